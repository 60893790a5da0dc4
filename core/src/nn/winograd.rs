//! 3x3 stride-1 convolutions as Winograd's F(2x2, 3x3), exact in integers.
//!
//! Without VNNI the exact int8 product costs a `vpmaddwd` per 16
//! multiply-accumulates, which caps the direct convolution at 32 a cycle.
//! F(2x2, 3x3) makes a 2x2 output tile from a 4x4 input tile with 16
//! products per input channel instead of 36. Every transform here has
//! integer coefficients: the input's `B^T d B` (0, +-1), the weights'
//! `G' g G'^T` with `G' = 2G` (0, 1, 2, +-1) and the output's `A^T M A`
//! (0, +-1), so the tile's sums are exactly four times the direct ones.
//! Wrapping i32 arithmetic keeps them exact modulo 2^32, and they fit an
//! i32 for at most [`MAX_CIN`] channels: the accumulators, shifted right
//! by two, equal the direct kernels' bit for bit (tested), and the same
//! requantization follows.
//!
//! The weights are transformed once per model by the host
//! ([`transform_weights`], [`weights_len`] i16; 16/9 of the taps, twice the
//! bytes), which keeps them next to the blob; the kernel needs
//! [`workspace_len`] words of its own. The products run on AVX2 (a
//! broadcast pair of transformed inputs against eight output channels'
//! pair of weights, as [`super::packed`] does); the scalar loop beside it
//! is the reference the tests compare it with.

use super::conv2d::ConvArgs;
use super::dot::Isa;
use super::requant::{RequantTable, requant_rows, requant_table_len};
use super::{ChannelParams, NnError, check_len, check_rows};
use core::ops::Range;
use tiles::{InputSide, Lane, Source};

pub(crate) mod tiles;

/// Most input channels: a tile's sum, four times the direct one, stays
/// inside an i32 (`4 * 9 * cin * 255 * 128 < 2^31`).
pub const MAX_CIN: usize = 1024;
/// Output channels of one weight group: a vector of eight i32 lanes.
pub const LANES: usize = 8;
/// Fewest output pixels for which the transforms pay: a 3x3 output is
/// computed as 4x4 (16 pixels for 9) and ran slower than the direct kernel.
pub const MIN_PIXELS: usize = 16;
/// Fewest input channels for which they pay: with fewer, the products'
/// rows are too short for the transforms around them.
pub const MIN_CIN: usize = 32;
/// Most transformed weight bytes per output tile: each is read once per
/// tile, so with fewer tiles than this allows (the paper's 512-channel
/// stage on 5x5 pixels: 8 MB for 9 tiles) the layer waits on memory for
/// weights 3.6 times the blob's.
pub const MAX_WEIGHT_BYTES_PER_TILE: usize = 256 << 10;
/// Transformed input values one block holds at most (128 KB of i16): the
/// block stays in L2 while every channel's weights stream past it once.
const BLOCK_VALUES: usize = 1 << 16;
/// Tiles of one register tile.
pub(crate) const ROWS: usize = 6;

/// Whether the convolution `a` runs here on `isa`: 3x3, stride 1, no
/// dilation, [`MIN_CIN`] to [`MAX_CIN`] input channels, output channels in
/// whole groups of [`LANES`], at least [`MIN_PIXELS`] outputs and at most
/// [`MAX_WEIGHT_BYTES_PER_TILE`], on AVX2.
pub fn applies(isa: Isa, a: &ConvArgs) -> bool {
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    let tiles = (a.output.h as usize).div_ceil(2) * (a.output.w as usize).div_ceil(2);
    isa == Isa::Avx2
        && isa.available()
        && shape_fits(a)
        && cin >= MIN_CIN
        && a.output.pixels() >= MIN_PIXELS
        && 2 * weights_len(cin, cout) <= MAX_WEIGHT_BYTES_PER_TILE * tiles
}

fn shape_fits(a: &ConvArgs) -> bool {
    let w = &a.window;
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    (w.k_h, w.k_w, w.stride_h, w.stride_w, w.dilation) == (3, 3, 1, 1, 1)
        && (1..=MAX_CIN).contains(&cin)
        && (-128..=127).contains(&a.in_zp)
        && cout > 0
        && cout.is_multiple_of(LANES)
}

