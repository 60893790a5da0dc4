//! The multiply-accumulate inner loop every matrix-shaped kernel shares,
//! with a scalar reference and fast paths (x86-64 AVX2, Arm DSP SMLAD).
//!
//! `acc[p][c] = sum_l patch[p][l] * w[c][l]` for a block of patches (input
//! pixels or token rows, already offset by the input zero point and widened to
//! i16) against `cout` weight rows. Pairs of patches share every weight load
//! and a block of patches shares every weight row fetched into cache, which is
//! where the fast paths win. [`block_rows`] says how many patches a caller
//! should gather per call. All paths are exact integer arithmetic, so they
//! give identical results (tested against each other).

use super::NnError;

/// Which implementation of the inner loops to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// Portable Rust, the reference.
    Scalar,
    /// x86-64 AVX2 (`vpmaddwd`); only valid where the CPU has AVX2.
    Avx2,
    /// x86-64 AVX-VNNI (`vpdpbusd`, u8 x i8 four-way dot products into i32).
    AvxVnni,
    /// The same on 256-bit vectors with the AVX512-VNNI (+VL) encoding, for
    /// CPUs that have it but not AVX-VNNI (e.g. AMD Zen 4, Intel Ice Lake server).
    Avx512Vnni,
    /// Armv7E-M DSP extension (`SMLAD`, two 16-bit MACs per instruction);
    /// compiled in on Arm with the crate feature `dsp`.
    Dsp,
}

impl Isa {
    /// The fastest path this machine supports (run-time detection with `std`,
    /// compile-time target features otherwise).
    pub fn detect() -> Isa {
        #[cfg(all(target_arch = "x86_64", feature = "std"))]
        {
            if Isa::AvxVnni.available() {
                return Isa::AvxVnni;
            }
            if Isa::Avx512Vnni.available() {
                return Isa::Avx512Vnni;
            }
            if std::is_x86_feature_detected!("avx2") {
                return Isa::Avx2;
            }
        }
        #[cfg(all(target_arch = "x86_64", not(feature = "std"), target_feature = "avx2"))]
        {
            return Isa::Avx2;
        }
        #[cfg(all(target_arch = "arm", feature = "dsp"))]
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
            Isa::AvxVnni => {
                #[cfg(all(target_arch = "x86_64", feature = "std"))]
                {
                    std::is_x86_feature_detected!("avx2")
                        && std::is_x86_feature_detected!("avxvnni")
                }
                #[cfg(all(target_arch = "x86_64", not(feature = "std")))]
                {
                    cfg!(all(target_feature = "avx2", target_feature = "avxvnni"))
                }
                #[cfg(not(target_arch = "x86_64"))]
                {
                    false
                }
            }
            Isa::Avx512Vnni => {
                #[cfg(all(target_arch = "x86_64", feature = "std"))]
                {
                    std::is_x86_feature_detected!("avx2")
                        && std::is_x86_feature_detected!("avx512vnni")
                        && std::is_x86_feature_detected!("avx512vl")
                }
                #[cfg(all(target_arch = "x86_64", not(feature = "std")))]
                {
                    cfg!(all(
                        target_feature = "avx2",
                        target_feature = "avx512vnni",
                        target_feature = "avx512vl"
                    ))
                }
                #[cfg(not(target_arch = "x86_64"))]
                {
                    false
                }
            }
            Isa::Dsp => cfg!(all(target_arch = "arm", feature = "dsp")),
        }
    }

    /// Every path, for tests and benchmarks that compare them.
    pub const ALL: [Isa; 5] = [
        Isa::Scalar,
        Isa::Avx2,
        Isa::AvxVnni,
        Isa::Avx512Vnni,
        Isa::Dsp,
    ];
}

/// Accumulate `patches` (`np` rows of `len` i16) against `cout` weight rows of
/// `len` i8, writing `acc[p * cout + c]`.
///
/// Patch values are `x - in_zp` for int8 inputs `x` (0 for padding). The
/// patches may be overwritten: the VNNI path narrows them in place to
/// `x + 128` as u8 and corrects with `wsum`, the sum of each weight row
/// ([`weight_sums`], computed once per operator by the caller).
#[allow(clippy::too_many_arguments)]
pub fn mac_rows(
    isa: Isa,
    patches: &mut [i16],
    np: usize,
    len: usize,
    in_zp: i32,
    weights: &[i8],
    wsum: &[i32],
    cout: usize,
    acc: &mut [i32],
) -> Result<(), NnError> {
    mac_rows_impl(
        isa, false, patches, np, len, len, in_zp, weights, wsum, cout, acc,
    )
}

/// i16 values per patch with which [`mac_rows_strided`] runs `isa` without
/// a scalar tail: `len` rounded up to 16 on AVX2, `len` on the others.
pub fn wide_patch_stride(isa: Isa, len: usize) -> usize {
    if isa == Isa::Avx2 && isa.available() {
        len.div_ceil(16) * 16
    } else {
        len
    }
}

/// [`mac_rows`] with patch `p` at `patches[p * stride..]` and zeros from
/// `len` to `stride` in each. `stride` must be `len` or, on AVX2, what
/// [`wide_patch_stride`] gives.
#[allow(clippy::too_many_arguments)]
pub fn mac_rows_strided(
    isa: Isa,
    patches: &mut [i16],
    np: usize,
    len: usize,
    stride: usize,
    in_zp: i32,
    weights: &[i8],
    wsum: &[i32],
    cout: usize,
    acc: &mut [i32],
) -> Result<(), NnError> {
    if stride != len && stride != wide_patch_stride(isa, len) {
        return Err(NnError::Param);
    }
    mac_rows_impl(
        isa, false, patches, np, len, stride, in_zp, weights, wsum, cout, acc,
    )
}

/// Whether [`mac_rows_taps`] has a fast kernel for `isa` and segments of
/// `cin`: AVX2, `cin` a multiple of 16.
pub fn takes_tap_patches(isa: Isa, cin: usize) -> bool {
    isa == Isa::Avx2 && isa.available() && cin > 0 && cin.is_multiple_of(16)
}

/// Accumulators of patches made of segments: patch `p` (at
/// `patches[p * taps.len() * cin..]`) is `taps.len()` runs of `cin` values
/// `x - in_zp`, run `t` against the `cout` weight rows of `cin` at
/// `weights[taps[t]..]`; `acc[p * cout + c]` sums every run's products. A
/// transposed convolution's taps for one output phase in one pass, without
/// regrouping its tap-major weights. Scalar where [`takes_tap_patches`]
/// does not hold.
#[allow(clippy::too_many_arguments)]
pub fn mac_rows_taps(
    isa: Isa,
    patches: &[i16],
    np: usize,
    cin: usize,
    taps: &[usize],
    weights: &[i8],
    cout: usize,
    acc: &mut [i32],
) -> Result<(), NnError> {
    let len = taps.len().checked_mul(cin).ok_or(NnError::Shape)?;
    if np == 0 || len == 0 || len > super::MAX_DOT_LEN {
        return Err(NnError::Param);
    }
    let block = cout.checked_mul(cin).ok_or(NnError::Shape)?;
    let need = np.checked_mul(len).ok_or(NnError::Shape)?;
    let outs = np.checked_mul(cout).ok_or(NnError::Shape)?;
    let fits = |&t: &usize| t.checked_add(block).is_some_and(|e| e <= weights.len());
    if patches.len() < need || acc.len() < outs || !taps.iter().all(fits) {
        return Err(NnError::BufferSize);
    }
    #[cfg(target_arch = "x86_64")]
    {
        if takes_tap_patches(isa, cin) {
            // SAFETY: AVX2 available, cin a multiple of 16; lengths checked above.
            unsafe { avx2::mac_rows_taps(patches, np, cin, taps, weights, cout, acc) };
            return Ok(());
        }
    }
    let _ = isa;
    for p in 0..np {
        let patch = &patches[p * len..(p + 1) * len];
        for c in 0..cout {
            acc[p * cout + c] = taps
                .iter()
                .zip(patch.chunks_exact(cin))
                .fold(0, |s, (&t, x)| {
                    s.wrapping_add(dot_scalar(x, &weights[t + c * cin..][..cin]))
                });
        }
    }
    Ok(())
}

