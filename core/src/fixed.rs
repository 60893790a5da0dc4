//! Fixed-point helpers shared by every int8 kernel.
//!
//! These follow the gemmlowp / TFLite definitions bit for bit so that a model
//! quantized here gives the same integers on x86, Arm and anything else:
//! `SaturatingRoundingDoublingHighMul` (SRDHM) and `RoundingDivideByPOT`
//! (RDBPOT, half away from zero).

use serde::{Deserialize, Serialize};

/// A real multiplier `M = m0 * 2^(shift - 31)` with `|m0|` in `[2^30, 2^31)`.
///
/// This is TFLite's `(quantized_multiplier, shift)` pair: `m0 = round(M0 * 2^31)`
/// for `M = M0 * 2^shift`, `M0` in `[0.5, 1)`. A zero multiplier is `m0 = 0`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Multiplier {
    /// Mantissa in Q31.
    pub m0: i32,
    /// Power-of-two exponent; valid range is [`Multiplier::MIN_SHIFT`, `Multiplier::MAX_SHIFT`].
    pub shift: i32,
}

impl Multiplier {
    /// Smallest exponent a kernel accepts (right shift of 31 leaves only the sign).
    pub const MIN_SHIFT: i32 = -31;
    /// Largest exponent a kernel accepts.
    pub const MAX_SHIFT: i32 = 30;

    /// Whether the kernels can use it: `shift` in range, and `m0` either
    /// zero or normalised (`|m0|` in `[2^30, 2^31)`, as [`Multiplier::from_f64`]
    /// makes it), so a blob cannot hand a kernel an arbitrary integer.
    pub const fn is_valid(&self) -> bool {
        let m = self.m0.unsigned_abs();
        self.shift >= Self::MIN_SHIFT
            && self.shift <= Self::MAX_SHIFT
            && (m == 0 || (m >= 1 << 30 && m < 1 << 31))
    }

    /// Decompose a real multiplier; `None` for non-finite values or an exponent out of range.
    ///
    /// Values too small to represent become the zero multiplier.
    pub fn from_f64(m: f64) -> Option<Self> {
        if !m.is_finite() {
            return None;
        }
        if m == 0.0 {
            return Some(Self { m0: 0, shift: 0 });
        }
        let (frac, mut exp) = frexp(m);
        // frac in [0.5, 1) in magnitude; round to Q31 and renormalise on carry.
        let mut q = round_half_away_f64(frac * 2_147_483_648.0) as i64;
        if q.abs() == 1i64 << 31 {
            q /= 2;
            exp += 1;
        }
        if exp < Self::MIN_SHIFT {
            return Some(Self { m0: 0, shift: 0 });
        }
        if exp > Self::MAX_SHIFT {
            return None;
        }
        Some(Self {
            m0: q as i32,
            shift: exp,
        })
    }

    /// The real value this multiplier stands for.
    pub fn to_f64(self) -> f64 {
        self.m0 as f64 / 2_147_483_648.0 * pow2(self.shift)
    }
}

/// `2^e` as f64, for |e| small (exact).
fn pow2(e: i32) -> f64 {
    f64::from_bits(((1023 + e as i64) as u64) << 52)
}

/// `x = frac * 2^exp` with `|frac|` in `[0.5, 1)`; x finite and non-zero.
fn frexp(x: f64) -> (f64, i32) {
    let bits = x.to_bits();
    let raw_exp = ((bits >> 52) & 0x7ff) as i32;
    if raw_exp == 0 {
        // Subnormal: scale up first.
        let (f, e) = frexp(x * pow2(64));
        return (f, e - 64);
    }
    let exp = raw_exp - 1022;
    let frac_bits = (bits & !(0x7ffu64 << 52)) | (1022u64 << 52);
    (f64::from_bits(frac_bits), exp)
}

/// Round half away from zero without libm.
pub fn round_half_away_f64(x: f64) -> f64 {
    // Values this large (and NaN) are already integers or beyond help.
    if x.is_nan() || x.abs() >= 4_503_599_627_370_496.0 {
        return x;
    }
    let t = x.abs() + 0.5;
    let i = t as i64 as f64;
    if x < 0.0 { -i } else { i }
}

/// SaturatingRoundingDoublingHighMul: `round(a * b / 2^31)` with gemmlowp's
/// nudge (ties round up, so `floor(a b / 2^31 + 1/2)`), saturating the single
/// overflowing case `a = b = i32::MIN`.
#[inline(always)]
pub fn srdhm(a: i32, b: i32) -> i32 {
    if a == i32::MIN && b == i32::MIN {
        return i32::MAX;
    }
    let ab = a as i64 * b as i64;
    let nudge: i64 = if ab >= 0 { 1 << 30 } else { 1 - (1 << 30) };
    // Division truncates toward zero, as in C.
    ((ab + nudge) / (1i64 << 31)) as i32
}

