//! 2-D convolution, groups = 1, int8 in / int8 out, per-channel weights.
//!
//! Weights are OHWI (`[cout][k_h][k_w][cin]`). For each output pixel the
//! receptive field is gathered into a patch, a block of patches at a time,
//! and the block runs against every weight row: i16 patches (input minus its
//! zero point, padding as 0) through [`mac_rows`](super::dot::mac_rows), or on
//! the VNNI paths u8 patches (input + 128, padding `in_zp + 128`) through
//! [`mac_rows_bytes`](super::dot::mac_rows_bytes). The Cortex-M DSP path
//! runs its own layout of interleaved pixel groups ([`super::interleave`]).

use super::dot::{
    Isa, block_rows, byte_patch_stride, gather, gather_bytes, gathers_in_layout, mac_rows_bytes,
    mac_rows_in_layout, mac_rows_strided, reads_weight_sums, takes_byte_patches, weight_sums,
    wide_patch_stride,
};
use super::interleave;
use super::packed::{
    MIN_PACKED_PIXELS, Segments, mac_rows_packed, pack_weights, packed_bytes, takes_packed,
};
use super::requant::{RequantTable, requant_rows, requant_table_len};
use super::window::{Dims, Window};
use super::{Act, ChannelParams, MAX_DOT_LEN, NnError, check_len, check_rows};
use crate::fixed::requantize_to_i8;
use core::ops::Range;

/// Everything but the tensors, for the whole convolution family
/// (conv2d, depthwise, transposed).
#[derive(Clone, Copy, Debug)]
pub struct ConvArgs<'a> {
    /// Input dimensions.
    pub input: Dims,
    /// Output dimensions.
    pub output: Dims,
    /// Kernel, stride, padding.
    pub window: Window,
    /// Input zero point.
    pub in_zp: i32,
    /// Output zero point.
    pub out_zp: i32,
    /// Bias and multiplier per output channel.
    pub params: ChannelParams<'a>,
    /// Fused activation.
    pub act: Act,
}

/// Arguments of [`conv2d_s8`].
pub type Conv2dArgs<'a> = ConvArgs<'a>;

/// Length of one receptive-field patch.
fn patch_len(input: Dims, window: &Window) -> usize {
    window.k_h as usize * window.k_w as usize * input.c as usize
}

/// Values per output channel's weight row (`k_h * k_w * cin`).
pub fn weight_row_len(a: &ConvArgs) -> usize {
    patch_len(a.input, &a.window)
}

/// The convolution of output channels `channels` alone (all of them for
/// `None`): its arguments and weight rows, for a worker's channel share.
pub fn conv2d_channels<'a, 'w>(
    a: &ConvArgs<'a>,
    weights: &'w [i8],
    channels: Option<Range<usize>>,
) -> Result<(ConvArgs<'a>, &'w [i8]), NnError> {
    let Some(ch) = channels else {
        return Ok((*a, weights));
    };
    let len = weight_row_len(a);
    let w = weights.get(ch.start.saturating_mul(len)..ch.end.saturating_mul(len));
    let c = u16::try_from(ch.len()).map_err(|_| NnError::Param)?;
    let sub = ConvArgs {
        output: Dims { c, ..a.output },
        params: a.params.slice(ch)?,
        ..*a
    };
    Ok((sub, w.ok_or(NnError::BufferSize)?))
}

/// Scratch (in i32 words) that [`conv2d_s8`] needs: a block of
/// [`block_rows`] i16 patches, as many rows of accumulators, the weight sums
/// and the decoded requantization table.
pub fn conv2d_scratch_len(input: Dims, window: &Window, output: Dims) -> usize {
    let len = patch_len(input, window);
    let p = block_rows(len);
    let cout = output.c as usize;
    (p * len).div_ceil(2) + (p + 1) * cout + requant_table_len(cout)
}

