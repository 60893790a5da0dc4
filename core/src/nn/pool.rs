//! Max pooling and global average pooling, int8.

use super::window::{Dims, Window};
use super::{Act, NnError, check_len};
use crate::fixed::{Multiplier, requantize};

/// Max pooling; the output has the input's scale and zero point. Padded
/// positions are ignored (never win the max).
pub fn max_pool_s8(
    input_dims: Dims,
    output_dims: Dims,
    w: &Window,
    act: Act,
    input: &[i8],
    output: &mut [i8],
) -> Result<(), NnError> {
    w.check_forward(input_dims, output_dims)?;
    if input_dims.c != output_dims.c || !act.is_valid() {
        return Err(NnError::Shape);
    }
    check_len(input.len(), input_dims.elems()?)?;
    check_len(output.len(), output_dims.elems()?)?;
    let c = input_dims.c as usize;
    for oy in 0..output_dims.h as usize {
        for ox in 0..output_dims.w as usize {
            let out = &mut output[(oy * output_dims.w as usize + ox) * c..][..c];
            out.fill(i8::MIN);
            for ky in 0..w.k_h as usize {
                let iy = (oy * w.stride_h as usize + ky * w.dilation as usize) as isize
                    - w.pad_top as isize;
                if iy < 0 || iy >= input_dims.h as isize {
                    continue;
                }
                for kx in 0..w.k_w as usize {
                    let ix = (ox * w.stride_w as usize + kx * w.dilation as usize) as isize
                        - w.pad_left as isize;
                    if ix < 0 || ix >= input_dims.w as isize {
                        continue;
                    }
                    let px = &input[(iy as usize * input_dims.w as usize + ix as usize) * c..][..c];
                    max_into(out, px);
                }
            }
            if (act.min, act.max) != (i8::MIN, i8::MAX) {
                for o in out.iter_mut() {
                    *o = (*o).clamp(act.min, act.max);
                }
            }
        }
    }
    Ok(())
}

/// `out[i] = max(out[i], x[i])`; on the Cortex-M DSP path four lanes at a
/// time (SSUB8 then SEL), where the per-byte loop costs ~8 instructions.
fn max_into(out: &mut [i8], x: &[i8]) {
    let n = out.len().min(x.len());
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    let n = {
        let words = n & !3;
        dsp::max_words(&mut out[..words], &x[..words]);
        for (o, &x) in out[words..n].iter_mut().zip(&x[words..n]) {
            *o = (*o).max(x);
        }
        0
    };
    for (o, &x) in out[..n].iter_mut().zip(&x[..n]) {
        *o = (*o).max(x);
    }
}

#[cfg(all(target_arch = "arm", feature = "dsp"))]
mod dsp {
    /// `out = max(out, x)` bytewise, signed, a word at a time (lengths
    /// equal, multiples of 4).
    pub(super) fn max_words(out: &mut [i8], x: &[i8]) {
        for (o, x) in out.chunks_exact_mut(4).zip(x.chunks_exact(4)) {
            // SAFETY: both chunks hold 4 bytes; unaligned word access is
            // allowed on Armv7E-M.
            unsafe {
                let a = core::ptr::read_unaligned(o.as_ptr() as *const u32);
                let b = core::ptr::read_unaligned(x.as_ptr() as *const u32);
                let m: u32;
                // SSUB8 sets each byte's GE flag where a >= b; SEL takes those from a.
                core::arch::asm!(
                    "ssub8 {t}, {a}, {b}",
                    "sel {m}, {a}, {b}",
                    a = in(reg) a,
                    b = in(reg) b,
                    t = out(reg) _,
                    m = lateout(reg) m,
                    options(pure, nomem, nostack),
                );
                core::ptr::write_unaligned(o.as_mut_ptr() as *mut u32, m);
            }
        }
    }
}

/// Largest pixel count global average pooling accepts (keeps the i32 sum exact).
pub const MAX_POOL_PIXELS: usize = 1 << 23;

