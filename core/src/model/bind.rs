//! Binding one operator to its kernel: resolve tensor ids and data sections,
//! build the kernel's arguments and compute every byte range it touches.
//!
//! The loader binds every operator once to validate the graph; the executor
//! binds again at run time (O(channels) work, negligible next to the MACs) so
//! that nothing but the borrowed blob needs to be kept.

use super::format::{ConvOp, DType, Op, Place, Section, TensorDesc, TensorId};
use crate::fixed::Multiplier;
use crate::nn::add::AddArgs;
use crate::nn::attention::{AttentionArgs, attention_check, attention_scratch_len};
use crate::nn::conv_transpose2d::{conv_transpose_check, conv_transpose_scratch_len};
use crate::nn::conv2d::{ConvArgs, conv2d_check, conv2d_scratch_len};
use crate::nn::depthwise_conv2d::{depthwise_check, depthwise_scratch_len};
use crate::nn::layer_norm::LayerNormArgs;
use crate::nn::linear::{LinearArgs, linear_check, linear_scratch_len};
use crate::nn::lut::LUT_LEN;
use crate::nn::softmax::ExpTable;
use crate::nn::window::{Dims, Window};
use crate::nn::{Act, ChannelParams, NnError};
use core::ops::Range;

/// What is wrong with a tensor or an operator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// A tensor id beyond the tensor table.
    UnknownTensor(TensorId),
    /// A section outside the data area.
    SectionOutOfRange,
    /// A section of the wrong length for its use.
    SectionLength,
    /// A tensor outside the arena.
    ArenaOutOfRange,
    /// An arena offset that is not a multiple of the arena alignment.
    Misaligned,
    /// The output overlaps an input or the working memory.
    Overlap,
    /// The operator writes to a constant.
    ConstOutput,
    /// A tensor of the wrong element type.
    DType,
    /// Dimensions that do not fit together.
    Shape,
    /// Quantization parameters out of range.
    Quant,
    /// The kernel's own check failed.
    Kernel(NnError),
}

impl From<NnError> for Fault {
    fn from(e: NnError) -> Self {
        Fault::Kernel(e)
    }
}

/// Where an input's bytes are.
#[derive(Clone, Debug)]
pub enum Loc<'d> {
    /// An arena byte range.
    Arena(Range<usize>),
    /// Constant bytes in the blob.
    Const(&'d [u8]),
}

