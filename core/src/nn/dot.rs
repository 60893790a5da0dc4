//! The multiply-accumulate inner loop every matrix-shaped kernel shares,
//! with a scalar reference and fast paths (x86-64 AVX2, Arm DSP SMLAD).
//!
//! `acc[p][c] = sum_l patch[p][l] * w[c][l]` for one or two patches (input
//! pixels or token rows, already offset by the input zero point and widened to
//! i16) against `cout` weight rows. Two patches share every weight load, which
//! is where the fast paths win. All paths are exact integer arithmetic, so they
//! give identical results (tested against each other).

use super::NnError;

/// Which implementation of the inner loops to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// Portable Rust, the reference.
    Scalar,
    /// x86-64 AVX2 (`vpmaddwd`); only valid where the CPU has AVX2.
    Avx2,
    /// Armv7E-M DSP extension (`SMLAD`, two 16-bit MACs per instruction).
    Dsp,
}

impl Isa {
    /// The fastest path this machine supports (run-time detection with `std`,
    /// compile-time target features otherwise).
    pub fn detect() -> Isa {
        #[cfg(all(target_arch = "x86_64", feature = "std"))]
        {
            if std::is_x86_feature_detected!("avx2") {
                return Isa::Avx2;
            }
        }
        #[cfg(all(target_arch = "x86_64", not(feature = "std"), target_feature = "avx2"))]
        {
            return Isa::Avx2;
        }
        #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
        {
            return Isa::Dsp;
        }
        #[allow(unreachable_code)]
        Isa::Scalar
    }

    /// Whether this path can run here; an unavailable path falls back to scalar.
    pub fn available(self) -> bool {
        match self {
            Isa::Scalar => true,
            Isa::Avx2 => {
                #[cfg(all(target_arch = "x86_64", feature = "std"))]
                {
                    std::is_x86_feature_detected!("avx2")
                }
                #[cfg(all(target_arch = "x86_64", not(feature = "std")))]
                {
                    cfg!(target_feature = "avx2")
                }
                #[cfg(not(target_arch = "x86_64"))]
                {
                    false
                }
            }
            Isa::Dsp => cfg!(all(target_arch = "arm", target_feature = "dsp")),
        }
    }
}

/// Accumulate `patches` (`np` rows of `len` i16, `np` = 1 or 2) against `cout`
/// weight rows of `len` i8, writing `acc[p * cout + c]`.
pub fn mac_rows(
    isa: Isa,
    patches: &[i16],
    np: usize,
    len: usize,
    weights: &[i8],
    cout: usize,
    acc: &mut [i32],
) -> Result<(), NnError> {
    if !(np == 1 || np == 2) || len == 0 || len > super::MAX_DOT_LEN {
        return Err(NnError::Param);
    }
    let wlen = cout.checked_mul(len).ok_or(NnError::Shape)?;
    if patches.len() < np * len || weights.len() != wlen || acc.len() < np * cout {
        return Err(NnError::BufferSize);
    }
    let isa = if isa.available() { isa } else { Isa::Scalar };
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => {
            // SAFETY: `available()` confirmed AVX2; lengths checked above.
            unsafe { avx2::mac_rows(patches, np, len, weights, cout, acc) }
        }
        #[cfg(target_arch = "arm")]
        Isa::Dsp => dsp::mac_rows(patches, np, len, weights, cout, acc),
        _ => scalar_mac_rows(patches, np, len, weights, cout, acc),
    }
    Ok(())
}

/// Reference path.
fn scalar_mac_rows(
    patches: &[i16],
    np: usize,
    len: usize,
    weights: &[i8],
    cout: usize,
    acc: &mut [i32],
) {
    for p in 0..np {
        let patch = &patches[p * len..(p + 1) * len];
        for (c, w) in weights.chunks_exact(len).enumerate() {
            acc[p * cout + c] = dot_scalar(patch, w);
        }
    }
}

