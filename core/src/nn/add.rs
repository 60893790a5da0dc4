//! Element-wise addition of two int8 tensors with different scales (residual
//! connections), with a fused activation. TFLite's rule: both inputs are
//! shifted left by `left_shift` bits, rescaled to a common scale, added, and
//! the sum rescaled to the output.

use super::dot::Isa;
use super::{Act, NnError, check_len};
use crate::fixed::{Multiplier, is_narrow, requantize, requantize_narrow};

/// Parameters of an addition.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AddArgs {
    /// Zero point of `a`.
    pub a_zp: i32,
    /// Zero point of `b`.
    pub b_zp: i32,
    /// Zero point of the output.
    pub out_zp: i32,
    /// `s_a / (2 max(s_a, s_b))`.
    pub a_mult: Multiplier,
    /// `s_b / (2 max(s_a, s_b))`.
    pub b_mult: Multiplier,
    /// `2 max(s_a, s_b) / (2^left_shift s_out)`.
    pub out_mult: Multiplier,
    /// Headroom bits (TFLite uses 20 for int8).
    pub left_shift: u8,
    /// Fused activation.
    pub act: Act,
}

impl AddArgs {
    /// Multipliers for input scales `s_a`, `s_b` and output scale `s_out`.
    pub fn from_scales(
        s_a: f32,
        a_zp: i32,
        s_b: f32,
        b_zp: i32,
        s_out: f32,
        out_zp: i32,
        act: Act,
    ) -> Option<Self> {
        let left_shift = 20u8;
        let twice_max = 2.0 * (s_a.max(s_b) as f64);
        Some(Self {
            a_zp,
            b_zp,
            out_zp,
            a_mult: Multiplier::from_f64(s_a as f64 / twice_max)?,
            b_mult: Multiplier::from_f64(s_b as f64 / twice_max)?,
            out_mult: Multiplier::from_f64(
                twice_max / ((1u64 << left_shift) as f64 * s_out as f64),
            )?,
            left_shift,
            act,
        })
    }

    /// Whether every field is in the range the kernel handles.
    pub fn is_valid(&self) -> bool {
        self.a_mult.is_valid()
            && self.b_mult.is_valid()
            && self.out_mult.is_valid()
            && self.left_shift <= 22
            && self.act.is_valid()
            && [self.a_zp, self.b_zp, self.out_zp]
                .iter()
                .all(|z| (-128..=127).contains(z))
    }
}

/// `out = a + b` element-wise.
/// `isa` picks the vector path (exact: the same bytes as [`Isa::Scalar`]).
pub fn add_s8(isa: Isa, p: &AddArgs, a: &[i8], b: &[i8], out: &mut [i8]) -> Result<(), NnError> {
    if !p.is_valid() {
        return Err(NnError::Param);
    }
    check_len(b.len(), a.len())?;
    check_len(out.len(), a.len())?;
    #[cfg(target_arch = "x86_64")]
    {
        let lanes_ok = |m: Multiplier| m.shift <= 0 && m.m0 != i32::MIN;
        if lanes_ok(p.a_mult)
            && lanes_ok(p.b_mult)
            && lanes_ok(p.out_mult)
            && matches!(isa, Isa::Avx2 | Isa::AvxVnni | Isa::Avx512Vnni)
            && isa.available()
        {
            // SAFETY: AVX2 is available; lengths checked above.
            let done = unsafe { avx2::add_s8(p, a, b, out) };
            scalar_add(p, &a[done..], &b[done..], &mut out[done..]);
            return Ok(());
        }
    }
    let _ = isa;
    scalar_add(p, a, b, out);
    Ok(())
}

/// The reference rule, for every element.
fn scalar_add(p: &AddArgs, a: &[i8], b: &[i8], out: &mut [i8]) {
    // Each input's rescaled term depends on its int8 value alone: tabulate
    // both (exactly the values the formula gives) and pay one requantization
    // per element instead of three.
    // The narrow rule gives the same integers for multipliers below 1 at
    // half the cost (the Cortex-M4 spends most of an addition on them).
    let rescale = |x: i32, m: Multiplier| {
        if is_narrow(m) {
            requantize_narrow(x, m)
        } else {
            requantize(x, m)
        }
    };
    // `a`'s terms, then `b`'s: one table, so the DSP loop indexes both from
    // one base register.
    let mut t = [0i32; 512];
    let (ta, tb) = t.split_at_mut(256);
    for (i, (x, y)) in ta.iter_mut().zip(tb.iter_mut()).enumerate() {
        let q = i as i32 - 128;
        *x = rescale((q - p.a_zp) << p.left_shift, p.a_mult);
        *y = rescale((q - p.b_zp) << p.left_shift, p.b_mult);
    }
    let (lo, hi) = (p.act.min as i32, p.act.max as i32);
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        if is_narrow(p.out_mult) {
            let n = out.len().min(a.len()).min(b.len());
            // SAFETY: `n` values of `a`, `b` and `out`; indices into `t`
            // are `x + 128` and `y + 384` for int8 `x`, `y`, within 512.
            unsafe { dsp::add_narrow(&a[..n], &b[..n], &t, p, &mut out[..n]) };
            return;
        }
    }
    let (ta, tb) = t.split_at(256);
    let sums = a.iter().zip(b).map(|(&x, &y)| {
        ta[(x as i32 + 128) as usize].saturating_add(tb[(y as i32 + 128) as usize])
    });
    if is_narrow(p.out_mult) {
        for (o, sum) in out.iter_mut().zip(sums) {
            let v = requantize_narrow(sum, p.out_mult).saturating_add(p.out_zp);
            *o = v.clamp(lo, hi) as i8;
        }
    } else {
        for (o, sum) in out.iter_mut().zip(sums) {
            *o = requantize(sum, p.out_mult)
                .saturating_add(p.out_zp)
                .clamp(lo, hi) as i8;
        }
    }
}