/// [`mac_rows`] for patches already in `isa`'s layout: written by
/// [`gather`] where [`gathers_in_layout`] holds, which saves the DSP path
/// its reordering pass.
#[allow(clippy::too_many_arguments)]
pub fn mac_rows_in_layout(
    isa: Isa,
    patches: &mut [i16],
    np: usize,
    len: usize,
    in_zp: i32,
    weights: &[i8],
    wsum: &[i32],
    cout: usize,
    acc: &mut [i32],
) -> Result<(), NnError> {
    mac_rows_impl(
        isa, true, patches, np, len, len, in_zp, weights, wsum, cout, acc,
    )
}

#[allow(clippy::too_many_arguments)]
fn mac_rows_impl(
    isa: Isa,
    in_layout: bool,
    patches: &mut [i16],
    np: usize,
    len: usize,
    stride: usize,
    in_zp: i32,
    weights: &[i8],
    wsum: &[i32],
    cout: usize,
    acc: &mut [i32],
) -> Result<(), NnError> {
    let sizes = (patches.len(), weights.len(), wsum.len(), acc.len());
    check_mac(np, len, stride, in_zp, cout, sizes)?;
    let isa = if isa.available() { isa } else { Isa::Scalar };
    let _ = in_layout;
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::AvxVnni => {
            // SAFETY: `available()` confirmed AVX2 and AVX-VNNI; lengths checked above.
            unsafe { vnni::mac_rows(patches, np, len, in_zp, weights, wsum, cout, acc) }
        }
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512Vnni => {
            // SAFETY: `available()` confirmed AVX2, AVX512-VNNI and VL; lengths checked above.
            unsafe { vnni512::mac_rows(patches, np, len, in_zp, weights, wsum, cout, acc) }
        }
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => {
            // SAFETY: `available()` confirmed AVX2; lengths checked above.
            unsafe { avx2::mac_rows(patches, np, len, stride, weights, cout, acc) }
        }
        #[cfg(all(target_arch = "arm", feature = "dsp"))]
        Isa::Dsp => {
            if !in_layout {
                dsp::to_layout(patches, np, len);
            }
            dsp::mac_rows(patches, np, len, weights, cout, acc)
        }
        _ => scalar_mac_rows(patches, np, len, weights, cout, acc),
    }
    Ok(())
}

/// The kernels' argument checks: `np` patches of `len` values, `stride`
/// apart, against `cout` weight rows; `sizes` = the lengths of the patches,
/// weights, weight sums and accumulators.
fn check_mac(
    np: usize,
    len: usize,
    stride: usize,
    in_zp: i32,
    cout: usize,
    (patches, weights, wsum, acc): (usize, usize, usize, usize),
) -> Result<(), NnError> {
    if np == 0 || len == 0 || len > super::MAX_DOT_LEN || !(-128..=127).contains(&in_zp) {
        return Err(NnError::Param);
    }
    let wlen = cout.checked_mul(len).ok_or(NnError::Shape)?;
    let need = np.checked_mul(stride).ok_or(NnError::Shape)?;
    let outs = np.checked_mul(cout).ok_or(NnError::Shape)?;
    if stride < len || patches < need || weights != wlen || acc < outs || wsum < cout {
        return Err(NnError::BufferSize);
    }
    Ok(())
}

/// Bytes per patch that [`mac_rows_bytes`] runs without a scalar tail:
/// `len` rounded up to 32.
pub const fn byte_patch_stride(len: usize) -> usize {
    len.div_ceil(32) * 32
}

/// Whether `isa` has a kernel on u8 patches ([`mac_rows_bytes`]).
pub fn takes_byte_patches(isa: Isa) -> bool {
    matches!(isa, Isa::AvxVnni | Isa::Avx512Vnni) && isa.available()
}

/// [`mac_rows`] on patches gathered as u8 `x + 128` (padding `in_zp + 128`),
/// patch `p` at `patches[p * stride..]`: the VNNI paths' own layout, which
/// saves the i16 gather and the narrowing pass. With `stride` from
/// [`byte_patch_stride`] and the bytes from `len` to `stride` zero, no patch
/// has a scalar tail. Only where [`takes_byte_patches`] holds.
#[allow(clippy::too_many_arguments)]
pub fn mac_rows_bytes(
    isa: Isa,
    patches: &[u8],
    np: usize,
    len: usize,
    stride: usize,
    in_zp: i32,
    weights: &[i8],
    wsum: &[i32],
    cout: usize,
    acc: &mut [i32],
) -> Result<(), NnError> {
    let sizes = (patches.len(), weights.len(), wsum.len(), acc.len());
    check_mac(np, len, stride, in_zp, cout, sizes)?;
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::AvxVnni if isa.available() => {
            // SAFETY: AVX2 and AVX-VNNI available; lengths checked above.
            unsafe {
                vnni::mac_rows_bytes(patches, np, len, stride, in_zp, weights, wsum, cout, acc)
            };
            Ok(())
        }
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512Vnni if isa.available() => {
            // SAFETY: AVX2, AVX512-VNNI and VL available; lengths checked above.
            unsafe {
                vnni512::mac_rows_bytes(patches, np, len, stride, in_zp, weights, wsum, cout, acc)
            };
            Ok(())
        }
        _ => Err(NnError::Param),
    }
}

/// `dst[i] = src[i] + 128` as u8: the byte patches' values.
#[inline]
pub fn gather_bytes(src: &[i8], dst: &mut [u8]) {
    for (d, &x) in dst.iter_mut().zip(src) {
        *d = x as u8 ^ 0x80;
    }
}

/// Gather whole patches from `rows` (each `len` int8 values; the caller
/// bounds how many, up to what `words` holds as i16) into `words` in the
/// layout `isa`'s kernel reads, then run it: [`mac_rows_bytes`] on the VNNI
/// paths, [`mac_rows`] on the others. Returns how many patches ran (0: none
/// and no call).
#[allow(clippy::too_many_arguments)]
pub fn mac_gathered<'r>(
    isa: Isa,
    words: &mut [i32],
    mut rows: impl Iterator<Item = &'r [i8]>,
    len: usize,
    in_zp: i32,
    weights: &[i8],
    wsum: &[i32],
    cout: usize,
    acc: &mut [i32],
) -> Result<usize, NnError> {
    let cap = (2 * words.len()).checked_div(len).unwrap_or(0);
    let stride = byte_patch_stride(len);
    if takes_byte_patches(isa) && cap * stride <= 4 * words.len() {
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(words);
        let mut np = 0;
        for (patch, row) in bytes.chunks_exact_mut(stride).take(cap).zip(rows.by_ref()) {
            let (body, zeros) = patch.split_at_mut(len);
            gather_bytes(row, body);
            zeros.fill(0);
            np += 1;
        }
        if rows.next().is_some() {
            return Err(NnError::BufferSize);
        }
        if np > 0 {
            mac_rows_bytes(isa, bytes, np, len, stride, in_zp, weights, wsum, cout, acc)?;
        }
        return Ok(np);
    }
    let patches: &mut [i16] = bytemuck::cast_slice_mut(words);
    let mut np = 0;
    for (patch, row) in patches
        .chunks_exact_mut(len.max(1))
        .take(cap)
        .zip(rows.by_ref())
    {
        for (d, &x) in patch.iter_mut().zip(row) {
            *d = (x as i32 - in_zp) as i16;
        }
        np += 1;
    }
    if rows.next().is_some() {
        return Err(NnError::BufferSize);
    }
    if np > 0 {
        mac_rows(isa, patches, np, len, in_zp, weights, wsum, cout, acc)?;
    }
    Ok(np)
}