/// Validate shapes, parameters and buffer lengths.
pub fn conv2d_check(
    a: &ConvArgs,
    input: usize,
    weights: usize,
    output: usize,
    scratch: usize,
) -> Result<(), NnError> {
    a.window.check_forward(a.input, a.output)?;
    let len = patch_len(a.input, &a.window);
    if len > MAX_DOT_LEN || !a.act.is_valid() || a.params.len() != a.output.c as usize {
        return Err(NnError::Param);
    }
    check_len(input, a.input.elems()?)?;
    check_len(output, a.output.elems()?)?;
    check_len(weights, len * a.output.c as usize)?;
    if scratch < conv2d_scratch_len(a.input, &a.window, a.output) {
        return Err(NnError::ScratchTooSmall);
    }
    Ok(())
}

/// Gather the receptive field of output pixel `(oy, ox)` into `patch`:
/// `copy` converts each contiguous run of input values, `pad` stands for
/// the taps outside the image.
fn fill_patch<T: Copy>(
    a: &ConvArgs,
    input: &[i8],
    (oy, ox): (usize, usize),
    patch: &mut [T],
    pad: T,
    copy: impl Fn(&[i8], &mut [T]),
) {
    let (dims, w) = (a.input, &a.window);
    let (ih, iw, c) = (dims.h as isize, dims.w as isize, dims.c as usize);
    let row = w.k_w as usize * c;
    let ix0 = (ox * w.stride_w as usize) as isize - w.pad_left as isize;
    // With no dilation a kernel row wholly inside the image is one
    // contiguous run of the HWC input: gather it in one go.
    let row_inside = w.dilation == 1 && ix0 >= 0 && ix0 + w.k_w as isize <= iw;
    let mut o = 0;
    for ky in 0..w.k_h as isize {
        let iy =
            (oy * w.stride_h as usize) as isize - w.pad_top as isize + ky * w.dilation as isize;
        if iy < 0 || iy >= ih {
            patch[o..o + row].fill(pad);
            o += row;
            continue;
        }
        if row_inside {
            let s = ((iy * iw + ix0) as usize) * c;
            copy(&input[s..s + row], &mut patch[o..o + row]);
            o += row;
            continue;
        }
        for kx in 0..w.k_w as isize {
            let ix = ix0 + kx * w.dilation as isize;
            let dst = &mut patch[o..o + c];
            if ix >= 0 && ix < iw {
                let s = ((iy * iw + ix) as usize) * c;
                copy(&input[s..s + c], dst);
            } else {
                dst.fill(pad);
            }
            o += c;
        }
    }
}

/// Patch `p`'s output pixel, row-major from `first`.
fn pixel(a: &ConvArgs, first: usize, p: usize) -> (usize, usize) {
    let ow = a.output.w as usize;
    ((first + p) / ow, (first + p) % ow)
}

/// Requantize `acc` (one pixel's accumulators) into `out`.
#[inline]
pub(crate) fn requant_row(
    acc: &[i32],
    params: &ChannelParams,
    out_zp: i32,
    act: Act,
    out: &mut [i8],
) {
    for (c, (o, &a)) in out.iter_mut().zip(acc).enumerate() {
        let (bias, m) = params.get(c);
        *o = requantize_to_i8(a.saturating_add(bias), m, out_zp, act.min, act.max);
    }
}

/// Run the convolution.
pub fn conv2d_s8(
    isa: Isa,
    a: &ConvArgs,
    input: &[i8],
    weights: &[i8],
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    conv2d_check(a, input.len(), weights.len(), output.len(), scratch.len())?;
    conv2d_s8_rows(
        isa,
        a,
        input,
        weights,
        0..a.output.pixels(),
        output,
        scratch,
    )
}

