//! int8 kernels, NHWC layout, batch 1.
//!
//! One file per operator. Each kernel checks the lengths of the slices it is
//! given against its parameters before touching them and returns
//! [`NnError`] otherwise, so a wrong call is an error, never an out-of-bounds
//! access. Kernels that need working memory have a `*_scratch_len` function
//! beside them (CMSIS-NN style); the caller provides that buffer.
//!
//! Quantization follows TFLite: `real = scale * (q - zero_point)`, weights
//! symmetric per output channel, activations asymmetric per tensor.

pub mod add;
pub mod attention;
pub mod conv2d;
pub mod conv_transpose2d;
pub mod depthwise_conv2d;
pub mod dot;
pub mod interleave;
pub mod layer_norm;
pub mod linear;
pub mod lut;
pub mod packed;
pub mod pool;
pub mod requant;
pub mod soft_argmax;
pub mod softmax;
pub mod window;
pub mod winograd;

#[cfg(test)]
pub(crate) mod testutil;

use crate::fixed::Multiplier;

pub use dot::Isa;

/// Why a kernel refused to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NnError {
    /// A slice is shorter or longer than the shape says.
    BufferSize,
    /// The scratch buffer is smaller than `*_scratch_len` asks.
    ScratchTooSmall,
    /// A shape is inconsistent (zero dimension, output size that does not follow
    /// from input, kernel and stride, ...).
    Shape,
    /// A parameter is out of range (stride 0, multiplier exponent, heads not
    /// dividing the width, an accumulator that could overflow, ...).
    Param,
}

/// Fused activation as the clamp range of the int8 output.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Act {
    /// Lowest output value.
    pub min: i8,
    /// Highest output value.
    pub max: i8,
}

impl Act {
    /// No activation: the full int8 range.
    pub const NONE: Act = Act {
        min: -128,
        max: 127,
    };

    /// ReLU for an output with this zero point: clamp below at the quantized 0.
    pub fn relu(zero_point: i32) -> Act {
        Act {
            min: zero_point.clamp(-128, 127) as i8,
            max: 127,
        }
    }

    /// Whether the range is non-empty.
    pub const fn is_valid(&self) -> bool {
        self.min <= self.max
    }
}

/// Bytes per output channel in a [`ChannelParams`] section.
pub const CHANNEL_PARAM_BYTES: usize = 12;

/// Per-output-channel bias and requantization multiplier, read in place from
/// little-endian bytes (no alignment needed, so a blob in flash is used as is).
///
/// Layout per channel: `bias: i32, m0: i32, shift: i32`.
#[derive(Clone, Copy, Debug)]
pub struct ChannelParams<'a> {
    bytes: &'a [u8],
}

impl<'a> ChannelParams<'a> {
    /// Wrap a section; its length must be a multiple of [`CHANNEL_PARAM_BYTES`]
    /// and every multiplier exponent in range.
    pub fn new(bytes: &'a [u8]) -> Result<Self, NnError> {
        if !bytes.len().is_multiple_of(CHANNEL_PARAM_BYTES) {
            return Err(NnError::BufferSize);
        }
        let p = Self { bytes };
        for c in 0..p.len() {
            if !p.get(c).1.is_valid() {
                return Err(NnError::Param);
            }
        }
        Ok(p)
    }

    /// Number of channels.
    pub fn len(&self) -> usize {
        self.bytes.len() / CHANNEL_PARAM_BYTES
    }

    /// Whether there are no channels.
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// The parameters of channels `range` alone.
    pub fn slice(&self, range: core::ops::Range<usize>) -> Result<Self, NnError> {
        let bytes = range.start.checked_mul(CHANNEL_PARAM_BYTES)
            ..range.end.checked_mul(CHANNEL_PARAM_BYTES);
        match (bytes.start, bytes.end) {
            (Some(s), Some(e)) => self.bytes.get(s..e).map(|bytes| Self { bytes }),
            _ => None,
        }
        .ok_or(NnError::Param)
    }

    /// Bias and multiplier of channel `c`; `c < len()`.
    #[inline(always)]
    pub fn get(&self, c: usize) -> (i32, Multiplier) {
        let b = &self.bytes[c * CHANNEL_PARAM_BYTES..(c + 1) * CHANNEL_PARAM_BYTES];
        let rd = |i: usize| i32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        (
            rd(0),
            Multiplier {
                m0: rd(4),
                shift: rd(8),
            },
        )
    }
}

/// Encode per-channel parameters in the [`ChannelParams`] layout.
#[cfg(any(test, feature = "alloc"))]
pub fn encode_channel_params(params: &[(i32, Multiplier)]) -> alloc::vec::Vec<u8> {
    let mut out = alloc::vec::Vec::with_capacity(params.len() * CHANNEL_PARAM_BYTES);
    for (bias, m) in params {
        out.extend_from_slice(&bias.to_le_bytes());
        out.extend_from_slice(&m.m0.to_le_bytes());
        out.extend_from_slice(&m.shift.to_le_bytes());
    }
    out
}

/// Number of elements of an `h x w x c` tensor, or `Shape` on overflow/zero.
pub(crate) fn elems(h: usize, w: usize, c: usize) -> Result<usize, NnError> {
    let n = h
        .checked_mul(w)
        .and_then(|x| x.checked_mul(c))
        .ok_or(NnError::Shape)?;
    if n == 0 {
        return Err(NnError::Shape);
    }
    Ok(n)
}

/// `Ok` when `len == want`.
pub(crate) fn check_len(len: usize, want: usize) -> Result<(), NnError> {
    if len == want {
        Ok(())
    } else {
        Err(NnError::BufferSize)
    }
}

/// `Ok` when `rows` lies in `0..total` and `out_len` holds exactly its rows
/// of `row_len` values: the output share of a kernel's `*_rows` form.
pub(crate) fn check_rows(
    rows: &core::ops::Range<usize>,
    total: usize,
    row_len: usize,
    out_len: usize,
) -> Result<(), NnError> {
    if rows.start > rows.end || rows.end > total {
        return Err(NnError::Shape);
    }
    check_len(
        out_len,
        rows.len().checked_mul(row_len).ok_or(NnError::Shape)?,
    )
}

/// Largest dot-product length whose i16 x i8 products cannot overflow i32
/// (255 * 128 per term, plus a bias).
pub const MAX_DOT_LEN: usize = 1 << 16;
