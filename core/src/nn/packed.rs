//! Multiply-accumulate on packed weights, for x86-64 AVX2.
//!
//! [`super::dot`]'s row kernel dots a patch with a weight row and sums the
//! vector's lanes at the end of every tile, and its caller gathers a patch
//! per pixel: cheap for long rows, dear for short ones (the stem, the
//! narrow stages, the heads of `tiny`). Here the weights of eight output channels sit side by
//! side a pair of taps at a time, so one broadcast pair of patch values
//! meets eight channels in one `vpmaddwd` and the accumulators are output
//! channels already: no lane sums, and rows padded to an even length only.
//! A row may be made of segments read where they lie (a convolution's
//! kernel rows in widened input rows, [`Segments`]), so no patch is
//! gathered. The weights are packed once per operator call into the
//! caller's scratch ([`pack_weights`]); exact integer arithmetic, so the
//! results equal the row kernel's (tested).

use super::NnError;
use super::dot::Isa;

/// Output channels per packed group: two vectors of eight i32 lanes.
pub const GROUP: usize = 16;
/// Longest row packed; longer rows keep the row kernel, whose lane sums
/// they amortise.
pub const MAX_PACKED_LEN: usize = 640;
/// Fewest output pixels per call for which packing pays: it touches every
/// weight once, as a pixel's dot products do.
pub const MIN_PACKED_PIXELS: usize = 64;

/// Whether [`mac_rows_packed`] has a fast kernel for `isa` and rows of `len`.
pub fn takes_packed(isa: Isa, len: usize) -> bool {
    isa == Isa::Avx2 && isa.available() && len > 0 && len <= MAX_PACKED_LEN
}

/// A packed row's length: `len` rounded up to a pair of taps. Patches for
/// [`mac_rows_packed`] are at least this far apart.
pub const fn pair_len(len: usize) -> usize {
    len.div_ceil(2) * 2
}

/// Lanes of the group of channels from `first`: 16, or 8 for a last group
/// of at most eight channels.
const fn lanes(first: usize, cout: usize) -> usize {
    if cout - first <= 8 { 8 } else { GROUP }
}

/// Bytes that [`pack_weights`] writes for `cout` rows of packed length `len`.
pub const fn packed_bytes(len: usize, cout: usize) -> usize {
    let last = cout % GROUP;
    let lanes = cout - last + if last == 0 { 0 } else { lanes(0, last) };
    lanes * pair_len(len)
}

/// How a row of the product is laid out in memory: `count` segments of
/// `len` values, `step` apart, each read as [`pair_len`] values (the packed
/// weights hold a zero for the one past an odd segment's end, so that value
/// must exist but may be anything).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Segments {
    /// Segments per row.
    pub count: usize,
    /// Values per segment.
    pub len: usize,
    /// i16 from one segment's start to the next.
    pub step: usize,
}

impl Segments {
    /// A row that is one run of `len` values.
    pub const fn whole(len: usize) -> Self {
        Self {
            count: 1,
            len,
            step: 0,
        }
    }

    /// The packed row's length: every segment padded to a pair.
    pub const fn packed_len(&self) -> usize {
        self.count * pair_len(self.len)
    }

    /// i16 a row reads from its start.
    const fn reach(&self) -> usize {
        match self.count {
            0 => 0,
            n => (n - 1) * self.step + pair_len(self.len),
        }
    }
}

/// Where the weight of segment `t`, value `r`, of channel `ch` goes: group
/// by group, each a pair of taps at a time, eight channels a vector, the
/// pair's two taps adjacent.
fn packed_index(ch: usize, (t, r): (usize, usize), segs: Segments, cout: usize) -> usize {
    let first = ch / GROUP * GROUP;
    let (v, c) = ((ch - first) / 8, (ch - first) % 8);
    let pair = t * pair_len(segs.len) / 2 + r / 2;
    first * segs.packed_len() + pair * 2 * lanes(first, cout) + v * 16 + c * 2 + r % 2
}

