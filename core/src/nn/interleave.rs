//! The Cortex-M DSP path's convolution on interleaved pixel groups.
//!
//! Patches of up to [`LANES`] output pixels are stored quad by quad: lane
//! 0's values 0-3, lane 1's 0-3, ..., then every lane's values 4-7, each
//! quad as i16 `x - in_zp` in the order x0 x2 x1 x3 that pairs with SXTB16
//! of a weight word (bytes 0, 2 and 1, 3). The kernel then walks one patch
//! pointer for all lanes with LDRD and sign-extends each weight word once
//! per group, which leaves registers for four accumulators (three before,
//! each on its own patch pointer): 32 instructions per 32 MACs in its body.
//!
//! Each kernel row (`k_w * cin` values) starts on a quad: where `cin` is
//! not a multiple of 4 (the 3-channel stem) the rows are padded with zeros
//! to one, and the weights copied once per call into the same layout.
//! Linear layers (`mac_rows_grouped`) and transposed convolutions (by
//! output phase, `mac_group_segments`) run on the same groups.

use super::conv2d::ConvArgs;
use super::dot::{Isa, block_rows};
use super::requant::{RequantTable, folded_table_len, requant_rows, requant_table_len};
use super::window::{Dims, Window};
use super::{NnError, check_rows};
use core::ops::Range;

/// Output pixels per interleaved group (the kernel's accumulators).
pub const LANES: usize = 4;

/// Longest kernel row whose `cin` is not a multiple of 4 that the path
/// takes: such rows are composed on the stack before they are widened.
pub const MAX_UNALIGNED_ROW: usize = 64;

/// Whether the convolution runs on this path: the DSP ISA, compiled in,
/// and a shape [`fits`] takes.
pub fn applies(isa: Isa, input: Dims, window: &Window, cout: usize) -> bool {
    isa == Isa::Dsp && isa.available() && fits(input, window, cout)
}

/// Whether rows of `cin` values (a linear layer's, a transposed
/// convolution's taps) run on this path: the DSP ISA, and `cin` whole quads.
pub fn takes_groups(isa: Isa, cin: usize) -> bool {
    isa == Isa::Dsp && isa.available() && cin > 0 && cin.is_multiple_of(4)
}

/// The shapes [`conv_rows`] takes: rows that are quads or short enough to
/// compose, and a scratch that holds a block beside the packed weights.
pub(crate) fn fits(input: Dims, window: &Window, cout: usize) -> bool {
    let aligned = input.c.is_multiple_of(4);
    (aligned || window.k_w as usize * input.c as usize <= MAX_UNALIGNED_ROW)
        && block_len(input, window, cout) > 0
}

/// i32 words of `conv2d_scratch_len` that hold the patches of the other
/// paths; this one keeps its patches and packed weights in them (the
/// blob's arena plan is the same for every path).
fn patch_words(input: Dims, window: &Window) -> usize {
    let len = window.k_h as usize * window.k_w as usize * input.c as usize;
    (block_rows(len) * len).div_ceil(2)
}

/// Output pixels per block: as many padded patches as fit beside the
/// packed weights, in whole groups where more than one fits (0: none fits).
fn block_len(input: Dims, window: &Window, cout: usize) -> usize {
    let len = window.k_h as usize * window.k_w as usize * input.c as usize;
    let free = patch_words(input, window).saturating_sub(packed_weight_words(input, window, cout));
    let n = (2 * free / padded_len(input, window)).min(block_rows(len));
    if n >= LANES { n / LANES * LANES } else { n }
}

/// A kernel row's length in the layout: `k_w * cin` rounded up to a quad.
fn row_len(input: Dims, window: &Window) -> usize {
    (window.k_w as usize * input.c as usize).next_multiple_of(4)
}

/// A patch's length in the layout (at least the patch's own).
pub fn padded_len(input: Dims, window: &Window) -> usize {
    window.k_h as usize * row_len(input, window)
}

/// i32 words of scratch for the weights in the padded layout: 0 where the
/// rows need no padding and the blob's weights are read as they are.
pub fn packed_weight_words(input: Dims, window: &Window, cout: usize) -> usize {
    if window.k_w as usize * input.c as usize == row_len(input, window) {
        0
    } else {
        (cout * padded_len(input, window)).div_ceil(4)
    }
}

/// Output pixels `pixels` of the convolution into `output`, the caller
/// ([`conv2d_s8_rows`](super::conv2d::conv2d_s8_rows)) having checked every
/// shape and that `scratch` holds `conv2d_scratch_len` words.
pub(crate) fn conv_rows(
    a: &ConvArgs,
    input: &[i8],
    weights: &[i8],
    pixels: Range<usize>,
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    let cout = a.output.c as usize;
    check_rows(&pixels, a.output.pixels(), cout, output.len())?;
    let plen = padded_len(a.input, &a.window);
    let row = a.window.k_w as usize * a.input.c as usize;
    let block = block_len(a.input, &a.window, cout);
    let (patch_words, rest) = scratch.split_at_mut(patch_words(a.input, &a.window));
    let packed_words = packed_weight_words(a.input, &a.window, cout);
    let (patch_words, packed) = patch_words.split_at_mut(patch_words.len() - packed_words);
    // The other paths' weight sums (cout words) are not read here.
    let (table, acc) = rest[cout..].split_at_mut(requant_table_len(cout));
    let weights = if packed.is_empty() {
        weights
    } else {
        pack_weights(weights, row, plen / a.window.k_h as usize, packed)
    };
    let table = RequantTable::decode(&a.params, table);
    // Whole groups requantize in the kernel's epilogue where every channel
    // folds: the table beside a partial group's accumulators.
    let fused = cfg!(all(target_arch = "arm", feature = "dsp"))
        && plen >= 16
        && acc.len() >= LANES * cout
        && table.fold(a.out_zp, a.act, &mut acc[LANES * cout..]);
    // Whole groups gathered without the zero point where their number pays
    // for the weight sums that correct the bias.
    let raw = fused
        && pixels.len() >= 2 * LANES * cout
        && (fold_input_zp(&mut acc[LANES * cout..], weights, plen, cout, a.in_zp) || {
            // A bias left i32: the table as it was, the zero point gathered.
            table.fold(a.out_zp, a.act, &mut acc[LANES * cout..]);
            false
        });
    let patches: &mut [i16] = bytemuck::cast_slice_mut(patch_words);
    // The edge lanes' composed rows, zeroed once per call (1 KiB of stack).
    let mut bufs = [[0i8; EDGE_ROW]; LANES];
    let mut n = pixels.start;
    while n < pixels.end {
        let np = block.min(pixels.end - n);
        for g in (0..np).step_by(LANES) {
            let width = LANES.min(np - g);
            let group = &mut patches[g * plen..(g + width) * plen];
            let sub = if raw && width == LANES { 0 } else { a.in_zp };
            fill_group(a, input, (n + g, width, sub), group, &mut bufs);
        }
        let o = n - pixels.start;
        let out = &mut output[o * cout..(o + np) * cout];
        let requant = |acc: &[i32], out: &mut [i8]| {
            requant_rows(Isa::Dsp, acc, cout, &table, a.out_zp, a.act, out)
        };
        if fused {
            let (acc, rest) = acc.split_at_mut(LANES * cout);
            let (folded, ext) = rest.split_at_mut(folded_table_len(cout));
            // Whole groups channel by channel where they are enough.
            let whole = np / LANES;
            let out_whole = &mut out[..whole * LANES * cout];
            let done = if fused_block(
                patches,
                (whole, plen),
                weights,
                (cout, folded),
                ext,
                out_whole,
            ) {
                whole * LANES
            } else {
                0
            };
            for g in (done..np).step_by(LANES) {
                let width = LANES.min(np - g);
                let (group, out) = (&patches[g * plen..], &mut out[g * cout..(g + width) * cout]);
                if !fused_group(group, weights, plen, (cout, folded), out) {
                    if raw && width == LANES {
                        // Gathered without the zero point for the kernel
                        // that did not run (it takes every whole group).
                        return Err(NnError::Shape);
                    }
                    mac_block(group, width, plen, weights, cout, acc);
                    requant(&acc[..width * cout], out);
                }
            }
        } else {
            mac_block(patches, np, plen, weights, cout, acc);
            requant(&acc[..np * cout], out);
        }
        n += np;
    }
    Ok(())
}