/// Output pixels `pixels` (row-major) of the convolution into `output`
/// (`pixels.len() * cout` values): one worker's share when the host splits
/// an operator across threads. Bit-identical to [`conv2d_s8`]'s.
pub fn conv2d_s8_rows(
    isa: Isa,
    a: &ConvArgs,
    input: &[i8],
    weights: &[i8],
    pixels: Range<usize>,
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    let full = a.output.elems()?;
    conv2d_check(a, input.len(), weights.len(), full, scratch.len())?;
    if interleave::applies(isa, a.input, &a.window, a.output.c as usize) {
        return interleave::conv_rows(a, input, weights, pixels, output, scratch);
    }
    let cout = a.output.c as usize;
    check_rows(&pixels, a.output.pixels(), cout, output.len())?;
    let len = patch_len(a.input, &a.window);
    let block = block_rows(len);
    // The table first: the packed path may take all the words after it.
    let (table, rest) = scratch.split_at_mut(requant_table_len(cout));
    let table = RequantTable::decode(&a.params, table);
    let patch = (block * len).div_ceil(2);
    let bytes = takes_byte_patches(isa) && block * byte_patch_stride(len) <= 4 * patch;
    if !bytes && let Some(plan) = RowPlan::new(isa, a, pixels.len(), (patch, rest.len()), block) {
        return conv_rows_packed(
            isa,
            a,
            (input, weights),
            &plan,
            rest,
            &table,
            (pixels, output),
        );
    }
    let (patch_words, rest) = rest.split_at_mut(patch);
    let (wsum, acc) = rest.split_at_mut(cout);
    if reads_weight_sums(isa) {
        weight_sums(weights, len, wsum);
    }
    // Padded i16 patches take more room: fewer of them per block.
    let block = if bytes {
        block
    } else {
        block.min(2 * patch_words.len() / wide_patch_stride(isa, len))
    };
    let mut n = pixels.start;
    while n < pixels.end {
        let np = block.min(pixels.end - n);
        if bytes {
            mac_bytes(isa, a, input, weights, (n, np), patch_words, wsum, acc)?;
        } else {
            mac_wide(isa, a, input, weights, (n, np), patch_words, wsum, acc)?;
        }
        let o = n - pixels.start;
        let out = &mut output[o * cout..(o + np) * cout];
        requant_rows(isa, &acc[..np * cout], cout, &table, a.out_zp, a.act, out);
        n += np;
    }
    Ok(())
}

/// The packed path of a convolution ([`super::packed`]): the kernel's rows
/// read where they lie in the input rows a window spans, widened to i16
/// `x - in_zp` with the padding as 0, so no patch is gathered. The words
/// after the requantization table hold the packed weights, the widened
/// rows of `tile` output columns and, last, the accumulators of `block`
/// pixels.
struct RowPlan {
    /// A pixel's row: a segment of `k_w * cin` values per kernel row, one
    /// widened row (`row_len(tile)`) to the next.
    segs: Segments,
    /// i16 from one output pixel's row to the next's.
    pstep: usize,
    /// Words of the packed weights at the front.
    head: usize,
    /// Output columns whose input rows are widened at a time.
    tile: usize,
    /// Pixels per kernel call.
    block: usize,
}

/// Pixels per kernel call where the widened rows are cut into tiles.
const TILE_BLOCK: usize = 16;

impl RowPlan {
    /// Where the packed kernel runs `isa` for this window and `pixels` make
    /// packing pay: the whole output row's widened rows in the patch area
    /// (`words.0`) as the other paths lay it out, or else tiles of output
    /// columns in all the `words.1` after the table, `block` pixels a call.
    fn new(
        isa: Isa,
        a: &ConvArgs,
        pixels: usize,
        words: (usize, usize),
        block: usize,
    ) -> Option<Self> {
        let (w, cin, cout) = (&a.window, a.input.c as usize, a.output.c as usize);
        let (kh, kw, sw) = (w.k_h as usize, w.k_w as usize, w.stride_w as usize);
        let ow = a.output.w as usize;
        let segs = |tile: usize| Segments {
            count: kh,
            len: kw * cin,
            step: row_len(tile, kw, sw, cin),
        };
        let rows_words = |tile: usize| (kh * row_len(tile, kw, sw, cin)).div_ceil(2);
        let head = packed_bytes(segs(ow).packed_len(), cout).div_ceil(4);
        let pays = pixels >= MIN_PACKED_PIXELS && takes_packed(isa, segs(ow).packed_len());
        if w.dilation != 1 || !pays || ow == 0 {
            return None;
        }
        let (tile, block) = if head + rows_words(ow) <= words.0 {
            (ow, block)
        } else {
            // The widest tile that fits beside the weights and accumulators.
            let free = words.1.checked_sub(head + TILE_BLOCK * cout)?;
            let tile = widest_tile(free, (kh, kw, sw, cin))?.min(ow);
            (tile >= TILE_BLOCK.min(ow)).then_some((tile, TILE_BLOCK))?
        };
        Some(RowPlan {
            segs: segs(tile),
            pstep: sw * cin,
            head,
            tile,
            block,
        })
    }
}

