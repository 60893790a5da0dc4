//! Requantizing rows of accumulators to int8, with an AVX2 path.
//!
//! The per-channel parameters are decoded once per operator from the blob's
//! little-endian bytes into three i32 arrays (in the operator's scratch), so
//! eight channels can be requantized at a time. The vector path is the exact
//! scalar rule ([`crate::fixed::requantize_to_i8`] after a saturating bias add)
//! in lanes; it is used only when every exponent is `<= 0` and no mantissa is
//! `i32::MIN` (always the case for multipliers below 1 from a well-formed
//! blob), and the scalar rule covers the rest.

use super::dot::Isa;
use super::{Act, ChannelParams};
use crate::fixed::{Folded, Multiplier, fold_narrow, requantize_to_i8};

/// Decoded per-channel parameters: `[bias | m0 | shift]`, `cout` words each.
#[derive(Clone, Copy, Debug)]
pub struct RequantTable<'s> {
    bias: &'s [i32],
    m0: &'s [i32],
    shift: &'s [i32],
    /// Every exponent `<= 0` and no mantissa `i32::MIN`: the vector and
    /// narrow paths' condition.
    vector_ok: bool,
    /// Besides, every mantissa `>= 0` and every exponent `< 0`: the AVX2
    /// folded rule's condition.
    #[cfg(target_arch = "x86_64")]
    folds: bool,
}

/// Scratch words [`RequantTable::decode`] needs.
pub const fn requant_table_len(cout: usize) -> usize {
    3 * cout
}

impl<'s> RequantTable<'s> {
    /// Decode `params` into `words` (at least [`requant_table_len`] long).
    pub fn decode(params: &ChannelParams, words: &'s mut [i32]) -> Self {
        let n = params.len();
        let (bias, rest) = words.split_at_mut(n);
        let (m0, rest) = rest.split_at_mut(n);
        let shift = &mut rest[..n];
        let mut vector_ok = true;
        for c in 0..n {
            let (b, m) = params.get(c);
            bias[c] = b;
            m0[c] = m.m0;
            shift[c] = m.shift;
            vector_ok &= m.shift <= 0 && m.m0 != i32::MIN;
        }
        #[cfg(target_arch = "x86_64")]
        let folds = vector_ok && (0..n).all(|c| m0[c] >= 0 && shift[c] < 0);
        Self {
            bias,
            m0,
            shift,
            vector_ok,
            #[cfg(target_arch = "x86_64")]
            folds,
        }
    }

    #[inline(always)]
    fn scalar(&self, c: usize, acc: i32, zp: i32, act: Act) -> i8 {
        let m = Multiplier {
            m0: self.m0[c],
            shift: self.shift[c],
        };
        requantize_to_i8(acc.saturating_add(self.bias[c]), m, zp, act.min, act.max)
    }
}

/// Words a [`RequantTable::fold`] table takes: `[bias, m0, k_hi, shift]`
/// per channel.
pub(crate) const fn folded_table_len(cout: usize) -> usize {
    4 * cout
}

impl RequantTable<'_> {
    /// Every channel's folded rule with output zero point `zp` into
    /// `words` ([`folded_table_len`]), for kernels that requantize in
    /// their epilogue; false (nothing to use) where a channel does not fold,
    /// `act` clamps inside int8 or `words` is short.
    pub(crate) fn fold(&self, zp: i32, act: Act, words: &mut [i32]) -> bool {
        let n = self.bias.len();
        if act.min > -128 || act.max < 127 || words.len() < folded_table_len(n) {
            return false;
        }
        for (c, dst) in words.chunks_exact_mut(4).take(n).enumerate() {
            let m = Multiplier {
                m0: self.m0[c],
                shift: self.shift[c],
            };
            let Some(f) = fold_narrow(m, zp) else {
                return false;
            };
            dst.copy_from_slice(&[self.bias[c], f.m0, f.k_hi, f.shift as i32]);
        }
        true
    }
}