/// Whole groups `0..groups` of a block into int8 outputs by the DSP block
/// kernel (channel by channel, the weights widened once into `ext`); false
/// where it does not take them (fewer than 3 groups, short slices).
fn fused_block(
    patches: &[i16],
    (groups, plen): (usize, usize),
    weights: &[i8],
    (cout, table): (usize, &[i32]),
    ext: &mut [i32],
    out: &mut [i8],
) -> bool {
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        let quads = plen / 4;
        let fits = groups >= 3
            && plen.is_multiple_of(4)
            && quads >= 4
            && cout >= 1
            && ext.len() >= 2 * quads
            && patches.len() / (LANES * plen) >= groups
            && weights.len() / plen >= cout
            && table.len() >= 4 * cout
            && out.len() / (LANES * cout) >= groups;
        if fits {
            // SAFETY: checked above; the patches start on a word (the
            // scratch is i32) and so does `ext`.
            unsafe {
                dsp::block4_fused(
                    patches.as_ptr(),
                    groups,
                    quads,
                    weights.as_ptr(),
                    (cout, table.as_ptr()),
                    ext.as_mut_ptr(),
                    out.as_mut_ptr(),
                )
            };
            return true;
        }
    }
    let _ = (patches, groups, plen, weights, cout, table, ext, out);
    false
}

/// The folded table's biases (every 4th word of `folded`) less `zp` times
/// each channel's weight sum, so patches gathered as `x` give the sums of
/// `x - zp`; false where a bias would leave i32 (the table is then part
/// changed: fold it again).
fn fold_input_zp(folded: &mut [i32], weights: &[i8], plen: usize, cout: usize, zp: i32) -> bool {
    // Sums in i32 while a row is shorter than 2^23 (|w| <= 128).
    if plen == 0 || plen >= 1 << 23 || folded.len() < 4 * cout || weights.len() / plen < cout {
        return false;
    }
    for (w, t) in weights
        .chunks_exact(plen)
        .zip(folded.chunks_exact_mut(4))
        .take(cout)
    {
        let sum: i32 = w.iter().map(|&v| i32::from(v)).sum();
        match i32::try_from(i64::from(t[0]) - i64::from(zp) * i64::from(sum)) {
            Ok(b) => t[0] = b,
            Err(_) => return false,
        }
    }
    true
}

/// A whole group into int8 outputs by the DSP kernel with the
/// requantization as its epilogue ([`RequantTable::fold`]'s table);
/// false where it does not take it (a partial group, short slices).
fn fused_group(
    group: &[i16],
    weights: &[i8],
    plen: usize,
    (cout, table): (usize, &[i32]),
    out: &mut [i8],
) -> bool {
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        let fits = plen.is_multiple_of(4)
            && plen >= 16
            && cout >= 1
            && group.len() >= LANES * plen
            && weights.len() / plen >= cout
            && table.len() >= 4 * cout
            && out.len() >= LANES * cout;
        if fits {
            // SAFETY: checked above; groups start on a word (their lengths
            // are multiples of 4 i16 and the scratch is i32).
            unsafe {
                dsp::group4_fused(
                    group.as_ptr(),
                    weights.as_ptr(),
                    plen / 4,
                    (cout, table.as_ptr()),
                    out.as_mut_ptr(),
                )
            };
            return true;
        }
    }
    let _ = (group, weights, plen, cout, table, out);
    false
}

/// The weights' rows of `row` values copied into rows of `padded`, zeros
/// after; returns the copy.
fn pack_weights<'w>(weights: &[i8], row: usize, padded: usize, words: &'w mut [i32]) -> &'w [i8] {
    let bytes: &mut [i8] = bytemuck::cast_slice_mut(words);
    let n = weights.len() / row * padded;
    for (dst, src) in bytes[..n]
        .chunks_exact_mut(padded)
        .zip(weights.chunks_exact(row))
    {
        let (body, zeros) = dst.split_at_mut(row);
        body.copy_from_slice(src);
        zeros.fill(0);
    }
    &bytes[..n]
}

/// The group of `width` lanes from output pixel `first` (row-major): kernel
/// row by kernel row, all four lanes in one pass where each reads its row
/// straight from the input, lane by lane elsewhere (edges, padding). Values
/// are stored as `x - sub`: `sub` is the input zero point, or 0 where the
/// kernel's bias takes it ([`fold_input_zp`]; padding then reads as the
/// zero point itself).
fn fill_group(
    a: &ConvArgs,
    input: &[i8],
    (first, width, sub): (usize, usize, i32),
    group: &mut [i16],
    bufs: &mut [[i8; EDGE_ROW]; LANES],
) {
    let quads = row_len(a.input, &a.window) / 4;
    let k_h = a.window.k_h as usize;
    if width == LANES {
        // Every row of every lane inside: the rows are one input row apart.
        // Lanes of one output row lie between the first and the last.
        let ow = a.output.w as usize;
        let corners = (first / ow == (first + LANES - 1) / ow).then(|| {
            let run = |p, ky| direct_run(a, input, p, ky);
            let last = first + LANES - 1;
            (
                run(first, 0),
                run(last, 0),
                run(first, k_h - 1),
                run(last, k_h - 1),
            )
        });
        if let Some((Some(s0), Some(_), Some(_), Some(_))) = corners {
            let dx = a.window.stride_w as usize * a.input.c as usize;
            let (s1, s2, s3) = (s0 + dx, s0 + 2 * dx, s0 + 3 * dx);
            let step = a.input.w as usize * a.input.c as usize;
            for (ky, dst) in group
                .chunks_exact_mut(quads * LANES * 4)
                .take(k_h)
                .enumerate()
            {
                let rows = [s0, s1, s2, s3].map(|s| &input[s + ky * step..][..quads * 4]);
                put_rows4(rows, quads, sub, dst);
            }
            return;
        }
    }
    for ky in 0..k_h {
        let dst = &mut group[ky * quads * width * 4..(ky + 1) * quads * width * 4];
        let runs: [_; LANES] = core::array::from_fn(|r| direct_run(a, input, first + r, ky));
        if width == LANES && quads * 4 <= EDGE_ROW {
            // Rows that leave the image composed with the zero point (0 once
            // widened), so the group still goes in one pass.
            for (r, (run, buf)) in runs.iter().zip(bufs.iter_mut()).enumerate() {
                if run.is_none() {
                    compose_row(a, input, first + r, ky, &mut buf[..quads * 4]);
                }
            }
            let rows = core::array::from_fn(|r| match runs[r] {
                Some(s) => &input[s..s + quads * 4],
                None => &bufs[r][..quads * 4],
            });
            put_rows4(rows, quads, sub, dst);
            continue;
        }
        for (r, run) in runs.into_iter().take(width).enumerate() {
            match run {
                Some(s) => put_quads(&input[s..s + quads * 4], sub, &mut dst[r * 4..], width),
                None => fill_row(a, input, (first + r, ky, sub), (r, width), dst),
            }
        }
    }
}