/// Whether a gather can write `isa`'s patch layout directly for runs of
/// `run` elements that start on multiples of `run` (see [`gather`]).
pub fn gathers_in_layout(isa: Isa, run: usize) -> bool {
    isa == Isa::Dsp && isa.available() && run.is_multiple_of(4)
}

/// `dst[i] = src[i] - zp` as i16, in `isa`'s patch layout. For the DSP path
/// (when [`gathers_in_layout`] holds) each quad `x0 x1 x2 x3` is stored
/// `x0 x2 x1 x3`, produced four at a time with SXTB16 and SSUB16; every other
/// path stores the natural order (the x86 ones 16 at a time with AVX2).
/// `dst` must start on a quad boundary of the patch for the DSP layout to
/// line up.
pub fn gather(isa: Isa, src: &[i8], zp: i32, dst: &mut [i16]) {
    let n = src.len().min(dst.len());
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        if gathers_in_layout(isa, n) {
            dsp::gather(&src[..n], zp, &mut dst[..n]);
            return;
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        let x86 = matches!(isa, Isa::Avx2 | Isa::AvxVnni | Isa::Avx512Vnni);
        if n >= 16 && x86 && Isa::Avx2.available() {
            // SAFETY: AVX2 is available; both slices hold n >= 16 values.
            unsafe { avx2::gather(&src[..n], zp, &mut dst[..n]) };
            return;
        }
    }
    let _ = isa;
    for (d, &x) in dst[..n].iter_mut().zip(&src[..n]) {
        *d = (x as i32 - zp) as i16;
    }
}

/// i16 elements of patches a kernel gathers per call (64 KiB), so they stay in L2.
pub const PATCH_BUDGET: usize = 1 << 15;
/// Most patches per call.
pub const MAX_BLOCK_ROWS: usize = 32;

/// Patches per call for patch length `len`: as many as fit [`PATCH_BUDGET`],
/// even, between 2 and [`MAX_BLOCK_ROWS`].
pub const fn block_rows(len: usize) -> usize {
    let n = match PATCH_BUDGET.checked_div(len) {
        Some(n) => n,
        None => MAX_BLOCK_ROWS,
    };
    let n = if n > MAX_BLOCK_ROWS {
        MAX_BLOCK_ROWS
    } else if n < 2 {
        2
    } else {
        n
    };
    n & !1
}

/// Whether `isa`'s kernels read the weight sums (the VNNI paths correct
/// for their `+ 128` with them); the others need not compute them.
pub fn reads_weight_sums(isa: Isa) -> bool {
    matches!(isa, Isa::AvxVnni | Isa::Avx512Vnni)
}

/// Sum of each of the `rows` weight rows of `len` (`out[r]`).
pub fn weight_sums(weights: &[i8], len: usize, out: &mut [i32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if Isa::Avx2.available() {
            // SAFETY: AVX2 is available.
            unsafe { avx2::weight_sums(weights, len, out) };
            return;
        }
    }
    weight_sums_scalar(weights, len, out);
}

