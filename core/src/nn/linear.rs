//! Fully connected layer over rows (tokens or pixels): `[rows, cin] x W^T`.
//!
//! Weights are `[cout][cin]`. The output is int8 (the usual case) or int32
//! with its own fine scale, for heads whose outputs are coordinates and need
//! more than 256 levels.

use super::dot::{Isa, block_rows, mac_gathered, reads_weight_sums, weight_sums};
use super::interleave;
use super::requant::{RequantTable, requant_rows, requant_table_len};
use super::{Act, ChannelParams, MAX_DOT_LEN, NnError, check_len, check_rows};
use crate::fixed::requantize;
use core::ops::Range;

/// Everything but the tensors.
#[derive(Clone, Copy, Debug)]
pub struct LinearArgs<'a> {
    /// Number of rows.
    pub rows: usize,
    /// Input features.
    pub cin: usize,
    /// Output features.
    pub cout: usize,
    /// Input zero point.
    pub in_zp: i32,
    /// Output zero point.
    pub out_zp: i32,
    /// Bias and multiplier per output feature.
    pub params: ChannelParams<'a>,
    /// Fused activation (int8 output only).
    pub act: Act,
}

/// Scratch (i32 words): a block of [`block_rows`] widened rows, their
/// accumulators, the weight sums and the decoded requantization table.
pub fn linear_scratch_len(cin: usize, cout: usize) -> usize {
    let p = block_rows(cin);
    (p * cin).div_ceil(2) + (p + 1) * cout + requant_table_len(cout)
}

/// Validate shapes, parameters and buffer lengths.
pub fn linear_check(
    a: &LinearArgs,
    input: usize,
    weights: usize,
    output: usize,
    scratch: usize,
) -> Result<(), NnError> {
    if a.rows == 0 || a.cin == 0 || a.cout == 0 {
        return Err(NnError::Shape);
    }
    if a.cin > MAX_DOT_LEN || !a.act.is_valid() || a.params.len() != a.cout {
        return Err(NnError::Param);
    }
    check_len(input, a.rows.checked_mul(a.cin).ok_or(NnError::Shape)?)?;
    check_len(output, a.rows.checked_mul(a.cout).ok_or(NnError::Shape)?)?;
    check_len(weights, a.cin.checked_mul(a.cout).ok_or(NnError::Shape)?)?;
    if scratch < linear_scratch_len(a.cin, a.cout) {
        return Err(NnError::ScratchTooSmall);
    }
    Ok(())
}

/// What the layer writes: int8 (requantized, with the fused activation) or
/// int32 (`q = out_zp + requantize(acc + bias)`, saturating, no activation).
pub trait LinearOut: Copy {
    /// Writes a block's accumulators `acc` (whole rows of `cout`) to `out`.
    fn emit(isa: Isa, a: &LinearArgs, acc: &[i32], table: &RequantTable, out: &mut [Self]);
}

impl LinearOut for i8 {
    fn emit(isa: Isa, a: &LinearArgs, acc: &[i32], table: &RequantTable, out: &mut [i8]) {
        requant_rows(isa, acc, a.cout, table, a.out_zp, a.act, out);
    }
}

impl LinearOut for i32 {
    fn emit(_: Isa, a: &LinearArgs, acc: &[i32], _: &RequantTable, out: &mut [i32]) {
        for (j, (o, &v)) in out.iter_mut().zip(acc).enumerate() {
            let (bias, m) = a.params.get(j % a.cout);
            *o = requantize(v.saturating_add(bias), m).saturating_add(a.out_zp);
        }
    }
}

/// The layer's output features `channels` alone (all of them for `None`):
/// its arguments and weight rows, for a worker's channel share.
pub fn linear_channels<'a, 'w>(
    a: &LinearArgs<'a>,
    weights: &'w [i8],
    channels: Option<Range<usize>>,
) -> Result<(LinearArgs<'a>, &'w [i8]), NnError> {
    let Some(ch) = channels else {
        return Ok((*a, weights));
    };
    let w = weights.get(ch.start.saturating_mul(a.cin)..ch.end.saturating_mul(a.cin));
    let sub = LinearArgs {
        cout: ch.len(),
        params: a.params.slice(ch)?,
        ..*a
    };
    Ok((sub, w.ok_or(NnError::BufferSize)?))
}