/// RoundingDivideByPOT: `x / 2^exponent` rounded half away from zero; `exponent` in 0..=31.
#[inline(always)]
pub fn rdbpot(x: i32, exponent: u32) -> i32 {
    // All in 32 bits (2 instructions per 64-bit step on a Cortex-M4): the
    // mask fits for exponents up to 31, and `(x >> e) + 1` cannot overflow
    // because the remainder test is false when `e` is 0.
    let exponent = exponent & 31;
    let mask = ((1u32 << exponent).wrapping_sub(1)) as i32;
    let remainder = x & mask;
    let threshold = (mask >> 1) + i32::from(x < 0);
    (x >> exponent) + i32::from(remainder > threshold)
}

/// MultiplyByQuantizedMultiplier: `acc * M` in integer arithmetic (TFLite's rule).
///
/// The left shift saturates instead of wrapping so an extreme accumulator cannot
/// flip sign.
#[inline(always)]
pub fn requantize(acc: i32, m: Multiplier) -> i32 {
    let left = if m.shift > 0 { m.shift as u32 } else { 0 };
    let right = if m.shift < 0 { (-m.shift) as u32 } else { 0 };
    let shifted = if left == 0 {
        acc
    } else {
        let wide = (acc as i64) << left;
        wide.clamp(i32::MIN as i64, i32::MAX as i64) as i32
    };
    rdbpot(srdhm(shifted, m.m0), right)
}

/// Whether [`requantize_narrow`] gives [`requantize`]'s integers for `m`:
/// no left shift and no SRDHM saturation case (every multiplier below 1).
#[inline(always)]
pub fn is_narrow(m: Multiplier) -> bool {
    m.shift <= 0 && m.m0 != i32::MIN
}

/// [`requantize`] where [`is_narrow`] holds: SRDHM as one 64-bit
/// multiply-add and shift (`floor((acc m0 + 2^30) / 2^31)`, gemmlowp's
/// nudged rounding for both signs), then [`rdbpot`]. Half the Cortex-M4
/// instructions of the general rule's 64-bit clamp and division.
#[inline(always)]
pub fn requantize_narrow(acc: i32, m: Multiplier) -> i32 {
    let r = ((acc as i64 * m.m0 as i64 + (1 << 30)) >> 31) as i32;
    rdbpot(r, m.shift.unsigned_abs())
}

/// [`requantize_narrow`] plus a zero point as one 64-bit multiply-add whose
/// high word is shifted once ([`requantize_folded`]): the two roundings
/// folded into the constant added, exact in 64 bits. Made by [`fold_narrow`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Folded {
    /// The multiplier's mantissa (non-negative).
    pub m0: i32,
    /// The high word of `2^30 + 2^(30+e) + zp 2^(31+e)` (the low word is `2^30`).
    pub k_hi: i32,
    /// `e - 1`, the high word's right shift.
    pub shift: u32,
}

/// The folded form of `m` and `zp`, where it is exact: `m` narrow with a
/// non-negative mantissa, a right shift `e` in `2..=24` (the constant's low
/// word is then `2^30` and the sum stays inside 64 bits) and `zp` an int8.
pub fn fold_narrow(m: Multiplier, zp: i32) -> Option<Folded> {
    let e = m.shift.unsigned_abs();
    let ok = is_narrow(m) && m.m0 >= 0 && (2..=24).contains(&e) && i8::try_from(zp).is_ok();
    ok.then(|| {
        let k = (1i64 << (30 + e)) + ((zp as i64) << (31 + e));
        Folded {
            m0: m.m0,
            k_hi: (k >> 32) as i32,
            shift: e - 1,
        }
    })
}

/// `requantize_narrow(x, m) + zp` for `f = fold_narrow(m, zp)`: with
/// `y = floor((x m0 + 2^30) / 2^31)`, the rounding divide by `2^e` is
/// `floor((y + 2^(e-1) - [y < 0]) / 2^e)`, and nested floors by powers of
/// two are one floor: `floor((x m0 + K - [x < 0] 2^31) / 2^(31+e))`, the
/// high word shifted by `e - 1` (`[y < 0]` may be read as `[x < 0]`: where
/// they differ `y` is 0 and both round to 0).
#[inline(always)]
pub fn requantize_folded(x: i32, f: Folded) -> i32 {
    let k = ((f.k_hi as i64) << 32) | (1 << 30);
    let v = x as i64 * f.m0 as i64 + k - (i64::from(x < 0) << 31);
    ((v >> 32) as i32) >> f.shift
}

