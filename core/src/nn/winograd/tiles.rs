//! The input side of the Winograd kernels: each tile's `T x T` input
//! pixels, `x - in_zp` (0 outside the image), through `B^T d B`, laid out
//! position by position for the products.

use crate::nn::dot::Isa;

/// Channels the scalar loop transforms at a time (also the AVX2 lanes).
const CHUNK: usize = 16;

/// What the transforms do to a lane of values: 16 i16 in an array or in
/// an AVX2 vector.
pub(crate) trait Lane: Copy {
    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
}

impl Lane for [i16; CHUNK] {
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        core::array::from_fn(|k| self[k] + o[k])
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        core::array::from_fn(|k| self[k] - o[k])
    }
}

#[cfg(target_arch = "x86_64")]
impl Lane for core::arch::x86_64::__m256i {
    // SAFETY (both): only reached from `avx2::tiles`, which runs where AVX2
    // is available and into which these inline.
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        unsafe { core::arch::x86_64::_mm256_add_epi16(self, o) }
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        unsafe { core::arch::x86_64::_mm256_sub_epi16(self, o) }
    }
}

/// A 1-D input transform `B^T` of `T` values.
pub(crate) trait InputSide<const T: usize> {
    fn rows<L: Lane>(d: [L; T]) -> [L; T];
}

/// The input tensor the tiles read.
#[derive(Clone, Copy)]
pub(crate) struct Source<'i> {
    pub(crate) input: &'i [i8],
    pub(crate) h: isize,
    pub(crate) w: isize,
    pub(crate) c: usize,
    pub(crate) zp: i16,
}

impl<'i> Source<'i> {
    /// The input of the convolution `a`.
    pub(crate) fn of(a: &crate::nn::conv2d::ConvArgs, input: &'i [i8]) -> Self {
        Self {
            input,
            h: a.input.h as isize,
            w: a.input.w as isize,
            c: a.input.c as usize,
            zp: a.in_zp as i16,
        }
    }

    /// Offsets of a tile's `T x T` pixels from `(y0, x0)`, `None` outside.
    #[inline(always)]
    fn offsets<const T: usize>(&self, (y0, x0): (isize, isize)) -> [[Option<usize>; T]; T] {
        core::array::from_fn(|r| {
            core::array::from_fn(|s| {
                let (y, x) = (y0 + r as isize, x0 + s as isize);
                let inside = y >= 0 && y < self.h && x >= 0 && x < self.w;
                inside.then(|| (y * self.w + x) as usize * self.c)
            })
        })
    }
}

/// `B^T d B` of one tile's lanes: down each column, then along each row.
#[inline(always)]
fn both_axes<const T: usize, S: InputSide<T>, L: Lane>(d: [[L; T]; T]) -> [[L; T]; T] {
    let cols: [[L; T]; T] = core::array::from_fn(|s| S::rows(d.map(|row| row[s])));
    core::array::from_fn(|p| S::rows(cols.map(|c| c[p])))
}

/// The transformed input of `nt` tiles (tile `t`'s first pixel at
/// `origin(t)`) into `v`: `T * T` planes of `nt` rows of `vlen` channels
/// (the odd channel's pair 0).
pub(crate) fn transform<const T: usize, S: InputSide<T>>(
    isa: Isa,
    src: &Source,
    origin: &dyn Fn(usize) -> (isize, isize),
    (nt, vlen): (usize, usize),
    v: &mut [i16],
) {
    #[cfg(target_arch = "x86_64")]
    let from = if isa == Isa::Avx2 && isa.available() {
        let whole = src.c / CHUNK * CHUNK;
        // SAFETY: AVX2 is available.
        unsafe { avx2::tiles::<T, S>(src, origin, (nt, vlen), whole, v) };
        whole
    } else {
        0
    };
    #[cfg(not(target_arch = "x86_64"))]
    let from = {
        let _ = isa;
        0
    };
    for t in 0..nt {
        let at = src.offsets::<T>(origin(t));
        let mut c0 = from;
        while c0 < vlen {
            let len = CHUNK.min(src.c.saturating_sub(c0));
            let d: [[[i16; CHUNK]; T]; T] = at.map(|row| {
                row.map(|p| {
                    let mut lane = [0i16; CHUNK];
                    if let Some(p) = p {
                        let x = &src.input[p + c0..p + c0 + len];
                        for (dst, &x) in lane.iter_mut().zip(x) {
                            *dst = x as i16 - src.zp;
                        }
                    }
                    lane
                })
            });
            let end = (c0 + CHUNK).min(vlen);
            for (p, row) in both_axes::<T, S, _>(d).iter().enumerate() {
                for (q, vals) in row.iter().enumerate() {
                    let at = ((p * T + q) * nt + t) * vlen + c0;
                    v[at..at + end - c0].copy_from_slice(&vals[..end - c0]);
                }
            }
            c0 += CHUNK;
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{CHUNK, InputSide, Source, both_axes};
    use core::arch::x86_64::*;

    /// See [`super::transform`]: channels `0..channels` (a multiple of 16),
    /// sixteen at a time in i16 lanes.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn tiles<const T: usize, S: InputSide<T>>(
        src: &Source,
        origin: &dyn Fn(usize) -> (isize, isize),
        (nt, vlen): (usize, usize),
        channels: usize,
        v: &mut [i16],
    ) {
        let zp = _mm256_set1_epi16(src.zp);
        for t in 0..nt {
            let at = src.offsets::<T>(origin(t));
            let mut c0 = 0;
            while c0 + CHUNK <= channels {
                let d: [[__m256i; T]; T] = at.map(|row| {
                    row.map(|p| match p {
                        Some(p) => {
                            let x = &src.input[p + c0..p + c0 + CHUNK];
                            // SAFETY: sixteen i8 from a slice of sixteen.
                            let x = unsafe { _mm_loadu_si128(x.as_ptr().cast()) };
                            _mm256_sub_epi16(_mm256_cvtepi8_epi16(x), zp)
                        }
                        None => _mm256_setzero_si256(),
                    })
                });
                for (p, row) in both_axes::<T, S, _>(d).iter().enumerate() {
                    for (q, &x) in row.iter().enumerate() {
                        let at = ((p * T + q) * nt + t) * vlen + c0;
                        let dst = &mut v[at..at + CHUNK];
                        // SAFETY: sixteen i16 into a slice of sixteen.
                        unsafe { _mm256_storeu_si256(dst.as_mut_ptr().cast(), x) };
                    }
                }
                c0 += CHUNK;
            }
        }
    }
}