/// Pairs of input channels (the products take two at a time).
pub(crate) const fn pairs(cin: usize) -> usize {
    cin.div_ceil(2)
}

/// i16 that [`transform_weights`] writes for `cin` to `cout` channels.
pub const fn weights_len(cin: usize, cout: usize) -> usize {
    16 * pairs(cin) * 2 * cout
}

/// Multiply-accumulates [`conv2d_rows`] issues for all of `a`: each
/// transformed weight once per 2x2 output tile (the direct kernel's
/// [`crate::model::format::Op::macs`] counts 36 for every 16 here).
pub fn issued_macs(a: &ConvArgs) -> u64 {
    let tiles = (a.output.h as u64).div_ceil(2) * (a.output.w as u64).div_ceil(2);
    tiles.saturating_mul(weights_len(a.input.c as usize, a.output.c as usize) as u64)
}

/// `G' = 2G` applied to three taps.
#[inline(always)]
fn weight_rows([a, b, c]: [i32; 3]) -> [i32; 4] {
    [2 * a, a + b + c, a - b + c, 2 * c]
}

/// OHWI weights (`cout` rows of `3 * 3 * cin`) into `out` ([`weights_len`]):
/// group of eight channels by group, then the 16 tile positions, then input
/// channel pairs, eight channels' pair side by side. Values stay within
/// `9 * 128`.
pub fn transform_weights(a: &ConvArgs, weights: &[i8], out: &mut [i16]) -> Result<(), NnError> {
    if !shape_fits(a) {
        return Err(NnError::Param);
    }
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    check_len(weights.len(), 9 * cin * cout)?;
    check_len(out.len(), weights_len(cin, cout))?;
    out.fill(0);
    let kp = pairs(cin);
    for o in 0..cout {
        let (g, lane) = (o / LANES, o % LANES);
        for i in 0..cin {
            let tap = |ky: usize, kx: usize| weights[((o * 3 + ky) * 3 + kx) * cin + i] as i32;
            let cols: [[i32; 4]; 3] =
                core::array::from_fn(|kx| weight_rows([tap(0, kx), tap(1, kx), tap(2, kx)]));
            for p in 0..4 {
                let row = weight_rows(cols.map(|c| c[p]));
                for (q, &v) in row.iter().enumerate() {
                    let xi = p * 4 + q;
                    out[((g * 16 + xi) * kp + i / 2) * 2 * LANES + lane * 2 + i % 2] = v as i16;
                }
            }
        }
    }
    Ok(())
}

/// How one call cuts its output: whole rows of tiles per block, each tile
/// `side x side` output pixels.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Plan {
    /// Tiles per tile row.
    pub(crate) tw: usize,
    /// Tile rows per block.
    pub(crate) rows: usize,
    /// i16 of one tile position's transformed input channels (even).
    pub(crate) vlen: usize,
    /// Tile positions (16 for F(2x2, 3x3), 9 for F(2x2, 2x2)).
    positions: usize,
    /// Output pixels along a tile's side (4 where four phases interleave).
    side: usize,
}

impl Plan {
    /// A grid of `tw x th` tiles of `positions` over `cin` input channels.
    pub(crate) fn new((tw, th): (usize, usize), cin: usize, positions: usize, side: usize) -> Self {
        let vlen = 2 * pairs(cin);
        let rows = (BLOCK_VALUES / (positions * vlen * tw).max(1)).clamp(1, th.max(1));
        Self {
            tw,
            rows,
            vlen,
            positions,
            side,
        }
    }

    fn for_conv(a: &ConvArgs) -> Self {
        let tiles = |n: u16| (n as usize).div_ceil(2);
        Self::new(
            (tiles(a.output.w), tiles(a.output.h)),
            a.input.c as usize,
            16,
            2,
        )
    }

    /// Words of a block's accumulators: `side * rows` pixel rows of
    /// `side * tw` pixels.
    fn acc_words(&self, cout: usize) -> usize {
        self.side * self.rows * self.side * self.tw * cout
    }

