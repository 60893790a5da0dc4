//! Layer normalisation over the channels of each row, in integers only.
//!
//! With `C` channels, `d_i = C x_i - sum(x)` is `C` times the deviation from
//! the mean, exactly. `t = 2^8 sum(d_i^2) / C + eps_c2` equals
//! `2^8 C^2 (var + eps / s_in^2)` (8 fraction bits keep an epsilon below one
//! input step squared from rounding to zero), so `n_i = d_i / sqrt(t)` is the normalised value;
//! it is formed in Q12 with an integer square root (a fixed-point inverse
//! square root, computed once per row). Then per channel
//! `q = out_zp + beta_c + requantize(n_q12, gamma_c)` where the channel
//! parameters hold `beta_c = round(beta / s_out)` and
//! `gamma_c = gamma / (s_out 2^12)`.

use super::dot::Isa;
use super::{ChannelParams, NnError, check_len};
use crate::fixed::{DivU64, Multiplier, is_narrow, isqrt_u64, requantize, requantize_narrow};

/// Fraction bits of `t` (and of `eps_c2`).
const T_FRAC_BITS: u32 = 8;

/// Largest channel count accepted (keeps every intermediate in 64 bits).
pub const MAX_LAYER_NORM_CHANNELS: usize = 4096;

/// Parameters of a layer norm.
#[derive(Clone, Copy, Debug)]
pub struct LayerNormArgs<'a> {
    /// Rows (tokens).
    pub rows: usize,
    /// Channels normalised together.
    pub channels: usize,
    /// Input zero point (cancels out; kept for the record and checks).
    pub in_zp: i32,
    /// Output zero point.
    pub out_zp: i32,
    /// `round(eps / s_in^2 * C^2 * 2^8)`.
    pub eps_c2: u64,
    /// Per channel: `(beta_c, gamma_c)` as described above.
    pub params: ChannelParams<'a>,
}

/// `eps_c2` for a float epsilon and input scale.
pub fn layer_norm_eps(eps: f64, s_in: f32, channels: usize) -> u64 {
    let v = eps / (s_in as f64 * s_in as f64)
        * (channels as f64)
        * (channels as f64)
        * (1u64 << T_FRAC_BITS) as f64;
    if v >= 1.8e19 {
        u64::MAX
    } else {
        crate::fixed::round_half_away_f64(v.max(0.0)) as u64
    }
}

/// Fraction bits of the normalised value.
pub const NORM_FRAC_BITS: u32 = 12;

/// A row's sum and the divisor of its normalised values.
#[derive(Clone, Copy)]
struct RowNorm {
    sum: i64,
    /// `256 sqrt(t / 2^8)`, at least 1 so the division is defined.
    root: u64,
}

impl RowNorm {
    fn of(row: &[i8], eps_c2: u64) -> Self {
        let c = row.len() as u64;
        let (sum, sq) = row.iter().fold((0i64, 0u64), |(s, q), &x| {
            (s + x as i64, q + (x as i64 * x as i64) as u64)
        });
        // sum_i (C x_i - sum)^2 = C (C sum x^2 - sum^2), exactly (< 2^51),
        // and the bracket is >= 0 by Cauchy-Schwarz.
        let ss = c * (c * sq - (sum * sum) as u64);
        let t = (ss.saturating_mul(1 << T_FRAC_BITS) / c).saturating_add(eps_c2);
        let root = isqrt_u64(t.saturating_mul(1 << (16 - T_FRAC_BITS))).max(1);
        Self { sum, root }
    }
}

/// One output of the reference rule: `x` of a row of `cc` channels.
#[inline(always)]
fn normalise(x: i8, cc: i64, n: RowNorm, by_root: DivU64, param: (i32, Multiplier), zp: i32) -> i8 {
    let d = x as i64 * cc - n.sum;
    // n in Q12: d * 2^12 * 256 / root, rounded half away from zero
    // (|num| < 2^41: |d| <= 255 * 4096).
    let num = d << (NORM_FRAC_BITS + 8);
    let q = by_root.quotient(num.unsigned_abs() + n.root / 2) as i64;
    let nq = if num >= 0 { q } else { -q };
    let nq = nq.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
    let (beta, gamma) = param;
    let scaled = if is_narrow(gamma) {
        requantize_narrow(nq, gamma)
    } else {
        requantize(nq, gamma)
    };
    scaled
        .saturating_add(beta)
        .saturating_add(zp)
        .clamp(-128, 127) as i8
}