/// i16 of one widened input row for `tile` output columns (one to spare
/// for a segment's odd pair).
const fn row_len(tile: usize, kw: usize, sw: usize, cin: usize) -> usize {
    ((tile - 1) * sw + kw) * cin + 1
}

/// The most output columns whose `kh` widened rows fit `free` words: the
/// largest `t >= 1` with `kh * row_len(t) <= 2 free`, if any.
fn widest_tile(free: usize, (kh, kw, sw, cin): (usize, usize, usize, usize)) -> Option<usize> {
    let per_row = free.checked_mul(2)? / kh.max(1);
    let cols = per_row.checked_sub(1)? / cin.max(1);
    Some(cols.checked_sub(kw)? / sw.max(1) + 1)
}

/// [`conv2d_s8_rows`] on the packed path: output row by output row and
/// tile by tile, the input rows its window spans widened once, then the
/// tile's pixels in blocks through the packed kernel and requantization.
fn conv_rows_packed(
    isa: Isa,
    a: &ConvArgs,
    (input, weights): (&[i8], &[i8]),
    plan: &RowPlan,
    words: &mut [i32],
    table: &RequantTable,
    (pixels, output): (Range<usize>, &mut [i8]),
) -> Result<(), NnError> {
    let (cout, ow) = (a.output.c as usize, a.output.w as usize);
    let (head, rest) = words.split_at_mut(plan.head);
    pack_weights(weights, plan.segs, cout, bytemuck::cast_slice_mut(head))?;
    let packed: &[i8] = bytemuck::cast_slice(head);
    let acc_at = rest
        .len()
        .checked_sub(plan.block * cout)
        .ok_or(NnError::ScratchTooSmall)?;
    let (rows, acc) = rest.split_at_mut(acc_at);
    let rows: &mut [i16] = bytemuck::cast_slice_mut(rows);
    let sw = a.window.stride_w as usize;
    // A short last tile widens the full tile's columns; it reads fewer.
    let rows = &mut rows[..plan.segs.count * plan.segs.step];
    let mut n = pixels.start;
    while n < pixels.end {
        let (oy, ox) = (n / ow, n % ow);
        let end = pixels.end.min((oy + 1) * ow) - oy * ow;
        let top = (oy * a.window.stride_h as usize) as isize - a.window.pad_top as isize;
        for x0 in (ox..end).step_by(plan.tile) {
            let x1 = end.min(x0 + plan.tile);
            let left = (x0 * sw) as isize - a.window.pad_left as isize;
            widen_rows(
                isa,
                (input, a.input, a.in_zp),
                (top, left),
                rows,
                plan.segs.step,
            );
            for first in (x0..x1).step_by(plan.block) {
                let np = plan.block.min(x1 - first);
                let x = &rows[(first - x0) * plan.pstep..];
                mac_rows_packed(isa, x, np, plan.pstep, plan.segs, packed, cout, acc)?;
                let o = oy * ow + first - pixels.start;
                let dst = &mut output[o * cout..(o + np) * cout];
                requant_rows(isa, &acc[..np * cout], cout, table, a.out_zp, a.act, dst);
            }
        }
        n = oy * ow + end;
    }
    Ok(())
}