/// [`weight_sums`]' reference.
fn weight_sums_scalar(weights: &[i8], len: usize, out: &mut [i32]) {
    for (o, row) in out.iter_mut().zip(weights.chunks_exact(len.max(1))) {
        *o = row.iter().map(|&w| w as i32).sum();
    }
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

    /// `acc[p][c..c + 4]` (and `acc[p + 1]` when `two`) for four weight rows
    /// at `w`, `len` apart, over their first `vlen` values.
    ///
    /// # Safety
    /// AVX2 available; `pa`/`pb` point at `vlen` i16, `w` at four rows each
    /// readable to `vlen`.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn block_2x4(
        pa: *const i16,
        pb: *const i16,
        w: *const i8,
        len: usize,
        vlen: usize,
    ) -> ([__m256i; 4], [__m256i; 4]) {
        let body = vlen & !15;
        let mut a = [_mm256_setzero_si256(); 4];
        let mut b = [_mm256_setzero_si256(); 4];
        let mut l = 0;
        while l < body {
            // SAFETY: l + 16 <= len for every pointer offset below.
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
        (a, b)
    }

    /// [`block_2x4`] over segmented patches (see [`super::mac_rows_taps`]):
    /// segment `t` of each patch against `R` rows `cin` apart at
    /// `w + taps[t]`, all into the same accumulators.
    ///
    /// # Safety
    /// AVX2 available; `pa`/`pb` point at `taps.len() * cin` i16, each
    /// `w + taps[t]` at `R` rows of `cin` i8; `cin` a multiple of 16.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn taps_2xr<const R: usize>(
        pa: *const i16,
        pb: *const i16,
        w: *const i8,
        taps: &[usize],
        cin: usize,
    ) -> ([__m256i; R], [__m256i; R]) {
        let mut a = [_mm256_setzero_si256(); R];
        let mut b = [_mm256_setzero_si256(); R];
        for (t, &off) in taps.iter().enumerate() {
            let mut l = 0;
            while l < cin {
                // SAFETY: l + 16 <= cin inside segment t and inside each weight row.
                unsafe {
                    let xa = _mm256_loadu_si256(pa.add(t * cin + l) as *const __m256i);
                    let xb = _mm256_loadu_si256(pb.add(t * cin + l) as *const __m256i);
                    for j in 0..R {
                        let wv = load_w16(w.add(off + j * cin + l));
                        a[j] = _mm256_add_epi32(a[j], _mm256_madd_epi16(xa, wv));
                        b[j] = _mm256_add_epi32(b[j], _mm256_madd_epi16(xb, wv));
                    }
                }
                l += 16;
            }
        }
        (a, b)
    }

    /// [`super::mac_rows_taps`] on AVX2: channel blocks of four (then one)
    /// outermost, patches in pairs.
    ///
    /// # Safety
    /// AVX2 available; lengths as checked by `mac_rows_taps`; `cin` a
    /// multiple of 16.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn mac_rows_taps(
        patches: &[i16],
        np: usize,
        cin: usize,
        taps: &[usize],
        weights: &[i8],
        cout: usize,
        acc: &mut [i32],
    ) {
        let len = taps.len() * cin;
        let mut c = 0;
        while c < cout {
            let rows = if c + 4 <= cout { 4 } else { 1 };
            let w = weights[c * cin..].as_ptr();
            let mut p = 0;
            while p < np {
                let two = p + 1 < np;
                let pa = patches[p * len..].as_ptr();
                // With one patch left, run it twice and keep one result.
                let pb = if two {
                    patches[(p + 1) * len..].as_ptr()
                } else {
                    pa
                };
                let ps = if two { [p, p + 1] } else { [p, p] };
                if rows == 4 {
                    // SAFETY: four weight rows from c in every tap's block, patches p (+1) in range.
                    let (a, b) = unsafe { taps_2xr::<4>(pa, pb, w, taps, cin) };
                    for (v, q) in [a, b].iter().zip(ps) {
                        let mut r = [0i32; 4];
                        // SAFETY: r holds four i32.
                        unsafe { _mm_storeu_si128(r.as_mut_ptr() as *mut __m128i, hsum4(v)) };
                        acc[q * cout + c..q * cout + c + 4].copy_from_slice(&r);
                    }
                } else {
                    // SAFETY: weight row c in every tap's block, patches p (+1) in range.
                    let (a, b) = unsafe { taps_2xr::<1>(pa, pb, w, taps, cin) };
                    acc[ps[0] * cout + c] = hsum(a[0]);
                    acc[ps[1] * cout + c] = hsum(b[0]);
                }
                p += 2;
            }
            c += rows;
        }
    }

    /// One weight row against two patches.
    ///
    /// # Safety
    /// As [`block_2x4`], with one weight row.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn block_2x1(
        pa: *const i16,
        pb: *const i16,
        w: *const i8,
        vlen: usize,
    ) -> (__m256i, __m256i) {
        let body = vlen & !15;
        let mut a = _mm256_setzero_si256();
        let mut b = _mm256_setzero_si256();
        let mut l = 0;
        while l < body {
            // SAFETY: l + 16 <= len.
            unsafe {
                let wv = load_w16(w.add(l));
                a = _mm256_add_epi32(
                    a,
                    _mm256_madd_epi16(_mm256_loadu_si256(pa.add(l) as *const __m256i), wv),
                );
                b = _mm256_add_epi32(
                    b,
                    _mm256_madd_epi16(_mm256_loadu_si256(pb.add(l) as *const __m256i), wv),
                );
            }
            l += 16;
        }
        (a, b)
    }

    /// [`super::gather`] 16 at a time; the last 16 overlap the ones before
    /// (the same values written twice).
    ///
    /// # Safety
    /// AVX2 available; `src` and `dst` hold the same number, at least 16.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn gather(src: &[i8], zp: i32, dst: &mut [i16]) {
        let n = src.len();
        let zv = _mm256_set1_epi16(zp as i16);
        let mut i = 0;
        loop {
            let at = i.min(n - 16);
            // SAFETY: at + 16 <= n for both slices.
            unsafe {
                let x =
                    _mm256_cvtepi8_epi16(_mm_loadu_si128(src.as_ptr().add(at) as *const __m128i));
                let d = _mm256_sub_epi16(x, zv);
                _mm256_storeu_si256(dst.as_mut_ptr().add(at) as *mut __m256i, d);
            }
            if at + 16 >= n {
                break;
            }
            i += 16;
        }
    }

    /// Four accumulators' horizontal sums in one vector.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(super) fn hsum4(a: &[__m256i; 4]) -> __m128i {
        let s = _mm256_hadd_epi32(_mm256_hadd_epi32(a[0], a[1]), _mm256_hadd_epi32(a[2], a[3]));
        _mm_add_epi32(_mm256_castsi256_si128(s), _mm256_extracti128_si256(s, 1))
    }

    /// [`super::weight_sums`]: `sum (w ^ 0x80)` as bytes by `vpsadbw`, 32 at
    /// a time, less `128 len`; exact.
    ///
    /// # Safety
    /// AVX2 available.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn weight_sums(weights: &[i8], len: usize, out: &mut [i32]) {
        let body = len & !31;
        let flip = _mm256_set1_epi8(-128);
        for (o, row) in out.iter_mut().zip(weights.chunks_exact(len.max(1))) {
            let mut s = _mm256_setzero_si256();
            for chunk in row[..body].chunks_exact(32) {
                // SAFETY: the chunk holds 32 bytes.
                let v = unsafe { _mm256_loadu_si256(chunk.as_ptr() as *const __m256i) };
                let u = _mm256_xor_si256(v, flip);
                s = _mm256_add_epi64(s, _mm256_sad_epu8(u, _mm256_setzero_si256()));
            }
            let s = _mm_add_epi64(_mm256_castsi256_si128(s), _mm256_extracti128_si256(s, 1));
            let total = _mm_cvtsi128_si64(s) + _mm_extract_epi64(s, 1);
            let tail: i32 = row[body..].iter().map(|&w| w as i32).sum();
            *o = (total - 128 * body as i64) as i32 + tail;
        }
    }

    /// Channel blocks of four outermost so their weights stay in L1 while
    /// every pair of patches passes over them. Patch `p` is at
    /// `patches[p * stride..]`; where `stride` is a multiple of 16 and each
    /// patch is zero from `len` to `stride`, the vector loop runs over the
    /// padding (zeros add nothing, whatever weights they meet) and only the
    /// last weight rows, which must not be read past the end, keep a scalar
    /// tail.
    ///
    /// # Safety
    /// AVX2 must be available; slice lengths as checked by `mac_rows`.
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn mac_rows(
        patches: &[i16],
        np: usize,
        len: usize,
        stride: usize,
        weights: &[i8],
        cout: usize,
        acc: &mut [i32],
    ) {
        let padded = stride.is_multiple_of(16) && stride >= len;
        let mut c = 0;
        while c < cout {
            let four = c + 4 <= cout;
            let n = if four { 4 } else { 1 };
            // Over-reading the weights by the padding stays inside them?
            let vlen = if padded && (c + n - 1) * len + stride <= weights.len() {
                stride
            } else {
                len & !15
            };
            let tail = |p: usize, c: usize| {
                if vlen >= len {
                    return 0;
                }
                super::dot_scalar(
                    &patches[p * stride + vlen..p * stride + len],
                    &weights[c * len + vlen..(c + 1) * len],
                )
            };
            let w = weights[c * len..].as_ptr();
            let mut p = 0;
            while p < np {
                let two = p + 1 < np;
                let pa = patches[p * stride..].as_ptr();
                // With one patch left, run it twice and keep one result.
                let pb = if two {
                    patches[(p + 1) * stride..].as_ptr()
                } else {
                    pa
                };
                if four {
                    // SAFETY: 4 weight rows from c (read to vlen), patches p and p (+1) in range.
                    let (a, b) = unsafe { block_2x4(pa, pb, w, len, vlen) };
                    let mut put = |v: &[__m256i; 4], p: usize| {
                        let out = &mut acc[p * cout + c..p * cout + c + 4];
                        // SAFETY: out holds four i32.
                        unsafe { _mm_storeu_si128(out.as_mut_ptr() as *mut __m128i, hsum4(v)) };
                        if vlen < len {
                            for (j, x) in out.iter_mut().enumerate() {
                                *x = x.wrapping_add(tail(p, c + j));
                            }
                        }
                    };
                    put(&a, p);
                    if two {
                        put(&b, p + 1);
                    }
                } else {
                    // SAFETY: weight row c (read to vlen), patches in range.
                    let (a, b) = unsafe { block_2x1(pa, pb, w, vlen) };
                    acc[p * cout + c] = hsum(a).wrapping_add(tail(p, c));
                    if two {
                        acc[(p + 1) * cout + c] = hsum(b).wrapping_add(tail(p + 1, c));
                    }
                }
                p += 2;
            }
            c += if four { 4 } else { 1 };
        }
    }
}

