//! Float <-> int8 conventions (TFLite): how a real range becomes a scale and a
//! zero point. Used by the host-side builder and the kernel tests; the
//! kernels themselves never touch floats.

use crate::fixed::round_half_away_f64;

/// Scale and zero point of a per-tensor asymmetric int8 tensor.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QParams {
    /// Real value of one step.
    pub scale: f32,
    /// Integer that stands for real 0.
    pub zero_point: i32,
}

impl QParams {
    /// Parameters that cover `[min, max]` (widened to contain 0) in 255 steps.
    pub fn from_range(min: f32, max: f32) -> QParams {
        let (min, max) = (min.min(0.0) as f64, max.max(0.0) as f64);
        let span = max - min;
        let scale = if span > 0.0 && span.is_finite() {
            span / 255.0
        } else {
            1.0 / 255.0
        };
        let zp = round_half_away_f64(-128.0 - min / scale).clamp(-128.0, 127.0) as i32;
        QParams {
            scale: scale as f32,
            zero_point: zp,
        }
    }

    /// Quantize one value, saturating.
    pub fn quantize(&self, x: f32) -> i8 {
        let q = round_half_away_f64(x as f64 / self.scale as f64) + self.zero_point as f64;
        q.clamp(-128.0, 127.0) as i8
    }

    /// Real value of `q`.
    pub fn dequantize(&self, q: i8) -> f32 {
        self.scale * (q as i32 - self.zero_point) as f32
    }
}

/// Scale of symmetric weights `[-127, 127]` covering `max_abs`.
pub fn symmetric_scale(max_abs: f32) -> f32 {
    if max_abs > 0.0 && max_abs.is_finite() {
        max_abs / 127.0
    } else {
        1.0
    }
}

/// Quantize a weight symmetrically, clamped to `[-127, 127]`.
pub fn quantize_symmetric(x: f32, scale: f32) -> i8 {
    round_half_away_f64(x as f64 / scale as f64).clamp(-127.0, 127.0) as i8
}

/// Quantize a bias into the accumulator's scale `s_in * s_w`, saturating.
pub fn quantize_bias(b: f32, acc_scale: f64) -> i32 {
    round_half_away_f64(b as f64 / acc_scale).clamp(i32::MIN as f64, i32::MAX as f64) as i32
}