/// Requantize, add the output zero point and clamp to `[lo, hi]`.
#[inline(always)]
pub fn requantize_to_i8(acc: i32, m: Multiplier, zero_point: i32, lo: i8, hi: i8) -> i8 {
    let v = requantize(acc, m).saturating_add(zero_point);
    v.clamp(lo as i32, hi as i32) as i8
}

/// Exact `n / d` (floor) for many `n` and one `d`, by a 64-bit reciprocal:
/// a multiply and a correction instead of a 64-bit division per element
/// (tens of cycles on x86, a library call on the Cortex-M4).
#[derive(Clone, Copy, Debug)]
pub struct DivU64 {
    d: u64,
    inv: u64,
}

impl DivU64 {
    /// Divisor `d`, taken as at least 1.
    pub const fn new(d: u64) -> Self {
        let d = if d == 0 { 1 } else { d };
        Self {
            d,
            inv: u64::MAX / d,
        }
    }

    /// `floor(n / d)` for `n < 2^63`.
    #[inline(always)]
    pub fn quotient(self, n: u64) -> u64 {
        // inv <= 2^64 / d < inv + 2, so the estimate is floor(n / d) or one
        // less while n < 2^63.
        let q = ((n as u128 * self.inv as u128) >> 64) as u64;
        q + u64::from(n - q * self.d >= self.d)
    }
}