/// `out[r][c] = requantize(acc[r][c] + bias[c])` for `rows x cout` values.
pub fn requant_rows(
    isa: Isa,
    acc: &[i32],
    cout: usize,
    t: &RequantTable,
    zp: i32,
    act: Act,
    out: &mut [i8],
) {
    let n = acc.len().min(out.len());
    #[cfg(target_arch = "x86_64")]
    {
        if t.vector_ok
            && matches!(isa, Isa::Avx2 | Isa::AvxVnni | Isa::Avx512Vnni)
            && isa.available()
        {
            let (acc, out) = (&acc[..n], &mut out[..n]);
            let folded = t.folds && (-128..=127).contains(&zp) && t.bias.len() == cout;
            // SAFETY (both): AVX2 is available (every path here implies
            // it); the table has `cout` channels for the folded rule.
            let done = match folded {
                true => unsafe { avx2::requant_folded(acc, cout, t, zp, act, out) },
                false => 0,
            };
            if done == 0 {
                unsafe { avx2::requant_rows(acc, cout, t, zp, act, out) };
                return;
            }
            // The folded rule's last values short of a vector.
            for (i, (o, &a)) in out.iter_mut().zip(acc).enumerate().skip(done) {
                *o = t.scalar(i % cout, a, zp, act);
            }
            return;
        }
    }
    if t.vector_ok && isa == Isa::Dsp && isa.available() {
        requant_rows_narrow(&acc[..n], cout, t, zp, act, &mut out[..n]);
        return;
    }
    for (row_acc, row_out) in acc[..n].chunks(cout).zip(out[..n].chunks_mut(cout)) {
        for (c, (o, &a)) in row_out.iter_mut().zip(row_acc).enumerate() {
            *o = t.scalar(c, a, zp, act);
        }
    }
}

/// The scalar rule for tables the vector path takes (every exponent `<= 0`,
/// no mantissa `i32::MIN`): no left shift, SRDHM as one 64-bit
/// multiply-add and shift. The DSP path's: on the Cortex-M4 the general
/// rule's 64-bit shifts and saturation cost about 70 instructions an output.
fn requant_rows_narrow(
    acc: &[i32],
    cout: usize,
    t: &RequantTable,
    zp: i32,
    act: Act,
    out: &mut [i8],
) {
    let whole = acc.len() / cout.max(1) * cout;
    let params = t.bias.iter().zip(t.m0).zip(t.shift).take(cout);
    let (acc_rows, out_rows) = (&acc[..whole], &mut out[..whole]);
    // Channel by channel, so its parameters stay in registers.
    for (c, ((&bias, &m0), &shift)) in params.enumerate() {
        let k = [zp, act.min as i32, act.max as i32];
        let rule = match fold_narrow(Multiplier { m0, shift }, zp) {
            Some(f) => Column::Folded { bias, f },
            None => {
                let e = shift.unsigned_abs() & 31;
                Column::Narrow(Narrow {
                    bias,
                    m0,
                    e,
                    mask: ((1u32 << e) - 1) as i32,
                })
            }
        };
        column(acc_rows, out_rows, c, cout, rule, k);
    }
    for (c, (o, &a)) in out[whole..].iter_mut().zip(&acc[whole..]).enumerate() {
        *o = t.scalar(c, a, zp, act);
    }
}

/// One channel's narrow parameters: bias, mantissa, right shift and its
/// rounding mask `2^e - 1`.
#[derive(Clone, Copy)]
struct Narrow {
    bias: i32,
    m0: i32,
    e: u32,
    mask: i32,
}

/// How a channel's column is requantized: the narrow rule, or the same
/// integers with the zero point folded in ([`requantize_folded`]).
#[derive(Clone, Copy)]
enum Column {
    Narrow(Narrow),
    Folded { bias: i32, f: Folded },
}

