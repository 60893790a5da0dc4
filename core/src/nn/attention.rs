//! Multi-head self-attention core: `softmax(Q K^T / sqrt(d)) V` per head.
//!
//! The input is the output of one fused QKV projection, `[tokens, 3 C]` with
//! one scale and zero point: per token `[q (C) | k (C) | v (C)]`, head `h`
//! using columns `h d .. (h + 1) d` of each, `d = C / heads`. Scores are exact
//! integer dot products; the softmax is [`softmax_row_q15`] (the `1 / sqrt(d)`
//! and the table step are folded into `score_mult`); the weighted sum of
//! values is accumulated in i32 and requantized to the int8 output `[tokens, C]`.
//! The output projection is a separate linear layer.

use super::dot::Isa;
use super::softmax::{ExpTable, MAX_SOFTMAX_LEN, softmax_row_q15};
use super::{NnError, check_len, check_rows};
use crate::fixed::{Multiplier, requantize};
use core::ops::Range;

/// Largest head width accepted (keeps scores and their gaps in i32).
pub const MAX_HEAD_DIM: usize = 4096;

/// Parameters of the attention core.
#[derive(Clone, Copy, Debug)]
pub struct AttentionArgs<'a> {
    /// Sequence length.
    pub tokens: usize,
    /// Model width `C`.
    pub width: usize,
    /// Number of heads (divides `width`).
    pub heads: usize,
    /// Zero point of the QKV tensor.
    pub qkv_zp: i32,
    /// Zero point of the output.
    pub out_zp: i32,
    /// `s_qkv^2 / (sqrt(d) step)`: score gap to exp-table index.
    pub score_mult: Multiplier,
    /// `exp(-i step)`.
    pub table: ExpTable<'a>,
    /// `s_qkv / (2^15 s_out)`: Q15-weighted values to output.
    pub out_mult: Multiplier,
}

/// Scratch (i32 words): one row of scores, one of Q15 probabilities, one head of sums.
pub fn attention_scratch_len(tokens: usize, width: usize, heads: usize) -> usize {
    tokens + tokens.div_ceil(2) + width / heads.max(1)
}

/// Validate parameters and buffer lengths.
pub fn attention_check(
    a: &AttentionArgs,
    input: usize,
    output: usize,
    scratch: usize,
) -> Result<(), NnError> {
    if a.tokens == 0 || a.width == 0 || a.heads == 0 {
        return Err(NnError::Shape);
    }
    if !a.width.is_multiple_of(a.heads)
        || a.width / a.heads > MAX_HEAD_DIM
        || a.tokens > MAX_SOFTMAX_LEN
        || !a.score_mult.is_valid()
        || !a.out_mult.is_valid()
    {
        return Err(NnError::Param);
    }
    let rows = a.tokens;
    check_len(input, rows.checked_mul(3 * a.width).ok_or(NnError::Shape)?)?;
    check_len(output, rows * a.width)?;
    if scratch < attention_scratch_len(a.tokens, a.width, a.heads) {
        return Err(NnError::ScratchTooSmall);
    }
    Ok(())
}

/// Run attention.
pub fn attention_s8(
    isa: Isa,
    a: &AttentionArgs,
    qkv: &[i8],
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    attention_check(a, qkv.len(), output.len(), scratch.len())?;
    attention_s8_rows(isa, a, qkv, 0..a.tokens, output, scratch)
}

/// The output rows of queries `rows` into `output` (`rows.len() * width`
/// values): one worker's share; bit-identical to the whole operator's.
/// `isa` picks the build of the loops (exact integers: the same bytes).
pub fn attention_s8_rows(
    isa: Isa,
    a: &AttentionArgs,
    qkv: &[i8],
    rows: Range<usize>,
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    let full = a.tokens.checked_mul(a.width).ok_or(NnError::Shape)?;
    attention_check(a, qkv.len(), full, scratch.len())?;
    check_rows(&rows, a.tokens, a.width, output.len())?;
    #[cfg(target_arch = "x86_64")]
    {
        if matches!(isa, Isa::Avx2 | Isa::AvxVnni | Isa::Avx512Vnni) && isa.available() {
            // SAFETY: AVX2 is available.
            return unsafe { rows_avx2(a, qkv, rows, output, scratch) };
        }
    }
    let _ = isa;
    rows_checked(a, qkv, rows, output, scratch)
}

