//! Shared helpers of the kernel tests: a tiny RNG, random quantized tensors
//! and the float-then-quantize golden outputs TFLite Micro compares against.

use crate::fixed::Multiplier;
use crate::nn::Act;
use crate::quant::{QParams, quantize_bias, quantize_symmetric, symmetric_scale};
use proptest::test_runner::TestCaseError;
use std::vec::Vec;

pub use crate::nn::encode_channel_params;

/// Deterministic 64-bit LCG (Knuth's constants).
pub struct Lcg(pub u64);

impl Lcg {
    pub fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 11
    }
    /// Uniform integer in `[lo, hi]`.
    pub fn range(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next() % ((hi - lo + 1) as u64)) as i64
    }
    /// Uniform in `[-1, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next() as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

/// A random activation tensor with random scale and zero point.
pub struct QTensor {
    pub q: Vec<i8>,
    pub scale: f32,
    pub zp: i32,
}

impl QTensor {
    pub fn random(rng: &mut Lcg, n: usize) -> Self {
        let scale = (0.005 + rng.unit().abs() * 0.05) as f32;
        let zp = rng.range(-60, 60) as i32;
        Self {
            q: (0..n).map(|_| rng.range(-128, 127) as i8).collect(),
            scale,
            zp,
        }
    }
    pub fn dequant(&self) -> Vec<f64> {
        self.q
            .iter()
            .map(|&q| self.scale as f64 * (q as i32 - self.zp) as f64)
            .collect()
    }
}

/// Random float weights quantized per output channel.
pub struct PerChannelWeights {
    pub q: Vec<i8>,
    pub scales: Vec<f32>,
    pub per: usize,
}

impl PerChannelWeights {
    pub fn random(rng: &mut Lcg, cout: usize, per: usize) -> Self {
        Self::from_layout(rng, cout, per, |c, i| c * per + i)
    }
    /// Random weights where element `i` of channel `c` sits at `index(c, i)`.
    pub fn from_layout(
        rng: &mut Lcg,
        cout: usize,
        per: usize,
        index: impl Fn(usize, usize) -> usize,
    ) -> Self {
        let mut q = std::vec![0i8; cout * per];
        let mut scales = Vec::new();
        for c in 0..cout {
            let f: Vec<f32> = (0..per).map(|_| (rng.unit() * 0.3) as f32).collect();
            let s = symmetric_scale(f.iter().fold(0.0f32, |m, v| m.max(v.abs())));
            for (i, &v) in f.iter().enumerate() {
                q[index(c, i)] = quantize_symmetric(v, s);
            }
            scales.push(s);
        }
        Self { q, scales, per }
    }
    /// Dequantize, where channel of element `j` is `chan(j)`.
    pub fn dequant_with(&self, chan: impl Fn(usize) -> usize) -> Vec<f64> {
        self.q
            .iter()
            .enumerate()
            .map(|(j, &q)| q as f64 * self.scales[chan(j)] as f64)
            .collect()
    }
    pub fn dequant(&self) -> Vec<f64> {
        self.dequant_with(|j| j / self.per)
    }
    /// Bias (real, quantized in place: the float reference uses the same rounded value)
    /// and multipliers for input/output scales.
    pub fn channel_params(&self, bias: &[f64], s_in: f32, s_out: f32) -> Vec<u8> {
        let p: Vec<(i32, Multiplier)> = self
            .scales
            .iter()
            .zip(bias)
            .map(|(&sw, &b)| {
                let acc_scale = s_in as f64 * sw as f64;
                (
                    quantize_bias(b as f32, acc_scale),
                    Multiplier::from_f64(acc_scale / s_out as f64).unwrap(),
                )
            })
            .collect();
        encode_channel_params(&p)
    }
}

/// Output quantization covering a set of real values.
pub struct OutQuant {
    pub scale: f32,
    pub zp: i32,
}

impl OutQuant {
    pub fn covering(real: &[f64], rng: &mut Lcg) -> Self {
        let (lo, hi) = real
            .iter()
            .fold((0.0f64, 0.0f64), |(a, b), &v| (a.min(v), b.max(v)));
        // Sometimes clip a little to exercise saturation.
        let f = if rng.range(0, 3) == 0 { 0.8 } else { 1.0 };
        let p = QParams::from_range((lo * f) as f32, (hi * f) as f32 + 1e-3);
        Self {
            scale: p.scale,
            zp: p.zero_point,
        }
    }
    pub fn params(&self) -> QParams {
        QParams {
            scale: self.scale,
            zero_point: self.zp,
        }
    }
    pub fn quantize(&self, real: &[f64], act: Act) -> Vec<i8> {
        real.iter()
            .map(|&r| {
                let q = self.params().quantize(r as f32);
                q.clamp(act.min, act.max)
            })
            .collect()
    }
}

/// Every element within `tol` quantized steps.
pub fn assert_within(got: &[i8], want: &[i8], tol: i32) -> Result<(), TestCaseError> {
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        if (g as i32 - w as i32).abs() > tol {
            return Err(TestCaseError::fail(std::format!(
                "element {i}: got {g}, want {w} (tolerance {tol})"
            )));
        }
    }
    if got.len() != want.len() {
        return Err(TestCaseError::fail("length differs"));
    }
    Ok(())
}

/// TFLM's tolerance for conv: one quantized step.
pub fn assert_within_one(got: &[i8], want: &[i8]) -> Result<(), TestCaseError> {
    assert_within(got, want, 1)
}

/// An operator's output computed as two channel shares, `0..cut` and
/// `cut..cout` (the non-empty ones): `part(channels, out)` writes one
/// share's `rows` rows, which are joined into whole rows of `cout`.
pub fn by_two_channel_shares<T: Copy + Default>(
    rows: usize,
    cout: usize,
    cut: usize,
    mut part: impl FnMut(core::ops::Range<usize>, &mut [T]),
) -> Vec<T> {
    let mut out = std::vec![T::default(); rows * cout];
    for ch in [0..cut, cut..cout].into_iter().filter(|c| !c.is_empty()) {
        let mut share = std::vec![T::default(); rows * ch.len()];
        part(ch.clone(), &mut share);
        for (row, p) in out.chunks_exact_mut(cout).zip(share.chunks_exact(ch.len())) {
            row[ch.clone()].copy_from_slice(p);
        }
    }
    out
}