/// The VNNI kernels, instantiated for the VEX (AVX-VNNI) and EVEX
/// (AVX512-VNNI + VL, 256-bit) encodings of the same `vpdpbusd`.
/// `$wide`: the encoding has 32 vector registers (EVEX), enough for a tile
/// of four patches by four weight rows (16 accumulators).
macro_rules! vnni_module {
    ($name:ident, $feat:literal, $dp:ident, $wide:literal) => {
        #[cfg(target_arch = "x86_64")]
        mod $name {
            use super::avx2::hsum4;
            use core::arch::x86_64::*;

            /// # Safety
            /// AVX2 and AVX-VNNI available; `pa`, `pb` at `vlen` bytes; `w` at four
            /// rows `len` apart, each readable to `vlen`.
            #[inline]
            #[target_feature(enable = $feat)]
            unsafe fn block_2x4(
                pa: *const u8,
                pb: *const u8,
                w: *const i8,
                len: usize,
                vlen: usize,
            ) -> ([__m256i; 4], [__m256i; 4]) {
                let body = vlen & !31;
                let mut a = [_mm256_setzero_si256(); 4];
                let mut b = [_mm256_setzero_si256(); 4];
                let mut l = 0;
                while l < body {
                    // SAFETY: l + 32 <= len for every offset below.
                    unsafe {
                        let xa = _mm256_loadu_si256(pa.add(l) as *const __m256i);
                        let xb = _mm256_loadu_si256(pb.add(l) as *const __m256i);
                        for j in 0..4 {
                            let wv = _mm256_loadu_si256(w.add(j * len + l) as *const __m256i);
                            a[j] = $dp(a[j], xa, wv);
                            b[j] = $dp(b[j], xb, wv);
                        }
                    }
                    l += 32;
                }
                (a, b)
            }

            /// Four patches against four weight rows: each weight load
            /// feeds four dot products instead of two.
            ///
            /// # Safety
            /// As [`block_2x4`] with four patches.
            #[inline]
            #[target_feature(enable = $feat)]
            unsafe fn block_4x4(
                ps: [*const u8; 4],
                w: *const i8,
                len: usize,
                vlen: usize,
            ) -> [[__m256i; 4]; 4] {
                let body = vlen & !31;
                let mut acc = [[_mm256_setzero_si256(); 4]; 4];
                let mut l = 0;
                while l < body {
                    // SAFETY: l + 32 <= vlen for every offset below.
                    unsafe {
                        let mut x = [_mm256_setzero_si256(); 4];
                        for i in 0..4 {
                            x[i] = _mm256_loadu_si256(ps[i].add(l) as *const __m256i);
                        }
                        for j in 0..4 {
                            let wv = _mm256_loadu_si256(w.add(j * len + l) as *const __m256i);
                            for i in 0..4 {
                                acc[i][j] = $dp(acc[i][j], x[i], wv);
                            }
                        }
                    }
                    l += 32;
                }
                acc
            }

            /// # Safety
            /// As [`block_2x4`] with one weight row.
            #[inline]
            #[target_feature(enable = $feat)]
            unsafe fn block_2x1(
                pa: *const u8,
                pb: *const u8,
                w: *const i8,
                vlen: usize,
            ) -> (__m256i, __m256i) {
                let body = vlen & !31;
                let mut a = _mm256_setzero_si256();
                let mut b = _mm256_setzero_si256();
                let mut l = 0;
                while l < body {
                    // SAFETY: l + 32 <= len.
                    unsafe {
                        let wv = _mm256_loadu_si256(w.add(l) as *const __m256i);
                        a = $dp(a, _mm256_loadu_si256(pa.add(l) as *const __m256i), wv);
                        b = $dp(b, _mm256_loadu_si256(pb.add(l) as *const __m256i), wv);
                    }
                    l += 32;
                }
                (a, b)
            }

            #[inline]
            #[target_feature(enable = "avx2")]
            fn hsum(v: __m256i) -> i32 {
                let s = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256(v, 1));
                let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b01_00_11_10));
                let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b10_11_00_01));
                _mm_cvtsi128_si32(s)
            }

            /// `sum (x + 128) w - (in_zp + 128) sum w` equals `sum (x - in_zp) w` exactly.
            ///
            /// # Safety
            /// AVX2 and AVX-VNNI available; lengths as checked by `mac_rows`.
            #[target_feature(enable = $feat)]
            #[allow(clippy::too_many_arguments)]
            pub(super) unsafe fn mac_rows(
                patches: &mut [i16],
                np: usize,
                len: usize,
                in_zp: i32,
                weights: &[i8],
                wsum: &[i32],
                cout: usize,
                acc: &mut [i32],
            ) {
                let off = in_zp + 128;
                // Narrow in place, front to back: byte j is written after i16 j (bytes 2j, 2j + 1) was read.
                let n = np * len;
                let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut patches[..n]);
                let body = n & !31;
                let offv = _mm256_set1_epi16(off as i16);
                let mut j = 0;
                while j < body {
                    // SAFETY: reads bytes [2j, 2j + 64) and writes [j, j + 32), both inside
                    // the 2n bytes; the write ends before any byte a later iteration reads.
                    unsafe {
                        let p = bytes.as_mut_ptr();
                        let lo = _mm256_add_epi16(
                            _mm256_loadu_si256(p.add(2 * j) as *const __m256i),
                            offv,
                        );
                        let hi = _mm256_add_epi16(
                            _mm256_loadu_si256(p.add(2 * j + 32) as *const __m256i),
                            offv,
                        );
                        // packus works per 128-bit lane; restore element order.
                        let packed =
                            _mm256_permute4x64_epi64(_mm256_packus_epi16(lo, hi), 0b11_01_10_00);
                        _mm256_storeu_si256(p.add(j) as *mut __m256i, packed);
                    }
                    j += 32;
                }
                for j in body..n {
                    let v = i16::from_le_bytes([bytes[2 * j], bytes[2 * j + 1]]) as i32;
                    bytes[j] = (v + off) as u8;
                }
                // SAFETY: as this function's.
                unsafe {
                    mac_rows_bytes(&bytes[..n], np, len, len, in_zp, weights, wsum, cout, acc)
                }
            }

            /// The kernel on u8 patches `x + 128` at `u[p * stride..]`. Where
            /// `stride` is a multiple of 32 of at least `len` and each patch's
            /// bytes from `len` to `stride` are 0, the vector loop runs over the
            /// padding (zero bytes add nothing, whatever weights they meet) and
            /// the scalar tail only for the last weight rows, which must not be
            /// read past the end.
            ///
            /// # Safety
            /// AVX2 and the VNNI encoding available; `u` holds `np` patches of
            /// `stride >= len`, `weights` `cout * len`, `wsum` and `acc` as `mac_rows`.
            #[target_feature(enable = $feat)]
            #[allow(clippy::too_many_arguments)]
            pub(super) unsafe fn mac_rows_bytes(
                u: &[u8],
                np: usize,
                len: usize,
                stride: usize,
                in_zp: i32,
                weights: &[i8],
                wsum: &[i32],
                cout: usize,
                acc: &mut [i32],
            ) {
                let off = in_zp + 128;
                let padded = stride.is_multiple_of(32) && stride >= len;
                let mut c = 0;
                while c < cout {
                    let four = c + 4 <= cout;
                    let n = if four { 4 } else { 1 };
                    // Over-reading the weights by the padding stays inside them?
                    let vlen = if padded && (c + n - 1) * len + stride <= weights.len() {
                        stride
                    } else {
                        len & !31
                    };
                    let tail = |p: usize, c: usize| -> i32 {
                        if vlen >= len {
                            return 0;
                        }
                        u[p * stride + vlen..p * stride + len]
                            .iter()
                            .zip(&weights[c * len + vlen..(c + 1) * len])
                            .fold(0i32, |s, (&x, &w)| s.wrapping_add(x as i32 * w as i32))
                    };
                    let mut corr = [0i32; 4];
                    for (j, k) in corr.iter_mut().enumerate().take(n) {
                        *k = off.wrapping_mul(wsum[c + j]);
                    }
                    // SAFETY: corr holds four i32.
                    let corrv = unsafe { _mm_loadu_si128(corr.as_ptr() as *const __m128i) };
                    let w = weights[c * len..].as_ptr();
                    let mut p = 0;
                    while $wide && four && p + 4 <= np {
                        let ps = [0, 1, 2, 3].map(|i| u[(p + i) * stride..].as_ptr());
                        // SAFETY: four weight rows from c (read to vlen) and patches p..p + 4 in range.
                        let tile = unsafe { block_4x4(ps, w, len, vlen) };
                        for (i, v) in tile.iter().enumerate() {
                            let mut r = [0i32; 4];
                            let s = _mm_sub_epi32(hsum4(v), corrv);
                            // SAFETY: r holds four i32.
                            unsafe { _mm_storeu_si128(r.as_mut_ptr() as *mut __m128i, s) };
                            for (j, &x) in r.iter().enumerate() {
                                acc[(p + i) * cout + c + j] = x.wrapping_add(tail(p + i, c + j));
                            }
                        }
                        p += 4;
                    }
                    while p < np {
                        let two = p + 1 < np;
                        let pa = u[p * stride..].as_ptr();
                        let pb = if two {
                            u[(p + 1) * stride..].as_ptr()
                        } else {
                            pa
                        };
                        if four {
                            // SAFETY: four weight rows from c (read to vlen) and patches p (+1) in range.
                            let (a, b) = unsafe { block_2x4(pa, pb, w, len, vlen) };
                            let mut put = |v: &[__m256i; 4], p: usize| {
                                let mut r = [0i32; 4];
                                let s = _mm_sub_epi32(hsum4(v), corrv);
                                // SAFETY: r holds four i32.
                                unsafe { _mm_storeu_si128(r.as_mut_ptr() as *mut __m128i, s) };
                                for (j, &x) in r.iter().enumerate() {
                                    acc[p * cout + c + j] = x.wrapping_add(tail(p, c + j));
                                }
                            };
                            put(&a, p);
                            if two {
                                put(&b, p + 1);
                            }
                        } else {
                            // SAFETY: weight row c (read to vlen) and patches in range.
                            let (a, b) = unsafe { block_2x1(pa, pb, w, vlen) };
                            let fix = |v: __m256i, p: usize| {
                                hsum(v).wrapping_add(tail(p, c)).wrapping_sub(corr[0])
                            };
                            acc[p * cout + c] = fix(a, p);
                            if two {
                                acc[(p + 1) * cout + c] = fix(b, p + 1);
                            }
                        }
                        p += 2;
                    }
                    c += n;
                }
            }
        }
    };
}

