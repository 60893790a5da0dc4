//! The `.vrbq` blob: what is stored, field by field.
//!
//! ```text
//! offset 0   "VRBQ"                         magic, 4 bytes
//! offset 4   Header (postcard, zero-padded  version, body length, CRC-32 of the body, graph length
//!            to HEADER_SLOT bytes)
//! offset 32  body:
//!              Graph (postcard)             tensors, ops, quantization, arena offsets
//!              zero padding                 up to a multiple of SECTION_ALIGN from the blob start
//!              data                         weight / parameter / table sections, each aligned
//! ```
//!
//! All multi-byte numbers in sections are little-endian and read in place, so
//! the blob needs no alignment in memory (a firmware can `include_bytes!` it).
//! Tensors live in one caller-provided arena at offsets chosen by the writer's
//! planner; constants (e.g. positional embeddings) live in the data.

use crate::fixed::Multiplier;
use crate::nn::Act;
use crate::nn::add::AddArgs;
use crate::nn::window::{Dims, Window};
use serde::{Deserialize, Serialize};

/// First four bytes of every blob.
pub const MAGIC: [u8; 4] = *b"VRBQ";
/// Version this code reads and writes.
pub const FORMAT_VERSION: u16 = 2;
/// Capacity for tensors in one graph.
pub const MAX_TENSORS: usize = 256;
/// Capacity for operators in one graph.
pub const MAX_OPS: usize = 192;
/// Bytes reserved for the postcard header after the magic, so the body starts
/// at a fixed, aligned offset (32) whatever the varints' lengths.
pub const HEADER_SLOT: usize = 28;
/// Offset of the body from the blob start.
pub const BODY_OFFSET: usize = MAGIC.len() + HEADER_SLOT;
/// Alignment of data sections relative to the blob start.
pub const SECTION_ALIGN: usize = 16;
/// Alignment of every arena offset; the arena itself must start at a multiple
/// of [`ARENA_BASE_ALIGN`].
pub const ARENA_ALIGN: usize = 16;
/// Required alignment of the arena's start address (i32 views).
pub const ARENA_BASE_ALIGN: usize = 4;
/// Bytes of the input normalisation table (three channels of 256 entries).
pub const INPUT_LUT_BYTES: usize = 3 * 256;

/// The fixed part in front of the body.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// [`FORMAT_VERSION`] of the writer.
    pub version: u16,
    /// Bytes of the body after the header.
    pub body_len: u32,
    /// CRC-32 (ISO-HDLC, as zlib) of the body.
    pub body_crc: u32,
    /// Bytes of the postcard graph at the start of the body.
    pub graph_len: u32,
}

/// A byte range of the data area.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Section {
    /// Offset from the start of the data area.
    pub offset: u32,
    /// Length in bytes.
    pub len: u32,
}

/// Element type of a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DType {
    /// int8 activations.
    I8,
    /// int32 (fine-scale outputs such as coordinates), 4-byte aligned.
    I32,
}

impl DType {
    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            DType::I8 => 1,
            DType::I32 => 4,
        }
    }
}

/// Where a tensor's bytes are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Place {
    /// In the arena at this offset.
    Arena(u32),
    /// Constant, in the data area.
    Const(Section),
}

/// Index of a tensor in [`Graph::tensors`].
pub type TensorId = u16;

/// Shape, type, quantization and place of one tensor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TensorDesc {
    /// Dimensions (NHWC, batch 1).
    pub dims: Dims,
    /// Element type.
    pub dtype: DType,
    /// `real = scale * (q - zero_point)`.
    pub scale: f32,
    /// Integer of real zero.
    pub zero_point: i32,
    /// Arena offset or constant data.
    pub place: Place,
}

impl TensorDesc {
    /// Bytes the tensor occupies (`None` on overflow or a zero dimension).
    pub fn bytes(&self) -> Option<usize> {
        self.dims.elems().ok()?.checked_mul(self.dtype.size())
    }
}