    /// Words of a block's transformed input.
    fn v_words(&self) -> usize {
        self.positions * self.rows * self.tw * self.vlen / 2
    }

    /// Working memory (i32 words): the requantization table, a block's
    /// accumulators and its transformed input.
    pub(crate) fn work_words(&self, cout: usize) -> usize {
        requant_table_len(cout) + self.acc_words(cout) + self.v_words()
    }

    /// `work` ([`Plan::work_words`]) cut into the decoded table of
    /// `params`, the accumulators and the transformed input.
    pub(crate) fn split<'w>(
        &self,
        params: &ChannelParams,
        work: &'w mut [i32],
    ) -> Result<(RequantTable<'w>, &'w mut [i32], &'w mut [i16]), NnError> {
        let cout = params.len();
        if work.len() < self.work_words(cout) {
            return Err(NnError::ScratchTooSmall);
        }
        let (table, rest) = work.split_at_mut(requant_table_len(cout));
        let (acc, rest) = rest.split_at_mut(self.acc_words(cout));
        let v = bytemuck::cast_slice_mut(&mut rest[..self.v_words()]);
        Ok((RequantTable::decode(params, table), acc, v))
    }
}

/// Working memory (i32 words) of [`conv2d_rows`].
pub fn workspace_len(a: &ConvArgs) -> usize {
    Plan::for_conv(a).work_words(a.output.c as usize)
}

/// The checks both kernels make of their arguments: the shape they take
/// (`fits`), the activation and parameters, the input's length and the
/// transformed weights' (`u_len`).
pub(crate) fn check_args(
    a: &ConvArgs,
    fits: bool,
    (input, u): (&[i8], &[i16]),
    u_len: usize,
) -> Result<(), NnError> {
    if !fits || !a.act.is_valid() || a.params.len() != a.output.c as usize {
        return Err(NnError::Param);
    }
    check_len(input.len(), a.input.elems()?)?;
    check_len(u.len(), u_len)
}

/// Output pixels `pixels` (row-major) of the convolution `a` into `output`,
/// from its [`transform_weights`] `u`: bit-identical to
/// [`super::conv2d::conv2d_s8_rows`]. Tiles are whole: a share that starts
/// or ends mid-row computes the rest of the row's tiles and writes its own
/// pixels only.
pub fn conv2d_rows(
    isa: Isa,
    a: &ConvArgs,
    input: &[i8],
    u: &[i16],
    pixels: Range<usize>,
    output: &mut [i8],
    work: &mut [i32],
) -> Result<(), NnError> {
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    a.window.check_forward(a.input, a.output)?;
    check_args(a, shape_fits(a), (input, u), weights_len(cin, cout))?;
    check_rows(&pixels, a.output.pixels(), cout, output.len())?;
    let plan = Plan::for_conv(a);
    let (table, acc, v) = plan.split(&a.params, work)?;
    if pixels.is_empty() {
        return Ok(());
    }
    let ow = a.output.w as usize;
    let tiles = pixels.start / ow / 2..((pixels.end - 1) / ow / 2) + 1;
    let mut ty = tiles.start;
    while ty < tiles.end {
        let n = plan.rows.min(tiles.end - ty);
        transform_input(isa, a, input, (ty, n), &plan, v);
        products(isa, &plan, n, (v, u), cout, acc)?;
        write_rows(isa, a, (&table, &*acc), (&plan, ty, n), &pixels, output);
        ty += n;
    }
    Ok(())
}

/// Requantizes the pixels of `pixels` among the block's `n` tile rows from
/// `ty` (accumulators four times the sums) into `output`.
fn write_rows(
    isa: Isa,
    a: &ConvArgs,
    (table, acc): (&RequantTable, &[i32]),
    (plan, ty, n): (&Plan, usize, usize),
    pixels: &Range<usize>,
    output: &mut [i8],
) {
    let (oh, ow, cout) = (
        a.output.h as usize,
        a.output.w as usize,
        a.output.c as usize,
    );
    let rows = 2 * ty..(2 * (ty + n)).min(oh);
    for y in rows.clone() {
        let run = (y * ow).max(pixels.start)..((y + 1) * ow).min(pixels.end);
        if run.is_empty() {
            continue;
        }
        let x0 = run.start - y * ow;
        let from = ((y - rows.start) * 2 * plan.tw + x0) * cout;
        let to = (run.start - pixels.start) * cout;
        let n = run.len() * cout;
        let out = &mut output[to..to + n];
        requant_rows(isa, &acc[from..from + n], cout, table, a.out_zp, a.act, out);
    }
}

