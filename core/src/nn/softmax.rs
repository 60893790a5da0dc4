//! Integer softmax by exponential lookup table.
//!
//! For a row of logits `z_j` (any integer scale), `z_max - z_j >= 0` is
//! rescaled by a multiplier into a table index `0..=255`; the table holds
//! `exp(-index * step)` in unsigned 16 bits. Probabilities come out in Q15
//! (`32768` = 1) for internal use (attention), or as int8 with scale 1/256 and
//! zero point -128 (TFLite's softmax output) from [`softmax_s8`].

use super::{NnError, check_len};
use crate::fixed::{DivU64, Multiplier, is_narrow, requantize, requantize_narrow};

/// Entries of an exponential table.
pub const EXP_TABLE_LEN: usize = 256;
/// Bytes of an exponential table (`u16` little-endian each).
pub const EXP_TABLE_BYTES: usize = 2 * EXP_TABLE_LEN;
/// One in Q15.
pub const Q15_ONE: u32 = 1 << 15;
/// Largest row length (keeps the sum of table entries in 32 bits).
pub const MAX_SOFTMAX_LEN: usize = 1 << 15;

/// A table of `exp(-i * step)`, read in place from little-endian bytes.
#[derive(Clone, Copy, Debug)]
pub struct ExpTable<'a> {
    bytes: &'a [u8],
}

impl<'a> ExpTable<'a> {
    /// Wrap [`EXP_TABLE_BYTES`] bytes. Entry 0 must be non-zero so a row sum is never 0.
    pub fn new(bytes: &'a [u8]) -> Result<Self, NnError> {
        check_len(bytes.len(), EXP_TABLE_BYTES)?;
        let t = Self { bytes };
        if t.get(0) == 0 {
            return Err(NnError::Param);
        }
        Ok(t)
    }

    /// Entry `i` (`i` clamped to the table).
    #[inline(always)]
    pub fn get(&self, i: usize) -> u32 {
        let i = i.min(EXP_TABLE_LEN - 1);
        u16::from_le_bytes([self.bytes[2 * i], self.bytes[2 * i + 1]]) as u32
    }
}

/// Encode `exp(-i * step) * 65535` for `i` in `0..256`.
#[cfg(any(test, feature = "std"))]
pub fn exp_table_bytes(step: f64) -> [u8; EXP_TABLE_BYTES] {
    let mut out = [0u8; EXP_TABLE_BYTES];
    for i in 0..EXP_TABLE_LEN {
        let v = ((-(i as f64) * step).exp() * 65535.0).round() as u16;
        out[2 * i..2 * i + 2].copy_from_slice(&v.to_le_bytes());
    }
    out
}

/// Step that makes the table span `exp(0)` to `exp(-range)`: beyond that the
/// weight is below 1/65535 and rounds to zero anyway.
pub const DEFAULT_EXP_RANGE: f64 = 12.0;

/// Table index of a non-negative logit gap.
#[inline(always)]
pub(crate) fn exp_index(gap: i32, mult: Multiplier) -> usize {
    let i = if is_narrow(mult) {
        requantize_narrow(gap, mult)
    } else {
        requantize(gap, mult)
    };
    i.clamp(0, EXP_TABLE_LEN as i32 - 1) as usize
}

/// Softmax of `logits` into Q15 probabilities `probs` (same length).
///
/// `mult` turns a logit gap into a table index: `s_logit / step`.
pub fn softmax_row_q15(
    logits: &[i32],
    mult: Multiplier,
    table: &ExpTable,
    probs: &mut [u16],
) -> Result<(), NnError> {
    if logits.is_empty() || logits.len() > MAX_SOFTMAX_LEN || !mult.is_valid() {
        return Err(NnError::Param);
    }
    check_len(probs.len(), logits.len())?;
    let max = logits.iter().copied().max().unwrap_or(0);
    let mut sum = 0u32;
    for (p, &z) in probs.iter_mut().zip(logits) {
        let e = table.get(exp_index(max.saturating_sub(z), mult));
        *p = e as u16;
        sum += e;
    }
    // sum >= table[0] > 0: the maximum itself contributes entry 0.
    let (half, by_sum) = (sum as u64 / 2, DivU64::new(sum as u64));
    for p in probs.iter_mut() {
        *p = by_sum.quotient(*p as u64 * Q15_ONE as u64 + half) as u16;
    }
    Ok(())
}

/// Softmax over the last axis of int8 logits (`rows x cols`); output int8 with
/// scale 1/256 and zero point -128. `mult` = `s_in / step`; `probs` needs `cols`
/// entries of scratch.
pub fn softmax_s8(
    rows: usize,
    cols: usize,
    mult: Multiplier,
    table: &ExpTable,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    let n = rows.checked_mul(cols).ok_or(NnError::Shape)?;
    if n == 0 {
        return Err(NnError::Shape);
    }
    check_len(input.len(), n)?;
    check_len(output.len(), n)?;
    if scratch.len() < cols + cols.div_ceil(2) {
        return Err(NnError::ScratchTooSmall);
    }
    let (logits, pw) = scratch.split_at_mut(cols);
    let probs: &mut [u16] = &mut bytemuck::cast_slice_mut(pw)[..cols];
    for (row, out) in input.chunks_exact(cols).zip(output.chunks_exact_mut(cols)) {
        for (l, &x) in logits.iter_mut().zip(row) {
            *l = x as i32;
        }
        softmax_row_q15(logits, mult, table, probs)?;
        for (o, &p) in out.iter_mut().zip(probs.iter()) {
            // Q15 -> Q8 with rounding, then shift by the zero point.
            *o = ((((p as i32) + 64) >> 7) - 128).clamp(-128, 127) as i8;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testutil::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn matches_float_softmax(rows in 1usize..4, cols in 1usize..50, seed in any::<u64>()) {
            let mut rng = Lcg(seed);
            let x = QTensor::random(&mut rng, rows * cols);
            let step = DEFAULT_EXP_RANGE / 255.0;
            let bytes = exp_table_bytes(step);
            let table = ExpTable::new(&bytes).unwrap();
            let mult = Multiplier::from_f64(x.scale as f64 / step).unwrap();
            let mut out = std::vec![0; rows * cols];
            let mut scratch = std::vec![0; cols * 2];
            softmax_s8(rows, cols, mult, &table, &x.q, &mut out, &mut scratch).unwrap();
            let xf = x.dequant();
            for r in 0..rows {
                let row = &xf[r * cols..(r + 1) * cols];
                let m = row.iter().cloned().fold(f64::MIN, f64::max);
                let s: f64 = row.iter().map(|v| (v - m).exp()).sum();
                for c in 0..cols {
                    let p = (row[c] - m).exp() / s;
                    let want = ((p * 256.0).round() - 128.0).clamp(-128.0, 127.0) as i32;
                    // Index rounding of the gap moves exp by up to step/2 (~2.4 %).
                    let tol = 1 + (p * 256.0 * 0.03).ceil() as i32;
                    prop_assert!((out[r * cols + c] as i32 - want).abs() <= tol, "{} vs {}", out[r * cols + c], want);
                }
            }
        }
    }
}
