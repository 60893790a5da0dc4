//! Transposed 2-D convolution (the decoder's upsampling), int8 in / int8 out.
//!
//! Output pixel `(oy, ox)` gathers from every tap `(ky, kx)` with
//! `oy + pad_top - ky * dilation = iy * stride` for an input row `iy` in range
//! (and the same for columns). Weights are tap-major, `[k_h][k_w][cout][cin]`,
//! so each tap's block is a contiguous `cout x cin` matrix for
//! [`mac_rows`](super::dot::mac_rows). One output row is accumulated at a
//! time: for each tap, the input pixels feeding that row through the tap are
//! gathered as a block and multiplied by the tap's matrix at once, so each
//! weight block is fetched once per output row rather than once per pixel.

use super::dot::{
    Isa, block_rows, gather, mac_gathered, mac_rows_taps, reads_weight_sums, takes_tap_patches,
    weight_sums,
};
use super::interleave;
use super::requant::{RequantTable, requant_rows, requant_table_len};
use super::window::{Dims, Window};
use super::{MAX_DOT_LEN, NnError, check_len, check_rows};
use core::ops::Range;

mod packed;
pub mod winograd;

/// Arguments of the kernel (the convolution family's shared set).
pub type ConvTransposeArgs<'a> = super::conv2d::ConvArgs<'a>;

/// Scratch (i32 words): a block of widened input pixels, their accumulators,
/// one output row of accumulators, the weight sums of every tap and the
/// decoded requantization table.
pub fn conv_transpose_scratch_len(input: Dims, window: &Window, output: Dims) -> usize {
    let (cin, cout) = (input.c as usize, output.c as usize);
    let p = block_rows(cin);
    let taps = window.k_h as usize * window.k_w as usize;
    (p * cin).div_ceil(2)
        + p * cout
        + output.w as usize * cout
        + taps * cout
        + requant_table_len(cout)
}

/// Validate shapes, parameters and buffer lengths.
pub fn conv_transpose_check(
    a: &ConvTransposeArgs,
    input: usize,
    weights: usize,
    output: usize,
    scratch: usize,
) -> Result<(), NnError> {
    a.window.check_transpose(a.input, a.output)?;
    let taps = a.window.k_h as usize * a.window.k_w as usize;
    // Every output can collect from all taps: bound the accumulated length.
    if taps * a.input.c as usize > MAX_DOT_LEN
        || !a.act.is_valid()
        || a.params.len() != a.output.c as usize
    {
        return Err(NnError::Param);
    }
    check_len(input, a.input.elems()?)?;
    check_len(output, a.output.elems()?)?;
    check_len(weights, taps * a.output.c as usize * a.input.c as usize)?;
    if scratch < conv_transpose_scratch_len(a.input, &a.window, a.output) {
        return Err(NnError::ScratchTooSmall);
    }
    Ok(())
}

/// Input index along one axis that tap `k` of output `o` reads, if any.
#[inline]
fn source(o: usize, k: usize, stride: usize, dil: usize, pad: usize, n: usize) -> Option<usize> {
    let t = (o + pad).checked_sub(k * dil)?;
    if t % stride != 0 || t / stride >= n {
        return None;
    }
    Some(t / stride)
}

/// Run the transposed convolution.
pub fn conv_transpose2d_s8(
    isa: Isa,
    a: &ConvTransposeArgs,
    input: &[i8],
    weights: &[i8],
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    conv_transpose_check(a, input.len(), weights.len(), output.len(), scratch.len())?;
    conv_transpose2d_s8_rows(
        isa,
        a,
        input,
        weights,
        0..a.output.h as usize,
        output,
        scratch,
    )
}