/// F(2x2, 3x3)'s `B^T`.
struct Side4;

impl InputSide<4> for Side4 {
    #[inline(always)]
    fn rows<L: Lane>([d0, d1, d2, d3]: [L; 4]) -> [L; 4] {
        [d0.sub(d2), d1.add(d2), d2.sub(d1), d1.sub(d3)]
    }
}

/// The transformed input of `n` tile rows from `ty` into `v`: tile
/// position by position, tile by tile, `vlen` channels each.
fn transform_input(
    isa: Isa,
    a: &ConvArgs,
    input: &[i8],
    (ty0, n): (usize, usize),
    plan: &Plan,
    v: &mut [i16],
) {
    let (pt, pl) = (a.window.pad_top as isize, a.window.pad_left as isize);
    let tw = plan.tw;
    let origin = |t: usize| {
        let (ty, tx) = ((ty0 + t / tw) as isize, (t % tw) as isize);
        (2 * ty - pt, 2 * tx - pl)
    };
    let src = Source::of(a, input);
    tiles::transform::<4, Side4>(isa, &src, &origin, (n * tw, plan.vlen), v);
}

/// The accumulators of a block's `n` tile rows: [`products_with`] the
/// 16 positions of F(2x2, 3x3), each tile put by [`put_tile`].
fn products(
    isa: Isa,
    plan: &Plan,
    n: usize,
    (v, u): (&[i16], &[i16]),
    cout: usize,
    acc: &mut [i32],
) -> Result<(), NnError> {
    let mut put = |t: usize, c: usize, m: &[[i32; LANES]; 16]| {
        put_tile(isa, plan, (t, c, cout), m, acc);
    };
    products_with(isa, (n * plan.tw, plan.vlen, 16), (v, u), cout, &mut put)
}

/// Takes a tile's sums by position: `(tile, first channel, sums)`.
pub(crate) type PutTile<'a> = dyn FnMut(usize, usize, &[[i32; LANES]; 16]) + 'a;

/// Transformed inputs `v` of `nt` tiles (`positions` planes of `nt` rows of
/// `vlen`) against transformed weights `u` (groups of eight channels, each
/// `positions` planes of `vlen / 2` pairs): for every pair of groups and
/// [`ROWS`] tiles at a time, each position's sums, handed to
/// `put(tile, first channel, sums by position)`.
pub(crate) fn products_with(
    isa: Isa,
    (nt, vlen, positions): (usize, usize, usize),
    (v, u): (&[i16], &[i16]),
    cout: usize,
    put: &mut PutTile<'_>,
) -> Result<(), NnError> {
    let kp = vlen / 2;
    let groups = cout / LANES;
    let plane = kp * 2 * LANES;
    let group_len = positions * plane;
    if positions > 16 || v.len() < positions * nt * vlen || u.len() < groups * group_len {
        return Err(NnError::BufferSize);
    }
    // Every entry a tile uses is written before it is read.
    let mut m = [[[[0i32; LANES]; 16]; 2]; ROWS];
    let mut g = 0;
    while g < groups {
        let gn = 2.min(groups - g);
        let mut t = 0;
        while t < nt {
            let r = ROWS.min(nt - t);
            for xi in 0..positions {
                let rows = &v[(xi * nt + t) * vlen..(xi * nt + t + r) * vlen];
                let w = |k: usize| &u[(g + k) * group_len + xi * plane..][..plane];
                let ws = [w(0), w(gn - 1)];
                tile_products(isa, rows, vlen, ws, (r, gn), xi, &mut m)?;
            }
            for (i, tile) in m.iter().enumerate().take(r) {
                for (k, lanes) in tile.iter().enumerate().take(gn) {
                    put(t + i, (g + k) * LANES, lanes);
                }
            }
            t += r;
        }
        g += gn;
    }
    Ok(())
}

