//! Tensor dimensions and the sliding window of convolutions and pooling.

use super::NnError;
use serde::{Deserialize, Serialize};

/// Height, width and channels of an NHWC tensor (batch 1). Token sequences are
/// `h = 1, w = tokens`, so a linear layer treats every pixel as a row.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    /// Rows.
    pub h: u16,
    /// Columns.
    pub w: u16,
    /// Channels.
    pub c: u16,
}

impl Dims {
    /// `h x w x c`.
    pub const fn new(h: u16, w: u16, c: u16) -> Self {
        Self { h, w, c }
    }

    /// `h * w * c`, or `Shape` for a zero dimension.
    pub fn elems(&self) -> Result<usize, NnError> {
        super::elems(self.h as usize, self.w as usize, self.c as usize)
    }

    /// `h * w`: the number of pixels (rows for a linear layer).
    pub fn pixels(&self) -> usize {
        self.h as usize * self.w as usize
    }
}

/// Kernel size, stride, padding and dilation of a 2-D window.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Window {
    /// Kernel height.
    pub k_h: u8,
    /// Kernel width.
    pub k_w: u8,
    /// Vertical stride.
    pub stride_h: u8,
    /// Horizontal stride.
    pub stride_w: u8,
    /// Dilation (both axes).
    pub dilation: u8,
    /// Padding before the first row.
    pub pad_top: u8,
    /// Padding before the first column.
    pub pad_left: u8,
    /// Padding after the last row.
    pub pad_bottom: u8,
    /// Padding after the last column.
    pub pad_right: u8,
}

impl Window {
    /// Square kernel `k`, stride `s`, symmetric padding `p`, no dilation.
    pub const fn square(k: u8, s: u8, p: u8) -> Self {
        Self {
            k_h: k,
            k_w: k,
            stride_h: s,
            stride_w: s,
            dilation: 1,
            pad_top: p,
            pad_left: p,
            pad_bottom: p,
            pad_right: p,
        }
    }

    fn check(&self) -> Result<(), NnError> {
        if self.k_h == 0
            || self.k_w == 0
            || self.stride_h == 0
            || self.stride_w == 0
            || self.dilation == 0
        {
            return Err(NnError::Param);
        }
        Ok(())
    }

    /// Output size of a forward (strided) window over `n` inputs along one axis.
    fn fwd(n: usize, k: u8, s: u8, d: u8, p0: u8, p1: u8) -> Result<usize, NnError> {
        let span = (k as usize - 1) * d as usize + 1;
        let padded = n + p0 as usize + p1 as usize;
        if padded < span {
            return Err(NnError::Shape);
        }
        Ok((padded - span) / s as usize + 1)
    }

    /// Output `(h, w)` of a convolution or pooling window over `(h, w)`.
    pub fn forward_out(&self, h: u16, w: u16) -> Result<(usize, usize), NnError> {
        self.check()?;
        Ok((
            Self::fwd(
                h as usize,
                self.k_h,
                self.stride_h,
                self.dilation,
                self.pad_top,
                self.pad_bottom,
            )?,
            Self::fwd(
                w as usize,
                self.k_w,
                self.stride_w,
                self.dilation,
                self.pad_left,
                self.pad_right,
            )?,
        ))
    }

    /// Output `(h, w)` of a transposed convolution: `(n - 1) s + (k - 1) d + 1 - p0 - p1`.
    pub fn transpose_out(&self, h: u16, w: u16) -> Result<(usize, usize), NnError> {
        self.check()?;
        let t = |n: u16, k: u8, s: u8, p0: u8, p1: u8| -> Result<usize, NnError> {
            let full =
                (n as usize - 1) * s as usize + (k as usize - 1) * self.dilation as usize + 1;
            full.checked_sub(p0 as usize + p1 as usize)
                .filter(|&v| v > 0)
                .ok_or(NnError::Shape)
        };
        if h == 0 || w == 0 {
            return Err(NnError::Shape);
        }
        Ok((
            t(h, self.k_h, self.stride_h, self.pad_top, self.pad_bottom)?,
            t(w, self.k_w, self.stride_w, self.pad_left, self.pad_right)?,
        ))
    }

    /// Check that `out` is what a forward window gives over `inp`.
    pub fn check_forward(&self, inp: Dims, out: Dims) -> Result<(), NnError> {
        inp.elems()?;
        out.elems()?;
        let (oh, ow) = self.forward_out(inp.h, inp.w)?;
        if oh != out.h as usize || ow != out.w as usize {
            return Err(NnError::Shape);
        }
        Ok(())
    }

    /// Check that `out` is what a transposed window gives over `inp`.
    pub fn check_transpose(&self, inp: Dims, out: Dims) -> Result<(), NnError> {
        inp.elems()?;
        out.elems()?;
        let (oh, ow) = self.transpose_out(inp.h, inp.w)?;
        if oh != out.h as usize || ow != out.w as usize {
            return Err(NnError::Shape);
        }
        Ok(())
    }
}
