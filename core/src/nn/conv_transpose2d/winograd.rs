//! The decoder's transposed convolutions (4x4, stride 2, padding 1) as
//! Winograd's F(2x2, 2x2), phase by phase, on AVX2.
//!
//! Split by output phase (as [`super::packed`] does), each of the four
//! phases is a 2x2 stride-1 convolution of the input: output row
//! `2m + py` reads input rows `m - 1, m` through taps 3, 1 (`py = 0`) or
//! `m, m + 1` through taps 2, 0 (`py = 1`), and the same for columns.
//! F(2x2, 2x2) makes a 2x2 tile of a phase from a 3x3 input tile with 9
//! products per input channel instead of 16. Its transforms have integer
//! coefficients as they stand (`B^T`: 0, +-1; `G`: 0, 1; `A^T`: 0, 1), so
//! the sums equal the direct kernel's exactly (computed modulo 2^32; the
//! true sums fit an i32). The products are [`crate::nn::winograd`]'s; the
//! weights are laid out by the host once per model, as there.

use super::ConvTransposeArgs;
use crate::nn::dot::Isa;
use crate::nn::requant::requant_rows;
use crate::nn::winograd::tiles::{self, InputSide, Lane, Source};
use crate::nn::winograd::{LANES, MIN_CIN, Plan, check_args, pairs, products_with};
use crate::nn::{NnError, check_len, check_rows};
use core::ops::Range;

/// Most input channels (the sums stay far inside an i32 well past it).
pub const MAX_CIN: usize = 2048;
/// Positions of a tile: 3x3.
const POSITIONS: usize = 9;
/// Per phase: the input offset of the first of its two taps, and the taps.
const FIRST: [isize; 2] = [-1, 0];
const TAPS: [[usize; 2]; 2] = [[3, 1], [2, 0]];
/// Most transformed weight bytes per tile of a phase, as for
/// [`crate::nn::winograd::MAX_WEIGHT_BYTES_PER_TILE`] (all four phases'
/// weights count: each is read once per tile of its phase).
pub const MAX_WEIGHT_BYTES_PER_TILE: usize = crate::nn::winograd::MAX_WEIGHT_BYTES_PER_TILE;

/// Whether the transposed convolution `a` runs here on `isa`: 4x4, stride
/// 2, padding 1, no dilation, an output twice the input, [`MIN_CIN`] to
/// [`MAX_CIN`] input channels, output channels in whole groups of
/// [`LANES`], few enough weight bytes per tile, on AVX2.
pub fn applies(isa: Isa, a: &ConvTransposeArgs) -> bool {
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    let tiles = (a.input.h as usize).div_ceil(2) * (a.input.w as usize).div_ceil(2);
    isa == Isa::Avx2
        && isa.available()
        && shape_fits(a)
        && cin >= MIN_CIN
        && 2 * weights_len(cin, cout) <= MAX_WEIGHT_BYTES_PER_TILE * tiles
}

fn shape_fits(a: &ConvTransposeArgs) -> bool {
    let w = &a.window;
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    (w.k_h, w.k_w, w.stride_h, w.stride_w, w.dilation) == (4, 4, 2, 2, 1)
        && (w.pad_top, w.pad_left, w.pad_bottom, w.pad_right) == (1, 1, 1, 1)
        && (a.output.h, a.output.w) == (2 * a.input.h, 2 * a.input.w)
        && (1..=MAX_CIN).contains(&cin)
        && (-128..=127).contains(&a.in_zp)
        && cout > 0
        && cout.is_multiple_of(LANES)
}

/// i16 that [`transform_weights`] writes for `cin` to `cout` channels.
pub const fn weights_len(cin: usize, cout: usize) -> usize {
    4 * POSITIONS * pairs(cin) * 2 * cout
}

/// Multiply-accumulates [`conv_transpose_rows`] issues for all of `a`:
/// each phase's transformed weights once per 2x2 tile of that phase.
pub fn issued_macs(a: &ConvTransposeArgs) -> u64 {
    let tiles = (a.input.h as u64).div_ceil(2) * (a.input.w as u64).div_ceil(2);
    tiles.saturating_mul(weights_len(a.input.c as usize, a.output.c as usize) as u64)
}