/// `A^T M A` along one axis.
#[inline(always)]
fn output_rows(m: [[i32; LANES]; 4]) -> [[i32; LANES]; 2] {
    let mut y = [[0i32; LANES]; 2];
    for c in 0..LANES {
        y[0][c] = m[0][c].wrapping_add(m[1][c]).wrapping_add(m[2][c]);
        y[1][c] = m[1][c].wrapping_sub(m[2][c]).wrapping_sub(m[3][c]);
    }
    y
}

/// Tile `t`'s four pixels of channels `c..c + LANES` (of `cout`) from its
/// 16 positions' sums `m`, divided by the four the weights were scaled by.
fn put_tile(
    isa: Isa,
    plan: &Plan,
    (t, c, cout): (usize, usize, usize),
    m: &[[i32; LANES]; 16],
    acc: &mut [i32],
) {
    let (ty, tx) = (t / plan.tw, t % plan.tw);
    let at = |a: usize, b: usize| ((2 * ty + a) * 2 * plan.tw + 2 * tx + b) * cout + c;
    let ats = [at(0, 0), at(0, 1), at(1, 0), at(1, 1)];
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2 && isa.available() {
        // SAFETY: AVX2 is available.
        unsafe { avx2::put_tile(m, ats, acc) };
        return;
    }
    let _ = isa;
    let z: [[[i32; LANES]; 2]; 4] =
        core::array::from_fn(|p| output_rows([m[p * 4], m[p * 4 + 1], m[p * 4 + 2], m[p * 4 + 3]]));
    for b in 0..2 {
        let y = output_rows([z[0][b], z[1][b], z[2][b], z[3][b]]);
        for (a, vals) in y.iter().enumerate() {
            for (dst, &s) in acc[ats[2 * a + b]..][..LANES].iter_mut().zip(vals) {
                *dst = s >> 2;
            }
        }
    }
}