/// Integer square root: the largest `r` with `r * r <= n`.
pub fn isqrt_u64(n: u64) -> u64 {
    if n < 2 {
        return n;
    }
    // Bit-by-bit method: bounded, 32 iterations at most.
    let mut rem = n;
    let mut root = 0u64;
    let mut bit = 1u64 << 62;
    while bit > rem {
        bit >>= 2;
    }
    while bit != 0 {
        if rem >= root + bit {
            rem -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    root
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn exact_srdhm(a: i32, b: i32) -> i32 {
        let ab = a as i128 * b as i128;
        // gemmlowp's nudge makes this floor(ab / 2^31 + 1/2): ties go up.
        let q = (ab + (1i128 << 30)).div_euclid(1i128 << 31);
        q.clamp(i32::MIN as i128, i32::MAX as i128) as i32
    }

    fn exact_rdbpot(x: i32, e: u32) -> i32 {
        let d = 1i128 << e;
        let x = x as i128;
        let q = if x >= 0 {
            (x + d / 2) / d
        } else {
            -((-x + d / 2) / d)
        };
        q as i32
    }

    #[test]
    fn only_zero_or_normalised_mantissas_are_valid() {
        let m = |m0| Multiplier { m0, shift: 0 };
        for bad in [1, -1, (1 << 30) - 1, -(1 << 30) + 1, i32::MIN] {
            assert!(!m(bad).is_valid(), "{bad}");
        }
        for good in [0, 1 << 30, i32::MAX, -(1 << 30), -i32::MAX] {
            assert!(m(good).is_valid(), "{good}");
        }
        assert!(
            !Multiplier {
                m0: 1 << 30,
                shift: 31
            }
            .is_valid()
        );
    }

    #[test]
    fn folded_requantize_holds_at_the_edges() {
        let xs = [
            i32::MIN,
            i32::MIN + 1,
            -(1 << 30),
            -2,
            -1,
            0,
            1,
            1 << 30,
            i32::MAX,
        ];
        let m0s = [0, 1, 1 << 30, (1 << 30) + 1, i32::MAX];
        for (&x, &m0) in xs.iter().flat_map(|x| m0s.iter().map(move |m| (x, m))) {
            for (e, zp) in (2..=24).flat_map(|e| [-128, 0, 127].map(|z| (e, z))) {
                let m = Multiplier { m0, shift: -e };
                let f = fold_narrow(m, zp).expect("foldable");
                assert_eq!(
                    requantize_folded(x, f),
                    requantize_narrow(x, m) + zp,
                    "x {x} m0 {m0} e {e} zp {zp}"
                );
            }
        }
    }

    proptest! {
        #[test]
        fn from_f64_makes_valid_multipliers(x in -1e9f64..1e9) {
            if let Some(m) = Multiplier::from_f64(x) {
                prop_assert!(m.is_valid(), "{:?}", m);
            }
        }

        #[test]
        fn narrow_requantize_equals_the_general_rule(acc in any::<i32>(), m0 in any::<i32>(), shift in -31i32..=0) {
            let m = Multiplier { m0, shift };
            prop_assume!(is_narrow(m), "i32::MIN mantissa");
            prop_assert_eq!(requantize_narrow(acc, m), requantize(acc, m));
        }

        #[test]
        fn folded_requantize_equals_narrow_plus_zero_point(
            x in any::<i32>(), m0 in 0..=i32::MAX, shift in -31i32..=0, zp in -128i32..=127,
        ) {
            let m = Multiplier { m0, shift };
            let f = fold_narrow(m, zp);
            prop_assume!(f.is_some(), "shift outside 2..=24");
            prop_assert_eq!(requantize_folded(x, f.unwrap()), requantize_narrow(x, m) + zp);
        }

        #[test]
        fn folding_refuses_what_it_cannot_fold(m0 in any::<i32>(), shift in -40i32..=8, zp in any::<i32>()) {
            let f = fold_narrow(Multiplier { m0, shift }, zp);
            let e = -shift;
            let foldable = m0 >= 0 && (2..=24).contains(&e) && (-128..=127).contains(&zp);
            prop_assert_eq!(f.is_some(), foldable);
        }

        #[test]
        fn srdhm_matches_exact(a in any::<i32>(), b in any::<i32>()) {
            prop_assert_eq!(srdhm(a, b), exact_srdhm(a, b));
        }

        #[test]
        fn rdbpot_matches_exact(x in any::<i32>(), e in 0u32..=31) {
            prop_assert_eq!(rdbpot(x, e), exact_rdbpot(x, e));
        }

        #[test]
        fn requantize_close_to_real(acc in -(1i32 << 24)..(1i32 << 24), m in 1e-6f64..4.0) {
            let mq = Multiplier::from_f64(m).unwrap();
            let got = requantize(acc, mq) as f64;
            let want = acc as f64 * m;
            // Mantissa rounding (2^-31 relative) plus one rounding of the result.
            prop_assert!((got - want).abs() <= 1.0 + want.abs() * 1e-8, "{got} vs {want}");
        }

        #[test]
        fn multiplier_round_trip(m in -8.0f64..8.0) {
            let mq = Multiplier::from_f64(m).unwrap();
            prop_assert!(mq.is_valid());
            prop_assert!((mq.to_f64() - m).abs() <= m.abs() * 1e-9 + 1e-300);
            if mq.m0 != 0 {
                prop_assert!(mq.m0.unsigned_abs() >= 1 << 30);
            }
        }

        #[test]
        fn reciprocal_division_is_exact(n in 0u64..(1 << 63), d in 1u64..u64::MAX, small in 1u64..1000) {
            prop_assert_eq!(DivU64::new(d).quotient(n), n / d);
            prop_assert_eq!(DivU64::new(small).quotient(n), n / small);
        }

        #[test]
                fn isqrt_is_floor_sqrt(n in any::<u64>()) {
            let r = isqrt_u64(n) as u128;
            prop_assert!(r * r <= n as u128);
            prop_assert!((r + 1) * (r + 1) > n as u128);
        }
    }

    #[test]
    fn srdhm_saturates_min_min() {
        assert_eq!(srdhm(i32::MIN, i32::MIN), i32::MAX);
    }

    #[test]
    fn srdhm_ties() {
        // a b = +-2^30 is exactly one half.
        assert_eq!(srdhm(1, 1 << 30), 1);
        assert_eq!(srdhm(-1, 1 << 30), 0);
        assert_eq!(srdhm(3, 1 << 30), 2);
        assert_eq!(srdhm(-3, 1 << 30), -1);
        for (a, b) in [
            (1, 1 << 30),
            (-1, 1 << 30),
            (-3, 1 << 30),
            (7, -(1 << 30)),
            (i32::MAX, i32::MIN + 1),
        ] {
            assert_eq!(srdhm(a, b), exact_srdhm(a, b), "{a} {b}");
        }
    }

    #[test]
    fn rdbpot_ties_away_from_zero() {
        assert_eq!(rdbpot(5, 1), 3);
        assert_eq!(rdbpot(-5, 1), -3);
        assert_eq!(rdbpot(4, 1), 2);
        assert_eq!(rdbpot(-4, 1), -2);
    }

    #[test]
    fn multiplier_edge_cases() {
        assert_eq!(
            Multiplier::from_f64(0.0),
            Some(Multiplier { m0: 0, shift: 0 })
        );
        assert_eq!(Multiplier::from_f64(f64::NAN), None);
        assert_eq!(Multiplier::from_f64(1e30), None);
        assert_eq!(Multiplier::from_f64(1e-30).unwrap().m0, 0);
        // 1.0 = 0.5 * 2^1
        assert_eq!(
            Multiplier::from_f64(1.0),
            Some(Multiplier {
                m0: 1 << 30,
                shift: 1
            })
        );
    }
}