vnni_module!(vnni, "avx2,avxvnni", _mm256_dpbusd_avx_epi32, false);
vnni_module!(
    vnni512,
    "avx2,avx512vnni,avx512vl",
    _mm256_dpbusd_epi32,
    true
);

#[cfg(all(target_arch = "arm", feature = "dsp"))]
mod dsp {
    use core::arch::asm;

    #[inline(always)]
    fn smlad(mut acc: i32, a: u32, b: u32) -> i32 {
        // SAFETY: pure register arithmetic; SMLAD exists on Armv7E-M (DSP).
        // The accumulator is tied in and out so no copies are needed.
        unsafe {
            asm!("smlad {c}, {a}, {b}, {c}", c = inout(reg) acc, a = in(reg) a, b = in(reg) b,
                 options(pure, nomem, nostack));
        }
        acc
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

    /// Sign-extend bytes 1 and 3 of `x` into two halfwords (the rotate is free).
    #[inline(always)]
    fn sxtb16_ror8(x: u32) -> u32 {
        let out: u32;
        // SAFETY: pure register arithmetic.
        unsafe {
            asm!("sxtb16 {o}, {x}, ror #8", o = lateout(reg) out, x = in(reg) x, options(pure, nomem, nostack));
        }
        out
    }

    /// A 32-bit load at any alignment (Armv7E-M LDR allows unaligned words).
    ///
    /// # Safety
    /// `p .. p + 4` must be readable.
    #[inline(always)]
    unsafe fn ld32<T>(p: *const T) -> u32 {
        // SAFETY: per the caller.
        unsafe { core::ptr::read_unaligned(p as *const u32) }
    }

    /// One patch row against one weight row: reordered body, natural tail.
    ///
    /// # Safety
    /// `p` and `w` hold at least `len` elements; the body quads of `p` are reordered.
    #[inline(always)]
    unsafe fn dot1(p: *const i16, w: *const i8, len: usize) -> i32 {
        let body = len & !3;
        let mut acc = 0i32;
        let mut l = 0;
        while l < body {
            // SAFETY: l + 4 <= body <= len.
            unsafe {
                let x = (ld32(p.add(l)), ld32(p.add(l + 2)));
                let wv = ld32(w.add(l));
                acc = smlad(acc, x.0, sxtb16(wv));
                acc = smlad(acc, x.1, sxtb16_ror8(wv));
            }
            l += 4;
        }
        // SAFETY: the tail lies within both rows.
        let (pt, wt) = unsafe {
            (
                core::slice::from_raw_parts(p.add(body), len - body),
                core::slice::from_raw_parts(w.add(body), len - body),
            )
        };
        acc.wrapping_add(super::dot_scalar(pt, wt))
    }

    /// One reordered weight word, loaded and sign-extended: `wv` pairs with
    /// a patch word's halfwords 0 and 2, `w13` with 1 and 3.
    macro_rules! weight_word {
        () => {
            "ldr {wv}, [{w}], #4\nsxtb16 {w13}, {wv}, ror #8\nsxtb16 {wv}, {wv}\n"
        };
    }

    /// A patch row's two words against the weight word into accumulator `acc`.
    macro_rules! row_quad {
        ($acc:literal, $p:literal) => {
            concat!(
                "ldr {x}, [{",
                $p,
                "}], #4\n",
                "smlad {",
                $acc,
                "}, {x}, {wv}, {",
                $acc,
                "}\n",
                "ldr {x}, [{",
                $p,
                "}], #4\n",
                "smlad {",
                $acc,
                "}, {x}, {w13}, {",
                $acc,
                "}\n",
            )
        };
    }

    /// The last odd quad of a tile's row `p` against weight word `wv`.
    ///
    /// # Safety
    /// `p .. p + 4` i16 must be readable.
    #[inline(always)]
    unsafe fn odd_quad(acc: i32, p: *const i16, wv: u32) -> i32 {
        // SAFETY: per the caller.
        unsafe {
            smlad(
                smlad(acc, ld32(p), sxtb16(wv)),
                ld32(p.add(2)),
                sxtb16_ror8(wv),
            )
        }
    }

    /// Two patch rows against one weight row over `quads` reordered quads:
    /// each weight word is loaded and sign-extended once for both patches.
    /// Hand-scheduled because LLVM spills the accumulators of this loop to
    /// the stack: 24 instructions per 16 MACs in the unrolled body.
    ///
    /// # Safety
    /// `pa`, `pb` hold `4 * quads` i16 and `w` `4 * quads` i8, readable.
    #[inline(always)]
    unsafe fn dot2x1(pa: *const i16, pb: *const i16, w: *const i8, quads: usize) -> (i32, i32) {
        let (mut a, mut b) = (0i32, 0i32);
        let (mut pa, mut pb, mut w) = (pa, pb, w);
        let pairs = quads / 2;
        if pairs > 0 {
            // SAFETY: reads 2 * pairs quads from each row, within the caller's bounds.
            unsafe {
                asm!(
                    concat!(
                        "2:\n",
                        weight_word!(), row_quad!("a", "pa"), row_quad!("b", "pb"),
                        weight_word!(), row_quad!("a", "pa"), row_quad!("b", "pb"),
                        "subs {n}, {n}, #1\nbne 2b",
                    ),
                    a = inout(reg) a,
                    b = inout(reg) b,
                    pa = inout(reg) pa,
                    pb = inout(reg) pb,
                    w = inout(reg) w,
                    n = inout(reg) pairs => _,
                    wv = out(reg) _,
                    w13 = out(reg) _,
                    x = out(reg) _,
                    options(nostack, readonly),
                );
            }
        }
        if quads % 2 == 1 {
            // SAFETY: the last quad lies within the rows.
            unsafe {
                let wv = ld32(w);
                (a, b) = (odd_quad(a, pa, wv), odd_quad(b, pb, wv));
            }
        }
        (a, b)
    }

    /// Three patch rows against one weight row over `quads` reordered
    /// quads: 32 instructions per 24 MACs in the unrolled body (the widest
    /// tile the registers Rust's `asm!` leaves on Thumb hold: three
    /// accumulators, three row pointers, the weight pointer, the count and
    /// three temporaries).
    ///
    /// # Safety
    /// `pa`, `pb`, `pc` hold `4 * quads` i16 and `w` `4 * quads` i8, readable.
    #[inline(always)]
    unsafe fn dot3x1([pa, pb, pc]: [*const i16; 3], w: *const i8, quads: usize) -> [i32; 3] {
        let (mut a, mut b, mut c) = (0i32, 0i32, 0i32);
        let (mut pa, mut pb, mut pc, mut w) = (pa, pb, pc, w);
        let pairs = quads / 2;
        if pairs > 0 {
            // SAFETY: reads 2 * pairs quads from each row, within the caller's bounds.
            unsafe {
                asm!(
                    concat!(
                        "2:\n",
                        weight_word!(), row_quad!("a", "pa"), row_quad!("b", "pb"), row_quad!("c", "pc"),
                        weight_word!(), row_quad!("a", "pa"), row_quad!("b", "pb"), row_quad!("c", "pc"),
                        "subs {n}, {n}, #1\nbne 2b",
                    ),
                    a = inout(reg) a,
                    b = inout(reg) b,
                    c = inout(reg) c,
                    pa = inout(reg) pa,
                    pb = inout(reg) pb,
                    pc = inout(reg) pc,
                    w = inout(reg) w,
                    n = inout(reg) pairs => _,
                    wv = out(reg) _,
                    w13 = out(reg) _,
                    x = out(reg) _,
                    options(nostack, readonly),
                );
            }
        }
        if quads % 2 == 1 {
            // SAFETY: the last quad lies within the rows.
            unsafe {
                let wv = ld32(w);
                [a, b, c] = [
                    odd_quad(a, pa, wv),
                    odd_quad(b, pb, wv),
                    odd_quad(c, pc, wv),
                ];
            }
        }
        [a, b, c]
    }

    /// Reorders each whole quad (x0 x1 x2 x3) -> (x0 x2 x1 x3) so one word
    /// load pairs with `sxtb16` of a weight word (bytes 0, 2) and the other
    /// with its ror-8 twin (bytes 1, 3). Once per patch, used by every channel.
    pub(super) fn to_layout(patches: &mut [i16], np: usize, len: usize) {
        let body = len & !3;
        for row in patches[..np * len].chunks_exact_mut(len) {
            for q in row[..body].chunks_exact_mut(4) {
                q.swap(1, 2);
            }
        }
    }

    #[inline(always)]
    fn ssub16(a: u32, b: u32) -> u32 {
        let out: u32;
        // SAFETY: pure register arithmetic.
        unsafe {
            asm!("ssub16 {o}, {a}, {b}", o = lateout(reg) out, a = in(reg) a, b = in(reg) b,
                 options(pure, nomem, nostack));
        }
        out
    }

    /// `src - zp` into `dst` in the reordered layout, four bytes at a time
    /// (`src.len()` is a multiple of 4 and equals `dst.len()`).
    pub(super) fn gather(src: &[i8], zp: i32, dst: &mut [i16]) {
        let z = zp as i16 as u16 as u32;
        let zz = z | (z << 16);
        for (s, d) in src.chunks_exact(4).zip(dst.chunks_exact_mut(4)) {
            // SAFETY: both chunks hold exactly 4 elements.
            unsafe {
                let w = ld32(s.as_ptr());
                let p = d.as_mut_ptr() as *mut u32;
                core::ptr::write_unaligned(p, ssub16(sxtb16(w), zz));
                core::ptr::write_unaligned(p.add(1), ssub16(sxtb16_ror8(w), zz));
            }
        }
    }

    /// Patches in the reordered layout ([`to_layout`]); the caller
    /// ([`super::mac_rows`]) checked every length.
    pub(super) fn mac_rows(
        patches: &[i16],
        np: usize,
        len: usize,
        weights: &[i8],
        cout: usize,
        acc: &mut [i32],
    ) {
        let body = len & !3;
        let (pp, wp) = (patches.as_ptr(), weights.as_ptr());
        let tail = len - body;
        let mut p = 0;
        while p + 2 < np {
            for c in 0..cout {
                // SAFETY: rows p .. p + 3 < np and c < cout, each `len` long,
                // lie within `patches` and `weights` (checked by the caller).
                unsafe {
                    let rows = [
                        pp.add(p * len),
                        pp.add((p + 1) * len),
                        pp.add((p + 2) * len),
                    ];
                    let w = wp.add(c * len);
                    let mut d = dot3x1(rows, w, body / 4);
                    if tail > 0 {
                        let wt = core::slice::from_raw_parts(w.add(body), tail);
                        for (d, r) in d.iter_mut().zip(rows) {
                            let pt = core::slice::from_raw_parts(r.add(body), tail);
                            *d = d.wrapping_add(super::dot_scalar(pt, wt));
                        }
                    }
                    for (k, d) in d.into_iter().enumerate() {
                        acc[(p + k) * cout + c] = d;
                    }
                }
            }
            p += 3;
        }
        while p + 1 < np {
            for c in 0..cout {
                // SAFETY: rows p, p + 1 < np and c < cout, each `len` long, lie
                // within `patches` and `weights` (checked by the caller).
                unsafe {
                    let (pa, pb, w) = (pp.add(p * len), pp.add((p + 1) * len), wp.add(c * len));
                    let (mut x, mut y) = dot2x1(pa, pb, w, body / 4);
                    if tail > 0 {
                        let wt = core::slice::from_raw_parts(w.add(body), tail);
                        x = x.wrapping_add(super::dot_scalar(
                            core::slice::from_raw_parts(pa.add(body), tail),
                            wt,
                        ));
                        y = y.wrapping_add(super::dot_scalar(
                            core::slice::from_raw_parts(pb.add(body), tail),
                            wt,
                        ));
                    }
                    acc[p * cout + c] = x;
                    acc[(p + 1) * cout + c] = y;
                }
            }
            p += 2;
        }
        if p < np {
            for c in 0..cout {
                // SAFETY: as above, for the last row.
                acc[p * cout + c] = unsafe { dot1(pp.add(p * len), wp.add(c * len), len) };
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
        fn fast_path_equals_scalar(len in 1usize..140, cout in 1usize..11, np in 1usize..8, seed in any::<u64>()) {
            let mut rng = crate::nn::testutil::Lcg(seed);
            let zp = rng.range(-128, 127) as i32;
            // Patches as kernels make them: x - zp for int8 x, or 0 (padding).
            let patches: Vec<i16> = (0..np * len)
                .map(|_| if rng.range(0, 9) == 0 { 0 } else { (rng.range(-128, 127) as i32 - zp) as i16 })
                .collect();
            let w: Vec<i8> = (0..cout * len).map(|_| rng.range(-127, 127) as i8).collect();
            let mut ws = std::vec![0; cout];
            weight_sums(&w, len, &mut ws);
            let mut want = std::vec![0; np * cout];
            mac_rows(Isa::Scalar, &mut patches.clone(), np, len, zp, &w, &ws, cout, &mut want).unwrap();
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut got = std::vec![0; np * cout];
                mac_rows(isa, &mut patches.clone(), np, len, zp, &w, &ws, cout, &mut got).unwrap();
                prop_assert_eq!(&got, &want, "{:?}", isa);
            }
        }
    }

    proptest! {
        #[test]
        fn strided_patches_equal_scalar(len in 1usize..140, cout in 1usize..11, np in 1usize..8, seed in any::<u64>()) {
            let mut rng = crate::nn::testutil::Lcg(seed);
            let zp = rng.range(-128, 127) as i32;
            let patches: Vec<i16> = (0..np * len).map(|_| (rng.range(-128, 127) as i32 - zp) as i16).collect();
            let w: Vec<i8> = (0..cout * len).map(|_| rng.range(-127, 127) as i8).collect();
            let ws = std::vec![0; cout];
            let mut want = std::vec![0; np * cout];
            mac_rows(Isa::Scalar, &mut patches.clone(), np, len, zp, &w, &ws, cout, &mut want).unwrap();
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let stride = wide_patch_stride(isa, len);
                let mut padded = std::vec![0i16; np * stride];
                for (p, row) in patches.chunks_exact(len).enumerate() {
                    padded[p * stride..p * stride + len].copy_from_slice(row);
                }
                let mut got = std::vec![0; np * cout];
                mac_rows_strided(isa, &mut padded, np, len, stride, zp, &w, &ws, cout, &mut got).unwrap();
                prop_assert_eq!(&got, &want, "{:?} stride {}", isa, stride);
            }
        }

        #[test]
        fn tap_patches_equal_their_segments_dots(cin16 in 1usize..4, taps in 1usize..5, cout in 1usize..11, np in 1usize..8, seed in any::<u64>()) {
            let (cin, mut rng) = (16 * cin16, crate::nn::testutil::Lcg(seed));
            // Each tap's block of cout rows somewhere in a weight tensor of 6 blocks.
            let w: Vec<i8> = (0..6 * cout * cin).map(|_| rng.range(-127, 127) as i8).collect();
            let offs: Vec<usize> = (0..taps).map(|_| rng.range(0, 5) as usize * cout * cin).collect();
            let patches: Vec<i16> = (0..np * taps * cin).map(|_| rng.range(-255, 255) as i16).collect();
            let mut want = std::vec![0i32; np * cout];
            for p in 0..np {
                for c in 0..cout {
                    for (t, &o) in offs.iter().enumerate() {
                        let x = &patches[(p * taps + t) * cin..][..cin];
                        want[p * cout + c] += dot_scalar(x, &w[o + c * cin..][..cin]);
                    }
                }
            }
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut got = std::vec![0; np * cout];
                mac_rows_taps(isa, &patches, np, cin, &offs, &w, cout, &mut got).unwrap();
                prop_assert_eq!(&got, &want, "{:?}", isa);
            }
        }

        #[test]
        fn gather_equals_the_scalar_widening(n in 0usize..70, zp in -128i32..128, seed in any::<u64>()) {
            let mut rng = crate::nn::testutil::Lcg(seed);
            let src: Vec<i8> = (0..n).map(|_| rng.range(-128, 127) as i8).collect();
            let want: Vec<i16> = src.iter().map(|&x| (x as i32 - zp) as i16).collect();
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut got = std::vec![0i16; n];
                gather(isa, &src, zp, &mut got);
                prop_assert_eq!(&got, &want, "{:?}", isa);
            }
        }
    }

    proptest! {
        #[test]
        fn byte_patches_equal_scalar(len in 1usize..140, cout in 1usize..11, np in 1usize..8, padded in any::<bool>(), seed in any::<u64>()) {
            let mut rng = crate::nn::testutil::Lcg(seed);
            let zp = rng.range(-128, 127) as i32;
            let x: Vec<i8> = (0..np * len).map(|_| rng.range(-128, 127) as i8).collect();
            let w: Vec<i8> = (0..cout * len).map(|_| rng.range(-127, 127) as i8).collect();
            let mut ws = std::vec![0; cout];
            weight_sums(&w, len, &mut ws);
            let mut patches: Vec<i16> = x.iter().map(|&v| (v as i32 - zp) as i16).collect();
            let mut want = std::vec![0; np * cout];
            mac_rows(Isa::Scalar, &mut patches, np, len, zp, &w, &ws, cout, &mut want).unwrap();
            let stride = if padded { byte_patch_stride(len) } else { len };
            let mut bytes = std::vec![0u8; np * stride];
            for (p, row) in x.chunks_exact(len).enumerate() {
                for (d, &v) in bytes[p * stride..].iter_mut().zip(row) {
                    *d = v as u8 ^ 0x80;
                }
            }
            for isa in Isa::ALL.into_iter().filter(|&i| takes_byte_patches(i)) {
                let mut got = std::vec![0; np * cout];
                mac_rows_bytes(isa, &bytes, np, len, stride, zp, &w, &ws, cout, &mut got).unwrap();
                prop_assert_eq!(&got, &want, "{:?}", isa);
            }
            let mut acc = std::vec![0; np * cout];
            prop_assert_eq!(
                mac_rows_bytes(Isa::Scalar, &bytes, np, len, stride, zp, &w, &ws, cout, &mut acc),
                Err(NnError::Param)
            );
        }
    }

    proptest! {
        #[test]
        fn weight_sums_equal_the_reference(len in 1usize..200, rows in 1usize..6, seed in any::<u64>()) {
            let mut rng = crate::nn::testutil::Lcg(seed);
            let w: Vec<i8> = (0..rows * len).map(|_| rng.range(-128, 127) as i8).collect();
            let (mut got, mut want) = (std::vec![0; rows], std::vec![0; rows]);
            weight_sums(&w, len, &mut got);
            weight_sums_scalar(&w, len, &mut want);
            prop_assert_eq!(got, want);
        }
    }

    #[test]
    fn extreme_values_do_not_overflow_differently() {
        let len = 4096;
        // x = -128 with zero point 127: every patch value is -255.
        let patches = std::vec![-255i16; 2 * len];
        let w = std::vec![-128i8; 8 * len];
        let mut ws = std::vec![0; 8];
        weight_sums(&w, len, &mut ws);
        let mut a = std::vec![0; 16];
        mac_rows(
            Isa::Scalar,
            &mut patches.clone(),
            2,
            len,
            127,
            &w,
            &ws,
            8,
            &mut a,
        )
        .unwrap();
        assert_eq!(a[0], 255 * 128 * len as i32);
        for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
            let mut b = std::vec![0; 16];
            mac_rows(isa, &mut patches.clone(), 2, len, 127, &w, &ws, 8, &mut b).unwrap();
            assert_eq!(a, b, "{isa:?}");
        }
    }

    #[test]
    fn rejects_bad_lengths() {
        let mut acc = [0; 2];
        assert_eq!(
            mac_rows(
                Isa::Scalar,
                &mut [1; 3],
                1,
                4,
                0,
                &[1; 8],
                &[0; 2],
                2,
                &mut acc
            ),
            Err(NnError::BufferSize)
        );
        assert_eq!(
            mac_rows(
                Isa::Scalar,
                &mut [1; 4],
                0,
                4,
                0,
                &[1; 8],
                &[0; 2],
                2,
                &mut acc
            ),
            Err(NnError::Param)
        );
    }
}