/// Longest kernel row (bytes) a group composes on the stack for its edge
/// lanes (four of them: 1 KiB).
const EDGE_ROW: usize = 256;

/// Kernel row `ky` of output pixel `p` as int8 into `buf` (its padded
/// length): the taps inside the image, the zero point elsewhere.
fn compose_row(a: &ConvArgs, input: &[i8], p: usize, ky: usize, buf: &mut [i8]) {
    let (d, w) = (a.input, &a.window);
    let (iw, c) = (d.w as isize, d.c as usize);
    let ow = a.output.w as usize;
    let (oy, ox) = (p / ow, p % ow);
    buf.fill(a.in_zp as i8);
    let iy = (oy * w.stride_h as usize + ky * w.dilation as usize) as isize - w.pad_top as isize;
    if iy < 0 || iy >= d.h as isize {
        return;
    }
    let ix0 = (ox * w.stride_w as usize) as isize - w.pad_left as isize;
    let at = |ix: isize| ((iy * iw + ix) as usize) * c;
    if w.dilation == 1 {
        // The taps inside the image are one run of the input.
        let k_w = w.k_w as isize;
        let (lo, hi) = ((-ix0).clamp(0, k_w), (iw - ix0).clamp(0, k_w));
        if lo < hi {
            let (l, h) = (lo as usize * c, hi as usize * c);
            buf[l..h].copy_from_slice(&input[at(ix0 + lo)..at(ix0 + hi)]);
        }
        return;
    }
    for kx in 0..w.k_w as usize {
        let ix = ix0 + (kx * w.dilation as usize) as isize;
        if ix >= 0 && ix < iw {
            buf[kx * c..(kx + 1) * c].copy_from_slice(&input[at(ix)..at(ix) + c]);
        }
    }
}

/// Where kernel row `ky` of output pixel `p` starts in the input when its
/// `row_len` values can be read straight from there: inside the image, and
/// (for rows padded to a quad) with the values after it in the input.
fn direct_run(a: &ConvArgs, input: &[i8], p: usize, ky: usize) -> Option<usize> {
    let (d, w) = (a.input, &a.window);
    let ow = a.output.w as usize;
    let (oy, ox) = (p / ow, p % ow);
    let iy =
        (oy * w.stride_h as usize + ky * w.dilation as usize).checked_sub(w.pad_top as usize)?;
    let ix0 = (ox * w.stride_w as usize).checked_sub(w.pad_left as usize)?;
    let inside = iy < d.h as usize && ix0 + w.k_w as usize <= d.w as usize;
    let start = (iy * d.w as usize + ix0) * d.c as usize;
    let fits = start + row_len(d, w) <= input.len();
    (w.dilation == 1 && inside && fits).then_some(start)
}

/// Lane `r` of kernel row `ky` (`dst`: that row's quads of a group of
/// `width` lanes) from output pixel `p`, taps outside the image as 0.
fn fill_row(
    a: &ConvArgs,
    input: &[i8],
    (p, ky, sub): (usize, usize, i32),
    (r, width): (usize, usize),
    dst: &mut [i16],
) {
    let (dims, w) = (a.input, &a.window);
    let (ih, iw, c) = (dims.h as isize, dims.w as isize, dims.c as usize);
    let ow = a.output.w as usize;
    let (oy, ox) = (p / ow, p % ow);
    let quads = row_len(dims, w) / 4;
    let ix0 = (ox * w.stride_w as usize) as isize - w.pad_left as isize;
    // Outside taps hold the zero point: 0 once it is subtracted.
    let outside = (a.in_zp - sub) as i16;
    let zero = |dst: &mut [i16], quads: core::ops::Range<usize>| {
        for q in quads {
            dst[(q * width + r) * 4..][..4].fill(outside);
        }
    };
    let put = |src: &[i8], quad: usize, dst: &mut [i16]| {
        put_quads(src, sub, &mut dst[(quad * width + r) * 4..], width);
    };
    let iy = (oy * w.stride_h as usize) as isize - w.pad_top as isize
        + (ky * w.dilation as usize) as isize;
    if iy < 0 || iy >= ih {
        zero(dst, 0..quads);
        return;
    }
    let at = |ix: isize| ((iy * iw + ix) as usize) * c;
    let k_w = w.k_w as isize;
    // Without dilation the taps inside the image are one run of the input.
    let (lo, hi) = if w.dilation == 1 {
        ((-ix0).clamp(0, k_w), (iw - ix0).clamp(0, k_w))
    } else {
        (0, 0)
    };
    let run = (lo < hi).then(|| &input[at(ix0 + lo)..at(ix0 + hi)]);
    if c.is_multiple_of(4) {
        for kx in 0..k_w {
            let ix = ix0 + kx * w.dilation as isize;
            let q = kx as usize * c / 4;
            match run {
                Some(run) if kx == lo => put(run, q, dst),
                Some(_) if kx > lo && kx < hi => {}
                _ if ix >= 0 && ix < iw => put(&input[at(ix)..at(ix) + c], q, dst),
                _ => zero(dst, q..q + c / 4),
            }
        }
        return;
    }
    // Outside taps and the row's padding as the zero point: 0 once widened.
    let mut buf = [0i8; MAX_UNALIGNED_ROW];
    compose_row(a, input, p, ky, &mut buf[..quads * 4]);
    put(&buf[..quads * 4], 0, dst);
}

/// `src` (whole quads) as i16 `x - zp`, each quad reordered x0 x2 x1 x3,
/// quad `q` at `dst[q * 4 * width..]`.
fn put_quads(src: &[i8], zp: i32, dst: &mut [i16], width: usize) {
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        dsp::put_quads(src, zp, dst, width);
    }
    #[cfg(not(all(target_arch = "arm", feature = "dsp")))]
    {
        for (s, d) in src.chunks_exact(4).zip(dst.chunks_mut(4 * width)) {
            for (d, i) in d.iter_mut().zip([0, 2, 1, 3]) {
                *d = (s[i] as i32 - zp) as i16;
            }
        }
    }
}

/// A group's kernel row from four lanes' rows (`quads` quads each, at
/// least) into `dst`, its `4 * LANES * quads` values.
fn put_rows4(rows: [&[i8]; LANES], quads: usize, zp: i32, dst: &mut [i16]) {
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        dsp::put_rows4(rows, quads, zp, dst);
    }
    #[cfg(not(all(target_arch = "arm", feature = "dsp")))]
    {
        for (r, row) in rows.iter().enumerate() {
            put_quads(&row[..quads * 4], zp, &mut dst[r * 4..], LANES);
        }
    }
}

/// Accumulators `acc[p * cout + c]` of `rows` (each `cin` values, whole
/// quads, as many as `words` holds) against the `cout` weight rows of
/// `cin`: the rows gathered into interleaved groups in `words`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn mac_rows_grouped<'r>(
    words: &mut [i32],
    rows: impl ExactSizeIterator<Item = &'r [i8]>,
    cin: usize,
    zp: i32,
    weights: &[i8],
    cout: usize,
    acc: &mut [i32],
) -> Result<(), NnError> {
    let np = rows.len();
    let patches: &mut [i16] = bytemuck::cast_slice_mut(words);
    if np * cin > patches.len() || acc.len() < np * cout || weights.len() < cout * cin {
        return Err(NnError::BufferSize);
    }
    for (p, row) in rows.enumerate() {
        let (g, r) = (p / LANES * LANES, p % LANES);
        let width = LANES.min(np - g);
        put_lane(&mut patches[g * cin..], (r, width), 0, Ok(row), zp);
    }
    mac_block(patches, np, cin, weights, cout, acc);
    Ok(())
}