/// Channel `c`'s column of whole rows of `cout`: `out[i] = clamp(zp +
/// requantize_narrow(acc[i] + bias))` for `i = c, c + cout, ...`;
/// `k = [zp, lo, hi]`.
fn column(acc: &[i32], out: &mut [i8], c: usize, cout: usize, rule: Column, k: [i32; 3]) {
    let rows = acc.len().min(out.len()) / cout.max(1);
    if c >= cout || rows == 0 {
        return;
    }
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        let (pa, po) = (acc[c..].as_ptr(), out[c..].as_mut_ptr());
        // SAFETY: `rows` rows of `cout` lie within both slices and `c < cout`.
        unsafe {
            match rule {
                Column::Narrow(ch) => dsp::narrow_column(pa, po, rows, cout, ch, &k),
                Column::Folded { bias, f } => dsp::folded_column(pa, po, rows, cout, bias, f, &k),
            }
        };
    }
    #[cfg(not(all(target_arch = "arm", feature = "dsp")))]
    {
        let [zp, lo, hi] = k;
        for r in 0..rows {
            let i = r * cout + c;
            let q = match rule {
                Column::Narrow(ch) => {
                    let x = acc[i].saturating_add(ch.bias);
                    // requantize_narrow, its rounding mask hoisted.
                    let r = ((x as i64 * ch.m0 as i64 + (1 << 30)) >> 31) as i32;
                    let half = ch.mask >> 1;
                    let q = (r >> ch.e) + i32::from(r & ch.mask > half + i32::from(r < 0));
                    q.saturating_add(zp)
                }
                Column::Folded { bias, f } => {
                    crate::fixed::requantize_folded(acc[i].saturating_add(bias), f)
                }
            };
            out[i] = q.clamp(lo, hi) as i8;
        }
    }
}

/// The narrow rule in Thumb-2 after `{x}` holds the (saturated) sum:
/// `floor((x m0 + 2^30) / 2^31)`, the rounding divide by `2^{e}` (half
/// away from zero, `{mask}` = `2^e - 1`), `+ zp` (saturating, `zp` at
/// `[{kp}]`) and SSAT to int8; `{rl}`, `{rh}` are scratch. Shared by the
/// requantization and addition loops.
#[cfg(all(target_arch = "arm", feature = "dsp"))]
macro_rules! narrow_asm {
    () => {
        concat!(
            "mov {rl}, #0x40000000\n",
            "mov {rh}, #0\n",
            "smlal {rl}, {rh}, {x}, {m0}\n",
            "lsr {rl}, {rl}, #31\n",
            "orr {x}, {rl}, {rh}, lsl #1\n",
            "and {rl}, {x}, {mask}\n",
            "lsr {rh}, {mask}, #1\n",
            "add {rh}, {rh}, {x}, lsr #31\n",
            "asr {x}, {x}, {e}\n",
            "cmp {rl}, {rh}\n",
            "it gt\n",
            "addgt {x}, {x}, #1\n",
            "ldr {rl}, [{kp}]\n",
            "qadd {x}, {x}, {rl}\n",
            "ssat {x}, #8, {x}\n",
        )
    };
}
#[cfg(all(target_arch = "arm", feature = "dsp"))]
pub(crate) use narrow_asm;

/// [`crate::fixed::requantize_folded`] in Thumb-2 after `{x}` holds the
/// (saturated) sum, SSAT to int8 included: `{rl}:{rh} = x m0 + K`, `2^31`
/// taken off where `x < 0` (the borrow from the low word is `x < 0` with
/// its bit 31 clear), the high word shifted by `{e1}`; `{kh}` is `K`'s high
/// word. Shared by the requantization and addition loops.
#[cfg(all(target_arch = "arm", feature = "dsp"))]
macro_rules! folded_asm {
    () => {
        concat!(
            "mov {rl}, #0x40000000\n",
            "mov {rh}, {kh}\n",
            "smlal {rl}, {rh}, {x}, {m0}\n",
            "bic {rl}, {x}, {rl}\n",
            "sub {rh}, {rh}, {rl}, lsr #31\n",
            "asr {rh}, {rh}, {e1}\n",
            "ssat {x}, #8, {rh}\n",
        )
    };
}
#[cfg(all(target_arch = "arm", feature = "dsp"))]
pub(crate) use folded_asm;

