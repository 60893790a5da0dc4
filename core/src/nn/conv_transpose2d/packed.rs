//! The transposed convolution on packed weights ([`crate::nn::packed`]):
//! split by output phase, each phase is an ordinary stride-1 convolution
//! of the input with the taps that phase meets, so its pixels' rows are
//! segments of widened input rows, read where they lie. One phase at a
//! time: its taps' weights packed once, then every output row of the share.

use super::ConvTransposeArgs;
use crate::nn::NnError;
use crate::nn::conv2d::widen_rows;
use crate::nn::dot::Isa;
use crate::nn::packed::{
    MIN_PACKED_PIXELS, Segments, mac_rows_packed, pack_weights_with, packed_bytes, takes_packed,
};
use crate::nn::requant::{RequantTable, requant_rows, requant_table_len};
use core::ops::Range;

/// Largest stride (phases per axis) the packed path takes.
const MAX_STRIDE: usize = 4;
/// Fewest pixels per kernel call worth the path (one tile of the kernel).
const MIN_BLOCK: usize = 6;

/// One axis split into output phases: output `o = s * m + ph` meets
/// `taps[ph]` taps, the `j`-th reading input `m + first[ph] + j` through
/// tap `ph + pad - s * (first[ph] + j)` (taps in falling order).
#[derive(Clone, Copy, Debug)]
struct Phases {
    s: usize,
    pad: usize,
    taps: [usize; MAX_STRIDE],
    first: [isize; MAX_STRIDE],
}

impl Phases {
    /// Kernel side `k`, stride `s`, leading padding `pad`; `None` past
    /// [`MAX_STRIDE`].
    fn new(k: usize, s: usize, pad: usize) -> Option<Self> {
        if s == 0 || s > MAX_STRIDE {
            return None;
        }
        let mut p = Phases {
            s,
            pad,
            taps: [0; MAX_STRIDE],
            first: [0; MAX_STRIDE],
        };
        for ph in 0..s {
            let r = (ph + pad) % s;
            let n = if r < k { (k - r).div_ceil(s) } else { 0 };
            p.taps[ph] = n;
            // Exact: ph + pad - (r + (n - 1) s) is a multiple of s.
            let last = (r + n.saturating_sub(1) * s) as isize;
            p.first[ph] = ((ph + pad) as isize - last) / s as isize;
        }
        Some(p)
    }

    /// The tap that phase `ph`'s `j`-th input offset goes through.
    fn tap(&self, ph: usize, j: usize) -> usize {
        ((ph + self.pad) as isize - self.s as isize * (self.first[ph] + j as isize)) as usize
    }

    /// Outputs of phase `ph` among `n`.
    fn outputs(&self, ph: usize, n: usize) -> usize {
        n.saturating_sub(ph).div_ceil(self.s)
    }
}

/// Where the packed path runs and how it lays out the scratch.
#[derive(Clone, Copy, Debug)]
pub(super) struct Plan {
    y: Phases,
    x: Phases,
    /// First input column of the widened rows.
    col0: isize,
    /// i16 per widened row (one spare).
    row_len: usize,
    /// Words of the largest phase's packed weights.
    packed_words: usize,
    /// Widened rows kept: the most taps a row phase meets.
    rows: usize,
    /// Pixels per kernel call.
    block: usize,
}

impl Plan {
    /// The plan for `pixels` output pixels in `words` of scratch, where the
    /// packed kernel runs `isa` and every part fits.
    pub(super) fn new(
        isa: Isa,
        a: &ConvTransposeArgs,
        pixels: usize,
        words: usize,
    ) -> Option<Self> {
        // Elsewhere (the Cortex-M4 among them) no packed kernel: plan nothing.
        if !takes_packed(isa, 1) {
            return None;
        }
        let (w, cin, cout) = (&a.window, a.input.c as usize, a.output.c as usize);
        let y = Phases::new(w.k_h as usize, w.stride_h as usize, w.pad_top as usize)?;
        let x = Phases::new(w.k_w as usize, w.stride_w as usize, w.pad_left as usize)?;
        let ow = a.output.w as usize;
        // The input columns any phase's pixels read.
        let live = (0..x.s).filter(|&ph| x.taps[ph] > 0 && x.outputs(ph, ow) > 0);
        let col0 = live.clone().map(|ph| x.first[ph]).min()?;
        let col1 = live
            .map(|ph| x.first[ph] + (x.outputs(ph, ow) + x.taps[ph]) as isize - 2)
            .max()?;
        let row_len = ((col1 - col0 + 1) as usize).checked_mul(cin)? + 1;
        let rows = *y.taps[..y.s].iter().max()?;
        let longest = rows * crate::nn::packed::pair_len(*x.taps[..x.s].iter().max()? * cin);
        if !takes_packed(isa, longest) {
            return None;
        }
        let packed_words = packed_bytes(longest, cout).div_ceil(4);
        let fixed = requant_table_len(cout) + packed_words + rows.checked_mul(row_len)?.div_ceil(2);
        // Per pixel: its accumulators and its requantized bytes.
        let block = words.checked_sub(fixed)? / (cout + cout.div_ceil(4));
        let plan = Plan {
            y,
            x,
            col0,
            row_len,
            packed_words,
            rows,
            block: block.min(ow),
        };
        // Each phase packs its taps' weights for its share of the pixels.
        let phases = y.s * x.s;
        let pays = pixels >= MIN_PACKED_PIXELS * phases && plan.block >= MIN_BLOCK.min(ow);
        (w.dilation == 1 && pays).then_some(plan)
    }
}