/// [`rows_checked`] compiled for AVX2: the dot products and the weighted
/// sum of values vectorise.
///
/// # Safety
/// AVX2 available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn rows_avx2(
    a: &AttentionArgs,
    qkv: &[i8],
    rows: Range<usize>,
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    rows_checked(a, qkv, rows, output, scratch)
}

/// The loops, on arguments [`attention_s8_rows`] has checked.
#[inline(always)]
fn rows_checked(
    a: &AttentionArgs,
    qkv: &[i8],
    rows: Range<usize>,
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    let (t, c) = (a.tokens, a.width);
    let d = c / a.heads;
    let stride = 3 * c;
    let (scores, rest) = scratch.split_at_mut(t);
    let (pw, acc) = rest.split_at_mut(t.div_ceil(2));
    let probs: &mut [u16] = &mut bytemuck::cast_slice_mut(pw)[..t];
    let acc = &mut acc[..d];
    let z = a.qkv_zp;
    for h in 0..a.heads {
        for i in rows.clone() {
            let q = &qkv[i * stride + h * d..][..d];
            for (j, s) in scores.iter_mut().enumerate() {
                let k = &qkv[j * stride + c + h * d..][..d];
                *s = q
                    .iter()
                    .zip(k)
                    .map(|(&x, &y)| (x as i32 - z) * (y as i32 - z))
                    .sum();
            }
            softmax_row_q15(scores, a.score_mult, &a.table, probs)?;
            acc.fill(0);
            for (j, &p) in probs.iter().enumerate() {
                let v = &qkv[j * stride + 2 * c + h * d..][..d];
                for (s, &x) in acc.iter_mut().zip(v) {
                    *s += p as i32 * (x as i32 - z);
                }
            }
            let out = &mut output[(i - rows.start) * c + h * d..][..d];
            for (o, &s) in out.iter_mut().zip(acc.iter()) {
                *o = requantize(s, a.out_mult)
                    .saturating_add(a.out_zp)
                    .clamp(-128, 127) as i8;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::softmax::{DEFAULT_EXP_RANGE, exp_table_bytes};
    use crate::nn::testutil::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn matches_float_attention(t in 1usize..12, heads in 1usize..4, d in 1usize..9, seed in any::<u64>()) {
            let c = heads * d;
            let mut rng = Lcg(seed);
            let x = QTensor::random(&mut rng, t * 3 * c);
            let xf = x.dequant();
            let mut real = std::vec![0.0; t * c];
            for h in 0..heads { for i in 0..t {
                let s: std::vec::Vec<f64> = (0..t).map(|j| (0..d).map(|e| xf[i * 3 * c + h * d + e] * xf[j * 3 * c + c + h * d + e]).sum::<f64>() / (d as f64).sqrt()).collect();
                let m = s.iter().cloned().fold(f64::MIN, f64::max);
                let den: f64 = s.iter().map(|v| (v - m).exp()).sum();
                for e in 0..d {
                    real[i * c + h * d + e] = (0..t).map(|j| (s[j] - m).exp() / den * xf[j * 3 * c + 2 * c + h * d + e]).sum();
                }
            }}
            let oq = OutQuant::covering(&real, &mut rng);
            let step = DEFAULT_EXP_RANGE / 255.0;
            let tb = exp_table_bytes(step);
            let s2 = x.scale as f64 * x.scale as f64;
            let args = AttentionArgs { tokens: t, width: c, heads, qkv_zp: x.zp, out_zp: oq.zp,
                score_mult: Multiplier::from_f64(s2 / ((d as f64).sqrt() * step)).unwrap(),
                table: ExpTable::new(&tb).unwrap(),
                out_mult: Multiplier::from_f64(x.scale as f64 / (32768.0 * oq.scale as f64)).unwrap() };
            let mut out = std::vec![0; t * c];
            let mut scratch = std::vec![0; attention_scratch_len(t, c, heads)];
            attention_s8(Isa::Scalar, &args, &x.q, &mut out, &mut scratch).unwrap();
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut got = std::vec![0; t * c];
                attention_s8(isa, &args, &x.q, &mut got, &mut scratch).unwrap();
                prop_assert_eq!(&got, &out, "{:?}", isa);
            }
            // The exp table's index rounding perturbs each weight by up to ~2.4 %.
            let vmax = xf.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let tol = 1 + (0.05 * vmax / oq.scale as f64).ceil() as i32;
            assert_within(&out, &oq.quantize(&real, crate::nn::Act::NONE), tol)?;
        }
    }
}