/// Packs `cout` OHWI weight rows, each `segs.count` segments of
/// `segs.len` values, into `out` (at least [`packed_bytes`] of
/// `segs.packed_len()`), zeros in the padding. Once per operator call, so
/// it must stay a small fraction of the products.
pub fn pack_weights(
    weights: &[i8],
    segs: Segments,
    cout: usize,
    out: &mut [i8],
) -> Result<(), NnError> {
    let (seg, len) = (segs.len, segs.count * segs.len);
    if weights.len() != cout * len {
        return Err(NnError::BufferSize);
    }
    pack_weights_with(segs, cout, out, |ch, t, dst| {
        dst.copy_from_slice(&weights[ch * len + t * seg..][..seg])
    })
}

/// [`pack_weights`] for weights in any layout: `segment(ch, t, dst)`
/// writes channel `ch`'s segment `t` (`segs.len` values, at most
/// [`MAX_PACKED_LEN`]) into `dst`.
pub fn pack_weights_with(
    segs: Segments,
    cout: usize,
    out: &mut [i8],
    segment: impl Fn(usize, usize, &mut [i8]),
) -> Result<(), NnError> {
    let need = packed_bytes(segs.packed_len(), cout);
    if segs.count * segs.len == 0 || segs.len > MAX_PACKED_LEN || out.len() < need {
        return Err(NnError::BufferSize);
    }
    out[..need].fill(0);
    let mut buf = [0i8; MAX_PACKED_LEN];
    let part = &mut buf[..segs.len];
    for ch in 0..cout {
        let step = 2 * lanes(ch / GROUP * GROUP, cout);
        let mut at = packed_index(ch, (0, 0), segs, cout);
        for t in 0..segs.count {
            segment(ch, t, part);
            // Pair by pair, the pair's two taps adjacent, pairs `step` apart.
            let mut pairs = part.chunks_exact(2);
            for pair in &mut pairs {
                out[at..at + 2].copy_from_slice(pair);
                at += step;
            }
            if let [last] = pairs.remainder() {
                out[at] = *last;
                at += step;
            }
        }
    }
    Ok(())
}

