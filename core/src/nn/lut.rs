//! Element-wise functions by 256-entry lookup table (GELU, ReLU, or any
//! function of one int8 value). The table is computed on the host for the
//! input and output quantization; here it is only indexed.

use super::{NnError, check_len};

/// Entries of a table: one per int8 value, index `q + 128`.
pub const LUT_LEN: usize = 256;

/// `out[i] = table[in[i] + 128]`.
pub fn lut_s8(table: &[i8], input: &[i8], output: &mut [i8]) -> Result<(), NnError> {
    check_len(table.len(), LUT_LEN)?;
    check_len(output.len(), input.len())?;
    for (o, &x) in output.iter_mut().zip(input) {
        *o = table[(x as i32 + 128) as usize];
    }
    Ok(())
}

/// Tabulate `f` for the given input and output quantization.
pub fn build_lut(
    input: crate::quant::QParams,
    output: crate::quant::QParams,
    f: impl Fn(f64) -> f64,
) -> [i8; LUT_LEN] {
    let mut t = [0i8; LUT_LEN];
    for (i, e) in t.iter_mut().enumerate() {
        let x = input.dequantize((i as i32 - 128) as i8) as f64;
        *e = output.quantize(f(x) as f32);
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::quant::QParams;

    #[test]
    fn relu_table() {
        let q = QParams {
            scale: 0.1,
            zero_point: -10,
        };
        let t = build_lut(q, q, |x| x.max(0.0));
        let input: std::vec::Vec<i8> = (-128..=127).collect();
        let mut out = std::vec![0; 256];
        lut_s8(&t, &input, &mut out).unwrap();
        for (&x, &y) in input.iter().zip(&out) {
            assert_eq!(y, x.max(-10));
        }
        assert_eq!(
            lut_s8(&t[..255], &input, &mut out),
            Err(crate::nn::NnError::BufferSize)
        );
    }
}