/// The convolution family's shared fields.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConvOp {
    /// Input tensor.
    pub input: TensorId,
    /// Output tensor.
    pub output: TensorId,
    /// int8 weights (layout per kernel: OHWI, 1HWO, tap-major for transposed).
    pub weights: Section,
    /// Per-channel bias and multiplier ([`crate::nn::ChannelParams`]).
    pub params: Section,
    /// Kernel geometry.
    pub window: Window,
    /// Fused activation.
    pub act: Act,
    /// Arena offset of the working memory (set by the planner).
    pub scratch: u32,
}

/// One operator of the graph.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub enum Op {
    /// Convolution, groups = 1.
    Conv2d(ConvOp),
    /// Depthwise convolution.
    DepthwiseConv2d(ConvOp),
    /// Transposed convolution.
    ConvTranspose2d(ConvOp),
    /// Fully connected over rows; an I32 output skips the int8 clamp.
    Linear {
        /// Input `[rows, cin]`.
        input: TensorId,
        /// Output `[rows, cout]`.
        output: TensorId,
        /// `[cout][cin]` int8.
        weights: Section,
        /// Per-channel parameters.
        params: Section,
        /// Fused activation (int8 output).
        act: Act,
        /// Working memory.
        scratch: u32,
    },
    /// `output = a + b`.
    Add {
        /// First addend.
        a: TensorId,
        /// Second addend (may be a constant).
        b: TensorId,
        /// Sum.
        output: TensorId,
        /// Requantization.
        args: AddArgs,
    },
    /// Max pooling (same quantization in and out).
    MaxPool {
        input: TensorId,
        output: TensorId,
        window: Window,
        /// Fused activation.
        act: Act,
    },
    /// Mean over all pixels, to `[1, 1, C]`.
    GlobalAvgPool {
        input: TensorId,
        output: TensorId,
        /// `s_in / (s_out * pixels)`.
        mult: Multiplier,
        /// Working memory.
        scratch: u32,
    },
    /// Layer normalisation over channels.
    LayerNorm {
        input: TensorId,
        output: TensorId,
        /// Per-channel `(beta, gamma)`.
        params: Section,
        /// Epsilon in the kernel's integer units.
        eps_c2: u64,
    },
    /// Element-wise lookup table.
    Lut {
        input: TensorId,
        output: TensorId,
        /// 256 int8 entries.
        table: Section,
    },
    /// Softmax over channels, int8 out with scale 1/256, zero point -128.
    Softmax {
        input: TensorId,
        output: TensorId,
        /// Logit step to table index.
        mult: Multiplier,
        /// Exponential table.
        table: Section,
        /// Working memory.
        scratch: u32,
    },
    /// Multi-head self-attention over a fused QKV tensor.
    Attention {
        /// `[tokens, 3 C]`.
        input: TensorId,
        /// `[tokens, C]`.
        output: TensorId,
        /// Number of heads.
        heads: u16,
        /// Score gap to table index.
        score_mult: Multiplier,
        /// Weighted values to output.
        out_mult: Multiplier,
        /// Exponential table.
        table: Section,
        /// Working memory.
        scratch: u32,
    },
    /// Heatmaps `[h, w, K]` to I32 `[1, K, 2]` normalised coordinates in Q16.
    SoftArgmax {
        /// Heatmaps.
        input: TensorId,
        /// Coordinates.
        output: TensorId,
        /// `s_in * beta / step`.
        mult: Multiplier,
        /// Exponential table.
        table: Section,
    },
}

