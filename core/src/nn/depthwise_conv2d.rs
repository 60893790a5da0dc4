//! Depthwise 2-D convolution with a channel multiplier, int8 in / int8 out.
//!
//! Weights are `[k_h][k_w][cout]` with `cout = cin * multiplier` (TFLite's
//! 1HWO); output channel `o` reads input channel `o / multiplier`. The
//! accumulation runs over taps outermost and channels innermost, which the
//! compiler vectorises; no hand-written fast path (no model here uses it hot).

use super::conv2d::requant_row;
use super::window::Dims;
use super::{NnError, check_len};

/// Arguments of the kernel (the convolution family's shared set).
pub type DepthwiseArgs<'a> = super::conv2d::ConvArgs<'a>;

/// Scratch (i32 words): one row of accumulators.
pub fn depthwise_scratch_len(output: Dims) -> usize {
    output.c as usize
}

/// Validate shapes, parameters and buffer lengths.
pub fn depthwise_check(
    a: &DepthwiseArgs,
    input: usize,
    weights: usize,
    output: usize,
    scratch: usize,
) -> Result<(), NnError> {
    a.window.check_forward(a.input, a.output)?;
    if !a.output.c.is_multiple_of(a.input.c)
        || !a.act.is_valid()
        || a.params.len() != a.output.c as usize
    {
        return Err(NnError::Param);
    }
    check_len(input, a.input.elems()?)?;
    check_len(output, a.output.elems()?)?;
    check_len(
        weights,
        a.window.k_h as usize * a.window.k_w as usize * a.output.c as usize,
    )?;
    if scratch < depthwise_scratch_len(a.output) {
        return Err(NnError::ScratchTooSmall);
    }
    Ok(())
}

/// Run the depthwise convolution.
pub fn depthwise_conv2d_s8(
    a: &DepthwiseArgs,
    input: &[i8],
    weights: &[i8],
    output: &mut [i8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    depthwise_check(a, input.len(), weights.len(), output.len(), scratch.len())?;
    let (cin, cout) = (a.input.c as usize, a.output.c as usize);
    let mult = cout / cin;
    let acc = &mut scratch[..cout];
    let w = &a.window;
    for oy in 0..a.output.h as usize {
        for ox in 0..a.output.w as usize {
            acc.fill(0);
            for ky in 0..w.k_h as usize {
                let iy = (oy * w.stride_h as usize + ky * w.dilation as usize) as isize
                    - w.pad_top as isize;
                if iy < 0 || iy >= a.input.h as isize {
                    continue;
                }
                for kx in 0..w.k_w as usize {
                    let ix = (ox * w.stride_w as usize + kx * w.dilation as usize) as isize
                        - w.pad_left as isize;
                    if ix < 0 || ix >= a.input.w as isize {
                        continue;
                    }
                    let px =
                        &input[(iy as usize * a.input.w as usize + ix as usize) * cin..][..cin];
                    let wt = &weights[(ky * w.k_w as usize + kx) * cout..][..cout];
                    for (o, (s, &wv)) in acc.iter_mut().zip(wt).enumerate() {
                        *s += (px[o / mult] as i32 - a.in_zp) * wv as i32;
                    }
                }
            }
            let out = &mut output[(oy * a.output.w as usize + ox) * cout..][..cout];
            requant_row(acc, &a.params, a.out_zp, a.act, out);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testutil::*;
    use crate::nn::window::Window;
    use crate::nn::{Act, ChannelParams};
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn matches_float_reference(h in 1u16..9, w in 1u16..9, cin in 1u16..6, mult in 1u16..3,
            k in 1u8..4, s in 1u8..3, p in 0u8..2, seed in any::<u64>()) {
            let win = Window::square(k, s, p);
            let d = Dims::new(h, w, cin);
            let out = win.forward_out(h, w);
            prop_assume!(out.is_ok(), "the window does not fit the input");
            let (oh, ow) = out.unwrap();
            let cout = cin * mult;
            let o = Dims::new(oh as u16, ow as u16, cout);
            let mut rng = Lcg(seed);
            let qin = QTensor::random(&mut rng, d.elems().unwrap());
            let taps = (k as usize).pow(2);
            // Layout [tap][cout]: channel c, tap t at t * cout + c.
            let wq = PerChannelWeights::from_layout(&mut rng, cout as usize, taps, |c, t| t * cout as usize + c);
            let wf = wq.dequant_with(|j| j % cout as usize);
            let bias: std::vec::Vec<f64> = (0..cout).map(|_| rng.unit() * 0.3).collect();
            let xf = qin.dequant();
            let mut real = std::vec![0.0; o.elems().unwrap()];
            for oy in 0..oh { for ox in 0..ow { for co in 0..cout as usize {
                let mut acc = bias[co];
                for ky in 0..k as usize { for kx in 0..k as usize {
                    let iy = (oy * s as usize + ky) as isize - p as isize;
                    let ix = (ox * s as usize + kx) as isize - p as isize;
                    if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize { continue; }
                    acc += xf[(iy as usize * w as usize + ix as usize) * cin as usize + co / mult as usize]
                        * wf[(ky * k as usize + kx) * cout as usize + co];
                }}
                real[(oy * ow + ox) * cout as usize + co] = acc;
            }}}
            let oq = OutQuant::covering(&real, &mut rng);
            let params = wq.channel_params(&bias, qin.scale, oq.scale);
            let args = DepthwiseArgs { input: d, output: o, window: win, in_zp: qin.zp, out_zp: oq.zp,
                params: ChannelParams::new(&params).unwrap(), act: Act::NONE };
            let mut scratch = std::vec![0; depthwise_scratch_len(o)];
            let mut got = std::vec![0; o.elems().unwrap()];
            depthwise_conv2d_s8(&args, &qin.q, &wq.q, &mut got, &mut scratch).unwrap();
            assert_within_one(&got, &oq.quantize(&real, Act::NONE))?;
        }
    }
}