/// A kernel with its arguments.
#[derive(Clone, Debug)]
#[allow(missing_docs)]
pub enum Kernel<'d> {
    /// Convolution, groups = 1.
    Conv2d(ConvArgs<'d>, &'d [i8]),
    /// Depthwise convolution.
    Depthwise(ConvArgs<'d>, &'d [i8]),
    /// Transposed convolution.
    ConvTranspose(ConvArgs<'d>, &'d [i8]),
    /// Linear with int8 output.
    Linear(LinearArgs<'d>, &'d [i8]),
    /// Linear with int32 output.
    LinearI32(LinearArgs<'d>, &'d [i8]),
    /// Addition.
    Add(AddArgs),
    /// Max pooling.
    MaxPool(Dims, Dims, Window, Act),
    /// Global average pooling.
    GlobalAvgPool(Dims, i32, i32, Multiplier),
    LayerNorm(LayerNormArgs<'d>),
    /// Lookup table.
    Lut(&'d [i8]),
    /// Softmax over channels.
    Softmax(usize, usize, Multiplier, ExpTable<'d>),
    Attention(AttentionArgs<'d>),
    SoftArgmax(Dims, Multiplier, ExpTable<'d>),
}

/// An operator ready to run: its kernel and every byte range it touches.
#[derive(Clone, Debug)]
pub struct Bound<'d> {
    /// Kernel and arguments.
    pub kernel: Kernel<'d>,
    /// Inputs (the second only for `Add`).
    pub inputs: [Option<Loc<'d>>; 2],
    /// Output arena range.
    pub output: Range<usize>,
    /// Working memory arena range (in bytes, a multiple of 4), possibly empty.
    pub scratch: Range<usize>,
}

/// Resolves ids and sections against one graph.
pub struct Binder<'g, 'd> {
    /// The tensor table.
    pub tensors: &'g [TensorDesc],
    /// The data area.
    pub data: &'d [u8],
    /// Arena size.
    pub arena: usize,
}

impl<'g, 'd> Binder<'g, 'd> {
    /// Bytes of a section.
    pub fn section(&self, s: Section) -> Result<&'d [u8], Fault> {
        let start = s.offset as usize;
        let end = start
            .checked_add(s.len as usize)
            .ok_or(Fault::SectionOutOfRange)?;
        self.data.get(start..end).ok_or(Fault::SectionOutOfRange)
    }

    fn tensor(&self, id: TensorId) -> Result<&'g TensorDesc, Fault> {
        self.tensors
            .get(id as usize)
            .ok_or(Fault::UnknownTensor(id))
    }

    fn arena_range(&self, offset: u32, bytes: usize) -> Result<Range<usize>, Fault> {
        let start = offset as usize;
        if !start.is_multiple_of(super::format::ARENA_ALIGN) {
            return Err(Fault::Misaligned);
        }
        let end = start.checked_add(bytes).ok_or(Fault::ArenaOutOfRange)?;
        if end > self.arena {
            return Err(Fault::ArenaOutOfRange);
        }
        Ok(start..end)
    }

    /// Location of a tensor's bytes, checked against the arena or the data.
    pub fn loc(&self, id: TensorId) -> Result<Loc<'d>, Fault> {
        let t = self.tensor(id)?;
        let bytes = t.bytes().ok_or(Fault::Shape)?;
        match t.place {
            Place::Arena(off) => Ok(Loc::Arena(self.arena_range(off, bytes)?)),
            Place::Const(s) => {
                let b = self.section(s)?;
                if b.len() != bytes {
                    return Err(Fault::SectionLength);
                }
                Ok(Loc::Const(b))
            }
        }
    }

    /// An arena range for an output tensor.
    fn out(&self, id: TensorId) -> Result<Range<usize>, Fault> {
        match self.loc(id)? {
            Loc::Arena(r) => Ok(r),
            Loc::Const(_) => Err(Fault::ConstOutput),
        }
    }

    fn i8s(&self, s: Section) -> Result<&'d [i8], Fault> {
        Ok(bytemuck::cast_slice(self.section(s)?))
    }

    fn int8(&self, id: TensorId) -> Result<(&'g TensorDesc, Dims), Fault> {
        let t = self.tensor(id)?;
        if t.dtype != DType::I8 {
            return Err(Fault::DType);
        }
        if !(-128..=127).contains(&t.zero_point) {
            return Err(Fault::Quant);
        }
        Ok((t, t.dims))
    }

    fn scratch(&self, offset: u32, words: usize) -> Result<Range<usize>, Fault> {
        self.arena_range(offset, words.checked_mul(4).ok_or(Fault::ArenaOutOfRange)?)
    }

    /// Bind one operator.
    pub fn bind(&self, op: &Op) -> Result<Bound<'d>, Fault> {
        let (ins, n_in) = op.inputs();
        let mut inputs = [None, None];
        for (slot, &id) in inputs.iter_mut().zip(&ins[..n_in]) {
            *slot = Some(self.loc(id)?);
        }
        let output = self.out(op.output())?;
        let (kernel, words) = self.kernel(op)?;
        let scratch_off = op.scratch();
        let scratch = if words == 0 {
            0..0
        } else {
            self.scratch(scratch_off, words)?
        };
        check_aliasing(&inputs, &output, &scratch)?;
        Ok(Bound {
            kernel,
            inputs,
            output,
            scratch,
        })
    }

    /// The operator's kernel with its arguments checked, and the words of
    /// working memory it needs (at `op.scratch()`).
    fn kernel(&self, op: &Op) -> Result<(Kernel<'d>, usize), Fault> {
        let none = |k: Kernel<'d>| (k, 0);
        Ok(match *op {
            Op::Conv2d(c) => {
                let (args, w, words) = self.conv(&c, conv2d_words, conv2d_check)?;
                (Kernel::Conv2d(args, w), words)
            }
            Op::DepthwiseConv2d(c) => {
                let (args, w, words) = self.conv(&c, depthwise_words, depthwise_check)?;
                (Kernel::Depthwise(args, w), words)
            }
            Op::ConvTranspose2d(c) => {
                let (args, w, words) = self.conv(&c, conv_transpose_words, conv_transpose_check)?;
                (Kernel::ConvTranspose(args, w), words)
            }
            Op::Linear {
                input,
                output,
                weights,
                params,
                act,
                ..
            } => self.linear(input, output, weights, params, act)?,
            Op::Add { a, b, output, args } => none(self.add(a, b, output, args)?),
            Op::MaxPool {
                input,
                output,
                window,
                act,
            } => none(self.max_pool(input, output, window, act)?),
            Op::GlobalAvgPool {
                input,
                output,
                mult,
                ..
            } => self.global_avg_pool(input, output, mult)?,
            Op::LayerNorm {
                input,
                output,
                params,
                eps_c2,
            } => none(self.layer_norm(input, output, params, eps_c2)?),
            Op::Lut {
                input,
                output,
                table,
            } => none(self.lut(input, output, table)?),
            Op::Softmax {
                input,
                output,
                mult,
                table,
                ..
            } => self.softmax(input, output, mult, table)?,
            Op::Attention {
                input,
                output,
                heads,
                score_mult,
                out_mult,
                table,
                ..
            } => self.attention(input, output, heads, (score_mult, out_mult), table)?,
            Op::SoftArgmax {
                input,
                output,
                mult,
                table,
            } => none(self.soft_argmax(input, output, mult, table)?),
        })
    }

    fn linear(
        &self,
        input: TensorId,
        out: TensorId,
        weights: Section,
        params: Section,
        act: Act,
    ) -> Result<(Kernel<'d>, usize), Fault> {
        let (ti, di) = self.int8(input)?;
        let to = self.tensor(out)?;
        if (to.dims.h, to.dims.w) != (di.h, di.w) {
            return Err(Fault::Shape);
        }
        let args = LinearArgs {
            rows: di.pixels(),
            cin: di.c as usize,
            cout: to.dims.c as usize,
            in_zp: ti.zero_point,
            out_zp: to.zero_point,
            params: ChannelParams::new(self.section(params)?)?,
            act,
        };
        let w = self.i8s(weights)?;
        let words = linear_scratch_len(args.cin, args.cout);
        linear_check(&args, di.elems()?, w.len(), to.dims.elems()?, words)?;
        let k = match to.dtype {
            DType::I8 => {
                self.int8(out)?;
                Kernel::Linear(args, w)
            }
            DType::I32 => Kernel::LinearI32(args, w),
        };
        Ok((k, words))
    }

    fn add(
        &self,
        a: TensorId,
        b: TensorId,
        out: TensorId,
        args: AddArgs,
    ) -> Result<Kernel<'d>, Fault> {
        let (ta, da) = self.int8(a)?;
        let (tb, db) = self.int8(b)?;
        let (to, dout) = self.int8(out)?;
        if da != db || da != dout {
            return Err(Fault::Shape);
        }
        if args.a_zp != ta.zero_point
            || args.b_zp != tb.zero_point
            || args.out_zp != to.zero_point
            || !args.is_valid()
        {
            return Err(Fault::Quant);
        }
        Ok(Kernel::Add(args))
    }

    fn max_pool(
        &self,
        input: TensorId,
        out: TensorId,
        window: Window,
        act: Act,
    ) -> Result<Kernel<'d>, Fault> {
        let (ti, di) = self.int8(input)?;
        let (to, dout) = self.int8(out)?;
        if ti.zero_point != to.zero_point || ti.scale != to.scale {
            return Err(Fault::Quant);
        }
        window.check_forward(di, dout)?;
        if di.c != dout.c || !act.is_valid() {
            return Err(Fault::Shape);
        }
        Ok(Kernel::MaxPool(di, dout, window, act))
    }

    fn global_avg_pool(
        &self,
        input: TensorId,
        out: TensorId,
        mult: Multiplier,
    ) -> Result<(Kernel<'d>, usize), Fault> {
        let (ti, di) = self.int8(input)?;
        let (to, dout) = self.int8(out)?;
        if dout != Dims::new(1, 1, di.c) {
            return Err(Fault::Shape);
        }
        if !mult.is_valid() || di.pixels() > crate::nn::pool::MAX_POOL_PIXELS {
            return Err(Fault::Quant);
        }
        let k = Kernel::GlobalAvgPool(di, ti.zero_point, to.zero_point, mult);
        Ok((k, di.c as usize))
    }

    fn layer_norm(
        &self,
        input: TensorId,
        out: TensorId,
        params: Section,
        eps_c2: u64,
    ) -> Result<Kernel<'d>, Fault> {
        let (ti, di) = self.int8(input)?;
        let (to, dout) = self.int8(out)?;
        if di != dout {
            return Err(Fault::Shape);
        }
        let args = LayerNormArgs {
            rows: di.pixels(),
            channels: di.c as usize,
            in_zp: ti.zero_point,
            out_zp: to.zero_point,
            eps_c2,
            params: ChannelParams::new(self.section(params)?)?,
        };
        if args.channels > crate::nn::layer_norm::MAX_LAYER_NORM_CHANNELS
            || args.params.len() != args.channels
        {
            return Err(Fault::Kernel(NnError::Param));
        }
        Ok(Kernel::LayerNorm(args))
    }

    fn lut(&self, input: TensorId, out: TensorId, table: Section) -> Result<Kernel<'d>, Fault> {
        let (_, di) = self.int8(input)?;
        let (_, dout) = self.int8(out)?;
        if di != dout {
            return Err(Fault::Shape);
        }
        let t = self.i8s(table)?;
        if t.len() != LUT_LEN {
            return Err(Fault::SectionLength);
        }
        Ok(Kernel::Lut(t))
    }

    fn softmax(
        &self,
        input: TensorId,
        out: TensorId,
        mult: Multiplier,
        table: Section,
    ) -> Result<(Kernel<'d>, usize), Fault> {
        let (_, di) = self.int8(input)?;
        let (to, dout) = self.int8(out)?;
        if di != dout || to.zero_point != -128 {
            return Err(Fault::Shape);
        }
        let cols = di.c as usize;
        if !mult.is_valid() || cols > crate::nn::softmax::MAX_SOFTMAX_LEN {
            return Err(Fault::Quant);
        }
        let t = ExpTable::new(self.section(table)?)?;
        Ok((
            Kernel::Softmax(di.pixels(), cols, mult, t),
            cols + cols.div_ceil(2),
        ))
    }

    /// `mults`: the scores' and the output's multipliers.
    fn attention(
        &self,
        input: TensorId,
        out: TensorId,
        heads: u16,
        (score_mult, out_mult): (Multiplier, Multiplier),
        table: Section,
    ) -> Result<(Kernel<'d>, usize), Fault> {
        let (ti, di) = self.int8(input)?;
        let (to, dout) = self.int8(out)?;
        if (di.h, di.w) != (dout.h, dout.w) || di.c as usize != 3 * dout.c as usize {
            return Err(Fault::Shape);
        }
        let args = AttentionArgs {
            tokens: di.pixels(),
            width: dout.c as usize,
            heads: heads as usize,
            qkv_zp: ti.zero_point,
            out_zp: to.zero_point,
            score_mult,
            table: ExpTable::new(self.section(table)?)?,
            out_mult,
        };
        let words = attention_scratch_len(args.tokens, args.width, args.heads);
        attention_check(&args, di.elems()?, dout.elems()?, words)?;
        Ok((Kernel::Attention(args), words))
    }

    fn soft_argmax(
        &self,
        input: TensorId,
        out: TensorId,
        mult: Multiplier,
        table: Section,
    ) -> Result<Kernel<'d>, Fault> {
        let (_, di) = self.int8(input)?;
        let to = self.tensor(out)?;
        if to.dtype != DType::I32 || to.dims != Dims::new(1, di.c, 2) {
            return Err(Fault::Shape);
        }
        if !mult.is_valid() || di.pixels() > crate::nn::soft_argmax::MAX_HEATMAP_PIXELS {
            return Err(Fault::Quant);
        }
        Ok(Kernel::SoftArgmax(
            di,
            mult,
            ExpTable::new(self.section(table)?)?,
        ))
    }

    /// Shared part of the convolution family: dims, zero points, parameters,
    /// weights, and the kernel's own check with its working-memory size.
    #[allow(clippy::type_complexity)]
    fn conv(
        &self,
        c: &ConvOp,
        scratch_len: impl Fn(&ConvArgs) -> usize,
        check: fn(&ConvArgs, usize, usize, usize, usize) -> Result<(), NnError>,
    ) -> Result<(ConvArgs<'d>, &'d [i8], usize), Fault> {
        let (ti, input) = self.int8(c.input)?;
        let (to, output) = self.int8(c.output)?;
        let params = ChannelParams::new(self.section(c.params)?)?;
        let args = ConvArgs {
            input,
            output,
            window: c.window,
            in_zp: ti.zero_point,
            out_zp: to.zero_point,
            params,
            act: c.act,
        };
        let w = self.i8s(c.weights)?;
        let words = scratch_len(&args);
        check(&args, input.elems()?, w.len(), output.elems()?, words)?;
        Ok((args, w, words))
    }
}