#[cfg(all(target_arch = "arm", feature = "dsp"))]
mod dsp {
    use super::AddArgs;
    use crate::fixed::{Folded, fold_narrow};
    use crate::nn::requant::{by_clamp, clamp_hi_asm, clamp_lo_asm, folded_asm, narrow_asm};

    /// One loop of [`super::scalar_add`] for a narrow output multiplier: the
    /// two table lookups and their saturating sum, `$rule` (leaving the
    /// int8 in `{x}`), `$clamp`, the store. The rule's operands follow.
    macro_rules! add_loop {
        ($a:expr, $b:expr, $t:expr, $out:expr, $k:expr, $rule:expr, $clamp:expr, $($ops:tt)*) => {
            core::arch::asm!(
                // `{kp}` (the clamps' and the zero point's words) may go unread.
                "/* {kp} */",
                "2:",
                "ldrsb {x}, [{pa}], #1",
                "ldrsb {rl}, [{pb}], #1",
                "add {x}, {x}, #128",
                "add {rl}, {rl}, #384",
                "ldr {x}, [{t}, {x}, lsl #2]",
                "ldr {rl}, [{t}, {rl}, lsl #2]",
                "qadd {x}, {x}, {rl}",
                $rule,
                $clamp,
                "strb {x}, [{po}], #1",
                "subs {n}, {n}, #1",
                "bne 2b",
                pa = inout(reg) $a.as_ptr() => _,
                pb = inout(reg) $b.as_ptr() => _,
                po = inout(reg) $out.as_mut_ptr() => _,
                n = inout(reg) $out.len() => _,
                t = in(reg) $t.as_ptr(),
                kp = in(reg) $k.as_ptr(),
                x = out(reg) _,
                rl = out(reg) _,
                rh = out(reg) _,
                $($ops)*
                options(nostack),
            )
        };
    }

    /// [`super::scalar_add`]'s loop for a narrow output multiplier: ~18 to
    /// 26 instructions a value with the zero point folded
    /// ([`folded_asm`]), 26 to 34 otherwise (LLVM's: ~36).
    ///
    /// # Safety
    /// `a`, `b` and `out` are equally long; `t` is the 512-word table.
    pub(super) unsafe fn add_narrow(
        a: &[i8],
        b: &[i8],
        t: &[i32; 512],
        p: &AddArgs,
        out: &mut [i8],
    ) {
        if out.is_empty() {
            return;
        }
        let m = p.out_mult;
        let k = [p.out_zp, p.act.min as i32, p.act.max as i32];
        if let Some(f) = fold_narrow(m, p.out_zp) {
            // SAFETY: per the caller.
            unsafe { add_folded(a, b, t, f, &k, out) };
            return;
        }
        let e = m.shift.unsigned_abs() & 31;
        let mask = ((1u32 << e) - 1) as i32;
        macro_rules! column {
            ($clamp:expr) => {
                // SAFETY: per the caller; `k` is three readable words.
                unsafe {
                    add_loop!(a, b, t, out, k, narrow_asm!(), $clamp,
                        m0 = in(reg) m.m0, e = in(reg) e, mask = in(reg) mask,)
                }
            };
        }
        by_clamp!(k, column)
    }