/// Input rows `origin.0..` of `d`-shaped `input`, one per `row_len`-long
/// row of `rows`, over the columns from `origin.1`, as `x - in_zp` in i16,
/// 0 outside the image (the last value of each row is a spare, 0).
pub(super) fn widen_rows(
    isa: Isa,
    (input, d, in_zp): (&[i8], Dims, i32),
    origin: (isize, isize),
    rows: &mut [i16],
    row_len: usize,
) {
    let (iw, cin) = (d.w as isize, d.c as usize);
    let cols = ((row_len - 1) / cin.max(1)) as isize;
    // The image's columns among the row's: from u0 to u1.
    let u0 = (-origin.1).clamp(0, cols);
    let u1 = (iw - origin.1).clamp(u0, cols);
    let (u0, u1, c0) = (u0 as usize, u1 as usize, (origin.1 + u0) as usize);
    for (r, row) in rows.chunks_exact_mut(row_len).enumerate() {
        let iy = origin.0 + r as isize;
        if iy < 0 || iy >= d.h as isize || u1 == u0 {
            row.fill(0);
            continue;
        }
        let src = &input[(iy as usize * iw as usize + c0) * cin..][..(u1 - u0) * cin];
        row[..u0 * cin].fill(0);
        gather(isa, src, in_zp, &mut row[u0 * cin..u1 * cin]);
        row[u1 * cin..].fill(0);
    }
}

/// Accumulators of the `np` pixels from `first` on i16 patches `x - in_zp`
/// (the DSP path's own order where it can gather straight into it).
#[allow(clippy::too_many_arguments)]
fn mac_wide(
    isa: Isa,
    a: &ConvArgs,
    input: &[i8],
    weights: &[i8],
    (first, np): (usize, usize),
    words: &mut [i32],
    wsum: &[i32],
    acc: &mut [i32],
) -> Result<(), NnError> {
    let (cout, len) = (a.output.c as usize, patch_len(a.input, &a.window));
    let patches: &mut [i16] = bytemuck::cast_slice_mut(words);
    // Each tap's run of `cin` values starts on a multiple of `cin`: when the
    // kernel's layout can be written run by run, gather straight into it.
    let in_layout = gathers_in_layout(isa, a.input.c as usize);
    // The DSP layout only where every run starts on a quad.
    let gather_isa = if isa == Isa::Dsp && !in_layout {
        Isa::Scalar
    } else {
        isa
    };
    let copy = |s: &[i8], d: &mut [i16]| gather(gather_isa, s, a.in_zp, d);
    if in_layout {
        for (p, patch) in patches.chunks_exact_mut(len).take(np).enumerate() {
            fill_patch(a, input, pixel(a, first, p), patch, 0, copy);
        }
        return mac_rows_in_layout(isa, patches, np, len, a.in_zp, weights, wsum, cout, acc);
    }
    let stride = wide_patch_stride(isa, len);
    for (p, patch) in patches.chunks_exact_mut(stride).take(np).enumerate() {
        let (body, zeros) = patch.split_at_mut(len);
        fill_patch(a, input, pixel(a, first, p), body, 0, copy);
        zeros.fill(0);
    }
    mac_rows_strided(
        isa, patches, np, len, stride, a.in_zp, weights, wsum, cout, acc,
    )
}