/// Checks a share `rows` of the layer whose output holds `out_len` values.
fn check_share(
    a: &LinearArgs,
    input: usize,
    weights: usize,
    rows: &Range<usize>,
    out_len: usize,
    scratch: usize,
) -> Result<(), NnError> {
    let full = a.rows.checked_mul(a.cout).ok_or(NnError::Shape)?;
    linear_check(a, input, weights, full, scratch)?;
    check_rows(rows, a.rows, a.cout, out_len)
}

/// The linear layer, int8 or int32 output by `O`.
pub fn linear<O: LinearOut>(
    isa: Isa,
    a: &LinearArgs,
    input: &[i8],
    weights: &[i8],
    output: &mut [O],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    linear_check(a, input.len(), weights.len(), output.len(), scratch.len())?;
    linear_rows(isa, a, input, weights, 0..a.rows, output, scratch)
}

/// Rows `rows` of [`linear`] into `output` (`rows.len() * cout` values):
/// one worker's share; bit-identical to the whole layer's. A block of rows
/// at a time is widened and accumulated, then written.
pub fn linear_rows<O: LinearOut>(
    isa: Isa,
    a: &LinearArgs,
    input: &[i8],
    weights: &[i8],
    rows: Range<usize>,
    output: &mut [O],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    check_share(
        a,
        input.len(),
        weights.len(),
        &rows,
        output.len(),
        scratch.len(),
    )?;
    let block = block_rows(a.cin);
    let (patch_words, rest) = scratch.split_at_mut((block * a.cin).div_ceil(2));
    let (wsum, rest) = rest.split_at_mut(a.cout);
    if reads_weight_sums(isa) {
        weight_sums(weights, a.cin, wsum);
    }
    let (table, acc) = rest.split_at_mut(requant_table_len(a.cout));
    let table = RequantTable::decode(&a.params, table);
    let groups = interleave::takes_groups(isa, a.cin);
    let mut r = rows.start;
    while r < rows.end {
        let np = block.min(rows.end - r);
        let block_rows = input[r * a.cin..(r + np) * a.cin].chunks_exact(a.cin);
        let (cin, zp) = (a.cin, a.in_zp);
        if groups {
            interleave::mac_rows_grouped(patch_words, block_rows, cin, zp, weights, a.cout, acc)?;
        } else {
            mac_gathered(
                isa,
                patch_words,
                block_rows,
                cin,
                zp,
                weights,
                wsum,
                a.cout,
                acc,
            )?;
        }
        let at = (r - rows.start) * a.cout;
        let acc = &acc[..np * a.cout];
        O::emit(isa, a, acc, &table, &mut output[at..at + acc.len()]);
        r += np;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testutil::*;
    use proptest::prelude::*;

    fn reference(
        x: &[f64],
        w: &[f64],
        b: &[f64],
        rows: usize,
        cin: usize,
        cout: usize,
    ) -> std::vec::Vec<f64> {
        (0..rows * cout)
            .map(|j| {
                let (r, c) = (j / cout, j % cout);
                b[c] + (0..cin)
                    .map(|i| x[r * cin + i] * w[c * cin + i])
                    .sum::<f64>()
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn matches_float_reference(rows in 1usize..7, cin in 1usize..70, cout in 1usize..20, relu in any::<bool>(), seed in any::<u64>()) {
            let mut rng = Lcg(seed);
            let x = QTensor::random(&mut rng, rows * cin);
            let w = PerChannelWeights::random(&mut rng, cout, cin);
            let b: std::vec::Vec<f64> = (0..cout).map(|_| rng.unit()).collect();
            let real = reference(&x.dequant(), &w.dequant(), &b, rows, cin, cout);
            let oq = OutQuant::covering(&real, &mut rng);
            let params = w.channel_params(&b, x.scale, oq.scale);
            let act = if relu { Act::relu(oq.zp) } else { Act::NONE };
            let args = LinearArgs { rows, cin, cout, in_zp: x.zp, out_zp: oq.zp, params: ChannelParams::new(&params).unwrap(), act };
            let mut scratch = std::vec![0; linear_scratch_len(cin, cout)];
            let mut got = std::vec![0; rows * cout];
            linear(Isa::Scalar, &args, &x.q, &w.q, &mut got, &mut scratch).unwrap();
            assert_within_one(&got, &oq.quantize(&real, act))?;
            let cut = (seed % (cout as u64 + 1)) as usize;
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut fast = std::vec![0; rows * cout];
                linear(isa, &args, &x.q, &w.q, &mut fast, &mut scratch).unwrap();
                prop_assert_eq!(&fast, &got, "{:?}", isa);
                let shares = by_two_channel_shares(rows, cout, cut, |ch, out: &mut [i8]| {
                    let (a, w) = linear_channels(&args, &w.q, Some(ch)).unwrap();
                    linear_rows(isa, &a, &x.q, w, 0..rows, out, &mut scratch).unwrap();
                });
                prop_assert_eq!(&shares, &got, "{:?}, channels cut at {}", isa, cut);
            }
        }

        #[test]
        fn many_rows_cross_blocks(rows in 17usize..40, seed in any::<u64>()) {
            // cin = 2000 gives blocks of 16 rows: several blocks and a remainder.
            let (cin, cout) = (2000, 5);
            let mut rng = Lcg(seed);
            let x = QTensor::random(&mut rng, rows * cin);
            let w = PerChannelWeights::random(&mut rng, cout, cin);
            let b: std::vec::Vec<f64> = (0..cout).map(|_| rng.unit()).collect();
            let real = reference(&x.dequant(), &w.dequant(), &b, rows, cin, cout);
            let oq = OutQuant::covering(&real, &mut rng);
            let params = w.channel_params(&b, x.scale, oq.scale);
            let args = LinearArgs { rows, cin, cout, in_zp: x.zp, out_zp: oq.zp, params: ChannelParams::new(&params).unwrap(), act: Act::NONE };
            let mut scratch = std::vec![0; linear_scratch_len(cin, cout)];
            let mut got = std::vec![0; rows * cout];
            linear(Isa::Scalar, &args, &x.q, &w.q, &mut got, &mut scratch).unwrap();
            assert_within_one(&got, &oq.quantize(&real, Act::NONE))?;
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut fast = std::vec![0; rows * cout];
                linear(isa, &args, &x.q, &w.q, &mut fast, &mut scratch).unwrap();
                prop_assert_eq!(&fast, &got, "{:?}", isa);
            }
        }

        #[test]
        fn int32_output_is_fine_grained(rows in 1usize..4, cin in 1usize..40, cout in 1usize..12, seed in any::<u64>()) {
            let mut rng = Lcg(seed);
            let x = QTensor::random(&mut rng, rows * cin);
            let w = PerChannelWeights::random(&mut rng, cout, cin);
            let b: std::vec::Vec<f64> = (0..cout).map(|_| rng.unit()).collect();
            let real = reference(&x.dequant(), &w.dequant(), &b, rows, cin, cout);
            let s_out = 1.0f32 / 4096.0;
            let params = w.channel_params(&b, x.scale, s_out);
            let args = LinearArgs { rows, cin, cout, in_zp: x.zp, out_zp: 0, params: ChannelParams::new(&params).unwrap(), act: Act::NONE };
            let mut scratch = std::vec![0; linear_scratch_len(cin, cout)];
            let mut got = std::vec![0i32; rows * cout];
            linear(Isa::detect(), &args, &x.q, &w.q, &mut got, &mut scratch).unwrap();
            for (g, r) in got.iter().zip(&real) {
                // Bias rounding is below one accumulator step; allow that plus one output step.
                let tol = 1.5 + (x.scale as f64 * 0.3 / 127.0) / s_out as f64;
                prop_assert!((*g as f64 * s_out as f64 - r).abs() / (s_out as f64) <= tol, "{} vs {}", *g as f64 * s_out as f64, r);
            }
            let cut = (seed % (cout as u64 + 1)) as usize;
            let shares = by_two_channel_shares(rows, cout, cut, |ch, out: &mut [i32]| {
                let (a, w) = linear_channels(&args, &w.q, Some(ch)).unwrap();
                linear_rows(Isa::detect(), &a, &x.q, w, 0..rows, out, &mut scratch).unwrap();
            });
            prop_assert_eq!(&shares, &got, "channels cut at {}", cut);
        }
    }
}