/// Position `xi`'s sums of `r` tiles (rows of `vlen` in `rows`) against
/// `gn` groups of weights `ws` (`vlen / 2` pairs of eight channels each)
/// into `m[tile][group][xi]`.
fn tile_products(
    isa: Isa,
    rows: &[i16],
    vlen: usize,
    ws: [&[i16]; 2],
    (r, gn): (usize, usize),
    xi: usize,
    m: &mut [[[[i32; LANES]; 16]; 2]; ROWS],
) -> Result<(), NnError> {
    let fits = (1..=ROWS).contains(&r)
        && (1..=2).contains(&gn)
        && rows.len() >= r * vlen
        && ws.iter().all(|w| w.len() >= vlen / 2 * 2 * LANES);
    if !fits || xi >= 16 {
        return Err(NnError::BufferSize);
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2 && isa.available() {
        // SAFETY: AVX2 is available; `rows` holds `r` rows of `vlen` and each
        // weight slice `vlen / 2` pairs of eight lanes (checked above).
        unsafe { avx2::tile_products(rows, vlen, ws, (r, gn), xi, m) };
        return Ok(());
    }
    let _ = isa;
    for (i, row) in rows.chunks_exact(vlen).enumerate().take(r) {
        for (k, w) in ws.iter().enumerate().take(gn) {
            let mut sums = [0i32; LANES];
            for (pair, wp) in row.chunks_exact(2).zip(w.chunks_exact(2 * LANES)) {
                for (c, s) in sums.iter_mut().enumerate() {
                    let p =
                        pair[0] as i32 * wp[2 * c] as i32 + pair[1] as i32 * wp[2 * c + 1] as i32;
                    *s = s.wrapping_add(p);
                }
            }
            m[i][k][xi] = sums;
        }
    }
    Ok(())
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{LANES, ROWS};
    use core::arch::x86_64::*;

    /// See [`super::tile_products`].
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn tile_products(
        rows: &[i16],
        vlen: usize,
        ws: [&[i16]; 2],
        (r, gn): (usize, usize),
        xi: usize,
        m: &mut [[[[i32; LANES]; 16]; 2]; ROWS],
    ) {
        // SAFETY (all): the caller's contract.
        unsafe {
            match (r, gn) {
                (6, 2) => block::<6, 2>(rows, vlen, ws, xi, m),
                (5, 2) => block::<5, 2>(rows, vlen, ws, xi, m),
                (4, 2) => block::<4, 2>(rows, vlen, ws, xi, m),
                (3, 2) => block::<3, 2>(rows, vlen, ws, xi, m),
                (2, 2) => block::<2, 2>(rows, vlen, ws, xi, m),
                (1, 2) => block::<1, 2>(rows, vlen, ws, xi, m),
                (6, _) => block::<6, 1>(rows, vlen, ws, xi, m),
                (5, _) => block::<5, 1>(rows, vlen, ws, xi, m),
                (4, _) => block::<4, 1>(rows, vlen, ws, xi, m),
                (3, _) => block::<3, 1>(rows, vlen, ws, xi, m),
                (2, _) => block::<2, 1>(rows, vlen, ws, xi, m),
                _ => block::<1, 1>(rows, vlen, ws, xi, m),
            }
        }
    }

    /// See [`super::put_tile`]: `A^T M A` of eight channels in lanes, into
    /// the accumulators at `ats` (pixels 00, 01, 10, 11).
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn put_tile(m: &[[i32; LANES]; 16], ats: [usize; 4], acc: &mut [i32]) {
        // SAFETY: eight i32 lanes from eight i32.
        let m: [__m256i; 16] =
            core::array::from_fn(|xi| unsafe { _mm256_loadu_si256(m[xi].as_ptr().cast()) });
        let rows = |a: __m256i, b: __m256i, c: __m256i, d: __m256i| {
            let y0 = _mm256_add_epi32(_mm256_add_epi32(a, b), c);
            let y1 = _mm256_sub_epi32(_mm256_sub_epi32(b, c), d);
            (y0, y1)
        };
        let z: [(__m256i, __m256i); 4] =
            core::array::from_fn(|p| rows(m[p * 4], m[p * 4 + 1], m[p * 4 + 2], m[p * 4 + 3]));
        let (y00, y10) = rows(z[0].0, z[1].0, z[2].0, z[3].0);
        let (y01, y11) = rows(z[0].1, z[1].1, z[2].1, z[3].1);
        for (y, at) in [y00, y01, y10, y11].into_iter().zip(ats) {
            let dst = &mut acc[at..at + LANES];
            // SAFETY: eight i32 into a slice of eight.
            unsafe { _mm256_storeu_si256(dst.as_mut_ptr().cast(), _mm256_srai_epi32(y, 2)) };
        }
    }

    /// `R` tiles against `G` groups: `R * G` accumulators, a broadcast pair
    /// of one tile's values meeting a group's eight channels in one
    /// `vpmaddwd`.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn block<const R: usize, const G: usize>(
        rows: &[i16],
        vlen: usize,
        ws: [&[i16]; 2],
        xi: usize,
        m: &mut [[[[i32; LANES]; 16]; 2]; ROWS],
    ) {
        let kp = vlen / 2;
        let mut acc = [[_mm256_setzero_si256(); G]; R];
        let (vp, wp) = (rows.as_ptr(), [ws[0].as_ptr(), ws[1].as_ptr()]);
        for k in 0..kp {
            // SAFETY: pair `k` of `R` rows of `vlen` and of `G` weight
            // slices of `kp` pairs of eight lanes.
            unsafe {
                let w: [__m256i; G] =
                    core::array::from_fn(|g| _mm256_loadu_si256(wp[g].add(k * 16).cast()));
                for (i, row) in acc.iter_mut().enumerate() {
                    let pair = vp.add(i * vlen + 2 * k).cast::<i32>().read_unaligned();
                    let b = _mm256_set1_epi32(pair);
                    for (a, &w) in row.iter_mut().zip(&w) {
                        *a = _mm256_add_epi32(*a, _mm256_madd_epi16(b, w));
                    }
                }
            }
        }
        for (i, row) in acc.iter().enumerate() {
            for (g, a) in row.iter().enumerate() {
                // SAFETY: eight i32 lanes into eight i32.
                unsafe { _mm256_storeu_si256(m[i][g][xi].as_mut_ptr().cast(), *a) };
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::nn::conv2d::{conv2d_s8, conv2d_scratch_len};
    use crate::nn::testutil::{Lcg, PerChannelWeights, QTensor, encode_channel_params};
    use crate::nn::window::{Dims, Window};
    use crate::nn::{Act, ChannelParams};
    use proptest::prelude::*;
    use std::vec;
    use std::vec::Vec;

    /// A random 3x3 case: input, weights, channel parameters.
    fn case(d: Dims, cout: u16, pad: u8, seed: u64) -> (Dims, QTensor, PerChannelWeights, Vec<u8>) {
        let mut rng = Lcg(seed);
        let win = Window::square(3, 1, pad);
        let (oh, ow) = win.forward_out(d.h, d.w).unwrap();
        let qin = QTensor::random(&mut rng, d.elems().unwrap());
        let wq = PerChannelWeights::random(&mut rng, cout as usize, 9 * d.c as usize);
        let m = crate::fixed::Multiplier {
            m0: 1 << 30,
            shift: -9,
        };
        let params: Vec<_> = (0..cout)
            .map(|_| (rng.range(-5000, 5000) as i32, m))
            .collect();
        (
            Dims::new(oh as u16, ow as u16, cout),
            qin,
            wq,
            encode_channel_params(&params),
        )
    }

    /// A 3x3 stride-1 convolution's arguments.
    fn args<'p>(d: Dims, o: Dims, pad: u8, in_zp: i32, params: &'p [u8]) -> ConvArgs<'p> {
        ConvArgs {
            input: d,
            output: o,
            window: Window::square(3, 1, pad),
            in_zp,
            out_zp: -3,
            params: ChannelParams::new(params).unwrap(),
            act: Act::NONE,
        }
    }

    /// The scalar direct convolution's output, and this one's transformed
    /// weights and working memory.
    fn direct_and_prepared(
        args: &ConvArgs,
        qin: &QTensor,
        wq: &PerChannelWeights,
    ) -> (Vec<i8>, Vec<i16>, Vec<i32>) {
        let (d, o) = (args.input, args.output);
        let mut scratch = vec![0i32; conv2d_scratch_len(d, &args.window, o)];
        let mut want = vec![0i8; o.elems().unwrap()];
        conv2d_s8(Isa::Scalar, args, &qin.q, &wq.q, &mut want, &mut scratch).unwrap();
        let mut u = vec![0i16; weights_len(d.c as usize, o.c as usize)];
        transform_weights(args, &wq.q, &mut u).unwrap();
        (want, u, vec![0i32; workspace_len(args)])
    }

    /// The paths to compare: the scalar loop, and AVX2 where it runs.
    fn paths() -> impl Iterator<Item = Isa> {
        [Isa::Scalar, Isa::Avx2]
            .into_iter()
            .filter(|i| i.available())
    }

    /// `run(isa, rows, out)` over all `n` rows and in two shares cut at
    /// `cut` (rows of `row` values) against `want`, on every path.
    pub(crate) fn whole_and_cut(
        want: &[i8],
        (n, row, cut): (usize, usize, usize),
        run: impl Fn(Isa, Range<usize>, &mut [i8]),
    ) -> Result<(), TestCaseError> {
        for isa in paths() {
            let mut got = vec![0i8; want.len()];
            run(isa, 0..n, &mut got);
            prop_assert_eq!(&got[..], want, "{:?}", isa);
            let (lo, hi) = got.split_at_mut(cut * row);
            run(isa, 0..cut, lo);
            run(isa, cut..n, hi);
            prop_assert_eq!(&got[..], want, "{:?}, rows cut at {}", isa, cut);
        }
        Ok(())
    }

    /// The scalar direct convolution and this one, whole and in two row
    /// shares cut at `cut`, on every path.
    fn equal_to_direct(d: Dims, cout: u16, pad: u8, seed: u64) -> Result<(), TestCaseError> {
        let (o, qin, wq, params) = case(d, cout, pad, seed);
        let args = args(d, o, pad, qin.zp, &params);
        let (want, u, work) = direct_and_prepared(&args, &qin, &wq);
        let work = core::cell::RefCell::new(work);
        let px = o.pixels();
        let cut = (seed % (px as u64 + 1)) as usize;
        whole_and_cut(&want, (px, cout as usize, cut), |isa, rows, out| {
            let work = &mut work.borrow_mut();
            conv2d_rows(isa, &args, &qin.q, &u, rows, out, work).unwrap();
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(40))]
        /// Odd and even sizes, padding 0 to 2, odd channel counts, one to
        /// three groups of output channels.
        #[test]
        fn equals_the_direct_convolution(
            h in 3u16..14, w in 3u16..14, cin in 1u16..40, groups in 1u16..4,
            pad in 0u8..3, seed in any::<u64>()
        ) {
            equal_to_direct(Dims::new(h, w, cin), groups * 8, pad, seed)?;
        }
    }

    #[test]
    fn extreme_values_stay_exact() {
        // Every input at one end of int8 against every weight at the
        // other, at the most channels allowed: the largest sums there are.
        let (d, cout) = (Dims::new(4, 4, MAX_CIN as u16), 8u16);
        let (o, mut qin, mut wq, _) = case(d, cout, 1, 7);
        qin.q.fill(127);
        qin.zp = -128;
        wq.q.fill(-128);
        // Scaled by 2^-22 so that even the largest sum (-3.0e8) stays inside
        // int8 and a wrong accumulator shows.
        let m = crate::fixed::Multiplier {
            m0: 1 << 30,
            shift: -21,
        };
        let params = encode_channel_params(&vec![(0, m); cout as usize]);
        let args = args(d, o, 1, qin.zp, &params);
        let (want, u, mut work) = direct_and_prepared(&args, &qin, &wq);
        for isa in paths() {
            let mut got = vec![0i8; want.len()];
            conv2d_rows(isa, &args, &qin.q, &u, 0..o.pixels(), &mut got, &mut work).unwrap();
            assert_eq!(got, want, "{isa:?}");
        }
        assert!(want.iter().all(|&v| v > -128 && v <= -35), "{want:?}");
    }

    #[test]
    fn issued_macs_are_16_of_the_direct_36_on_even_outputs_and_more_on_odd() {
        let direct = |o: Dims, cin: u64| o.pixels() as u64 * o.c as u64 * 9 * cin;
        let (d, cout) = (Dims::new(6, 6, 32), 8u16);
        let (o, qin, _, params) = case(d, cout, 1, 1);
        let a = args(d, o, 1, qin.zp, &params);
        assert_eq!(issued_macs(&a) * 36, direct(o, 32) * 16);
        // 5x5 outputs take 3x3 tiles (6x6) and an odd channel count a pair.
        let (d, cout) = (Dims::new(5, 5, 31), 8u16);
        let (o, qin, _, params) = case(d, cout, 1, 1);
        let a = args(d, o, 1, qin.zp, &params);
        assert_eq!(issued_macs(&a), 9 * 16 * 32 * 8);
        assert!(issued_macs(&a) < direct(o, 31));
    }

    #[test]
    fn refuses_what_it_does_not_compute() {
        let (d, cout) = (Dims::new(6, 6, 4), 8u16);
        let (o, qin, wq, params) = case(d, cout, 1, 1);
        let mut args = args(d, o, 1, qin.zp, &params);
        let mut u = vec![0i16; weights_len(4, 8)];
        transform_weights(&args, &wq.q, &mut u).unwrap();
        let mut out = vec![0i8; o.elems().unwrap()];
        let mut short = vec![0i32; workspace_len(&args) - 1];
        let r = conv2d_rows(Isa::Scalar, &args, &qin.q, &u, 0..36, &mut out, &mut short);
        assert_eq!(r, Err(NnError::ScratchTooSmall));
        let mut work = vec![0i32; workspace_len(&args)];
        let r = conv2d_rows(
            Isa::Scalar,
            &args,
            &qin.q,
            &u[1..],
            0..36,
            &mut out,
            &mut work,
        );
        assert_eq!(r, Err(NnError::BufferSize));
        args.window = Window::square(3, 2, 1);
        assert!(!applies(Isa::Avx2, &args));
        let r = transform_weights(&args, &wq.q, &mut u);
        assert_eq!(r, Err(NnError::Param));
    }
}