/// One loop per clamp of `k = [zp, lo, hi]`: none beyond int8 (SSAT), a
/// lower bound (ReLU), or both; `$column!` takes the clamp's asm text.
#[cfg(all(target_arch = "arm", feature = "dsp"))]
macro_rules! by_clamp {
    ($k:expr, $column:ident) => {
        match ($k[1] <= -128, $k[2] >= 127) {
            (true, true) => $column!(""),
            (false, true) => $column!(clamp_lo_asm!()),
            _ => $column!(concat!(clamp_lo_asm!(), clamp_hi_asm!())),
        }
    };
}
#[cfg(all(target_arch = "arm", feature = "dsp"))]
pub(crate) use by_clamp;

/// `{x} = max({x}, lo)`, `lo` at `[{kp}, #4]`.
#[cfg(all(target_arch = "arm", feature = "dsp"))]
macro_rules! clamp_lo_asm {
    () => {
        "ldr {rl}, [{kp}, #4]\ncmp {x}, {rl}\nit lt\nmovlt {x}, {rl}\n"
    };
}
#[cfg(all(target_arch = "arm", feature = "dsp"))]
pub(crate) use clamp_lo_asm;

/// `{x} = min({x}, hi)`, `hi` at `[{kp}, #8]`.
#[cfg(all(target_arch = "arm", feature = "dsp"))]
macro_rules! clamp_hi_asm {
    () => {
        "ldr {rl}, [{kp}, #8]\ncmp {x}, {rl}\nit gt\nmovgt {x}, {rl}\n"
    };
}
#[cfg(all(target_arch = "arm", feature = "dsp"))]
pub(crate) use clamp_hi_asm;

#[cfg(all(target_arch = "arm", feature = "dsp"))]
mod dsp {
    use super::Narrow;
    use crate::fixed::Folded;

    /// One column loop: an accumulator loaded and its bias added
    /// (saturating), `$rule` leaving the int8 in `{x}`, `$clamp`, the store.
    /// The operands after `$clamp` are the rule's; the loop's own are here.
    macro_rules! column_loop {
        ($acc:expr, $out:expr, $rows:expr, $cout:expr, $bias:expr, $k:expr, $rule:expr, $clamp:expr, $($ops:tt)*) => {
            core::arch::asm!(
                // `{kp}` (the clamps' and the zero point's words) may go unread.
                "/* {kp} */",
                "2:",
                "ldr {x}, [{pa}]",
                "add {pa}, {pa}, {sa}",
                "qadd {x}, {x}, {b}",
                $rule,
                $clamp,
                "strb {x}, [{po}]",
                "add {po}, {po}, {sa}, lsr #2",
                "subs {n}, {n}, #1",
                "bne 2b",
                pa = inout(reg) $acc => _,
                po = inout(reg) $out => _,
                n = inout(reg) $rows => _,
                sa = in(reg) 4 * $cout,
                b = in(reg) $bias,
                kp = in(reg) $k.as_ptr(),
                x = out(reg) _,
                rl = out(reg) _,
                rh = out(reg) _,
                $($ops)*
                options(nostack),
            )
        };
    }

    /// [`super::Column::Narrow`] on the Cortex-M4: 22 to 30 instructions
    /// an output by the clamp (LLVM's loop spilled to ~40).
    ///
    /// # Safety
    /// `acc` and `out` point at `rows` values `cout` apart, readable and
    /// writable.
    pub(super) unsafe fn narrow_column(
        acc: *const i32,
        out: *mut i8,
        rows: usize,
        cout: usize,
        ch: Narrow,
        k: &[i32; 3],
    ) {
        macro_rules! column {
            ($clamp:expr) => {
                // SAFETY: per the caller; `k` is three readable words.
                unsafe {
                    column_loop!(acc, out, rows, cout, ch.bias, k, narrow_asm!(), $clamp,
                        m0 = in(reg) ch.m0, e = in(reg) ch.e, mask = in(reg) ch.mask,)
                }
            };
        }
        by_clamp!(k, column)
    }