/// `G` applied to two taps.
#[inline(always)]
fn weight_rows([a, b]: [i32; 2]) -> [i32; 3] {
    [a, a + b, b]
}

/// Tap-major weights (`[4][4][cout][cin]`) into `out` ([`weights_len`]):
/// phase by phase (`py * 2 + px`), then as [`crate::nn::winograd`]'s
/// (group of eight channels, position, input channel pair, lanes).
pub fn transform_weights(
    a: &ConvTransposeArgs,
    weights: &[i8],
    out: &mut [i16],
) -> Result<(), NnError> {
    if !shape_fits(a) {
        return Err(NnError::Param);
    }
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    check_len(weights.len(), 16 * cin * cout)?;
    check_len(out.len(), weights_len(cin, cout))?;
    out.fill(0);
    let kp = pairs(cin);
    let phase_len = weights_len(cin, cout) / 4;
    for (ph, phase) in out.chunks_exact_mut(phase_len).enumerate() {
        let (ty, tx) = (TAPS[ph / 2], TAPS[ph % 2]);
        for o in 0..cout {
            let (g, lane) = (o / LANES, o % LANES);
            for i in 0..cin {
                let tap = |j: usize, k: usize| weights[((ty[j] * 4 + tx[k]) * cout + o) * cin + i];
                let cols: [[i32; 3]; 2] =
                    core::array::from_fn(|k| weight_rows([tap(0, k) as i32, tap(1, k) as i32]));
                for p in 0..3 {
                    for (q, &v) in weight_rows(cols.map(|c| c[p])).iter().enumerate() {
                        let xi = p * 3 + q;
                        let at = ((g * POSITIONS + xi) * kp + i / 2) * 2 * LANES + lane * 2 + i % 2;
                        phase[at] = v as i16;
                    }
                }
            }
        }
    }
    Ok(())
}

/// How one call cuts its output: tiles of 2x2 outputs of a phase (4x4
/// output pixels over the four phases), whole rows of tiles per block.
fn plan(a: &ConvTransposeArgs) -> Plan {
    let tiles = |n: u16| (n as usize).div_ceil(2);
    let grid = (tiles(a.input.w), tiles(a.input.h));
    Plan::new(grid, a.input.c as usize, POSITIONS, 4)
}

/// Working memory (i32 words) of [`conv_transpose_rows`].
pub fn workspace_len(a: &ConvTransposeArgs) -> usize {
    plan(a).work_words(a.output.c as usize)
}

/// Output rows `rows` of the transposed convolution `a` into `output`
/// (`rows.len() * width * cout` values) from its [`transform_weights`] `u`:
/// bit-identical to [`super::conv_transpose2d_s8_rows`]. A share that
/// starts or ends inside a block of four output rows computes the block's
/// other rows too and writes its own.
pub fn conv_transpose_rows(
    isa: Isa,
    a: &ConvTransposeArgs,
    input: &[i8],
    u: &[i16],
    rows: Range<usize>,
    output: &mut [i8],
    work: &mut [i32],
) -> Result<(), NnError> {
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    check_args(a, shape_fits(a), (input, u), weights_len(cin, cout))?;
    let row_len = a.output.w as usize * cout;
    check_rows(&rows, a.output.h as usize, row_len, output.len())?;
    let plan = plan(a);
    let (table, acc, v) = plan.split(&a.params, work)?;
    if rows.is_empty() {
        return Ok(());
    }
    let phase_len = weights_len(cin, cout) / 4;
    let tiles = rows.start / 4..(rows.end - 1) / 4 + 1;
    let mut ty = tiles.start;
    while ty < tiles.end {
        let n = plan.rows.min(tiles.end - ty);
        for (ph, up) in u.chunks_exact(phase_len).enumerate() {
            transform_input(isa, a, input, (ty, n), ph, &plan, v);
            let mut put = |t: usize, c: usize, m: &[[i32; LANES]; 16]| {
                put_tile(isa, &plan, ph, (t, c, cout), m, acc);
            };
            products_with(
                isa,
                (n * plan.tw, plan.vlen, POSITIONS),
                (v, up),
                cout,
                &mut put,
            )?;
        }
        let block = 4 * ty..(4 * (ty + n)).min(a.output.h as usize);
        for y in block.start.max(rows.start)..block.end.min(rows.end) {
            let from = (y - block.start) * 4 * plan.tw * cout;
            let to = (y - rows.start) * row_len;
            let out = &mut output[to..to + row_len];
            requant_rows(
                isa,
                &acc[from..from + row_len],
                cout,
                &table,
                a.out_zp,
                a.act,
                out,
            );
        }
        ty += n;
    }
    Ok(())
}