    /// [`add_narrow`] with the zero point folded.
    ///
    /// # Safety
    /// As [`add_narrow`].
    unsafe fn add_folded(
        a: &[i8],
        b: &[i8],
        t: &[i32; 512],
        f: Folded,
        k: &[i32; 3],
        out: &mut [i8],
    ) {
        macro_rules! column {
            ($clamp:expr) => {
                // SAFETY: per the caller; `k` is three readable words.
                unsafe {
                    add_loop!(a, b, t, out, k, folded_asm!(), $clamp,
                        m0 = in(reg) f.m0, kh = in(reg) f.k_hi, e1 = in(reg) f.shift,)
                }
            };
        }
        by_clamp!(k, column)
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::AddArgs;
    use crate::nn::requant::avx2::{
        add_zp_clamp_lanes, requantize_lanes, saturating_add_lanes, store_i8x8,
    };
    use core::arch::x86_64::*;

    /// The scalar rule eight elements at a time (each input's term computed,
    /// not tabulated: the same values); returns how many it wrote, a
    /// multiple of 8.
    ///
    /// # Safety
    /// AVX2 available; every multiplier has `shift <= 0` and `m0 != i32::MIN`;
    /// `a`, `b` and `out` have the same length.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn add_s8(p: &AddArgs, a: &[i8], b: &[i8], out: &mut [i8]) -> usize {
        let set = _mm256_set1_epi32;
        let (a_zp, b_zp) = (set(p.a_zp), set(p.b_zp));
        let (am, ash) = (set(p.a_mult.m0), set(p.a_mult.shift));
        let (bm, bsh) = (set(p.b_mult.m0), set(p.b_mult.shift));
        let (om, osh) = (set(p.out_mult.m0), set(p.out_mult.shift));
        let (zp, lo, hi) = (set(p.out_zp), set(p.act.min as i32), set(p.act.max as i32));
        let ls = _mm_cvtsi32_si128(p.left_shift as i32);
        let body = a.len() & !7;
        let mut i = 0;
        while i < body {
            // SAFETY: i + 8 <= body <= each slice's length.
            unsafe {
                let x = _mm256_cvtepi8_epi32(_mm_loadl_epi64(a.as_ptr().add(i) as *const __m128i));
                let y = _mm256_cvtepi8_epi32(_mm_loadl_epi64(b.as_ptr().add(i) as *const __m128i));
                let ta = requantize_lanes(_mm256_sll_epi32(_mm256_sub_epi32(x, a_zp), ls), am, ash);
                let tb = requantize_lanes(_mm256_sll_epi32(_mm256_sub_epi32(y, b_zp), ls), bm, bsh);
                let v = requantize_lanes(saturating_add_lanes(ta, tb), om, osh);
                store_i8x8(add_zp_clamp_lanes(v, zp, lo, hi), out.as_mut_ptr().add(i));
            }
            i += 8;
        }
        body
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testutil::*;
    use proptest::prelude::*;

    #[test]
    fn an_extreme_output_multiplier_saturates_instead_of_overflowing() {
        // The largest valid multiplier (just under 2^31) and the highest
        // zero point: the requantized sum sits at i32::MAX before the zero point.
        let p = AddArgs {
            a_zp: -128,
            b_zp: -128,
            out_zp: 127,
            a_mult: Multiplier {
                m0: i32::MAX,
                shift: 0,
            },
            b_mult: Multiplier {
                m0: i32::MAX,
                shift: 0,
            },
            out_mult: Multiplier {
                m0: i32::MAX,
                shift: 30,
            },
            left_shift: 20,
            act: Act::NONE,
        };
        assert!(p.is_valid());
        let mut out = [0i8; 2];
        add_s8(Isa::detect(), &p, &[127, 127], &[127, 127], &mut out).unwrap();
        assert_eq!(out, [127, 127]);
    }

    proptest! {
        #[test]
        fn vector_path_equals_the_scalar_rule(n in 0usize..80, seed in any::<u64>(), relu in any::<bool>()) {
            let mut rng = Lcg(seed);
            let a = QTensor::random(&mut rng, n.max(1));
            let b = QTensor::random(&mut rng, n.max(1));
            let out_zp = rng.range(-128, 127) as i32;
            let act = if relu { Act::relu(out_zp) } else { Act::NONE };
            let s_out = rng.range(1, 400) as f32 / 100.0 * a.scale.max(b.scale);
            let p = AddArgs::from_scales(a.scale, a.zp, b.scale, b.zp, s_out, out_zp, act).unwrap();
            let (x, y) = (&a.q[..n], &b.q[..n]);
            let mut want = std::vec![0; n];
            add_s8(Isa::Scalar, &p, x, y, &mut want).unwrap();
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut got = std::vec![0; n];
                add_s8(isa, &p, x, y, &mut got).unwrap();
                prop_assert_eq!(&got, &want, "{:?}", isa);
            }
        }

        #[test]
        fn matches_float_reference(n in 1usize..200, relu in any::<bool>(), seed in any::<u64>()) {
            let mut rng = Lcg(seed);
            let a = QTensor::random(&mut rng, n);
            let b = QTensor::random(&mut rng, n);
            let real: std::vec::Vec<f64> = a.dequant().iter().zip(b.dequant()).map(|(x, y)| x + y).collect();
            let oq = OutQuant::covering(&real, &mut rng);
            let act = if relu { Act::relu(oq.zp) } else { Act::NONE };
            let p = AddArgs::from_scales(a.scale, a.zp, b.scale, b.zp, oq.scale, oq.zp, act).unwrap();
            let mut got = std::vec![0; n];
            add_s8(Isa::detect(), &p, &a.q, &b.q, &mut got).unwrap();
            assert_within_one(&got, &oq.quantize(&real, act))?;
        }
    }
}