/// The scratch's parts for [`run_rows`].
struct Work<'s> {
    packed: &'s mut [i32],
    rows: &'s mut [i16],
    acc: &'s mut [i32],
    bytes: &'s mut [i8],
}

/// Output rows `rows` into `output` on the packed path of `plan`, phase by
/// phase; bit-identical to the other paths.
#[allow(clippy::too_many_arguments)]
pub(super) fn run_rows(
    isa: Isa,
    a: &ConvTransposeArgs,
    plan: &Plan,
    input: &[i8],
    weights: &[i8],
    rows: Range<usize>,
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    let cout = a.output.c as usize;
    let (table, rest) = scratch.split_at_mut(requant_table_len(cout));
    let table = RequantTable::decode(&a.params, table);
    let (packed, rest) = rest.split_at_mut(plan.packed_words);
    let (row_words, rest) = rest.split_at_mut((plan.rows * plan.row_len).div_ceil(2));
    let (acc, bytes) = rest.split_at_mut(plan.block * cout);
    let rows_i16: &mut [i16] = bytemuck::cast_slice_mut(row_words);
    let mut work = Work {
        packed,
        rows: rows_i16,
        acc,
        bytes: bytemuck::cast_slice_mut(bytes),
    };
    for py in 0..plan.y.s {
        for px in 0..plan.x.s {
            phase(
                isa,
                a,
                plan,
                (py, px),
                (input, weights),
                &rows,
                output,
                &table,
                &mut work,
            )?;
        }
    }
    Ok(())
}

/// The outputs of phase `(py, px)` in the share's rows.
#[allow(clippy::too_many_arguments)]
fn phase(
    isa: Isa,
    a: &ConvTransposeArgs,
    plan: &Plan,
    (py, px): (usize, usize),
    (input, weights): (&[i8], &[i8]),
    rows: &Range<usize>,
    output: &mut [i8],
    table: &RequantTable,
    work: &mut Work,
) -> Result<(), NnError> {
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    let (ow, kw) = (a.output.w as usize, a.window.k_w as usize);
    let (ty, tx) = (plan.y.taps[py], plan.x.taps[px]);
    let cols = plan.x.outputs(px, ow);
    let segs = Segments {
        count: ty,
        len: tx * cin,
        step: plan.row_len,
    };
    let live = ty > 0 && tx > 0;
    if live {
        // Segment t: its row tap's column taps, a run of cin values each.
        let segment = |ch: usize, t: usize, dst: &mut [i8]| {
            for (j, run) in dst.chunks_exact_mut(cin).enumerate() {
                let tap = plan.y.tap(py, t) * kw + plan.x.tap(px, j);
                run.copy_from_slice(&weights[(tap * cout + ch) * cin..][..cin]);
            }
        };
        pack_weights_with(segs, cout, bytemuck::cast_slice_mut(work.packed), segment)?;
    }
    let packed: &[i8] = bytemuck::cast_slice(work.packed);
    let first_row = rows.start + (py + plan.y.s - rows.start % plan.y.s) % plan.y.s;
    for oy in (first_row..rows.end).step_by(plan.y.s) {
        let m = (oy / plan.y.s) as isize;
        let wide = &mut work.rows[..ty * plan.row_len];
        if live {
            let origin = (m + plan.y.first[py], plan.col0);
            widen_rows(isa, (input, a.input, a.in_zp), origin, wide, plan.row_len);
        }
        let out_row = &mut output[(oy - rows.start) * ow * cout..][..ow * cout];
        for n0 in (0..cols).step_by(plan.block) {
            let np = plan.block.min(cols - n0);
            let acc = &mut work.acc[..np * cout];
            if live {
                let at = (n0 as isize + plan.x.first[px] - plan.col0) as usize * cin;
                mac_rows_packed(isa, &wide[at..], np, cin, segs, packed, cout, acc)?;
            } else {
                acc.fill(0);
            }
            let bytes = &mut work.bytes[..np * cout];
            requant_rows(isa, acc, cout, table, a.out_zp, a.act, bytes);
            for (j, px_bytes) in bytes.chunks_exact(cout).enumerate() {
                let ox = (n0 + j) * plan.x.s + px;
                out_row[ox * cout..(ox + 1) * cout].copy_from_slice(px_bytes);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_list_each_tap_once_with_its_input_offset() {
        for (k, s, pad) in
            (1..7).flat_map(|k| (1..5).flat_map(move |s| (0..4).map(move |p| (k, s, p))))
        {
            let p = Phases::new(k, s, pad).unwrap();
            for ph in 0..s {
                // Brute force: output s * m + ph meets tap t where
                // s m + ph + pad - t = s i, i.e. input i = m + (ph + pad - t) / s.
                let mut want: std::vec::Vec<(usize, isize)> = (0..k)
                    .filter(|&t| (ph + pad + s * k - t) % s == 0)
                    .map(|t| (t, (ph + pad) as isize - t as isize))
                    .map(|(t, d)| (t, d / s as isize))
                    .collect();
                want.reverse();
                let got: std::vec::Vec<(usize, isize)> = (0..p.taps[ph])
                    .map(|j| (p.tap(ph, j), p.first[ph] + j as isize))
                    .collect();
                assert_eq!(got, want, "k {k} s {s} pad {pad} phase {ph}");
            }
        }
        assert!(Phases::new(3, MAX_STRIDE + 1, 0).is_none());
    }
}