/// Scalar dot product of a widened patch and an i8 weight row.
#[inline]
pub fn dot_scalar(a: &[i16], w: &[i8]) -> i32 {
    a.iter()
        .zip(w)
        .fold(0i32, |s, (&x, &y)| s.wrapping_add(x as i32 * y as i32))
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use core::arch::x86_64::*;

    #[inline]
    #[target_feature(enable = "avx2")]
    fn hsum(v: __m256i) -> i32 {
        let lo = _mm256_castsi256_si128(v);
        let hi = _mm256_extracti128_si256(v, 1);
        let s = _mm_add_epi32(lo, hi);
        let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b01_00_11_10));
        let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b10_11_00_01));
        _mm_cvtsi128_si32(s)
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn load_w16(p: *const i8) -> __m256i {
        // SAFETY: caller guarantees 16 readable bytes.
        unsafe { _mm256_cvtepi8_epi16(_mm_loadu_si128(p as *const __m128i)) }
    }

    /// # Safety
    /// AVX2 must be available; slice lengths as checked by `mac_rows`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn mac_rows(
        patches: &[i16],
        np: usize,
        len: usize,
        weights: &[i8],
        cout: usize,
        acc: &mut [i32],
    ) {
        let body = len & !15;
        let pa = patches.as_ptr();
        // With one patch, point the second at the first and drop its results.
        let pb = if np == 2 { unsafe { pa.add(len) } } else { pa };
        let mut c = 0;
        while c + 4 <= cout {
            let w = unsafe { weights.as_ptr().add(c * len) };
            let mut a = [_mm256_setzero_si256(); 4];
            let mut b = [_mm256_setzero_si256(); 4];
            let mut l = 0;
            while l < body {
                unsafe {
                    let xa = _mm256_loadu_si256(pa.add(l) as *const __m256i);
                    let xb = _mm256_loadu_si256(pb.add(l) as *const __m256i);
                    for j in 0..4 {
                        let wv = load_w16(w.add(j * len + l));
                        a[j] = _mm256_add_epi32(a[j], _mm256_madd_epi16(xa, wv));
                        b[j] = _mm256_add_epi32(b[j], _mm256_madd_epi16(xb, wv));
                    }
                }
                l += 16;
            }
            for j in 0..4 {
                let wrow = &weights[(c + j) * len..(c + j + 1) * len];
                let ta = super::dot_scalar(&patches[body..len], &wrow[body..]);
                acc[c + j] = hsum(a[j]).wrapping_add(ta);
                if np == 2 {
                    let tb = super::dot_scalar(&patches[len + body..2 * len], &wrow[body..]);
                    acc[cout + c + j] = hsum(b[j]).wrapping_add(tb);
                }
            }
            c += 4;
        }
        while c < cout {
            let w = unsafe { weights.as_ptr().add(c * len) };
            let mut a = _mm256_setzero_si256();
            let mut b = _mm256_setzero_si256();
            let mut l = 0;
            while l < body {
                unsafe {
                    let wv = load_w16(w.add(l));
                    let xa = _mm256_loadu_si256(pa.add(l) as *const __m256i);
                    let xb = _mm256_loadu_si256(pb.add(l) as *const __m256i);
                    a = _mm256_add_epi32(a, _mm256_madd_epi16(xa, wv));
                    b = _mm256_add_epi32(b, _mm256_madd_epi16(xb, wv));
                }
                l += 16;
            }
            let wrow = &weights[c * len..(c + 1) * len];
            let ta = super::dot_scalar(&patches[body..len], &wrow[body..]);
            acc[c] = hsum(a).wrapping_add(ta);
            if np == 2 {
                let tb = super::dot_scalar(&patches[len + body..2 * len], &wrow[body..]);
                acc[cout + c] = hsum(b).wrapping_add(tb);
            }
            c += 1;
        }
    }
}

#[cfg(target_arch = "arm")]
mod dsp {
    use core::arch::asm;

    #[inline(always)]
    fn smlad(acc: i32, a: u32, b: u32) -> i32 {
        let out: i32;
        // SAFETY: pure register arithmetic; SMLAD exists on Armv7E-M (DSP).
        unsafe {
            asm!("smlad {o}, {a}, {b}, {c}", o = lateout(reg) out, a = in(reg) a, b = in(reg) b,
                 c = in(reg) acc, options(pure, nomem, nostack));
        }
        out
    }

