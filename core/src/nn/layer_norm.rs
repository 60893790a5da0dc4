//! Layer normalisation over the channels of each row, in integers only.
//!
//! With `C` channels, `d_i = C x_i - sum(x)` is `C` times the deviation from
//! the mean, exactly. `t = 2^8 sum(d_i^2) / C + eps_c2` equals
//! `2^8 C^2 (var + eps / s_in^2)` (8 fraction bits keep an epsilon below one
//! input step squared from rounding to zero), so `n_i = d_i / sqrt(t)` is the normalised value;
//! it is formed in Q12 with an integer square root (a fixed-point inverse
//! square root, computed once per row). Then per channel
//! `q = out_zp + beta_c + requantize(n_q12, gamma_c)` where the channel
//! parameters hold `beta_c = round(beta / s_out)` and
//! `gamma_c = gamma / (s_out 2^12)`.

use super::{ChannelParams, NnError, check_len};
use crate::fixed::{DivU64, is_narrow, isqrt_u64, requantize, requantize_narrow};

/// Fraction bits of `t` (and of `eps_c2`).
const T_FRAC_BITS: u32 = 8;

/// Largest channel count accepted (keeps every intermediate in 64 bits).
pub const MAX_LAYER_NORM_CHANNELS: usize = 4096;

/// Parameters of a layer norm.
#[derive(Clone, Copy, Debug)]
pub struct LayerNormArgs<'a> {
    /// Rows (tokens).
    pub rows: usize,
    /// Channels normalised together.
    pub channels: usize,
    /// Input zero point (cancels out; kept for the record and checks).
    pub in_zp: i32,
    /// Output zero point.
    pub out_zp: i32,
    /// `round(eps / s_in^2 * C^2 * 2^8)`.
    pub eps_c2: u64,
    /// Per channel: `(beta_c, gamma_c)` as described above.
    pub params: ChannelParams<'a>,
}

/// `eps_c2` for a float epsilon and input scale.
pub fn layer_norm_eps(eps: f64, s_in: f32, channels: usize) -> u64 {
    let v = eps / (s_in as f64 * s_in as f64)
        * (channels as f64)
        * (channels as f64)
        * (1u64 << T_FRAC_BITS) as f64;
    if v >= 1.8e19 {
        u64::MAX
    } else {
        crate::fixed::round_half_away_f64(v.max(0.0)) as u64
    }
}

/// Fraction bits of the normalised value.
pub const NORM_FRAC_BITS: u32 = 12;

/// Normalise each row.
pub fn layer_norm_s8(a: &LayerNormArgs, input: &[i8], output: &mut [i8]) -> Result<(), NnError> {
    let c = a.channels;
    if a.rows == 0 || c == 0 {
        return Err(NnError::Shape);
    }
    if c > MAX_LAYER_NORM_CHANNELS || a.params.len() != c {
        return Err(NnError::Param);
    }
    let n = a.rows.checked_mul(c).ok_or(NnError::Shape)?;
    check_len(input.len(), n)?;
    check_len(output.len(), n)?;
    let cc = c as i64;
    for (row, out) in input.chunks_exact(c).zip(output.chunks_exact_mut(c)) {
        let sum: i64 = row.iter().map(|&x| x as i64).sum();
        let ss: u64 = row
            .iter()
            .map(|&x| (x as i64 * cc - sum).unsigned_abs().pow(2))
            .sum();
        let t = (ss.saturating_mul(1 << T_FRAC_BITS) / c as u64).saturating_add(a.eps_c2);
        // 256 sqrt(t / 2^8), at least 1 so the division below is defined.
        let root = isqrt_u64(t.saturating_mul(1 << (16 - T_FRAC_BITS))).max(1) as i64;
        let (by_root, half) = (DivU64::new(root as u64), root as u64 / 2);
        for (ch, (o, &x)) in out.iter_mut().zip(row).enumerate() {
            let d = x as i64 * cc - sum;
            // n in Q12: d * 2^12 * 256 / root, rounded half away from zero
            // (|num| < 2^41: |d| <= 255 * 4096).
            let num = d << (NORM_FRAC_BITS + 8);
            let q = by_root.quotient(num.unsigned_abs() + half) as i64;
            let nq = if num >= 0 { q } else { -q };
            let nq = nq.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
            let (beta, gamma) = a.params.get(ch);
            let scaled = if is_narrow(gamma) {
                requantize_narrow(nq, gamma)
            } else {
                requantize(nq, gamma)
            };
            let v = scaled.saturating_add(beta).saturating_add(a.out_zp);
            *o = v.clamp(-128, 127) as i8;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed::Multiplier;
    use crate::nn::testutil::*;
    use proptest::prelude::*;
    use std::vec::Vec;

    proptest! {
        #[test]
        fn matches_float_reference(rows in 1usize..5, c in 2usize..100, seed in any::<u64>()) {
            let mut rng = Lcg(seed);
            let x = QTensor::random(&mut rng, rows * c);
            let gamma: Vec<f64> = (0..c).map(|_| 0.5 + rng.unit() * 0.5).collect();
            let beta: Vec<f64> = (0..c).map(|_| rng.unit() * 0.2).collect();
            let eps = 1e-5;
            let xf = x.dequant();
            let mut real = Vec::new();
            for r in 0..rows {
                let row = &xf[r * c..(r + 1) * c];
                let mean = row.iter().sum::<f64>() / c as f64;
                let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / c as f64;
                for ch in 0..c {
                    real.push((row[ch] - mean) / (var + eps).sqrt() * gamma[ch] + beta[ch]);
                }
            }
            let oq = OutQuant::covering(&real, &mut rng);
            let params: Vec<(i32, Multiplier)> = (0..c)
                .map(|ch| (
                    crate::fixed::round_half_away_f64(beta[ch] / oq.scale as f64) as i32,
                    Multiplier::from_f64(gamma[ch] / (oq.scale as f64 * 4096.0)).unwrap(),
                ))
                .collect();
            let bytes = encode_channel_params(&params);
            let args = LayerNormArgs { rows, channels: c, in_zp: x.zp, out_zp: oq.zp,
                eps_c2: layer_norm_eps(eps, x.scale, c), params: ChannelParams::new(&bytes).unwrap() };
            let mut got = std::vec![0; rows * c];
            layer_norm_s8(&args, &x.q, &mut got).unwrap();
            // beta is rounded separately from the product: up to two roundings.
            assert_within(&got, &oq.quantize(&real, crate::nn::Act::NONE), 2)?;
        }
    }

    #[test]
    fn constant_row_gives_beta() {
        let bytes = encode_channel_params(
            &[(
                5,
                Multiplier {
                    m0: 1 << 30,
                    shift: 0,
                },
            ); 4],
        );
        let args = LayerNormArgs {
            rows: 1,
            channels: 4,
            in_zp: 0,
            out_zp: -3,
            eps_c2: 0,
            params: ChannelParams::new(&bytes).unwrap(),
        };
        let mut out = [0i8; 4];
        layer_norm_s8(&args, &[7, 7, 7, 7], &mut out).unwrap();
        assert_eq!(out, [2; 4]);
    }
}