/// Output rows `rows` of the transposed convolution into `output`
/// (`rows.len() * width * cout` values): one worker's share when the host
/// splits an operator across threads; bit-identical to the whole kernel's.
pub fn conv_transpose2d_s8_rows(
    isa: Isa,
    a: &ConvTransposeArgs,
    input: &[i8],
    weights: &[i8],
    rows: Range<usize>,
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    let full = a.output.elems()?;
    conv_transpose_check(a, input.len(), weights.len(), full, scratch.len())?;
    let ow = a.output.w as usize;
    if let Some(plan) = packed::Plan::new(isa, a, rows.len() * ow, scratch.len()) {
        let row_len = ow * a.output.c as usize;
        check_rows(&rows, a.output.h as usize, row_len, output.len())?;
        return packed::run_rows(isa, a, &plan, input, weights, rows, output, scratch);
    }
    let groups = interleave::takes_groups(isa, a.input.c as usize);
    run_rows(isa, groups, a, input, weights, rows, output, scratch)
}

/// [`conv_transpose2d_s8_rows`] once checked; `groups`: the output phases
/// in interleaved groups (the DSP path's, where the window allows).
#[allow(clippy::too_many_arguments)]
fn run_rows(
    isa: Isa,
    groups: bool,
    a: &ConvTransposeArgs,
    input: &[i8],
    weights: &[i8],
    rows: Range<usize>,
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    let row_len = a.output.w as usize * cout;
    check_rows(&rows, a.output.h as usize, row_len, output.len())?;
    let block = block_rows(cin);
    let (patch_words, rest) = scratch.split_at_mut((block * cin).div_ceil(2));
    let (tap_acc, rest) = rest.split_at_mut(block * cout);
    let (row_acc, wsum) = rest.split_at_mut(a.output.w as usize * cout);
    let taps = a.window.k_h as usize * a.window.k_w as usize;
    let (wsum, table) = wsum.split_at_mut(taps * cout);
    if reads_weight_sums(isa) {
        weight_sums(weights, cin, wsum);
    }
    let table = RequantTable::decode(&a.params, table);
    let phases = takes_tap_patches(isa, cin)
        && phase_taps(&a.window)
            // Two phase patches (n * cin each) fit the block of cin-long ones.
            .is_some_and(|n| block >= 2 * n && n * cout * cin <= PHASE_WEIGHT_BYTES);
    // A phase with fewer columns than a group has lanes runs tap by tap
    // (measured: its partial groups lose to the long dot products there).
    let columns = (a.output.w as usize).div_ceil(a.window.stride_w.max(1) as usize);
    let groups = groups
        && columns >= interleave::LANES
        && phase_taps(&a.window)
            .is_some_and(|n| 2 * patch_words.len() >= interleave::LANES * n * cin);
    for oy in rows.clone() {
        let work = (&mut *patch_words, &mut *tap_acc);
        if groups {
            row_by_phase_groups(a, input, weights, oy, work.0, row_acc)?;
        } else if phases {
            row_by_phases(isa, a, input, weights, oy, work, row_acc)?;
        } else {
            row_by_taps(isa, a, input, (weights, wsum), oy, block, work, row_acc)?;
        }
        let o = oy - rows.start;
        let out = &mut output[o * row_len..(o + 1) * row_len];
        requant_rows(isa, row_acc, cout, &table, a.out_zp, a.act, out);
    }
    Ok(())
}

/// Most weight bytes one phase may span for [`row_by_phases`]: a phase
/// block passes over all of its taps' weights for a few pixels, where the
/// tap-by-tap path reuses one tap's over a block of 32; past L2's share
/// that costs more than the horizontal sums it saves.
const PHASE_WEIGHT_BYTES: usize = 128 * 1024;

/// Most taps one output phase may collect for [`row_by_phases`].
const MAX_PHASE_TAPS: usize = 16;

/// Input index along one axis that tap `k` of output `o` would read, and
/// whether it lies inside `0..n`; `None` when the tap does not meet `o`'s
/// phase at all.
#[inline]
fn phase_source(
    o: usize,
    k: usize,
    stride: usize,
    dil: usize,
    pad: usize,
    n: usize,
) -> Option<Option<usize>> {
    let t = (o + pad) as isize - (k * dil) as isize;
    if t.rem_euclid(stride as isize) != 0 {
        return None;
    }
    let i = t.div_euclid(stride as isize);
    Some((i >= 0 && (i as usize) < n).then_some(i as usize))
}