/// Accumulators `acc[p * cout + c]` of the block's `np` patches against the
/// `cout` weight rows of `plen`.
fn mac_block(
    patches: &[i16],
    np: usize,
    plen: usize,
    weights: &[i8],
    cout: usize,
    acc: &mut [i32],
) {
    for g in (0..np).step_by(LANES) {
        let width = LANES.min(np - g);
        let group = &patches[g * plen..(g + width) * plen];
        let rows = weights.chunks_exact(plen).take(cout);
        // The width chosen once per group, not per channel.
        match width {
            4 => channels4(group, weights, plen, cout, &mut acc[g * cout..]),
            3 => mac_channels::<3>(group, rows, &mut acc[g * cout..], cout),
            2 => mac_channels::<2>(group, rows, &mut acc[g * cout..], cout),
            _ => mac_channels::<1>(group, rows, &mut acc[g * cout..], cout),
        }
    }
}

/// [`mac_channels`] for a whole group: the DSP kernel runs every channel
/// in one call where the lengths allow.
fn channels4(group: &[i16], weights: &[i8], plen: usize, cout: usize, acc: &mut [i32]) {
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        let quads = plen / 4;
        let fits = plen.is_multiple_of(4)
            && quads >= 4
            && cout >= 1
            && group.len() >= LANES * plen
            && weights.len() / plen >= cout
            && acc.len() >= LANES * cout;
        if fits {
            // SAFETY: checked above; groups start on a word (their lengths
            // are multiples of 4 i16 and the scratch is i32).
            unsafe {
                dsp::group4_channels(
                    group.as_ptr(),
                    weights.as_ptr(),
                    quads,
                    cout,
                    acc.as_mut_ptr(),
                )
            };
            return;
        }
    }
    let rows = weights.chunks_exact(plen).take(cout);
    mac_channels::<4>(group, rows, acc, cout);
}

/// A group of `W` lanes against every weight row: `acc[r * cout + c]`.
fn mac_channels<'w, const W: usize>(
    group: &[i16],
    rows: impl Iterator<Item = &'w [i8]>,
    acc: &mut [i32],
    cout: usize,
) {
    for (c, w) in rows.enumerate() {
        let sums = mac_group_w::<W>(group, w, [0; LANES]);
        for (r, &s) in sums.iter().take(W).enumerate() {
            acc[r * cout + c] = s;
        }
    }
}

/// `sums` plus one group of `W` lanes (1 to [`LANES`]) against one weight row (`w.len()`
/// values, whole quads; `group` holds `W * w.len()` values, and starts
/// on a word for the DSP kernel's LDRD). Returns `sums` unchanged where the
/// lengths disagree.
#[inline(always)]
fn mac_group_w<const W: usize>(group: &[i16], w: &[i8], sums: [i32; LANES]) -> [i32; LANES] {
    let quads = w.len() / 4;
    if W == 0 || W > LANES || group.len() < W * quads * 4 {
        return sums;
    }
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        // SAFETY: `group` holds `W * quads` quads and `w` `quads`
        // (checked above); the callers' groups start on a word boundary
        // (their lengths are multiples of 4 i16 and the scratch is i32).
        unsafe { dsp::mac_group::<W>(group.as_ptr(), w.as_ptr(), quads, sums) }
    }
    #[cfg(not(all(target_arch = "arm", feature = "dsp")))]
    {
        let mut sums = sums;
        for (q, wq) in w.chunks_exact(4).enumerate() {
            for (r, s) in sums.iter_mut().enumerate().take(W) {
                let x = &group[(q * W + r) * 4..][..4];
                for (&x, i) in x.iter().zip([0, 2, 1, 3]) {
                    *s = s.wrapping_add(x as i32 * wq[i] as i32);
                }
            }
        }
        sums
    }
}

/// A full group of a transposed convolution's phase against every
/// channel in one DSP kernel call: channel `c`'s tap `t` weights at
/// `weights[offs[t] + c * seg..][..seg]`, lane `r`'s sums to `acc[r *
/// lane_stride + c]`. False where the kernel does not take the shape (not
/// the DSP build, `seg` not whole fours of quads, short slices): the caller
/// then runs [`mac_group_segments`] channel by channel.
pub(crate) fn segments4_channels(
    group: &[i16],
    weights: &[i8],
    offs: &[usize],
    seg: usize,
    cout: usize,
    (acc, lane_stride): (&mut [i32], usize),
) -> bool {
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        let n = offs.len();
        let span = cout.checked_mul(seg);
        let fits = seg.is_multiple_of(16)
            && seg > 0
            && n > 0
            && cout > 0
            && group.len() >= LANES * n * seg
            && span.is_some_and(|s| {
                offs.iter()
                    .all(|&o| o.checked_add(s).is_some_and(|e| e <= weights.len()))
            })
            && lane_stride
                .checked_mul(LANES - 1)
                .is_some_and(|l| l.checked_add(cout).is_some_and(|e| e <= acc.len()));
        if fits {
            // SAFETY: checked above; groups start on a word (their lengths
            // are multiples of 4 i16 and the scratch is i32).
            unsafe {
                dsp::group4_segments(
                    group.as_ptr(),
                    weights.as_ptr(),
                    offs.as_ptr(),
                    n,
                    seg / 16,
                    seg,
                    cout,
                    (acc.as_mut_ptr(), 4 * lane_stride),
                )
            };
            return true;
        }
    }
    let _ = (group, weights, offs, seg, cout, acc, lane_stride);
    false
}

/// One group of `width` lanes whose patches are segments of `seg` values
/// (a transposed convolution's taps of one output phase), against a weight
/// row in pieces: segment `t` against `weights[offs[t]..][..seg]`.
pub(crate) fn mac_group_segments(
    group: &[i16],
    width: usize,
    weights: &[i8],
    offs: &[usize],
    seg: usize,
) -> [i32; LANES] {
    match width {
        4 => segments_w::<4>(group, weights, offs, seg),
        3 => segments_w::<3>(group, weights, offs, seg),
        2 => segments_w::<2>(group, weights, offs, seg),
        1 => segments_w::<1>(group, weights, offs, seg),
        _ => [0; LANES],
    }
}

/// [`mac_group_segments`] for `W` lanes.
fn segments_w<const W: usize>(
    group: &[i16],
    weights: &[i8],
    offs: &[usize],
    seg: usize,
) -> [i32; LANES] {
    let mut sums = [0; LANES];
    for (t, &o) in offs.iter().enumerate() {
        let (Some(w), Some(g)) = (weights.get(o..o + seg), group.get(t * seg * W..)) else {
            return sums;
        };
        sums = mac_group_w::<W>(g, w, sums);
    }
    sums
}

/// Lane `r` of a group of `width` lanes from quad `q` on: `src` (whole
/// quads) as `x - zp`, or `zeros` quads of 0.
pub(crate) fn put_lane(
    group: &mut [i16],
    (r, width): (usize, usize),
    q: usize,
    src: Result<&[i8], usize>,
    zp: i32,
) {
    match src {
        Ok(src) => put_quads(src, zp, &mut group[(q * width + r) * 4..], width),
        Err(zeros) => {
            for q in q..q + zeros {
                group[(q * width + r) * 4..][..4].fill(0);
            }
        }
    }
}