    /// [`super::Column::Folded`] on the Cortex-M4 ([`folded_asm`], the zero
    /// point in its constant): 15 to 23 instructions an output.
    ///
    /// # Safety
    /// As [`narrow_column`].
    pub(super) unsafe fn folded_column(
        acc: *const i32,
        out: *mut i8,
        rows: usize,
        cout: usize,
        bias: i32,
        f: Folded,
        k: &[i32; 3],
    ) {
        macro_rules! column {
            ($clamp:expr) => {
                // SAFETY: per the caller; `k` is three readable words.
                unsafe {
                    column_loop!(acc, out, rows, cout, bias, k,
                        folded_asm!(),
                        $clamp,
                        m0 = in(reg) f.m0, kh = in(reg) f.k_hi, e1 = in(reg) f.shift,)
                }
            };
        }
        by_clamp!(k, column)
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2 {
    use super::{Act, RequantTable};
    use core::arch::x86_64::*;
    use core::mem::MaybeUninit;

    /// Vectors of the longest repeat of channels (`lcm(cout, 8) / 8`) that
    /// [`requant_folded`] lays out: 512 channels.
    const MAX_REPEAT: usize = 64;
    /// The longest repeat for a `cout` that is not a multiple of 8 (whose
    /// lanes are gathered first).
    const SHORT_REPEAT: usize = 8;

    const fn gcd(a: usize, b: usize) -> usize {
        if b == 0 { a } else { gcd(b, a % b) }
    }

    /// Eight channels' parameters of the folded rule, as vectors.
    #[derive(Clone, Copy)]
    struct Folded8 {
        bias: __m256i,
        m0: __m256i,
        /// `e - 1` for the right shift `e`.
        shift: __m256i,
        /// `2^30 + 2^(30+e)` per 64-bit lane, of the even channels and the odd.
        k_even: __m256i,
        k_odd: __m256i,
    }

    impl Folded8 {
        /// From eight biases, mantissas and exponents (`-e`).
        #[inline]
        #[target_feature(enable = "avx2")]
        fn new([bias, m0, exponent]: [__m256i; 3]) -> Self {
            let e = _mm256_sub_epi32(_mm256_setzero_si256(), exponent);
            let (c30, one) = (_mm256_set1_epi64x(1 << 30), _mm256_set1_epi64x(1));
            let k = |e64: __m256i| {
                let pow = _mm256_sllv_epi64(one, _mm256_add_epi64(e64, _mm256_set1_epi64x(30)));
                _mm256_add_epi64(c30, pow)
            };
            let low = _mm256_set1_epi64x(0xffff_ffff);
            Self {
                bias,
                m0,
                shift: _mm256_sub_epi32(e, _mm256_set1_epi32(1)),
                k_even: k(_mm256_and_si256(e, low)),
                k_odd: k(_mm256_srli_epi64(e, 32)),
            }
        }
    }

    /// Eight lanes of the folded rule: `x + bias` (saturating) requantized,
    /// plus `zp`, clamped to `[lo, hi]`. Where `m0 >= 0` and the right
    /// shift `e` is in `1..=31`, `requantize_narrow(x) = floor((x m0 + 2^30
    /// + 2^(30+e) - [x < 0] 2^31) / 2^(31+e))` (the rounding of
    /// [`crate::fixed::requantize_folded`], its constant in 64 bits): the
    /// high word of a 64-bit lane shifted by `e - 1`.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn folded_lanes(x: __m256i, p: &Folded8, zp: __m256i, [lo, hi]: [__m256i; 2]) -> __m256i {
        let x = saturating_add_lanes(x, p.bias);
        // [x < 0] 2^31 per 64-bit lane, of the even lanes and the odd.
        let c31 = _mm256_set1_epi64x(1 << 31);
        let neg = _mm256_srai_epi32(x, 31);
        let even = _mm256_add_epi64(_mm256_mul_epi32(x, p.m0), p.k_even);
        let even = _mm256_sub_epi64(even, _mm256_and_si256(neg, c31));
        let odd = _mm256_mul_epi32(_mm256_srli_epi64(x, 32), _mm256_srli_epi64(p.m0, 32));
        let odd = _mm256_add_epi64(odd, p.k_odd);
        let odd = _mm256_sub_epi64(odd, _mm256_and_si256(_mm256_srli_epi64(neg, 32), c31));
        let high = _mm256_blend_epi32(_mm256_srli_epi64(even, 32), odd, 0b1010_1010);
        let q = _mm256_add_epi32(_mm256_srav_epi32(high, p.shift), zp);
        _mm256_min_epi32(_mm256_max_epi32(q, lo), hi)
    }

    /// [`super::requant_rows`] by the folded rule (the table's `folds`) for
    /// the whole vectors of the flat `acc`, rows of `cout`. Lane `j` of
    /// vector `v` meets channel `(8 v + j) % cout`, and the vectors repeat
    /// every `lcm(cout, 8) / 8`, laid out first. Returns the values done (0
    /// for a repeat longer than [`MAX_REPEAT`]).
    ///
    /// # Safety
    /// AVX2 available; `out` at least as long as `acc`; `t` has `cout`
    /// channels.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn requant_folded(
        acc: &[i32],
        cout: usize,
        t: &RequantTable,
        zp: i32,
        act: Act,
        out: &mut [i8],
    ) -> usize {
        let repeat = cout / gcd(cout, 8);
        if cout == 0 || repeat > MAX_REPEAT {
            return 0;
        }
        // The repeat's lanes: the table's own where it is whole vectors.
        let raw: [[i32; 8 * SHORT_REPEAT]; 3];
        let lanes: [&[i32]; 3] = if cout.is_multiple_of(8) {
            [t.bias, t.m0, t.shift]
        } else if repeat <= SHORT_REPEAT {
            raw = [t.bias, t.m0, t.shift].map(|src| {
                let mut dst = [0; 8 * SHORT_REPEAT];
                for (w, &v) in dst[..8 * repeat].iter_mut().zip(src.iter().cycle()) {
                    *w = v;
                }
                dst
            });
            [&raw[0], &raw[1], &raw[2]]
        } else {
            return 0;
        };
        let mut p = [const { MaybeUninit::<Folded8>::uninit() }; MAX_REPEAT];
        for (v, f) in p[..repeat].iter_mut().enumerate() {
            // SAFETY: eight values of each lane array from 8 v < 8 repeat.
            f.write(Folded8::new(lanes.map(|l| unsafe {
                _mm256_loadu_si256(l[8 * v..8 * v + 8].as_ptr() as *const __m256i)
            })));
        }
        let zpv = _mm256_set1_epi32(zp);
        let clamp = [
            _mm256_set1_epi32(act.min as i32),
            _mm256_set1_epi32(act.max as i32),
        ];
        let whole = acc.len().min(out.len()) / 8 * 8;
        for (i, v) in (0..whole).step_by(8).zip((0..repeat).cycle()) {
            // SAFETY: `v < repeat`: written above; `i + 8 <= whole`: eight
            // values of `acc` and of `out`.
            unsafe {
                let x = _mm256_loadu_si256(acc.as_ptr().add(i) as *const __m256i);
                let q = folded_lanes(x, p[v].assume_init_ref(), zpv, clamp);
                store_i8x8(q, out.as_mut_ptr().add(i));
            }
        }
        whole
    }