/// `acc[p * cout + c] = sum_k row_p[k] * w[c][k]` for the `np` rows at
/// `x[p * pstep..]`, each laid out as `segs` says, against the weights
/// [`pack_weights`] made for `segs` of `cout` channels.
#[allow(clippy::too_many_arguments)]
pub fn mac_rows_packed(
    isa: Isa,
    x: &[i16],
    np: usize,
    pstep: usize,
    segs: Segments,
    packed: &[i8],
    cout: usize,
    acc: &mut [i32],
) -> Result<(), NnError> {
    let len = segs.packed_len();
    if np == 0
        || segs.len == 0
        || len > super::MAX_DOT_LEN
        || segs.step < pair_len(segs.len) && segs.count > 1
    {
        return Err(NnError::Param);
    }
    let need = (np - 1)
        .checked_mul(pstep)
        .and_then(|n| n.checked_add(segs.reach()));
    let outs = np.checked_mul(cout).ok_or(NnError::Shape)?;
    if x.len() < need.ok_or(NnError::Shape)?
        || packed.len() < packed_bytes(len, cout)
        || acc.len() < outs
    {
        return Err(NnError::BufferSize);
    }
    #[cfg(target_arch = "x86_64")]
    {
        if takes_packed(isa, len) {
            // SAFETY: AVX2 is available; lengths checked above.
            unsafe { avx2::mac_rows(x, np, pstep, segs, packed, cout, acc) };
            return Ok(());
        }
    }
    let _ = isa;
    for p in 0..np {
        for (c, o) in acc[p * cout..(p + 1) * cout].iter_mut().enumerate() {
            let mut s = 0i32;
            for t in 0..segs.count {
                let part = &x[p * pstep + t * segs.step..][..segs.len];
                for (r, &v) in part.iter().enumerate() {
                    let w = packed[packed_index(c, (t, r), segs, cout)];
                    s = s.wrapping_add(v as i32 * w as i32);
                }
            }
            *o = s;
        }
    }
    Ok(())
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{GROUP, Segments, lanes, pair_len};
    use core::arch::x86_64::*;

    /// Rows per tile: 12 accumulators (two vectors a row), the two weight
    /// vectors and the broadcast take 15 of the 16 registers.
    const TILE: usize = 6;
    // `mac_rows` has a tile for every count of rows up to TILE.
    const _: () = assert!(TILE == 6);

    /// `P` rows `pstep` apart, laid out as `segs` says, against the `V`
    /// vectors of eight channels at `w` (`16 V` bytes a pair of taps).
    ///
    /// # Safety
    /// AVX2 available; every row readable to `segs.reach()` i16, `w` to
    /// `16 V` bytes for each of the row's pairs.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn tile<const P: usize, const V: usize>(
        x: *const i16,
        pstep: usize,
        segs: Segments,
        mut w: *const i8,
    ) -> [[__m256i; V]; P] {
        let mut acc = [[_mm256_setzero_si256(); V]; P];
        let pairs = pair_len(segs.len) / 2;
        for t in 0..segs.count {
            // SAFETY: segment t of every row is inside it.
            let xs = unsafe { x.add(t * segs.step) };
            for j in 0..pairs {
                let mut wv = [_mm256_setzero_si256(); V];
                for (v, wv) in wv.iter_mut().enumerate() {
                    // SAFETY: the pair's vector v is inside the packed group.
                    *wv = unsafe {
                        _mm256_cvtepi8_epi16(_mm_loadu_si128(w.add(v * 16) as *const __m128i))
                    };
                }
                // SAFETY: the group holds 16 V bytes per pair.
                w = unsafe { w.add(16 * V) };
                for (p, acc) in acc.iter_mut().enumerate() {
                    // SAFETY: the pair 2j, 2j + 1 of the segment is inside row p.
                    let pair =
                        unsafe { (xs.add(p * pstep + 2 * j) as *const i32).read_unaligned() };
                    let b = _mm256_set1_epi32(pair);
                    for (a, &wv) in acc.iter_mut().zip(&wv) {
                        *a = _mm256_add_epi32(*a, _mm256_madd_epi16(b, wv));
                    }
                }
            }
        }
        acc
    }

    /// Writes a tile's `n` first channels of each row to `out` (rows
    /// `cout` apart).
    #[inline]
    #[target_feature(enable = "avx2")]
    fn store<const P: usize, const V: usize>(
        t: &[[__m256i; V]; P],
        n: usize,
        cout: usize,
        out: &mut [i32],
    ) {
        for (p, vs) in t.iter().enumerate() {
            let row = &mut out[p * cout..p * cout + n];
            for (v, chunk) in row.chunks_mut(8).enumerate() {
                let mut lanes = [0i32; 8];
                // SAFETY: `lanes` holds eight i32.
                unsafe { _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, vs[v]) };
                chunk.copy_from_slice(&lanes[..chunk.len()]);
            }
        }
    }

    /// Every group of channels, then every tile of rows within it.
    ///
    /// # Safety
    /// AVX2 available; lengths as checked by `mac_rows_packed`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn mac_rows(
        x: &[i16],
        np: usize,
        pstep: usize,
        segs: Segments,
        packed: &[i8],
        cout: usize,
        acc: &mut [i32],
    ) {
        let mut first = 0;
        while first < cout {
            let n = (cout - first).min(GROUP);
            let w = packed[first * segs.packed_len()..].as_ptr();
            let wide = lanes(first, cout) == GROUP;
            let mut p = 0;
            while p < np {
                let xp = x[p * pstep..].as_ptr();
                let out = &mut acc[p * cout + first..];
                let rows = (np - p).min(TILE);
                // A tile of `$p` rows on one or two vectors of channels.
                // SAFETY (each arm): the tile's rows are inside `x` (p + rows
                // <= np), the group's packed weights inside `packed`.
                macro_rules! run {
                    ($p:literal) => {
                        if wide {
                            store(&unsafe { tile::<$p, 2>(xp, pstep, segs, w) }, n, cout, out)
                        } else {
                            store(&unsafe { tile::<$p, 1>(xp, pstep, segs, w) }, n, cout, out)
                        }
                    };
                }
                // Every remainder its own tile: one row at a time reloads the
                // weights for each and runs at a third of the speed.
                match rows {
                    6 => run!(6),
                    5 => run!(5),
                    4 => run!(4),
                    3 => run!(3),
                    2 => run!(2),
                    _ => run!(1),
                }
                p += rows;
            }
            first += GROUP;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::dot::{dot_scalar, mac_rows};
    use proptest::prelude::*;
    use std::vec::Vec;

    proptest! {
        #[test]
        fn packed_weights_give_the_row_kernels_sums(
            seg in 1usize..70, count in 1usize..4, gap in 0usize..3, cout in 1usize..40,
            np in 1usize..11, seed in any::<u64>()
        ) {
            let mut rng = crate::nn::testutil::Lcg(seed);
            let step = pair_len(seg) + gap;
            let segs = Segments { count, len: seg, step };
            let pstep = 1 + (seed % 7) as usize;
            // Values as the kernels make them (x - zp); whatever lies between
            // the segments meets zero weights.
            let x: Vec<i16> = (0..(np - 1) * pstep + segs.reach()).map(|_| rng.range(-255, 255) as i16).collect();
            let len = count * seg;
            let w: Vec<i8> = (0..cout * len).map(|_| rng.range(-127, 127) as i8).collect();
            let mut packed = std::vec![0i8; packed_bytes(segs.packed_len(), cout)];
            pack_weights(&w, segs, cout, &mut packed).unwrap();
            let mut want = std::vec![0i32; np * cout];
            for p in 0..np {
                for c in 0..cout {
                    want[p * cout + c] = (0..count).fold(0i32, |s, t| {
                        let row = &x[p * pstep + t * step..][..seg];
                        s.wrapping_add(dot_scalar(row, &w[c * len + t * seg..][..seg]))
                    });
                }
            }
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut got = std::vec![0i32; np * cout];
                mac_rows_packed(isa, &x, np, pstep, segs, &packed, cout, &mut got).unwrap();
                prop_assert_eq!(&got, &want, "{:?}", isa);
            }
        }
    }

    #[test]
    fn packing_leaves_every_weight_once_and_zeros_elsewhere() {
        for (len, count, cout) in [(21, 7, 16), (90, 1, 5), (48, 3, 10), (3, 1, 17), (1, 1, 1)] {
            let segs = Segments {
                count,
                len,
                step: pair_len(len),
            };
            let w: Vec<i8> = (0..cout * len * count)
                .map(|i| (i % 97 + 1) as i8)
                .collect();
            let bytes = packed_bytes(segs.packed_len(), cout);
            let mut packed = std::vec![-1i8; bytes + 4];
            pack_weights(&w, segs, cout, &mut packed).unwrap();
            let nonzero = packed[..bytes].iter().filter(|&&v| v != 0).count();
            assert_eq!(nonzero, w.len(), "len {len} x {count}, cout {cout}");
            let sum: i64 = packed[..bytes].iter().map(|&v| v as i64).sum();
            assert_eq!(sum, w.iter().map(|&v| v as i64).sum::<i64>());
            // Nothing written past what packed_bytes says.
            assert_eq!(&packed[bytes..], &[-1; 4]);
        }
    }

    #[test]
    fn rejects_short_buffers_and_strides() {
        let w = [1i8; 30];
        let segs = Segments::whole(15);
        // Two channels take a group of eight lanes: 8 x 16 bytes.
        assert_eq!(packed_bytes(segs.packed_len(), 2), 128);
        let mut packed = [0i8; 128];
        assert_eq!(
            pack_weights(&w, segs, 2, &mut packed[..127]),
            Err(NnError::BufferSize)
        );
        pack_weights(&w, segs, 2, &mut packed).unwrap();
        let x = [1i16; 32];
        let mut acc = [0i32; 4];
        let isa = Isa::Scalar;
        let split = Segments {
            count: 3,
            len: 5,
            step: 5,
        };
        assert_eq!(
            mac_rows_packed(isa, &x, 2, 16, split, &packed, 2, &mut acc),
            Err(NnError::Param)
        );
        assert_eq!(
            mac_rows_packed(isa, &x[..31], 2, 16, segs, &packed, 2, &mut acc),
            Err(NnError::BufferSize)
        );
        assert_eq!(
            mac_rows_packed(isa, &x, 2, 16, segs, &packed, 2, &mut acc[..3]),
            Err(NnError::BufferSize)
        );
        mac_rows_packed(isa, &x, 2, 16, segs, &packed, 2, &mut acc).unwrap();
        assert_eq!(acc, [15; 4]);
        // The row kernel agrees.
        let mut want = [0i32; 4];
        let mut xs = [1i16; 30];
        mac_rows(isa, &mut xs, 2, 15, 0, &w, &[0, 0], 2, &mut want).unwrap();
        assert_eq!(acc, want);
    }
}