#[cfg(all(target_arch = "arm", feature = "dsp"))]
mod dsp {
    use super::LANES;
    use core::arch::asm;

    /// One weight word, loaded and sign-extended: `wv` pairs with a patch
    /// word's halfwords x0 x2, `w13` with x1 x3.
    macro_rules! weight_word {
        () => {
            "ldr {wv}, [{w}], #4\nsxtb16 {w13}, {wv}, ror #8\nsxtb16 {wv}, {wv}\n"
        };
    }

    /// One lane's quad (two words, one LDRD) into accumulator `$acc`.
    macro_rules! lane_quad {
        ($acc:ident) => {
            concat!(
                "ldrd {x0}, {x1}, [{p}], #8\n",
                "smlad {",
                stringify!($acc),
                "}, {x0}, {wv}, {",
                stringify!($acc),
                "}\n",
                "smlad {",
                stringify!($acc),
                "}, {x1}, {w13}, {",
                stringify!($acc),
                "}\n",
            )
        };
    }

    /// One quad of four lanes against one weight word, each lane pair's
    /// four words loaded by one LDM into r0-r3: 13 instructions per 16 MACs
    /// (15 with an LDRD per lane).
    macro_rules! ldm_quad {
        () => {
            concat!(
                weight_word!(),
                "ldmia {p}!, {{r0, r1, r2, r3}}\n",
                "smlad {a0}, r0, {wv}, {a0}\n",
                "smlad {a0}, r1, {w13}, {a0}\n",
                "smlad {a1}, r2, {wv}, {a1}\n",
                "smlad {a1}, r3, {w13}, {a1}\n",
                "ldmia {p}!, {{r0, r1, r2, r3}}\n",
                "smlad {a2}, r0, {wv}, {a2}\n",
                "smlad {a2}, r1, {w13}, {a2}\n",
                "smlad {a3}, r2, {wv}, {a3}\n",
                "smlad {a3}, r3, {w13}, {a3}\n",
            )
        };
    }

    /// Fours of [`ldm_quad`] until `{p}` reaches the end kept at
    /// `[sp, #$end]` (no register is left for a counter): 55 instructions
    /// per 64 MACs. The group's other quads go before, one by one.
    macro_rules! ldm_fours {
        ($end:literal) => {
            concat!(
                "2:\n",
                ldm_quad!(),
                ldm_quad!(),
                ldm_quad!(),
                ldm_quad!(),
                "ldr {w13}, [sp, #",
                $end,
                "]\n",
                "cmp {p}, {w13}\n",
                "blo 2b\n",
            )
        };
    }

    /// `$kernel!` with the asm text of `$quads % 4` single quads, the ones
    /// before [`ldm_fours`].
    macro_rules! by_remainder {
        ($quads:expr, $kernel:ident) => {
            match $quads % 4 {
                0 => $kernel!(""),
                1 => $kernel!(ldm_quad!()),
                2 => $kernel!(concat!(ldm_quad!(), ldm_quad!())),
                _ => $kernel!(concat!(ldm_quad!(), ldm_quad!(), ldm_quad!())),
            }
        };
    }

    /// The four accumulators zeroed.
    macro_rules! zero_accs {
        () => {
            "mov {a0}, #0\nmov {a1}, #0\nmov {a2}, #0\nmov {a3}, #0\n"
        };
    }

    /// The four accumulators stored `[sp, #$stride]` bytes apart from the
    /// pointer at `[sp, #$out]`, which then moves on a word.
    macro_rules! store_accs {
        ($out:literal, $stride:literal) => {
            concat!(
                "ldr r0, [sp, #",
                $out,
                "]\n",
                "ldr r1, [sp, #",
                $stride,
                "]\n",
                "str {a0}, [r0]\n",
                "str {a1}, [r0, r1]\n",
                "add r2, r0, r1, lsl #1\n",
                "str {a2}, [r2]\n",
                "str {a3}, [r2, r1]\n",
                "add r0, r0, #4\n",
                "str r0, [sp, #",
                $out,
                "]\n",
            )
        };
    }

    /// The word at `[sp, #$at]` less one, the flags set for the branch.
    macro_rules! count_down {
        ($at:literal) => {
            concat!(
                "ldr r0, [sp, #",
                $at,
                "]\n",
                "subs r0, r0, #1\n",
                "str r0, [sp, #",
                $at,
                "]\n",
            )
        };
    }

    /// `$n` state words from `[r0]` to `[sp]` (r1 as the carrier).
    macro_rules! state_to_stack {
        ($($off:literal),+) => {
            concat!($("ldr r1, [r0, #", $off, "]\nstr r1, [sp, #", $off, "]\n",)+)
        };
    }

    /// Accumulator `$acc` requantized to int8 in place by the folded rule
    /// (`crate::nn::requant`'s `folded_asm`): the bias in r1, `m0` in r2,
    /// `K`'s high word in `{wv}`, the shift in `{w13}`; r3 and `{$t}` scratch.
    macro_rules! folded_lane {
        ($acc:ident, $t:ident) => {
            concat!(
                "qadd {",
                stringify!($acc),
                "}, {",
                stringify!($acc),
                "}, r1\n",
                "mov r3, #0x40000000\n",
                "mov {",
                stringify!($t),
                "}, {wv}\n",
                "smlal r3, {",
                stringify!($t),
                "}, {",
                stringify!($acc),
                "}, r2\n",
                "bic r3, {",
                stringify!($acc),
                "}, r3\n",
                "sub {",
                stringify!($t),
                "}, {",
                stringify!($t),
                "}, r3, lsr #31\n",
                "asr {",
                stringify!($t),
                "}, {",
                stringify!($t),
                "}, {w13}\n",
                "ssat {",
                stringify!($acc),
                "}, #8, {",
                stringify!($t),
                "}\n",
            )
        };
    }

    /// One quad of four lanes against a weight word already widened (the
    /// block kernel's: an LDRD of its two halves), 11 instructions per 16 MACs.
    macro_rules! ext_quad {
        () => {
            concat!(
                "ldrd {wv}, {w13}, [{e}], #8\n",
                "ldmia {p}!, {{r0, r1, r2, r3}}\n",
                "smlad {a0}, r0, {wv}, {a0}\n",
                "smlad {a0}, r1, {w13}, {a0}\n",
                "smlad {a1}, r2, {wv}, {a1}\n",
                "smlad {a1}, r3, {w13}, {a1}\n",
                "ldmia {p}!, {{r0, r1, r2, r3}}\n",
                "smlad {a2}, r0, {wv}, {a2}\n",
                "smlad {a2}, r1, {w13}, {a2}\n",
                "smlad {a3}, r2, {wv}, {a3}\n",
                "smlad {a3}, r3, {w13}, {a3}\n",
            )
        };
    }