    /// Eight lanes of [`crate::fixed::requantize`] for multipliers with
    /// `shift <= 0` and `m0 != i32::MIN`: SRDHM by `m0`, then RDBPOT by `-shift`.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(crate) fn requantize_lanes(x: __m256i, m0: __m256i, shift: __m256i) -> __m256i {
        // SRDHM: floor((x m0 + 2^30) / 2^31); the low 32 bits of a logical
        // 64-bit shift equal those of the arithmetic one.
        let nudge = _mm256_set1_epi64x(1 << 30);
        let even = _mm256_srli_epi64(_mm256_add_epi64(_mm256_mul_epi32(x, m0), nudge), 31);
        let odd = _mm256_mul_epi32(_mm256_srli_epi64(x, 32), _mm256_srli_epi64(m0, 32));
        let odd = _mm256_srli_epi64(_mm256_add_epi64(odd, nudge), 31);
        let r = _mm256_blend_epi32(even, _mm256_slli_epi64(odd, 32), 0b1010_1010);
        // RDBPOT by e = -shift, half away from zero.
        let one = _mm256_set1_epi32(1);
        let e = _mm256_sub_epi32(_mm256_setzero_si256(), shift);
        let mask = _mm256_sub_epi32(_mm256_sllv_epi32(one, e), one);
        let rem = _mm256_and_si256(r, mask);
        let thr = _mm256_add_epi32(
            _mm256_srli_epi32(mask, 1),
            _mm256_and_si256(_mm256_srai_epi32(r, 31), one),
        );
        _mm256_add_epi32(
            _mm256_srav_epi32(r, e),
            _mm256_and_si256(_mm256_cmpgt_epi32(rem, thr), one),
        )
    }

    /// Eight lanes of `i32::saturating_add`.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(crate) fn saturating_add_lanes(a: __m256i, b: __m256i) -> __m256i {
        let sum = _mm256_add_epi32(a, b);
        let ovf = _mm256_and_si256(_mm256_xor_si256(a, sum), _mm256_xor_si256(b, sum));
        let sat = _mm256_xor_si256(_mm256_srai_epi32(a, 31), _mm256_set1_epi32(i32::MAX));
        _mm256_blendv_epi8(sum, sat, _mm256_srai_epi32(ovf, 31))
    }

    /// `clamp(q + zp, lo, hi)` with the scalar rule's saturating add: `q` is
    /// bounded first so adding the zero point cannot wrap, and the int8
    /// clamp then gives the same result.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(crate) fn add_zp_clamp_lanes(q: __m256i, zp: __m256i, lo: __m256i, hi: __m256i) -> __m256i {
        let q = _mm256_max_epi32(
            _mm256_min_epi32(q, _mm256_set1_epi32(1 << 30)),
            _mm256_set1_epi32(-(1 << 30)),
        );
        _mm256_min_epi32(_mm256_max_epi32(_mm256_add_epi32(q, zp), lo), hi)
    }

    /// Store eight lanes already in `-128..=127` as bytes at `out`.
    ///
    /// # Safety
    /// `out` points at 8 writable bytes.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(crate) unsafe fn store_i8x8(v: __m256i, out: *mut i8) {
        // packs work per 128-bit lane: lane 0 ends with v0..v3 in its low
        // dword, lane 1 with v4..v7.
        let p = _mm256_packs_epi16(_mm256_packs_epi32(v, v), _mm256_setzero_si256());
        let lo = _mm256_cvtsi256_si32(p) as u32 as u64;
        let hi = _mm256_extract_epi32(p, 4) as u32 as u64;
        // SAFETY: the caller guarantees 8 bytes.
        unsafe { core::ptr::write_unaligned(out as *mut u64, lo | (hi << 32)) };
    }

    /// Eight lanes of the scalar rule.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn lanes(
        acc: __m256i,
        bias: __m256i,
        m0: __m256i,
        shift: __m256i,
        zp: __m256i,
        lo: __m256i,
        hi: __m256i,
    ) -> __m256i {
        let x = saturating_add_lanes(acc, bias);
        add_zp_clamp_lanes(requantize_lanes(x, m0, shift), zp, lo, hi)
    }

    /// # Safety
    /// AVX2 available; `acc.len() == out.len()`, a multiple of `cout` long rows.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn requant_rows(
        acc: &[i32],
        cout: usize,
        t: &RequantTable,
        zp: i32,
        act: Act,
        out: &mut [i8],
    ) {
        let body = cout & !7;
        let (zpv, lo, hi) = (
            _mm256_set1_epi32(zp),
            _mm256_set1_epi32(act.min as i32),
            _mm256_set1_epi32(act.max as i32),
        );
        let ld = |s: &[i32], i: usize| -> __m256i {
            // SAFETY: i + 8 <= body <= s.len().
            unsafe { _mm256_loadu_si256(s[i..i + 8].as_ptr() as *const __m256i) }
        };
        for (row_acc, row_out) in acc.chunks(cout).zip(out.chunks_mut(cout)) {
            let mut c = 0;
            while c < body.min(row_acc.len()) {
                let v = lanes(
                    ld(row_acc, c),
                    ld(t.bias, c),
                    ld(t.m0, c),
                    ld(t.shift, c),
                    zpv,
                    lo,
                    hi,
                );
                // SAFETY: c + 8 <= body <= row_out.len().
                unsafe { store_i8x8(v, row_out[c..c + 8].as_mut_ptr()) };
                c += 8;
            }
            for (k, (o, &a)) in row_out.iter_mut().zip(row_acc).enumerate().skip(c) {
                *o = t.scalar(k, a, zp, act);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::encode_channel_params;
    use crate::nn::testutil::Lcg;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn vector_and_narrow_equal_scalar(
            rows in 1usize..20,
            cout in prop_oneof![1usize..80, 500usize..530],
            seed in any::<u64>(),
            wide in any::<bool>(),
            folds in any::<bool>(),
        ) {
            let mut rng = Lcg(seed);
            let params: std::vec::Vec<_> = (0..cout).map(|_| {
                let bias = if wide { rng.range(i32::MIN as i64, i32::MAX as i64) as i32 } else { rng.range(-5000, 5000) as i32 };
                // Normalised mantissas of either sign (what a valid blob holds).
                let mag = rng.range(1i64 << 30, (1i64 << 31) - 1);
                // `folds`: what the folded lanes take (m0 >= 0, a right shift).
                let m0 = if folds || rng.range(0, 1) == 0 { mag } else { -mag } as i32;
                let m0 = if rng.range(0, 15) == 0 { 0 } else { m0 };
                let shift = rng.range(-31, if folds { -1 } else { 0 }) as i32;
                let m = Multiplier { m0, shift };
                (bias, m)
            }).collect();
            let bytes = encode_channel_params(&params);
            let cp = ChannelParams::new(&bytes).unwrap();
            let mut words = std::vec![0; requant_table_len(cout)];
            let t = RequantTable::decode(&cp, &mut words);
            let acc: std::vec::Vec<i32> = (0..rows * cout).map(|_| if wide { rng.range(i32::MIN as i64, i32::MAX as i64) as i32 } else { rng.range(-1 << 20, 1 << 20) as i32 }).collect();
            let zp = rng.range(-128, 127) as i32;
            let act = Act { min: rng.range(-128, 0) as i8, max: rng.range(0, 127) as i8 };
            let mut want = std::vec![0i8; rows * cout];
            requant_rows(Isa::Scalar, &acc, cout, &t, zp, act, &mut want);
            let mut narrow = std::vec![0i8; rows * cout];
            requant_rows_narrow(&acc, cout, &t, zp, act, &mut narrow);
            prop_assert_eq!(&narrow, &want, "narrow");
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                let mut got = std::vec![0i8; rows * cout];
                requant_rows(isa, &acc, cout, &t, zp, act, &mut got);
                prop_assert_eq!(&got, &want, "{:?}", isa);
            }
        }
    }
}