impl Op {
    /// Short name for messages.
    pub fn name(&self) -> &'static str {
        match self {
            Op::Conv2d(_) => "conv2d",
            Op::DepthwiseConv2d(_) => "depthwise_conv2d",
            Op::ConvTranspose2d(_) => "conv_transpose2d",
            Op::Linear { .. } => "linear",
            Op::Add { .. } => "add",
            Op::MaxPool { .. } => "max_pool",
            Op::GlobalAvgPool { .. } => "global_avg_pool",
            Op::LayerNorm { .. } => "layer_norm",
            Op::Lut { .. } => "lut",
            Op::Softmax { .. } => "softmax",
            Op::Attention { .. } => "attention",
            Op::SoftArgmax { .. } => "soft_argmax",
        }
    }

    /// Tensors read (up to two).
    pub fn inputs(&self) -> ([TensorId; 2], usize) {
        match *self {
            Op::Conv2d(c) | Op::DepthwiseConv2d(c) | Op::ConvTranspose2d(c) => ([c.input, 0], 1),
            Op::Add { a, b, .. } => ([a, b], 2),
            Op::Linear { input, .. }
            | Op::MaxPool { input, .. }
            | Op::GlobalAvgPool { input, .. }
            | Op::LayerNorm { input, .. }
            | Op::Lut { input, .. }
            | Op::Softmax { input, .. }
            | Op::Attention { input, .. }
            | Op::SoftArgmax { input, .. } => ([input, 0], 1),
        }
    }

    /// Tensor written.
    pub fn output(&self) -> TensorId {
        match *self {
            Op::Conv2d(c) | Op::DepthwiseConv2d(c) | Op::ConvTranspose2d(c) => c.output,
            Op::Add { output, .. }
            | Op::Linear { output, .. }
            | Op::MaxPool { output, .. }
            | Op::GlobalAvgPool { output, .. }
            | Op::LayerNorm { output, .. }
            | Op::Lut { output, .. }
            | Op::Softmax { output, .. }
            | Op::Attention { output, .. }
            | Op::SoftArgmax { output, .. } => output,
        }
    }

    /// The arena offset of the working memory, if the op has one.
    pub fn scratch_mut(&mut self) -> Option<&mut u32> {
        match self {
            Op::Conv2d(c) | Op::DepthwiseConv2d(c) | Op::ConvTranspose2d(c) => Some(&mut c.scratch),
            Op::Linear { scratch, .. }
            | Op::GlobalAvgPool { scratch, .. }
            | Op::Softmax { scratch, .. }
            | Op::Attention { scratch, .. } => Some(scratch),
            _ => None,
        }
    }

    /// The arena offset of the working memory (0 if the op has none).
    pub fn scratch(&self) -> u32 {
        let mut op = *self;
        op.scratch_mut().map_or(0, |s| *s)
    }

    /// Multiply-accumulates of one run, given the graph's tensors.
    pub fn macs(&self, tensors: &[TensorDesc]) -> u64 {
        let d = |t: TensorId| {
            tensors
                .get(t as usize)
                .map(|t| t.dims)
                .unwrap_or(Dims::new(0, 0, 0))
        };
        // Saturating: a crafted blob's dimensions must not wrap the count.
        let prod = |xs: &[u64]| xs.iter().fold(1u64, |a, &x| a.saturating_mul(x));
        let px = |x: Dims| x.h as u64 * x.w as u64;
        match *self {
            Op::Conv2d(c) => {
                let (i, o) = (d(c.input), d(c.output));
                let k = c.window.k_h as u64 * c.window.k_w as u64;
                prod(&[px(o), o.c as u64, k, i.c as u64])
            }
            Op::DepthwiseConv2d(c) => {
                let o = d(c.output);
                let k = c.window.k_h as u64 * c.window.k_w as u64;
                prod(&[px(o), o.c as u64, k])
            }
            Op::ConvTranspose2d(c) => {
                let (i, o) = (d(c.input), d(c.output));
                let k = c.window.k_h as u64 * c.window.k_w as u64;
                prod(&[px(i), i.c as u64, o.c as u64, k])
            }
            Op::Linear { input, output, .. } => {
                prod(&[px(d(input)), d(input).c as u64, d(output).c as u64])
            }
            Op::Attention { input, .. } => {
                let i = d(input);
                // QK^T and PV: 2 * tokens^2 * width.
                prod(&[2, px(i), px(i), i.c as u64 / 3])
            }
            _ => 0,
        }
    }
}