/// Most taps an output phase meets without dilation (each phase the same
/// when each kernel side is a multiple of its stride), if within
/// [`MAX_PHASE_TAPS`]; `None` with dilation.
fn phase_taps(w: &Window) -> Option<usize> {
    if w.dilation != 1 {
        return None;
    }
    let n = (w.k_h as usize).div_ceil(w.stride_h as usize)
        * (w.k_w as usize).div_ceil(w.stride_w as usize);
    (n <= MAX_PHASE_TAPS).then_some(n)
}

/// One output row into `row_acc`, tap by tap: each tap's input columns
/// through its `cout x cin` block, added into the row's accumulators.
#[allow(clippy::too_many_arguments)]
fn row_by_taps(
    isa: Isa,
    a: &ConvTransposeArgs,
    input: &[i8],
    (weights, wsum): (&[i8], &[i32]),
    oy: usize,
    block: usize,
    (patch_words, tap_acc): (&mut [i32], &mut [i32]),
    row_acc: &mut [i32],
) -> Result<(), NnError> {
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    let (ow, iw) = (a.output.w as usize, a.input.w as usize);
    let w = &a.window;
    let tap_block = cout * cin;
    let (sw, dil, pl) = (
        w.stride_w as usize,
        w.dilation as usize,
        w.pad_left as usize,
    );
    row_acc.fill(0);
    for ky in 0..w.k_h as usize {
        let sh = w.stride_h as usize;
        let Some(iy) = source(oy, ky, sh, dil, w.pad_top as usize, a.input.h as usize) else {
            continue;
        };
        for kx in 0..w.k_w as usize {
            let tap = ky * w.k_w as usize + kx;
            let wt = &weights[tap * tap_block..][..tap_block];
            let ws = &wsum[tap * cout..(tap + 1) * cout];
            // Input column ix feeds output column ix * s - pad + kx * d.
            let target = |ix: usize| (ix * sw + kx * dil).checked_sub(pl).filter(|&ox| ox < ow);
            let in_row = &input[iy * iw * cin..][..iw * cin];
            let work = (&mut *patch_words, &mut *tap_acc);
            add_tap(isa, a, in_row, (wt, ws), &target, block, work, row_acc)?;
        }
    }
    Ok(())
}

/// One output row into `row_acc`, phase by phase: the output columns of
/// one phase meet the same taps, so each pixel's patch is those taps' input
/// pixels side by side (zeros where a tap falls outside the input) and one
/// [`mac_rows_taps`] pass sums them; no scatter, one horizontal sum per
/// output instead of one per tap.
fn row_by_phases(
    isa: Isa,
    a: &ConvTransposeArgs,
    input: &[i8],
    weights: &[i8],
    oy: usize,
    (patch_words, tap_acc): (&mut [i32], &mut [i32]),
    row_acc: &mut [i32],
) -> Result<(), NnError> {
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    let (ow, sw) = (a.output.w as usize, a.window.stride_w as usize);
    let patches: &mut [i16] = bytemuck::cast_slice_mut(patch_words);
    for phase in 0..sw.min(ow) {
        let PhaseTaps { offs, kyx, n } = phase_taps_of(a, oy, phase)?;
        let columns = (phase..ow).step_by(sw);
        if n == 0 {
            columns.for_each(|ox| row_acc[ox * cout..(ox + 1) * cout].fill(0));
            continue;
        }
        let len = n * cin;
        let cap = patches.len() / len;
        let mut next = columns.peekable();
        while next.peek().is_some() {
            let mut done = [0usize; crate::nn::dot::MAX_BLOCK_ROWS];
            let mut np = 0;
            for (ox, patch) in next
                .by_ref()
                .zip(patches.chunks_exact_mut(len))
                .take(cap.min(done.len()))
            {
                for (seg, &(ky, kx)) in patch.chunks_exact_mut(cin).zip(&kyx[..n]) {
                    match tap_pixel(a, (oy, ox), (ky, kx)) {
                        Some(px) => gather(isa, &input[px * cin..][..cin], a.in_zp, seg),
                        None => seg.fill(0),
                    }
                }
                done[np] = ox;
                np += 1;
            }
            mac_rows_taps(isa, patches, np, cin, &offs[..n], weights, cout, tap_acc)?;
            for (p, &ox) in done[..np].iter().enumerate() {
                row_acc[ox * cout..(ox + 1) * cout]
                    .copy_from_slice(&tap_acc[p * cout..(p + 1) * cout]);
            }
        }
    }
    Ok(())
}