    /// Sign-extend bytes 0 and 2 of `x` into two halfwords.
    #[inline(always)]
    fn sxtb16(x: u32) -> u32 {
        let out: u32;
        // SAFETY: pure register arithmetic.
        unsafe {
            asm!("sxtb16 {o}, {x}", o = lateout(reg) out, x = in(reg) x, options(pure, nomem, nostack));
        }
        out
    }

    /// (x0, x2) and (x1, x3) halfword pairs, matching `sxtb16` of a weight word.
    #[inline(always)]
    fn patch_quad(p: &[i16], i: usize) -> (u32, u32) {
        let x02 = (p[i] as u16 as u32) | ((p[i + 2] as u16 as u32) << 16);
        let x13 = (p[i + 1] as u16 as u32) | ((p[i + 3] as u16 as u32) << 16);
        (x02, x13)
    }

    #[inline(always)]
    fn dot(p: &[i16], w: &[i8], len: usize) -> i32 {
        let body = len & !3;
        let mut acc = 0i32;
        let mut l = 0;
        while l < body {
            let word =
                u32::from_le_bytes([w[l] as u8, w[l + 1] as u8, w[l + 2] as u8, w[l + 3] as u8]);
            let w02 = sxtb16(word);
            let w13 = sxtb16(word.rotate_right(8));
            let (x02, x13) = patch_quad(p, l);
            acc = smlad(acc, x02, w02);
            acc = smlad(acc, x13, w13);
            l += 4;
        }
        acc.wrapping_add(super::dot_scalar(&p[body..len], &w[body..len]))
    }

    pub(super) fn mac_rows(
        patches: &[i16],
        np: usize,
        len: usize,
        weights: &[i8],
        cout: usize,
        acc: &mut [i32],
    ) {
        for p in 0..np {
            let patch = &patches[p * len..(p + 1) * len];
            for (c, w) in weights.chunks_exact(len).enumerate() {
                acc[p * cout + c] = dot(patch, w, len);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::vec::Vec;

    proptest! {
        #[test]
        fn fast_path_equals_scalar(len in 1usize..80, cout in 1usize..11, np in 1usize..3, seed in any::<u64>()) {
            let mut rng = crate::nn::testutil::Lcg(seed);
            let patches: Vec<i16> = (0..np * len).map(|_| rng.range(-255, 255) as i16).collect();
            let w: Vec<i8> = (0..cout * len).map(|_| rng.range(-127, 127) as i8).collect();
            let mut a = std::vec![0; np * cout];
            let mut b = std::vec![0; np * cout];
            mac_rows(Isa::Scalar, &patches, np, len, &w, cout, &mut a).unwrap();
            mac_rows(Isa::detect(), &patches, np, len, &w, cout, &mut b).unwrap();
            prop_assert_eq!(a, b);
        }
    }

    #[test]
    fn extreme_values_do_not_overflow_differently() {
        let len = 4096;
        let patches = std::vec![-255i16; 2 * len];
        let w = std::vec![-128i8; 8 * len];
        let mut a = std::vec![0; 16];
        let mut b = std::vec![0; 16];
        mac_rows(Isa::Scalar, &patches, 2, len, &w, 8, &mut a).unwrap();
        mac_rows(Isa::detect(), &patches, 2, len, &w, 8, &mut b).unwrap();
        assert_eq!(a, b);
        assert_eq!(a[0], 255 * 128 * len as i32);
    }

    #[test]
    fn rejects_bad_lengths() {
        let mut acc = [0; 2];
        assert_eq!(
            mac_rows(Isa::Scalar, &[1; 3], 1, 4, &[1; 8], 2, &mut acc),
            Err(NnError::BufferSize)
        );
        assert_eq!(
            mac_rows(Isa::Scalar, &[1; 4], 3, 4, &[1; 8], 2, &mut acc),
            Err(NnError::Param)
        );
    }
}