/// The reference rule for the rows of `input` from channel `from` on.
fn scalar_rows(a: &LayerNormArgs, input: &[i8], output: &mut [i8], from: usize) {
    let c = a.channels;
    for (row, out) in input.chunks_exact(c).zip(output.chunks_exact_mut(c)) {
        let n = RowNorm::of(row, a.eps_c2);
        let by_root = DivU64::new(n.root);
        for ch in from..c {
            out[ch] = normalise(row[ch], c as i64, n, by_root, a.params.get(ch), a.out_zp);
        }
    }
}

/// Normalise each row. `isa` picks the vector path (exact: the same bytes
/// as [`Isa::Scalar`]).
pub fn layer_norm_s8(
    isa: Isa,
    a: &LayerNormArgs,
    input: &[i8],
    output: &mut [i8],
) -> Result<(), NnError> {
    let c = a.channels;
    if a.rows == 0 || c == 0 {
        return Err(NnError::Shape);
    }
    if c > MAX_LAYER_NORM_CHANNELS || a.params.len() != c {
        return Err(NnError::Param);
    }
    let n = a.rows.checked_mul(c).ok_or(NnError::Shape)?;
    check_len(input.len(), n)?;
    check_len(output.len(), n)?;
    let (input, output) = (&input[..n], &mut output[..n]);
    #[cfg(target_arch = "x86_64")]
    {
        let lanes_ok =
            (0..c).all(|ch| is_narrow(a.params.get(ch).1)) && (-128..=127).contains(&a.out_zp);
        if lanes_ok
            && c >= 8
            && matches!(isa, Isa::Avx2 | Isa::AvxVnni | Isa::Avx512Vnni)
            && isa.available()
        {
            // SAFETY: AVX2 is available; lengths checked above.
            let done = unsafe { avx2::rows(a, input, output) };
            scalar_rows(a, input, output, done);
            return Ok(());
        }
    }
    let _ = isa;
    scalar_rows(a, input, output, 0);
    Ok(())
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{LayerNormArgs, NORM_FRAC_BITS, RowNorm};
    use crate::nn::requant::avx2::{
        add_zp_clamp_lanes, requantize_lanes, saturating_add_lanes, store_i8x8,
    };
    use core::arch::x86_64::*;

    /// Rows whose statistics are kept while a group of channels is swept.
    const BLOCK: usize = 32;

    /// Four lanes of the reference rule's `nq` from `d` (as f64) and its
    /// row's `root` and `half`. The floor of `a / root` in f64 is exact:
    /// `a < 2^42` and `root <= 2^32` are exact, and a quotient that is not
    /// an integer lies at least `1 / root` below the next one, more than its
    /// rounding error (`(a + root) 2^-53 / root`).
    #[inline]
    #[target_feature(enable = "avx2")]
    fn quotient(d: __m256d, root: __m256d, half: __m256d) -> __m128i {
        let num = _mm256_mul_pd(d, _mm256_set1_pd((1u64 << (NORM_FRAC_BITS + 8)) as f64));
        let abs = _mm256_andnot_pd(_mm256_set1_pd(-0.0), num);
        let q = _mm256_round_pd::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(_mm256_div_pd(
            _mm256_add_pd(abs, half),
            root,
        ));
        let signed = _mm256_blendv_pd(q, _mm256_sub_pd(_mm256_setzero_pd(), q), num);
        let clamped = _mm256_max_pd(
            _mm256_min_pd(signed, _mm256_set1_pd(i32::MAX as f64)),
            _mm256_set1_pd(i32::MIN as f64),
        );
        _mm256_cvttpd_epi32(clamped)
    }

    /// Channels `0..c / 8 * 8` of every row; returns the first channel left.
    ///
    /// # Safety
    /// AVX2 available; `input` and `output` hold `a.rows * a.channels`
    /// values; every gamma narrow and `a.out_zp` an int8.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn rows(a: &LayerNormArgs, input: &[i8], output: &mut [i8]) -> usize {
        let c = a.channels;
        let groups = c / 8;
        let (zp, lo, hi) = (
            _mm256_set1_epi32(a.out_zp),
            _mm256_set1_epi32(-128),
            _mm256_set1_epi32(127),
        );
        let cc = _mm256_set1_epi32(c as i32);
        for r0 in (0..a.rows).step_by(BLOCK) {
            let rows = (a.rows - r0).min(BLOCK);
            let mut stats = [(
                _mm256_setzero_si256(),
                _mm256_setzero_pd(),
                _mm256_setzero_pd(),
            ); BLOCK];
            for (r, s) in stats[..rows].iter_mut().enumerate() {
                let n = RowNorm::of(&input[(r0 + r) * c..][..c], a.eps_c2);
                // |sum| <= 128 * 4096 and root < 2^33: exact in i32 and f64.
                *s = (
                    _mm256_set1_epi32(n.sum as i32),
                    _mm256_set1_pd(n.root as f64),
                    _mm256_set1_pd((n.root / 2) as f64),
                );
            }
            for g in 0..groups {
                let (mut beta, mut m0, mut shift) = ([0i32; 8], [0i32; 8], [0i32; 8]);
                for i in 0..8 {
                    let (b, m) = a.params.get(g * 8 + i);
                    (beta[i], m0[i], shift[i]) = (b, m.m0, m.shift);
                }
                // SAFETY: eight readable i32 each.
                let (beta, m0, shift) = unsafe {
                    (
                        _mm256_loadu_si256(beta.as_ptr() as *const __m256i),
                        _mm256_loadu_si256(m0.as_ptr() as *const __m256i),
                        _mm256_loadu_si256(shift.as_ptr() as *const __m256i),
                    )
                };
                for (r, &(sum, root, half)) in stats[..rows].iter().enumerate() {
                    let at = (r0 + r) * c + g * 8;
                    // SAFETY: `at + 8 <= rows * c`: the group lies in the row.
                    let x = unsafe { _mm_loadl_epi64(input.as_ptr().add(at) as *const __m128i) };
                    // |x c - sum| <= 2^20.
                    let d = _mm256_sub_epi32(_mm256_mullo_epi32(_mm256_cvtepi8_epi32(x), cc), sum);
                    let lo4 = quotient(_mm256_cvtepi32_pd(_mm256_castsi256_si128(d)), root, half);
                    let hi4 = quotient(
                        _mm256_cvtepi32_pd(_mm256_extracti128_si256::<1>(d)),
                        root,
                        half,
                    );
                    let nq = _mm256_inserti128_si256::<1>(_mm256_castsi128_si256(lo4), hi4);
                    let v = saturating_add_lanes(requantize_lanes(nq, m0, shift), beta);
                    // SAFETY: as the load.
                    unsafe {
                        store_i8x8(
                            add_zp_clamp_lanes(v, zp, lo, hi),
                            output.as_mut_ptr().add(at),
                        )
                    };
                }
            }
        }
        groups * 8
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed::Multiplier;
    use crate::nn::testutil::*;
    use proptest::prelude::*;
    use std::vec::Vec;

    proptest! {
        #[test]
        fn matches_float_reference(rows in 1usize..5, c in 2usize..100, seed in any::<u64>()) {
            let mut rng = Lcg(seed);
            let x = QTensor::random(&mut rng, rows * c);
            let gamma: Vec<f64> = (0..c).map(|_| 0.5 + rng.unit() * 0.5).collect();
            let beta: Vec<f64> = (0..c).map(|_| rng.unit() * 0.2).collect();
            let eps = 1e-5;
            let xf = x.dequant();
            let mut real = Vec::new();
            for r in 0..rows {
                let row = &xf[r * c..(r + 1) * c];
                let mean = row.iter().sum::<f64>() / c as f64;
                let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / c as f64;
                for ch in 0..c {
                    real.push((row[ch] - mean) / (var + eps).sqrt() * gamma[ch] + beta[ch]);
                }
            }
            let oq = OutQuant::covering(&real, &mut rng);
            let params: Vec<(i32, Multiplier)> = (0..c)
                .map(|ch| (
                    crate::fixed::round_half_away_f64(beta[ch] / oq.scale as f64) as i32,
                    Multiplier::from_f64(gamma[ch] / (oq.scale as f64 * 4096.0)).unwrap(),
                ))
                .collect();
            let bytes = encode_channel_params(&params);
            let args = LayerNormArgs { rows, channels: c, in_zp: x.zp, out_zp: oq.zp,
                eps_c2: layer_norm_eps(eps, x.scale, c), params: ChannelParams::new(&bytes).unwrap() };
            let mut got = std::vec![0; rows * c];
            layer_norm_s8(Isa::Scalar, &args, &x.q, &mut got).unwrap();
            // beta is rounded separately from the product: up to two roundings.
            assert_within(&got, &oq.quantize(&real, crate::nn::Act::NONE), 2)?;
        }
    }

    fn random_multiplier(rng: &mut Lcg, narrow: bool) -> Multiplier {
        // Normalised mantissas of either sign, sometimes zero (what is_valid takes).
        let m0 = match rng.range(0, 9) {
            0 => 0,
            k => (rng.range(1 << 30, (1 << 31) - 1) * if k % 2 == 0 { 1 } else { -1 }) as i32,
        };
        let shift = if narrow {
            rng.range(-31, 0)
        } else {
            rng.range(-31, 8)
        } as i32;
        Multiplier { m0, shift }
    }

    proptest! {
        #[test]
        fn every_path_gives_the_scalar_bytes(
            rows in 1usize..70,
            c in 1usize..300,
            narrow in any::<bool>(),
            out_zp in -130i32..130,
            eps_c2 in prop_oneof![Just(0u64), 0u64..1 << 40, Just(u64::MAX)],
            seed in any::<u64>(),
        ) {
            let mut rng = Lcg(seed);
            // Constant, two-valued and full-range rows: the extremes of the variance.
            let spread = [0, 1, 127][rng.range(0, 2) as usize];
            let base = rng.range(-128, 127);
            let x: Vec<i8> = (0..rows * c)
                .map(|_| (base + rng.range(-spread, spread)).clamp(-128, 127) as i8)
                .collect();
            let params: Vec<(i32, Multiplier)> = (0..c)
                .map(|_| {
                    let beta = rng.range(i32::MIN as i64, i32::MAX as i64) as i32 >> rng.range(0, 31);
                    (beta, random_multiplier(&mut rng, narrow))
                })
                .collect();
            let bytes = encode_channel_params(&params);
            let Ok(params) = ChannelParams::new(&bytes) else {
                prop_assume!(false);
                unreachable!()
            };
            let args = LayerNormArgs { rows, channels: c, in_zp: 0, out_zp, eps_c2, params };
            let mut want = std::vec![0; rows * c];
            layer_norm_s8(Isa::Scalar, &args, &x, &mut want).unwrap();
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut got = std::vec![0; rows * c];
                layer_norm_s8(isa, &args, &x, &mut got).unwrap();
                prop_assert_eq!(&got, &want, "{:?}", isa);
            }
        }
    }

    #[test]
    fn constant_row_gives_beta() {
        let bytes = encode_channel_params(
            &[(
                5,
                Multiplier {
                    m0: 1 << 30,
                    shift: 0,
                },
            ); 4],
        );
        let args = LayerNormArgs {
            rows: 1,
            channels: 4,
            in_zp: 0,
            out_zp: -3,
            eps_c2: 0,
            params: ChannelParams::new(&bytes).unwrap(),
        };
        let mut out = [0i8; 4];
        layer_norm_s8(Isa::Scalar, &args, &[7, 7, 7, 7], &mut out).unwrap();
        assert_eq!(out, [2; 4]);
    }
}