/// The input pixel (row-major) that tap `(ky, kx)` of output `(oy, ox)`
/// reads, where it lies inside the input.
fn tap_pixel(
    a: &ConvTransposeArgs,
    (oy, ox): (usize, usize),
    (ky, kx): (usize, usize),
) -> Option<usize> {
    let w = &a.window;
    let (dil, iw) = (w.dilation as usize, a.input.w as usize);
    let sy = phase_source(
        oy,
        ky,
        w.stride_h as usize,
        dil,
        w.pad_top as usize,
        a.input.h as usize,
    );
    let sx = phase_source(ox, kx, w.stride_w as usize, dil, w.pad_left as usize, iw);
    Some(sy.flatten()? * iw + sx.flatten()?)
}

/// One output phase's taps: their weight blocks' offsets and `(ky, kx)`.
struct PhaseTaps {
    offs: [usize; MAX_PHASE_TAPS],
    kyx: [(usize, usize); MAX_PHASE_TAPS],
    n: usize,
}

/// The taps that output row `oy`'s columns of phase `phase` meet.
fn phase_taps_of(a: &ConvTransposeArgs, oy: usize, phase: usize) -> Result<PhaseTaps, NnError> {
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    let w = &a.window;
    let (sw, dil) = (w.stride_w as usize, w.dilation as usize);
    let (ih, iw) = (a.input.h as usize, a.input.w as usize);
    let src_y = |ky| phase_source(oy, ky, w.stride_h as usize, dil, w.pad_top as usize, ih);
    let src_x = |kx| phase_source(phase, kx, sw, dil, w.pad_left as usize, iw);
    let mut t = PhaseTaps {
        offs: [0; MAX_PHASE_TAPS],
        kyx: [(0, 0); MAX_PHASE_TAPS],
        n: 0,
    };
    for ky in (0..w.k_h as usize).filter(|&ky| src_y(ky).is_some()) {
        for kx in (0..w.k_w as usize).filter(|&kx| src_x(kx).is_some()) {
            if t.n == MAX_PHASE_TAPS {
                return Err(NnError::Param);
            }
            t.offs[t.n] = (ky * w.k_w as usize + kx) * cout * cin;
            t.kyx[t.n] = (ky, kx);
            t.n += 1;
        }
    }
    Ok(t)
}

/// [`row_by_phases`] for the DSP path: four output columns of a phase at a
/// time in the interleaved layout of [`interleave`], their taps' input
/// pixels as segments of one patch, each channel's taps' weight rows read
/// in place (no scatter-add, no reordering pass, no tail: `cin` is whole quads).
fn row_by_phase_groups(
    a: &ConvTransposeArgs,
    input: &[i8],
    weights: &[i8],
    oy: usize,
    patch_words: &mut [i32],
    row_acc: &mut [i32],
) -> Result<(), NnError> {
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    let (ow, sw) = (a.output.w as usize, a.window.stride_w as usize);
    let patches: &mut [i16] = bytemuck::cast_slice_mut(patch_words);
    for phase in 0..sw.min(ow) {
        let PhaseTaps { offs, kyx, n } = phase_taps_of(a, oy, phase)?;
        let mut columns = (phase..ow).step_by(sw).peekable();
        let group = patches
            .get_mut(..interleave::LANES * n * cin)
            .ok_or(NnError::ScratchTooSmall)?;
        while columns.peek().is_some() {
            let mut ox = [0usize; interleave::LANES];
            let width = ox
                .iter_mut()
                .zip(columns.by_ref())
                .map(|(o, x)| *o = x)
                .count();
            for (r, &x) in ox[..width].iter().enumerate() {
                for (t, &(ky, kx)) in kyx[..n].iter().enumerate() {
                    let src = match tap_pixel(a, (oy, x), (ky, kx)) {
                        Some(px) => Ok(&input[px * cin..][..cin]),
                        None => Err(cin / 4),
                    };
                    interleave::put_lane(group, (r, width), t * cin / 4, src, a.in_zp);
                }
            }
            let acc = (&mut row_acc[ox[0] * cout..], sw * cout);
            if width == interleave::LANES
                && interleave::segments4_channels(group, weights, &offs[..n], cin, cout, acc)
            {
                continue;
            }
            for c in 0..cout {
                let row = &weights[c * cin..];
                let sums = interleave::mac_group_segments(group, width, row, &offs[..n], cin);
                for (&x, s) in ox[..width].iter().zip(sums) {
                    row_acc[x * cout + c] = s;
                }
            }
        }
    }
    Ok(())
}