    /// `$name(p, w, quads)`: a group of as many lanes as accumulators named.
    macro_rules! group_kernel {
        ($name:ident, $(($acc:ident, $i:literal)),+) => {
            /// # Safety
            /// `p` word-aligned, holding the group's quads; `w` `4 * quads` i8.
            #[inline(always)]
            unsafe fn $name(
                mut p: *const i16,
                mut w: *const i8,
                quads: usize,
                init: [i32; LANES],
            ) -> [i32; LANES] {
                $(let mut $acc = init[$i];)+
                if quads % 2 == 1 {
                    // SAFETY: one quad of each lane and one weight word, within the caller's bounds.
                    unsafe {
                        asm!(
                            concat!(weight_word!(), $(lane_quad!($acc),)+),
                            $($acc = inout(reg) $acc,)+
                            p = inout(reg) p,
                            w = inout(reg) w,
                            wv = out(reg) _,
                            w13 = out(reg) _,
                            x0 = out(reg) _,
                            x1 = out(reg) _,
                            options(nostack, readonly),
                        );
                    }
                }
                let pairs = quads / 2;
                if pairs > 0 {
                    // SAFETY: the remaining 2 * pairs quads, within the caller's bounds.
                    unsafe {
                        asm!(
                            concat!(
                                "2:\n",
                                weight_word!(), $(lane_quad!($acc),)+
                                weight_word!(), $(lane_quad!($acc),)+
                                "subs {n}, {n}, #1\nbne 2b",
                            ),
                            $($acc = inout(reg) $acc,)+
                            p = inout(reg) p,
                            w = inout(reg) w,
                            n = inout(reg) pairs => _,
                            wv = out(reg) _,
                            w13 = out(reg) _,
                            x0 = out(reg) _,
                            x1 = out(reg) _,
                            options(nostack, readonly),
                        );
                    }
                }
                let _ = (p, w);
                let mut out = init;
                $(out[$i] = $acc;)+
                out
            }
        };
    }

    group_kernel!(group1, (a0, 0));
    group_kernel!(group2, (a0, 0), (a1, 1));
    group_kernel!(group3, (a0, 0), (a1, 1), (a2, 2));
    group_kernel!(group4, (a0, 0), (a1, 1), (a2, 2), (a3, 3));

    /// `asm!` of a whole-group kernel (`$text`): the state words' address in
    /// r0, r1-r3 its fixed scratch (the LDM list), the weight cursor `{w}`
    /// from `$w`, the group pointer `{p}`, four accumulators and the two
    /// widened weight halves.
    macro_rules! group_asm {
        ($state:expr, $w:expr, $($text:expr),+ $(,)?) => {
            asm!(
                $($text),+,
                inout("r0") $state.as_ptr() => _,
                out("r1") _,
                out("r2") _,
                out("r3") _,
                w = inout(reg) $w => _,
                p = out(reg) _,
                a0 = out(reg) _,
                a1 = out(reg) _,
                a2 = out(reg) _,
                a3 = out(reg) _,
                wv = out(reg) _,
                w13 = out(reg) _,
            )
        };
    }

    /// A 4-lane group against `cout` contiguous weight rows of `quads`
    /// words: `acc[r * cout + c]`. The channel loop is in the asm too, its
    /// state on the stack: ~18 instructions a channel around the MACs.
    /// `quads >= 4`.
    ///
    /// # Safety
    /// `p` word-aligned, holding `4 * quads` quads; `w` `cout * 4 * quads`
    /// i8; `acc` writable at `r * cout + c` for `r < 4`, `c < cout`; `cout
    /// >= 1`.
    pub(super) unsafe fn group4_channels(
        p: *const i16,
        w: *const i8,
        quads: usize,
        cout: usize,
        acc: *mut i32,
    ) {
        // Group base, its end, lane stride, channels left, out.
        let end = p as usize + 32 * quads;
        let state = [p as usize, end, 4 * cout, cout, acc as usize];
        macro_rules! channels {
            ($odd:expr) => {
                // SAFETY: per the caller; the stack words are this asm's own.
                unsafe {
                    group_asm!(
                        state,
                        w,
                        "sub sp, sp, #24",
                        state_to_stack!("0", "4", "8", "12", "16"),
                        "3:",
                        "ldr {p}, [sp]",
                        zero_accs!(),
                        $odd,
                        ldm_fours!("4"),
                        store_accs!("16", "8"),
                        count_down!("12"),
                        "bne 3b",
                        "add sp, sp, #24",
                    );
                }
            };
        }
        by_remainder!(quads, channels)
    }

    /// [`group4_channels`] with the requantization as its epilogue: each
    /// channel's four sums go out as int8 (`out[r * cout + c]`) by the
    /// folded rule, its words `[bias, m0, k_hi, shift]` at `table + 4 c`.
    /// `quads >= 4`.
    ///
    /// # Safety
    /// As [`group4_channels`]; `table` `4 * cout` readable words; `out`
    /// writable at `r * cout + c`.
    pub(super) unsafe fn group4_fused(
        p: *const i16,
        w: *const i8,
        quads: usize,
        (cout, table): (usize, *const i32),
        out: *mut i8,
    ) {
        // Group base, its end, lane stride, channels left, table, out.
        let end = p as usize + 32 * quads;
        let state = [p as usize, end, cout, cout, table as usize, out as usize];
        macro_rules! channels {
            ($odd:expr) => {
                // SAFETY: per the caller; the stack words are this asm's own.
                unsafe {
                    group_asm!(
                        state,
                        w,
                        "sub sp, sp, #24",
                        state_to_stack!("0", "4", "8", "12", "16", "20"),
                        "3:",
                        "ldr {p}, [sp]",
                        zero_accs!(),
                        $odd,
                        ldm_fours!("4"),
                        "ldr r0, [sp, #16]",
                        "ldrd r1, r2, [r0], #8",
                        "ldrd {wv}, {w13}, [r0], #8",
                        "str r0, [sp, #16]",
                        folded_lane!(a0, p),
                        folded_lane!(a1, p),
                        folded_lane!(a2, p),
                        folded_lane!(a3, p),
                        "ldr r0, [sp, #20]",
                        "ldr r1, [sp, #8]",
                        "strb {a0}, [r0]",
                        "strb {a1}, [r0, r1]",
                        "add r2, r0, r1, lsl #1",
                        "strb {a2}, [r2]",
                        "strb {a3}, [r2, r1]",
                        "add r0, r0, #1",
                        "str r0, [sp, #20]",
                        count_down!("12"),
                        "bne 3b",
                        "add sp, sp, #24",
                    );
                }
            };
        }
        by_remainder!(quads, channels)
    }