/// How the u8 RGB image enters the graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputSpec {
    /// The int8 `[h, w, 3]` tensor the image is written to.
    pub tensor: TensorId,
    /// Per-channel table u8 -> int8 ([`INPUT_LUT_BYTES`]); it folds the
    /// ImageNet normalisation and the input quantization.
    pub lut: Section,
}

/// The graph: everything but the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct Graph<'a> {
    /// Configuration name (e.g. "paper", "tiny").
    pub name: &'a str,
    /// Arena bytes a run needs.
    pub arena_bytes: u32,
    /// Image input.
    pub input: InputSpec,
    pub tensors: heapless::Vec<TensorDesc, MAX_TENSORS>,
    /// Operators in execution order.
    pub ops: heapless::Vec<Op, MAX_OPS>,
    /// I32 `[1, K, 2]` contact points, normalised Q16.
    pub contacts: TensorId,
    /// I32 `[1, 1, 2 N]` waypoints `(dx, dy)` in crop pixels (its scale and zero point).
    pub waypoints: TensorId,
}

impl<'a> Graph<'a> {
    /// A graph of nothing: the state of a model slot before a load.
    pub const fn empty() -> Self {
        Graph {
            name: "",
            arena_bytes: 0,
            input: InputSpec {
                tensor: 0,
                lut: Section { offset: 0, len: 0 },
            },
            tensors: heapless::Vec::new(),
            ops: heapless::Vec::new(),
            contacts: 0,
            waypoints: 0,
        }
    }

    /// Decodes postcard `bytes` (all of them) into `self`, field by field
    /// and element by element, so no second graph is ever on the stack; the
    /// verdict of postcard's `take_from_bytes::<Graph>` with nothing left
    /// over. On `Err` the graph is left empty.
    pub fn decode_into(&mut self, bytes: &'a [u8]) -> Result<(), postcard::Error> {
        self.clear();
        let r = self.decode_fields(bytes);
        if r.is_err() {
            self.clear();
        }
        r
    }

    /// Empties the graph field by field (assigning [`Graph::empty`] would
    /// build the whole struct on the stack first).
    pub fn clear(&mut self) {
        self.name = "";
        self.arena_bytes = 0;
        self.input = InputSpec {
            tensor: 0,
            lut: Section::default(),
        };
        self.tensors.clear();
        self.ops.clear();
        self.contacts = 0;
        self.waypoints = 0;
    }

    fn decode_fields(&mut self, bytes: &'a [u8]) -> Result<(), postcard::Error> {
        let rest = take(bytes, &mut self.name)?;
        let rest = take(rest, &mut self.arena_bytes)?;
        let rest = take(rest, &mut self.input)?;
        let rest = take_seq(rest, &mut self.tensors)?;
        let rest = take_seq(rest, &mut self.ops)?;
        let rest = take(rest, &mut self.contacts)?;
        let rest = take(rest, &mut self.waypoints)?;
        if rest.is_empty() {
            Ok(())
        } else {
            Err(postcard::Error::DeserializeBadEncoding)
        }
    }
}

/// Decodes one `T` from the front of `bytes` into `out`; the rest.
fn take<'a, T: Deserialize<'a>>(bytes: &'a [u8], out: &mut T) -> Result<&'a [u8], postcard::Error> {
    let (v, rest) = postcard::take_from_bytes(bytes)?;
    *out = v;
    Ok(rest)
}

/// Decodes a sequence (varint length, then the elements, as postcard writes
/// a `heapless::Vec`) into `out`, one element at a time.
fn take_seq<'a, T: Deserialize<'a>, const N: usize>(
    bytes: &'a [u8],
    out: &mut heapless::Vec<T, N>,
) -> Result<&'a [u8], postcard::Error> {
    let (len, mut rest) = postcard::take_from_bytes::<usize>(bytes)?;
    if len > N {
        return Err(postcard::Error::DeserializeBadEncoding);
    }
    for _ in 0..len {
        let (v, r) = postcard::take_from_bytes::<T>(rest)?;
        out.push(v)
            .map_err(|_| postcard::Error::DeserializeBadEncoding)?;
        rest = r;
    }
    Ok(rest)
}
