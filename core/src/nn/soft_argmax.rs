//! Spatial soft-argmax: K heatmaps `[h, w, K]` to K expected positions.
//!
//! Per channel, `p(y, x) = softmax(beta * heat)` over all pixels (by
//! exponential table, `beta` folded into `mult`), and the output is
//! `E[(x + 0.5) / w]`, `E[(y + 0.5) / h]` in Q16 (65536 = 1): normalised image
//! coordinates of pixel centres, computed with exact 64-bit sums.

use super::softmax::{ExpTable, exp_index};
use super::window::Dims;
use super::{NnError, check_len};
use crate::fixed::Multiplier;

/// Fraction bits of the output coordinates.
pub const COORD_FRAC_BITS: u32 = 16;

/// Largest heatmap accepted (pixels; keeps the 64-bit sums exact).
pub const MAX_HEATMAP_PIXELS: usize = 1 << 24;

/// `out[2k] = x_k`, `out[2k + 1] = y_k` in Q16. `mult` = `s_in beta / step`.
pub fn soft_argmax_s8(
    dims: Dims,
    mult: Multiplier,
    table: &ExpTable,
    input: &[i8],
    out: &mut [i32],
) -> Result<(), NnError> {
    let k = dims.c as usize;
    if !mult.is_valid() || dims.pixels() > MAX_HEATMAP_PIXELS {
        return Err(NnError::Param);
    }
    if dims.pixels() == 0 {
        // No pixel to weigh (and no row to walk).
        return Err(NnError::Shape);
    }
    check_len(input.len(), dims.elems()?)?;
    check_len(out.len(), 2 * k)?;
    let (w, h) = (dims.w as u64, dims.h as u64);
    // `max - v` is 0..=255: its exponentials once, not a requantization
    // per pixel.
    let mut exp = [0u32; 256];
    for (d, e) in exp.iter_mut().enumerate() {
        *e = table.get(exp_index(d as i32, mult));
    }
    for ch in 0..k {
        let max = input.iter().skip(ch).step_by(k).copied().max().unwrap_or(0) as i32;
        let (mut s, mut sx, mut sy) = (0u64, 0u64, 0u64);
        for (y, row) in input.chunks(w as usize * k).enumerate() {
            let (mut rs, mut rx) = (0u64, 0u64);
            for (x, px) in row.chunks_exact(k).enumerate() {
                let e = exp[(max - px[ch] as i32) as usize & 255] as u64;
                rs += e;
                rx += e * (2 * x as u64 + 1);
            }
            s += rs;
            sx += rx;
            sy += rs * (2 * y as u64 + 1);
        }
        // s >= table[0] > 0 (the maximum's own entry).
        // 128-bit so the shifted numerator cannot overflow for any accepted size.
        let q = |num: u64, den: u64| {
            let (num, den) = (num as u128, den as u128);
            (((num << COORD_FRAC_BITS) + den / 2) / den) as i32
        };
        out[2 * ch] = q(sx, 2 * w * s);
        out[2 * ch + 1] = q(sy, 2 * h * s);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::softmax::{DEFAULT_EXP_RANGE, exp_table_bytes};
    use crate::nn::testutil::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn matches_float_soft_argmax(h in 1u16..20, w in 1u16..20, k in 1u16..6, seed in any::<u64>()) {
            let mut rng = Lcg(seed);
            let d = Dims::new(h, w, k);
            let x = QTensor::random(&mut rng, d.elems().unwrap());
            let beta = 1.0 + rng.unit().abs() * 20.0;
            let step = DEFAULT_EXP_RANGE / 255.0;
            let tb = exp_table_bytes(step);
            let mult = Multiplier::from_f64(x.scale as f64 * beta / step).unwrap();
            let mut out = std::vec![0; 2 * k as usize];
            soft_argmax_s8(d, mult, &ExpTable::new(&tb).unwrap(), &x.q, &mut out).unwrap();
            let xf = x.dequant();
            for ch in 0..k as usize {
                let vals: std::vec::Vec<f64> = (0..d.pixels()).map(|p| xf[p * k as usize + ch] * beta).collect();
                let m = vals.iter().cloned().fold(f64::MIN, f64::max);
                let e: std::vec::Vec<f64> = vals.iter().map(|v| (v - m).exp()).collect();
                let s: f64 = e.iter().sum();
                let ex: f64 = e.iter().enumerate().map(|(p, v)| v * ((p % w as usize) as f64 + 0.5) / w as f64).sum::<f64>() / s;
                let ey: f64 = e.iter().enumerate().map(|(p, v)| v * ((p / w as usize) as f64 + 0.5) / h as f64).sum::<f64>() / s;
                let gx = out[2 * ch] as f64 / 65536.0;
                let gy = out[2 * ch + 1] as f64 / 65536.0;
                // Table rounding moves each weight by a few per cent: a small
                // fraction of the image at most.
                prop_assert!((gx - ex).abs() < 0.03 && (gy - ey).abs() < 0.03, "({gx},{gy}) vs ({ex},{ey})");
            }
        }
    }

    #[test]
    fn peak_gives_its_centre() {
        let d = Dims::new(4, 8, 1);
        let mut x = std::vec![-128i8; 32];
        x[2 * 8 + 5] = 127;
        let tb = exp_table_bytes(DEFAULT_EXP_RANGE / 255.0);
        let mut out = [0; 2];
        soft_argmax_s8(
            d,
            Multiplier::from_f64(1.0).unwrap(),
            &ExpTable::new(&tb).unwrap(),
            &x,
            &mut out,
        )
        .unwrap();
        assert_eq!(
            out,
            [(5.5 / 8.0 * 65536.0) as i32, (2.5 / 4.0 * 65536.0) as i32]
        );
    }
}