    /// `groups` whole 4-lane groups (contiguous, `quads` quads each) against
    /// every channel, channel by channel: each channel's weight row widened
    /// once into `ext` (`2 * quads` words), then every group's sums from it
    /// (11 instructions per 16 MACs, no SXTB16s) and requantized as in
    /// [`group4_fused`] into `out[(4 g + r) * cout + c]`. Pays where the
    /// widening (5 instructions a quad) is shared by three groups or more.
    ///
    /// # Safety
    /// `p` word-aligned, holding `groups * 4 * quads` quads; `w` `cout * 4 *
    /// quads` i8; `table` `4 * cout` words; `ext` `2 * quads` writable
    /// words, word-aligned; `out` writable at `(4 g + r) * cout + c`;
    /// `quads >= 4`, `groups`, `cout >= 1`.
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn block4_fused(
        p: *const i16,
        groups: usize,
        quads: usize,
        w: *const i8,
        (cout, table): (usize, *const i32),
        ext: *mut i32,
        out: *mut i8,
    ) {
        // Patches, ext, ext end, out lane stride, channels left, groups,
        // groups left, out cursor, out channel base, table, weights, quads;
        // then the channel's four table words at 48..64.
        let ext_end = ext as usize + 8 * quads;
        let state = [
            p as usize,
            ext as usize,
            ext_end,
            cout,
            cout,
            groups,
            0,
            0,
            out as usize,
            table as usize,
            w as usize,
            quads,
        ];
        macro_rules! block {
            ($rem:expr) => {
                // SAFETY: per the caller; the stack words are this asm's own.
                unsafe {
                    asm!(
                        "sub sp, sp, #64",
                        state_to_stack!("0", "4", "8", "12", "16", "20", "32", "36", "40", "44"),
                        "3:",
                        // The channel's weights widened: [w0 w2 | w1 w3] a word.
                        "ldr r0, [sp, #40]",
                        "ldr r1, [sp, #4]",
                        "ldr r2, [sp, #44]",
                        "5:",
                        "ldr r3, [r0], #4",
                        "sxtb16 {wv}, r3, ror #8",
                        "sxtb16 r3, r3",
                        "strd r3, {wv}, [r1], #8",
                        "subs r2, r2, #1",
                        "bne 5b",
                        "str r0, [sp, #40]",
                        "ldr r0, [sp, #36]",
                        "ldrd r1, r2, [r0], #8",
                        "ldrd r3, {wv}, [r0], #8",
                        "str r0, [sp, #36]",
                        "strd r1, r2, [sp, #48]",
                        "strd r3, {wv}, [sp, #56]",
                        "ldr r0, [sp, #20]",
                        "str r0, [sp, #24]",
                        "ldr r0, [sp, #32]",
                        "str r0, [sp, #28]",
                        "ldr {p}, [sp]",
                        "4:",
                        "ldr {e}, [sp, #4]",
                        zero_accs!(),
                        $rem,
                        "2:",
                        ext_quad!(),
                        ext_quad!(),
                        ext_quad!(),
                        ext_quad!(),
                        "ldr {w13}, [sp, #8]",
                        "cmp {e}, {w13}",
                        "blo 2b",
                        "ldrd r1, r2, [sp, #48]",
                        "ldrd {wv}, {w13}, [sp, #56]",
                        folded_lane!(a0, e),
                        folded_lane!(a1, e),
                        folded_lane!(a2, e),
                        folded_lane!(a3, e),
                        "ldr r0, [sp, #28]",
                        "ldr r1, [sp, #12]",
                        "strb {a0}, [r0]",
                        "strb {a1}, [r0, r1]",
                        "add r2, r0, r1, lsl #1",
                        "strb {a2}, [r2]",
                        "strb {a3}, [r2, r1]",
                        "add r0, r0, r1, lsl #2",
                        "str r0, [sp, #28]",
                        count_down!("24"),
                        "bne 4b",
                        "ldr r0, [sp, #32]",
                        "add r0, r0, #1",
                        "str r0, [sp, #32]",
                        count_down!("16"),
                        "bne 3b",
                        "add sp, sp, #64",
                        inout("r0") state.as_ptr() => _,
                        out("r1") _,
                        out("r2") _,
                        out("r3") _,
                        p = out(reg) _,
                        e = out(reg) _,
                        a0 = out(reg) _,
                        a1 = out(reg) _,
                        a2 = out(reg) _,
                        a3 = out(reg) _,
                        wv = out(reg) _,
                        w13 = out(reg) _,
                    );
                }
            };
        }
        match quads % 4 {
            0 => block!(""),
            1 => block!(ext_quad!()),
            2 => block!(concat!(ext_quad!(), ext_quad!())),
            _ => block!(concat!(ext_quad!(), ext_quad!(), ext_quad!())),
        }
    }

    /// A 4-lane group of tap segments against `cout` channels: channel
    /// `c`'s weights for tap `t` at `w + offs[t] + c * row`, `4 * fours`
    /// quads each, the group's segments in tap order; `acc[r * stride / 4 +
    /// c]`. The tap and channel loops are in the asm (their state on the
    /// stack): ~16 instructions a tap and ~25 a channel around the MACs.
    ///
    /// # Safety
    /// `p` word-aligned, holding `4 * n * 4 * fours` quads; every
    /// `w + offs[t] + c * row` readable for `16 * fours` i8 (`t < n`, `c <
    /// cout`); `offs` `n` readable words; `acc` writable at `r * stride / 4
    /// + c` (`r < 4`, `c < cout`); `n`, `fours`, `cout >= 1`.
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn group4_segments(
        p: *const i16,
        w: *const i8,
        offs: *const usize,
        n: usize,
        fours: usize,
        row: usize,
        cout: usize,
        (acc, stride): (*mut i32, usize),
    ) {
        // Group base, segment bytes, lane stride, channels left, offs, taps,
        // row step, channel row, out; then taps left (36), offs cursor
        // (40) and the segment's end (44).
        let state = [
            p as usize,
            128 * fours,
            stride,
            cout,
            offs as usize,
            n,
            row,
            w as usize,
            acc as usize,
        ];
        // SAFETY: per the caller; the stack words are this asm's own.
        unsafe {
            asm!(
                "sub sp, sp, #48",
                state_to_stack!("0", "4", "8", "12", "16", "20", "24", "28", "32"),
                "3:",
                "ldr {p}, [sp]",
                "ldr r0, [sp, #16]",
                "str r0, [sp, #40]",
                "ldr r0, [sp, #20]",
                "str r0, [sp, #36]",
                zero_accs!(),
                "4:",
                "ldr r0, [sp, #40]",
                "ldr {w}, [r0], #4",
                "str r0, [sp, #40]",
                "ldr r1, [sp, #28]",
                "add {w}, {w}, r1",
                "ldr r0, [sp, #4]",
                "add r0, {p}, r0",
                "str r0, [sp, #44]",
                ldm_fours!("44"),
                "ldr r0, [sp, #36]",
                "subs r0, r0, #1",
                "str r0, [sp, #36]",
                "bne 4b",
                store_accs!("32", "8"),
                "ldr r0, [sp, #28]",
                "ldr r1, [sp, #24]",
                "add r0, r0, r1",
                "str r0, [sp, #28]",
                count_down!("12"),
                "bne 3b",
                "add sp, sp, #48",
                inout("r0") state.as_ptr() => _,
                out("r1") _,
                out("r2") _,
                out("r3") _,
                w = out(reg) _,
                p = out(reg) _,
                a0 = out(reg) _,
                a1 = out(reg) _,
                a2 = out(reg) _,
                a3 = out(reg) _,
                wv = out(reg) _,
                w13 = out(reg) _,
            );
        }
    }

    /// # Safety
    /// As [`group4`], for `W` lanes (1 to [`LANES`]).
    #[inline(always)]
    pub(super) unsafe fn mac_group<const W: usize>(
        p: *const i16,
        w: *const i8,
        quads: usize,
        sums: [i32; LANES],
    ) -> [i32; LANES] {
        // SAFETY: per the caller.
        unsafe {
            match W {
                4 => group4(p, w, quads, sums),
                3 => group3(p, w, quads, sums),
                2 => group2(p, w, quads, sums),
                _ => group1(p, w, quads, sums),
            }
        }
    }