/// Mean over all pixels of each channel: `out = zp_out + requantize(sum(x - zp_in), mult)`
/// with `mult = s_in / (s_out * pixels)`. `acc` needs `c` words.
pub fn global_avg_pool_s8(
    input_dims: Dims,
    in_zp: i32,
    out_zp: i32,
    mult: Multiplier,
    input: &[i8],
    output: &mut [i8],
    acc: &mut [i32],
) -> Result<(), NnError> {
    let c = input_dims.c as usize;
    if !mult.is_valid() || input_dims.pixels() > MAX_POOL_PIXELS {
        return Err(NnError::Param);
    }
    check_len(input.len(), input_dims.elems()?)?;
    check_len(output.len(), c)?;
    if acc.len() < c {
        return Err(NnError::ScratchTooSmall);
    }
    let acc = &mut acc[..c];
    acc.fill(0);
    for px in input.chunks_exact(c) {
        for (s, &x) in acc.iter_mut().zip(px) {
            *s += x as i32 - in_zp;
        }
    }
    for (o, &s) in output.iter_mut().zip(acc.iter()) {
        *o = requantize(s, mult).saturating_add(out_zp).clamp(-128, 127) as i8;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testutil::*;
    use proptest::prelude::*;

    #[test]
    fn global_pool_saturates_instead_of_overflowing_at_the_zero_point() {
        let dims = Dims::new(2, 2, 1);
        let mult = Multiplier {
            m0: i32::MAX,
            shift: 30,
        };
        let (mut out, mut acc) = ([0i8; 1], [0i32; 1]);
        global_avg_pool_s8(dims, -128, 127, mult, &[127; 4], &mut out, &mut acc).unwrap();
        assert_eq!(out, [127]);
    }

    proptest! {
        #[test]
        fn max_pool_matches_reference(h in 1u16..10, w in 1u16..10, c in 1u16..5, k in 1u8..4, s in 1u8..3, p in 0u8..2, seed in any::<u64>()) {
            let win = Window::square(k, s, p);
            let d = Dims::new(h, w, c);
            let out = win.forward_out(h, w);
            prop_assume!(out.is_ok(), "the window does not fit the input");
            let (oh, ow) = out.unwrap();
            prop_assume!(p < k);
            let o = Dims::new(oh as u16, ow as u16, c);
            let mut rng = Lcg(seed);
            let x = QTensor::random(&mut rng, d.elems().unwrap());
            let mut got = std::vec![0; o.elems().unwrap()];
            max_pool_s8(d, o, &win, Act::NONE, &x.q, &mut got).unwrap();
            for oy in 0..oh { for ox in 0..ow { for ch in 0..c as usize {
                let mut m = i8::MIN;
                for ky in 0..k as isize { for kx in 0..k as isize {
                    let iy = (oy * s as usize) as isize - p as isize + ky;
                    let ix = (ox * s as usize) as isize - p as isize + kx;
                    if iy >= 0 && ix >= 0 && iy < h as isize && ix < w as isize {
                        m = m.max(x.q[(iy as usize * w as usize + ix as usize) * c as usize + ch]);
                    }
                }}
                prop_assert_eq!(got[(oy * ow + ox) * c as usize + ch], m);
            }}}
        }

        #[test]
        fn avg_pool_matches_reference(pixels in 1u16..60, c in 1u16..9, seed in any::<u64>()) {
            let mut rng = Lcg(seed);
            let d = Dims::new(1, pixels, c);
            let x = QTensor::random(&mut rng, d.elems().unwrap());
            let xf = x.dequant();
            let real: std::vec::Vec<f64> = (0..c as usize)
                .map(|ch| (0..pixels as usize).map(|p| xf[p * c as usize + ch]).sum::<f64>() / pixels as f64)
                .collect();
            let oq = OutQuant::covering(&real, &mut rng);
            let mult = Multiplier::from_f64(x.scale as f64 / (oq.scale as f64 * pixels as f64)).unwrap();
            let mut got = std::vec![0; c as usize];
            let mut acc = std::vec![0; c as usize];
            global_avg_pool_s8(d, x.zp, oq.zp, mult, &x.q, &mut got, &mut acc).unwrap();
            assert_within_one(&got, &oq.quantize(&real, Act::NONE))?;
        }
    }
}