/// [`mac_wide`] on u8 patches `x + 128` for the VNNI paths, each padded
/// with zeros to [`byte_patch_stride`] so no pixel has a scalar tail.
#[allow(clippy::too_many_arguments)]
fn mac_bytes(
    isa: Isa,
    a: &ConvArgs,
    input: &[i8],
    weights: &[i8],
    (first, np): (usize, usize),
    words: &mut [i32],
    wsum: &[i32],
    acc: &mut [i32],
) -> Result<(), NnError> {
    let (cout, len) = (a.output.c as usize, patch_len(a.input, &a.window));
    let stride = byte_patch_stride(len);
    let patches: &mut [u8] = bytemuck::cast_slice_mut(words);
    let pad = (a.in_zp + 128) as u8;
    for (p, patch) in patches.chunks_exact_mut(stride).take(np).enumerate() {
        let (body, zeros) = patch.split_at_mut(len);
        fill_patch(a, input, pixel(a, first, p), body, pad, gather_bytes);
        zeros.fill(0);
    }
    mac_rows_bytes(
        isa, patches, np, len, stride, a.in_zp, weights, wsum, cout, acc,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testutil::*;
    use proptest::prelude::*;
    use std::vec::Vec;

    /// Float twin: dequantize, convolve in f64, quantize.
    fn conv2d_f64(
        input: &[f64],
        d: Dims,
        w: &[f64],
        bias: &[f64],
        win: &Window,
        o: Dims,
    ) -> Vec<f64> {
        let mut out = std::vec![0.0; o.elems().unwrap()];
        for oy in 0..o.h as isize {
            for ox in 0..o.w as isize {
                for co in 0..o.c as usize {
                    let mut s = bias[co];
                    for ky in 0..win.k_h as isize {
                        for kx in 0..win.k_w as isize {
                            let iy = oy * win.stride_h as isize - win.pad_top as isize
                                + ky * win.dilation as isize;
                            let ix = ox * win.stride_w as isize - win.pad_left as isize
                                + kx * win.dilation as isize;
                            if iy < 0 || ix < 0 || iy >= d.h as isize || ix >= d.w as isize {
                                continue;
                            }
                            for ci in 0..d.c as usize {
                                let xi = ((iy * d.w as isize + ix) as usize) * d.c as usize + ci;
                                let wi = ((co * win.k_h as usize + ky as usize) * win.k_w as usize
                                    + kx as usize)
                                    * d.c as usize
                                    + ci;
                                s += input[xi] * w[wi];
                            }
                        }
                    }
                    out[(oy as usize * o.w as usize + ox as usize) * o.c as usize + co] = s;
                }
            }
        }
        out
    }

    /// Random input and weights for `win` over `d` to `cout` channels, with
    /// the output's dimensions; `None` where the window does not fit.
    fn random_case(
        d: Dims,
        cout: u16,
        win: &Window,
        rng: &mut Lcg,
    ) -> Option<(Dims, Dims, QTensor, PerChannelWeights)> {
        let (oh, ow) = win.forward_out(d.h, d.w).ok()?;
        let o = Dims::new(oh as u16, ow as u16, cout);
        let qin = QTensor::random(rng, d.elems().unwrap());
        let len = win.k_h as usize * win.k_w as usize * d.c as usize;
        let wq = PerChannelWeights::random(rng, cout as usize, len);
        Some((d, o, qin, wq))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn matches_float_reference(
            h in 1u16..9, w in 1u16..9, cin in 1u16..9, cout in 1u16..9,
            k in 1u8..4, s in 1u8..3, p in 0u8..2, dil in 1u8..3, relu in any::<bool>(), seed in any::<u64>()
        ) {
            let win = Window { dilation: dil, ..Window::square(k, s, p) };
            let mut rng = Lcg(seed);
            let case = random_case(Dims::new(h, w, cin), cout, &win, &mut rng);
            prop_assume!(case.is_some(), "the window does not fit the input");
            let (d, o, qin, wq) = case.unwrap();
            let bias_f: Vec<f64> = (0..cout).map(|_| rng.unit() * 0.5).collect();
            let real = conv2d_f64(&qin.dequant(), d, &wq.dequant(), &bias_f, &win, o);
            let out_q = OutQuant::covering(&real, &mut rng);
            let params = wq.channel_params(&bias_f, qin.scale, out_q.scale);
            let act = if relu { Act::relu(out_q.zp) } else { Act::NONE };
            let args = ConvArgs { input: d, output: o, window: win, in_zp: qin.zp, out_zp: out_q.zp,
                params: ChannelParams::new(&params).unwrap(), act };
            let mut scratch = std::vec![0i32; conv2d_scratch_len(d, &win, o)];
            let mut got = std::vec![0i8; o.elems().unwrap()];
            conv2d_s8(Isa::Scalar, &args, &qin.q, &wq.q, &mut got, &mut scratch).unwrap();
            let want = out_q.quantize(&real, act);
            assert_within_one(&got, &want)?;
            let (px, cut) = (o.pixels(), (seed % (cout as u64 + 1)) as usize);
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut fast = std::vec![0i8; got.len()];
                conv2d_s8(isa, &args, &qin.q, &wq.q, &mut fast, &mut scratch).unwrap();
                prop_assert_eq!(&fast, &got, "{:?}", isa);
                let shares = by_two_channel_shares(px, cout as usize, cut, |ch, out| {
                    let (a, w) = conv2d_channels(&args, &wq.q, Some(ch)).unwrap();
                    conv2d_s8_rows(isa, &a, &qin.q, w, 0..px, out, &mut scratch).unwrap();
                });
                prop_assert_eq!(&shares, &got, "{:?}, channels cut at {}", isa, cut);
            }
        }
    }

    /// A random case for `win` with the packed path's fixed multipliers:
    /// its dimensions, input, weights and encoded channel parameters.
    fn packed_case(
        d: Dims,
        cout: u16,
        win: &Window,
        seed: u64,
    ) -> Option<(Dims, QTensor, PerChannelWeights, Vec<u8>)> {
        let mut rng = Lcg(seed);
        let (_, o, qin, wq) = random_case(d, cout, win, &mut rng)?;
        let params = (0..cout).map(|_| {
            let m = crate::fixed::Multiplier {
                m0: 1 << 30,
                shift: -8,
            };
            (rng.range(-5000, 5000) as i32, m)
        });
        Some((
            o,
            qin,
            wq,
            encode_channel_params(&params.collect::<Vec<_>>()),
        ))
    }

    /// The whole operator and two row shares cut at `cut` (mid-row
    /// included, as the host's workers cut) against the scalar path's
    /// output, on every path.
    fn shares_equal(
        args: &ConvArgs,
        (qin, wq): (&QTensor, &PerChannelWeights),
        cut: usize,
    ) -> Result<(), TestCaseError> {
        let (px, c) = (args.output.pixels(), args.output.c as usize);
        let mut scratch =
            std::vec![0i32; conv2d_scratch_len(args.input, &args.window, args.output)];
        let mut want = std::vec![0i8; px * c];
        conv2d_s8(Isa::Scalar, args, &qin.q, &wq.q, &mut want, &mut scratch).unwrap();
        let want = &want[..];
        for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
            let mut got = std::vec![0i8; want.len()];
            conv2d_s8(isa, args, &qin.q, &wq.q, &mut got, &mut scratch).unwrap();
            prop_assert_eq!(&got[..], want, "{:?}", isa);
            let (lo, hi) = got.split_at_mut(cut * c);
            conv2d_s8_rows(isa, args, &qin.q, &wq.q, 0..cut, lo, &mut scratch).unwrap();
            conv2d_s8_rows(isa, args, &qin.q, &wq.q, cut..px, hi, &mut scratch).unwrap();
            prop_assert_eq!(&got[..], want, "{:?}, rows cut at {}", isa, cut);
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        /// Images large enough for the packed path (at least
        /// `MIN_PACKED_PIXELS` outputs), stems of 7x7 and odd rows included.
        #[test]
        fn packed_path_equals_scalar(
            h in 8u16..24, w in 8u16..24, cin in 1u16..20, cout in 1u16..26,
            k in 1u8..8, s in 1u8..3, seed in any::<u64>()
        ) {
            let (d, win) = (Dims::new(h, w, cin), Window::square(k, s, k / 2));
            let case = packed_case(d, cout, &win, seed);
            prop_assume!(case.is_some(), "the window does not fit the input");
            let (o, qin, wq, params) = case.unwrap();
            let args = ConvArgs { input: d, output: o, window: win, in_zp: qin.zp, out_zp: 3,
                params: ChannelParams::new(&params).unwrap(), act: Act::NONE };
            shares_equal(&args, (&qin, &wq), (seed % o.pixels() as u64) as usize)?;
        }
    }

    proptest! {
        // About 2 % of the drawn shapes tile (the rest are rejected), so the
        // default 1,024 rejects ran out before 24 cases now and then.
        #![proptest_config(ProptestConfig {
            cases: 24,
            max_global_rejects: 20_000,
            ..ProptestConfig::default()
        })]
        /// Stems whose packed weights outgrow the patch area (the paper's:
        /// 3 -> 64, 7x7 s2): the widened rows cut into tiles of columns.
        #[test]
        fn tiled_packed_path_equals_scalar(
            h in 8u16..14, w in 20u16..90, cin in 1u16..4, cout in 48u16..80,
            k in 5u8..8, s in 1u8..3, seed in any::<u64>()
        ) {
            let (d, win) = (Dims::new(h, w, cin), Window::square(k, s, k / 2));
            let case = packed_case(d, cout, &win, seed);
            prop_assume!(case.is_some(), "the window does not fit the input");
            let (o, qin, wq, params) = case.unwrap();
            let args = ConvArgs { input: d, output: o, window: win, in_zp: qin.zp, out_zp: 3,
                params: ChannelParams::new(&params).unwrap(), act: Act::NONE };
            let words = conv2d_scratch_len(d, &win, o);
            let len = patch_len(d, &win);
            let after_table = words - requant_table_len(cout as usize);
            let patch = (block_rows(len) * len).div_ceil(2);
            let plan = RowPlan::new(Isa::Avx2, &args, o.pixels(), (patch, after_table), block_rows(len));
            prop_assume!(plan.is_some_and(|p| p.tile < o.w as usize), "not tiled here");
            shares_equal(&args, (&qin, &wq), (seed % o.pixels() as u64) as usize)?;
        }
    }

    proptest! {
        #[test]
        fn the_widest_tile_is_the_largest_that_fits(
            free in 0usize..5000, kh in 1usize..8, kw in 1usize..8, sw in 1usize..4, cin in 1usize..70
        ) {
            let fits = |t: usize| (kh * row_len(t, kw, sw, cin)).div_ceil(2) <= free;
            let brute = (1..=2 * free + 2).rev().find(|&t| fits(t));
            prop_assert_eq!(widest_tile(free, (kh, kw, sw, cin)), brute);
        }
    }

    #[test]
    fn rejects_wrong_buffers() {
        let d = Dims::new(4, 4, 2);
        let win = Window::square(3, 1, 1);
        let o = Dims::new(4, 4, 3);
        let params = encode_channel_params(
            &[(
                0,
                crate::fixed::Multiplier {
                    m0: 1 << 30,
                    shift: 0,
                },
            ); 3],
        );
        let args = ConvArgs {
            input: d,
            output: o,
            window: win,
            in_zp: 0,
            out_zp: 0,
            params: ChannelParams::new(&params).unwrap(),
            act: Act::NONE,
        };
        let mut scratch = std::vec![0i32; conv2d_scratch_len(d, &win, o)];
        let mut out = std::vec![0i8; 48];
        assert_eq!(
            conv2d_s8(
                Isa::Scalar,
                &args,
                &[0; 31],
                &[0; 54],
                &mut out,
                &mut scratch
            ),
            Err(NnError::BufferSize)
        );
        assert_eq!(
            conv2d_s8(
                Isa::Scalar,
                &args,
                &[0; 32],
                &[0; 54],
                &mut out,
                &mut scratch[..10]
            ),
            Err(NnError::ScratchTooSmall)
        );
        let bad = ConvArgs {
            output: Dims::new(3, 4, 3),
            ..args
        };
        assert_eq!(
            conv2d_s8(
                Isa::Scalar,
                &bad,
                &[0; 32],
                &[0; 54],
                &mut out[..36],
                &mut scratch
            ),
            Err(NnError::Shape)
        );
    }
}