    /// [`super::put_rows4`]: the four lanes' quads in turn, 6 instructions
    /// each, the stores sequential.
    pub(super) fn put_rows4(rows: [&[i8]; LANES], quads: usize, zp: i32, dst: &mut [i16]) {
        let short = rows.iter().any(|r| r.len() < 4 * quads);
        if quads == 0 || short || dst.len() < 4 * LANES * quads {
            return;
        }
        let z = zp as i16 as u16 as u32;
        macro_rules! lane {
            ($s:literal, $sub:expr) => {
                concat!(
                    "ldr {v}, [{",
                    $s,
                    "}], #4\n",
                    "sxtb16 {a}, {v}\n",
                    "sxtb16 {v}, {v}, ror #8\n",
                    $sub,
                    "strd {a}, {v}, [{d}], #8\n",
                )
            };
        }
        // A zero point of 0 (one the kernel's bias takes) is not subtracted.
        macro_rules! rows {
            ($sub:expr) => {
                // SAFETY: each lane reads `quads` words of its row (checked
                // above); the stores fill `dst`'s first `4 * LANES * quads`
                // values in order, word-aligned (the group's rows start on
                // 32 bytes), as STRD needs.
                unsafe {
                    asm!(
                        // `{zz}` goes unread without the subtraction.
                        "/* {zz} */",
                        concat!(
                            "2:\n",
                            lane!("s0", $sub),
                            lane!("s1", $sub),
                            lane!("s2", $sub),
                            lane!("s3", $sub),
                            "subs {n}, {n}, #1\nbne 2b"
                        ),
                        s0 = inout(reg) rows[0].as_ptr() => _,
                        s1 = inout(reg) rows[1].as_ptr() => _,
                        s2 = inout(reg) rows[2].as_ptr() => _,
                        s3 = inout(reg) rows[3].as_ptr() => _,
                        d = inout(reg) dst.as_mut_ptr() => _,
                        n = inout(reg) quads => _,
                        zz = in(reg) z | (z << 16),
                        v = out(reg) _,
                        a = out(reg) _,
                        options(nostack),
                    )
                }
            };
        }
        if zp == 0 {
            rows!("");
        } else {
            rows!("ssub16 {a}, {a}, {zz}\nssub16 {v}, {v}, {zz}\n");
        }
    }

    pub(super) fn put_quads(src: &[i8], zp: i32, dst: &mut [i16], width: usize) {
        let quads = src.len() / 4;
        // The last quad's lane must lie within `dst`.
        if quads == 0 || dst.len() < (quads - 1) * 4 * width + 4 {
            return;
        }
        let z = zp as i16 as u16 as u32;
        // SAFETY: reads `quads` words from `src` and writes two words at
        // `dst + 8 * width * q` for each q < quads, within `dst` (checked
        // above); `dst` is word-aligned (the group starts on a word and
        // every quad on 8 bytes), as STRD needs.
        unsafe {
            asm!(
                "2:",
                "ldr {v}, [{s}], #4",
                "sxtb16 {a}, {v}",
                "sxtb16 {v}, {v}, ror #8",
                "ssub16 {a}, {a}, {zz}",
                "ssub16 {v}, {v}, {zz}",
                "strd {a}, {v}, [{d}]",
                "add {d}, {d}, {step}",
                "subs {n}, {n}, #1",
                "bne 2b",
                s = inout(reg) src.as_ptr() => _,
                d = inout(reg) dst.as_mut_ptr() => _,
                n = inout(reg) quads => _,
                step = in(reg) 8 * width,
                zz = in(reg) z | (z << 16),
                v = out(reg) _,
                a = out(reg) _,
                options(nostack),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::conv2d::{conv2d_s8, conv2d_scratch_len};
    use crate::nn::testutil::*;
    use crate::nn::{Act, ChannelParams};
    use proptest::prelude::*;
    use std::vec::Vec;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// The interleaved layout (on the host: its portable kernel and
        /// gather) gives exactly the scalar path's output, for any share of
        /// the pixels, padded rows (`cin` not a multiple of 4) included.
        #[test]
        fn interleaved_groups_match_the_scalar_path(
            h in 1u16..10, w in 1u16..10, cin in 1u16..13, cout in 1u16..7,
            k in 1u8..8, s in 1u8..3, p in 0u8..4, dil in 1u8..3, relu in any::<bool>(),
            from in 0usize..40, seed in any::<u64>()
        ) {
            let win = Window { dilation: dil, ..Window::square(k, s, p) };
            let d = Dims::new(h, w, cin);
            prop_assume!(fits(d, &win, cout as usize), "a long unaligned row is not this path's");
            let out = win.forward_out(h, w);
            prop_assume!(out.is_ok(), "the window does not fit the input");
            let (oh, ow) = out.unwrap();
            let o = Dims::new(oh as u16, ow as u16, cout);
            let mut rng = Lcg(seed);
            let qin = QTensor::random(&mut rng, d.elems().unwrap());
            let len = (k as usize).pow(2) * cin as usize;
            let wq = PerChannelWeights::random(&mut rng, cout as usize, len);
            let bias: Vec<f64> = (0..cout).map(|_| rng.unit() * 0.5).collect();
            let params = wq.channel_params(&bias, qin.scale, 0.05);
            let act = if relu { Act::relu(3) } else { Act::NONE };
            let args = ConvArgs { input: d, output: o, window: win, in_zp: qin.zp, out_zp: 3,
                params: ChannelParams::new(&params).unwrap(), act };
            let mut scratch = std::vec![0i32; conv2d_scratch_len(d, &win, o)];
            let mut want = std::vec![0i8; o.elems().unwrap()];
            conv2d_s8(Isa::Scalar, &args, &qin.q, &wq.q, &mut want, &mut scratch).unwrap();
            let pixels = from.min(o.pixels())..o.pixels();
            let c = cout as usize;
            let mut got = std::vec![0i8; pixels.len() * c];
            conv_rows(&args, &qin.q, &wq.q, pixels.clone(), &mut got, &mut scratch).unwrap();
            prop_assert_eq!(&got[..], &want[pixels.start * c..]);
        }
    }

    proptest! {
        /// Rows gathered into groups (a linear layer's DSP path; on the
        /// host its portable twin) give the scalar multiply-accumulate's sums.
        #[test]
        fn grouped_rows_match_the_scalar_sums(np in 1usize..33, quads in 1usize..20, cout in 1usize..9, seed in any::<u64>()) {
            let cin = 4 * quads;
            let mut rng = Lcg(seed);
            let zp = rng.range(-128, 127) as i32;
            let x: Vec<i8> = (0..np * cin).map(|_| rng.range(-128, 127) as i8).collect();
            let w: Vec<i8> = (0..cout * cin).map(|_| rng.range(-127, 127) as i8).collect();
            let mut words = std::vec![0i32; (np * cin).div_ceil(2)];
            let mut got = std::vec![0i32; np * cout];
            mac_rows_grouped(&mut words, x.chunks_exact(cin), cin, zp, &w, cout, &mut got).unwrap();
            for (p, row) in x.chunks_exact(cin).enumerate() {
                for (c, wr) in w.chunks_exact(cin).enumerate() {
                    let want: i32 = row.iter().zip(wr).map(|(&a, &b)| (a as i32 - zp) * b as i32).sum();
                    prop_assert_eq!(got[p * cout + c], want, "row {} channel {}", p, c);
                }
            }
        }
    }

    #[test]
    fn only_unaligned_rows_copy_their_weights() {
        let stem = Window::square(7, 2, 3);
        assert_eq!(packed_weight_words(Dims::new(96, 96, 16), &stem, 16), 0);
        // 7 x 3 = 21 values per row, padded to 24: 16 channels x 7 rows x 24 bytes.
        assert_eq!(padded_len(Dims::new(96, 96, 3), &stem), 168);
        assert_eq!(
            packed_weight_words(Dims::new(96, 96, 3), &stem, 16),
            16 * 168 / 4
        );
        assert!(fits(Dims::new(8, 8, 3), &stem, 16));
        assert!(!fits(Dims::new(8, 8, 22), &Window::square(3, 1, 1), 16));
        assert!(fits(Dims::new(8, 8, 24), &Window::square(3, 1, 1), 16));
        // The stem's 32 patches of 147 leave room for 20 of 168 beside its weights.
        assert_eq!(block_len(Dims::new(96, 96, 3), &stem, 16), 20);
        // A 1x1 on 3 channels into many: its packed weights leave no room.
        assert!(!fits(Dims::new(8, 8, 3), &Window::square(1, 1, 0), 512));
    }
}