/// Adds one tap's products from an input row to the output row's
/// accumulators: the input columns that `target` maps into the output,
/// `block` at a time through the multiply-accumulate (`work`: its patch
/// words and per-patch accumulators).
#[allow(clippy::too_many_arguments)]
fn add_tap(
    isa: Isa,
    a: &ConvTransposeArgs,
    in_row: &[i8],
    (wt, ws): (&[i8], &[i32]),
    target: &impl Fn(usize) -> Option<usize>,
    block: usize,
    (patch_words, tap_acc): (&mut [i32], &mut [i32]),
    row_acc: &mut [i32],
) -> Result<(), NnError> {
    let (cin, cout, iw) = (a.input.c as usize, a.output.c as usize, a.input.w as usize);
    let mut ix = 0;
    while ix < iw {
        // The next `block` input columns that land in the output.
        let first = ix;
        let mut taken = 0;
        while ix < iw && taken < block {
            taken += usize::from(target(ix).is_some());
            ix += 1;
        }
        let px = (first..ix)
            .filter(|&jx| target(jx).is_some())
            .map(|jx| &in_row[jx * cin..][..cin]);
        if mac_gathered(isa, patch_words, px, cin, a.in_zp, wt, ws, cout, tap_acc)? == 0 {
            continue;
        }
        let mut p = 0;
        for jx in first..ix {
            if let Some(ox) = target(jx) {
                for (s, &t) in row_acc[ox * cout..(ox + 1) * cout]
                    .iter_mut()
                    .zip(&tap_acc[p * cout..(p + 1) * cout])
                {
                    *s = s.wrapping_add(t);
                }
                p += 1;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testutil::*;
    use crate::nn::{Act, ChannelParams};
    use proptest::prelude::*;

    /// A random case: the shapes, the input and tap-major weights.
    struct Case {
        d: Dims,
        o: Dims,
        win: Window,
        qin: QTensor,
        wq: PerChannelWeights,
    }

    impl Case {
        /// `None` when the window does not fit the input.
        fn draw(rng: &mut Lcg, d: Dims, win: Window, cout: u16) -> Option<Case> {
            let (oh, ow) = win.transpose_out(d.h, d.w).ok()?;
            let o = Dims::new(oh as u16, ow as u16, cout);
            let qin = QTensor::random(rng, d.elems().unwrap());
            let (taps, ci, co) = (
                win.k_h as usize * win.k_w as usize,
                d.c as usize,
                cout as usize,
            );
            // Channel c, element i = tap * cin + ci sits at (tap * cout + c) * cin + ci.
            let wq = PerChannelWeights::from_layout(rng, co, taps * ci, |c, i| {
                ((i / ci) * co + c) * ci + i % ci
            });
            Some(Case { d, o, win, qin, wq })
        }

        /// Random biases and output scale, encoded, for [`Case::args`].
        fn params(&self, rng: &mut Lcg) -> std::vec::Vec<u8> {
            let bias: std::vec::Vec<f64> = (0..self.o.c).map(|_| rng.unit() * 0.3).collect();
            let out_scale = 0.02 + rng.unit() as f32 * 0.05;
            self.wq.channel_params(&bias, self.qin.scale, out_scale)
        }

        /// The kernel's arguments with `params` from [`Case::params`].
        fn args<'p>(&self, params: &'p [u8], out_zp: i32, act: Act) -> ConvTransposeArgs<'p> {
            ConvTransposeArgs {
                input: self.d,
                output: self.o,
                window: self.win,
                in_zp: self.qin.zp,
                out_zp,
                params: ChannelParams::new(params).unwrap(),
                act,
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn matches_float_reference(h in 1u16..6, w in 1u16..6, cin in 1u16..7, cout in 1u16..7,
            k in 1u8..5, s in 1u8..3, p in 0u8..2, seed in any::<u64>()) {
            let win = Window::square(k, s, p);
            let mut rng = Lcg(seed);
            let case = Case::draw(&mut rng, Dims::new(h, w, cin), win, cout);
            prop_assume!(case.is_some(), "the window does not fit the input");
            let Case { d, o, qin, wq, .. } = case.unwrap();
            let (oh, ow, kk) = (o.h as usize, o.w as usize, k as usize);
            let (ci, co_n) = (cin as usize, cout as usize);
            let wf = wq.dequant_with(|j| (j / ci) % co_n);
            let bias: std::vec::Vec<f64> = (0..cout).map(|_| rng.unit() * 0.3).collect();
            let xf = qin.dequant();
            // Scatter form of the float twin: each input adds into its outputs.
            let mut real = std::vec![0.0; o.elems().unwrap()];
            for (j, r) in real.iter_mut().enumerate() { *r = bias[j % co_n]; }
            for iy in 0..h as usize { for ix in 0..w as usize { for ky in 0..kk { for kx in 0..kk {
                let oy = (iy * s as usize + ky) as isize - p as isize;
                let ox = (ix * s as usize + kx) as isize - p as isize;
                if oy < 0 || ox < 0 || oy >= oh as isize || ox >= ow as isize { continue; }
                for c in 0..co_n { for i in 0..ci {
                    real[(oy as usize * ow + ox as usize) * co_n + c] +=
                        xf[(iy * w as usize + ix) * ci + i] * wf[((ky * kk + kx) * co_n + c) * ci + i];
                }}
            }}}}
            let oq = OutQuant::covering(&real, &mut rng);
            let params = wq.channel_params(&bias, qin.scale, oq.scale);
            let args = ConvTransposeArgs { input: d, output: o, window: win, in_zp: qin.zp, out_zp: oq.zp,
                params: ChannelParams::new(&params).unwrap(), act: Act::NONE };
            let mut scratch = std::vec![0; conv_transpose_scratch_len(d, &win, o)];
            let mut got = std::vec![0; o.elems().unwrap()];
            conv_transpose2d_s8(Isa::Scalar, &args, &qin.q, &wq.q, &mut got, &mut scratch).unwrap();
            assert_within_one(&got, &oq.quantize(&real, Act::NONE))?;
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut fast = std::vec![0; got.len()];
                conv_transpose2d_s8(isa, &args, &qin.q, &wq.q, &mut fast, &mut scratch).unwrap();
                prop_assert_eq!(&fast, &got, "{:?}", isa);
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        #[test]
        fn phases_equal_the_tap_by_tap_scalar(h in 1u16..6, w in 1u16..6, cin16 in 1u16..3, cout in 1u16..11,
            k in 1u8..6, s in 1u8..4, p in 0u8..3, relu in any::<bool>(), seed in any::<u64>()) {
            let win = Window::square(k, s, p);
            let mut rng = Lcg(seed);
            let case = Case::draw(&mut rng, Dims::new(h, w, 16 * cin16), win, cout);
            prop_assume!(case.is_some(), "the window does not fit the input");
            let case = case.unwrap();
            let params = case.params(&mut rng);
            let act = if relu { Act::relu(-3) } else { Act::NONE };
            let args = case.args(&params, -3, act);
            let Case { d, o, qin, wq, .. } = &case;
            let (d, o, x, wq) = (*d, *o, &qin.q, &wq.q);
            let mut scratch = std::vec![0; conv_transpose_scratch_len(d, &win, o)];
            let mut want = std::vec![0; o.elems().unwrap()];
            conv_transpose2d_s8(Isa::Scalar, &args, x, wq, &mut want, &mut scratch).unwrap();
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut got = std::vec![0; want.len()];
                conv_transpose2d_s8(isa, &args, x, wq, &mut got, &mut scratch).unwrap();
                prop_assert_eq!(&got, &want, "{:?}", isa);
            }
        }

        /// The packed path (AVX2) equals the tap-by-tap scalar path, the
        /// whole output and a share of rows cut anywhere.
        #[test]
        fn packed_path_equals_scalar(h in 3u16..13, w in 3u16..13, cin in 1u16..40, cout in 1u16..40,
            k in 1u8..6, s in 1u8..4, p in 0u8..3, from in 0usize..9, relu in any::<bool>(), seed in any::<u64>()) {
            if !Isa::Avx2.available() {
                return Ok(());
            }
            let win = Window::square(k, s, p);
            let mut rng = Lcg(seed);
            let case = Case::draw(&mut rng, Dims::new(h, w, cin), win, cout);
            prop_assume!(case.is_some(), "the window does not fit the input");
            let case = case.unwrap();
            let params = case.params(&mut rng);
            let act = if relu { Act::relu(-5) } else { Act::NONE };
            let args = case.args(&params, -5, act);
            let Case { d, o, qin, wq, .. } = &case;
            let (d, o, x, wq) = (*d, *o, &qin.q, &wq.q);
            let mut scratch = std::vec![0; conv_transpose_scratch_len(d, &win, o)];
            let plan = packed::Plan::new(Isa::Avx2, &args, o.pixels(), scratch.len());
            prop_assume!(plan.is_some(), "the packed path does not take this case");
            let mut want = std::vec![0; o.elems().unwrap()];
            conv_transpose2d_s8(Isa::Scalar, &args, x, wq, &mut want, &mut scratch).unwrap();
            let mut got = std::vec![0; want.len()];
            conv_transpose2d_s8(Isa::Avx2, &args, x, wq, &mut got, &mut scratch).unwrap();
            prop_assert_eq!(&got, &want);
            let (oh, row) = (o.h as usize, o.w as usize * cout as usize);
            let rows = from.min(oh - 1)..oh;
            let mut share = std::vec![0; rows.len() * row];
            conv_transpose2d_s8_rows(Isa::Avx2, &args, x, wq, rows.clone(), &mut share, &mut scratch).unwrap();
            prop_assert_eq!(&share[..], &want[rows.start * row..]);
        }

        /// The DSP path's interleaved phase groups (on the host: their
        /// portable twin) equal the tap-by-tap scalar path, any share of rows.
        #[test]
        fn phase_groups_equal_the_tap_by_tap_scalar(h in 1u16..7, w in 1u16..13, cin4 in 1u16..5, cout in 1u16..7,
            k in 1u8..6, s in 1u8..4, p in 0u8..3, from in 0usize..6, seed in any::<u64>()) {
            let win = Window::square(k, s, p);
            let mut rng = Lcg(seed);
            let case = Case::draw(&mut rng, Dims::new(h, w, 4 * cin4), win, cout);
            prop_assume!(case.is_some(), "the window does not fit the input");
            prop_assume!(phase_taps(&win).is_some(), "too many taps per phase");
            let case = case.unwrap();
            let params = case.params(&mut rng);
            let args = case.args(&params, 2, Act::relu(2));
            let Case { d, o, qin, wq, .. } = &case;
            let (d, o, x, wq) = (*d, *o, &qin.q, &wq.q);
            let mut scratch = std::vec![0; conv_transpose_scratch_len(d, &win, o)];
            let mut want = std::vec![0; o.elems().unwrap()];
            conv_transpose2d_s8(Isa::Scalar, &args, x, wq, &mut want, &mut scratch).unwrap();
            let (oh, row) = (o.h as usize, o.w as usize * cout as usize);
            let rows = from.min(oh)..oh;
            let mut got = std::vec![0; rows.len() * row];
            run_rows(Isa::Scalar, true, &args, x, wq, rows.clone(), &mut got, &mut scratch).unwrap();
            prop_assert_eq!(&got[..], &want[rows.start * row..]);
        }
    }
}