/// F(2x2, 2x2)'s `B^T`.
struct Side3;

impl InputSide<3> for Side3 {
    #[inline(always)]
    fn rows<L: Lane>([d0, d1, d2]: [L; 3]) -> [L; 3] {
        [d0.sub(d1), d1, d2.sub(d1)]
    }
}

/// Phase `ph`'s transformed input of `n` tile rows from `ty` into `v`:
/// position by position, tile by tile, `vlen` channels each.
fn transform_input(
    isa: Isa,
    a: &ConvTransposeArgs,
    input: &[i8],
    (ty0, n): (usize, usize),
    ph: usize,
    plan: &Plan,
    v: &mut [i16],
) {
    let (fy, fx) = (FIRST[ph / 2], FIRST[ph % 2]);
    let tw = plan.tw;
    let origin = |t: usize| {
        let (ty, tx) = ((ty0 + t / tw) as isize, (t % tw) as isize);
        (2 * ty + fy, 2 * tx + fx)
    };
    let src = Source::of(a, input);
    tiles::transform::<3, Side3>(isa, &src, &origin, (n * tw, plan.vlen), v);
}

/// Phase `ph`'s tile `t`: its four outputs of channels `c..c + LANES` from
/// the nine positions' sums `m`, into the block's accumulators.
fn put_tile(
    isa: Isa,
    plan: &Plan,
    ph: usize,
    (t, c, cout): (usize, usize, usize),
    m: &[[i32; LANES]; 16],
    acc: &mut [i32],
) {
    let (ty, tx) = (t / plan.tw, t % plan.tw);
    let (py, px) = (ph / 2, ph % 2);
    let at = |a: usize, b: usize| {
        let (oy, ox) = (2 * (2 * ty + a) + py, 2 * (2 * tx + b) + px);
        (oy * 4 * plan.tw + ox) * cout + c
    };
    let ats = [at(0, 0), at(0, 1), at(1, 0), at(1, 1)];
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2 && isa.available() {
        // SAFETY: AVX2 is available.
        unsafe { avx2::put_tile(m, ats, acc) };
        return;
    }
    let _ = isa;
    let rows = |a: [i32; 3]| [a[0].wrapping_add(a[1]), a[1].wrapping_add(a[2])];
    for lane in 0..LANES {
        let z: [[i32; 2]; 3] =
            core::array::from_fn(|p| rows([0, 1, 2].map(|q| m[p * 3 + q][lane])));
        for b in 0..2 {
            for (a, &y) in rows(z.map(|zp| zp[b])).iter().enumerate() {
                acc[ats[2 * a + b] + lane] = y;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::LANES;
    use core::arch::x86_64::*;

    /// See [`super::put_tile`]: `A^T M A` of eight channels in lanes, into
    /// the accumulators at `ats` (outputs 00, 01, 10, 11 of the tile).
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn put_tile(m: &[[i32; LANES]; 16], ats: [usize; 4], acc: &mut [i32]) {
        // SAFETY: eight i32 lanes from eight i32.
        let m: [__m256i; 9] =
            core::array::from_fn(|xi| unsafe { _mm256_loadu_si256(m[xi].as_ptr().cast()) });
        let rows = |a, b, c| (_mm256_add_epi32(a, b), _mm256_add_epi32(b, c));
        let z: [(__m256i, __m256i); 3] =
            core::array::from_fn(|p| rows(m[p * 3], m[p * 3 + 1], m[p * 3 + 2]));
        let (y00, y10) = rows(z[0].0, z[1].0, z[2].0);
        let (y01, y11) = rows(z[0].1, z[1].1, z[2].1);
        for (y, at) in [y00, y01, y10, y11].into_iter().zip(ats) {
            let dst = &mut acc[at..at + LANES];
            // SAFETY: eight i32 into a slice of eight.
            unsafe { _mm256_storeu_si256(dst.as_mut_ptr().cast(), y) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::conv_transpose2d::{conv_transpose_scratch_len, conv_transpose2d_s8};
    use crate::nn::testutil::{Lcg, PerChannelWeights, QTensor, encode_channel_params};
    use crate::nn::window::{Dims, Window};
    use crate::nn::winograd::tests::whole_and_cut;
    use crate::nn::{Act, ChannelParams};
    use proptest::prelude::*;
    use std::vec;

    fn window() -> Window {
        Window::square(4, 2, 1)
    }

    /// The scalar direct kernel and this one, whole and in two row shares
    /// cut at `cut`, on the scalar products and on AVX2 where it runs.
    fn equal_to_direct(d: Dims, cout: u16, seed: u64) -> Result<(), TestCaseError> {
        let mut rng = Lcg(seed);
        let o = Dims::new(2 * d.h, 2 * d.w, cout);
        let qin = QTensor::random(&mut rng, d.elems().unwrap());
        let wq = PerChannelWeights::random(&mut rng, cout as usize, 16 * d.c as usize);
        let m = crate::fixed::Multiplier {
            m0: 1 << 30,
            shift: -9,
        };
        let params: std::vec::Vec<_> = (0..cout)
            .map(|_| (rng.range(-5000, 5000) as i32, m))
            .collect();
        let params = encode_channel_params(&params);
        let args = ConvTransposeArgs {
            input: d,
            output: o,
            window: window(),
            in_zp: qin.zp,
            out_zp: 2,
            params: ChannelParams::new(&params).unwrap(),
            act: Act::NONE,
        };
        // PerChannelWeights draws channel-major rows; the kernel reads
        // tap-major blocks: any layout of random weights will do.
        let mut scratch = vec![0i32; conv_transpose_scratch_len(d, &args.window, o)];
        let mut want = vec![0i8; o.elems().unwrap()];
        conv_transpose2d_s8(Isa::Scalar, &args, &qin.q, &wq.q, &mut want, &mut scratch).unwrap();
        let mut u = vec![0i16; weights_len(d.c as usize, cout as usize)];
        transform_weights(&args, &wq.q, &mut u).unwrap();
        let work = core::cell::RefCell::new(vec![0i32; workspace_len(&args)]);
        let (oh, row) = (o.h as usize, o.w as usize * cout as usize);
        let cut = (seed % (oh as u64 + 1)) as usize;
        whole_and_cut(&want, (oh, row, cut), |isa, rows, out| {
            let work = &mut work.borrow_mut();
            conv_transpose_rows(isa, &args, &qin.q, &u, rows, out, work).unwrap();
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        /// Odd and even sizes, odd channel counts, one to three groups.
        #[test]
        fn equals_the_direct_transposed_convolution(
            h in 1u16..9, w in 1u16..9, cin in 1u16..40, groups in 1u16..4, seed in any::<u64>()
        ) {
            equal_to_direct(Dims::new(h, w, cin), groups * 8, seed)?;
        }
    }

    #[test]
    fn only_the_decoders_window_is_taken() {
        let d = Dims::new(6, 6, 32);
        let m = crate::fixed::Multiplier {
            m0: 1 << 30,
            shift: 0,
        };
        let params = encode_channel_params(&[(0, m); 8]);
        let mut args = ConvTransposeArgs {
            input: d,
            output: Dims::new(12, 12, 8),
            window: window(),
            in_zp: 0,
            out_zp: 0,
            params: ChannelParams::new(&params).unwrap(),
            act: Act::NONE,
        };
        assert!(shape_fits(&args));
        args.window = Window::square(3, 2, 1);
        assert!(!shape_fits(&args) && !applies(Isa::Avx2, &args));
        let mut u = vec![0i16; weights_len(32, 8)];
        let w = vec![0i8; 16 * 32 * 8];
        assert_eq!(transform_weights(&args, &w, &mut u), Err(NnError::Param));
    }
}