/// Working memory (i32 words) an operator needs; used by the planner.
pub fn scratch_words(op: &Op, tensors: &[TensorDesc]) -> usize {
    let d = |t: TensorId| {
        tensors
            .get(t as usize)
            .map(|t| t.dims)
            .unwrap_or(Dims::new(0, 0, 0))
    };
    match *op {
        Op::Conv2d(c) => conv2d_scratch_len(d(c.input), &c.window, d(c.output)),
        Op::DepthwiseConv2d(c) => depthwise_scratch_len(d(c.output)),
        Op::ConvTranspose2d(c) => conv_transpose_scratch_len(d(c.input), &c.window, d(c.output)),
        Op::Linear { input, output, .. } => {
            linear_scratch_len(d(input).c as usize, d(output).c as usize)
        }
        Op::GlobalAvgPool { input, .. } => d(input).c as usize,
        Op::Softmax { input, .. } => d(input).c as usize + (d(input).c as usize).div_ceil(2),
        Op::Attention {
            input,
            output,
            heads,
            ..
        } => attention_scratch_len(d(input).pixels(), d(output).c as usize, heads as usize),
        _ => 0,
    }
}

fn conv2d_words(a: &ConvArgs) -> usize {
    conv2d_scratch_len(a.input, &a.window, a.output)
}

fn depthwise_words(a: &ConvArgs) -> usize {
    depthwise_scratch_len(a.output)
}

fn conv_transpose_words(a: &ConvArgs) -> usize {
    conv_transpose_scratch_len(a.input, &a.window, a.output)
}

/// The output must not alias an arena input or the working memory, nor the
/// working memory an input.
fn check_aliasing(
    inputs: &[Option<Loc<'_>>; 2],
    output: &Range<usize>,
    scratch: &Range<usize>,
) -> Result<(), Fault> {
    let overlaps = |a: &Range<usize>, b: &Range<usize>| a.start < b.end && b.start < a.end;
    for loc in inputs.iter().flatten() {
        if let Loc::Arena(r) = loc
            && (overlaps(r, output) || overlaps(r, scratch))
        {
            return Err(Fault::Overlap);
        }
    }
    if overlaps(output, scratch) {
        return Err(Fault::Overlap);
    }
    Ok(())
}
