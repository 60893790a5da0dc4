//! Running a loaded model in a caller-provided arena.

use super::bind::{Binder, Kernel, Loc};
use super::format::ARENA_BASE_ALIGN;
use super::load::Model;
use super::prepared::Prepared;
use super::workers::{Channels, Rows, Sequential, Share, Workers, run_shares};
use crate::nn::layer_norm::LayerNormArgs;
use crate::nn::{self, Isa, NnError};
use core::ops::Range;

/// Why a run failed. After a successful load only the first three can happen
/// (and `NotLoaded` on an empty slot).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunError {
    /// The arena is smaller than [`Model::arena_bytes`].
    ArenaTooSmall {
        /// Bytes needed.
        needed: usize,
    },
    /// The arena does not start at a multiple of 4 bytes.
    ArenaMisaligned,
    /// The image is not `width * height * 3` bytes.
    InputSize {
        /// Bytes expected.
        expected: usize,
    },
    /// The model slot holds no model ([`Model::empty`], or a failed
    /// [`Model::load_into`]).
    NotLoaded,
    /// A kernel refused its arguments (a bug if it happens after load).
    Kernel {
        /// Operator index.
        op: u16,
        /// The kernel's error.
        error: NnError,
    },
}

/// Most contact points a model may output.
pub const MAX_CONTACTS: usize = 16;
/// Most waypoints a model may output.
pub const MAX_WAYPOINTS: usize = 16;

/// The raw outputs of one run.
#[derive(Clone, Debug, PartialEq)]
pub struct RawOutputs {
    /// Contact points as normalised Q16 `(x, y)`.
    pub contacts: heapless::Vec<[i32; 2], MAX_CONTACTS>,
    /// Waypoint components `dx0, dy0, dx1, ...` as quantized integers.
    pub waypoints: heapless::Vec<i32, { 2 * MAX_WAYPOINTS }>,
    /// Scale of the waypoint integers (crop pixels per step).
    pub waypoint_scale: f32,
    /// Zero point of the waypoint integers.
    pub waypoint_zero_point: i32,
}

impl RawOutputs {
    /// CRC-32 of every output integer (little-endian, in order: counts,
    /// contacts, waypoints, scale bits, zero point): equal digests mean
    /// bit-identical outputs, so a firmware can check itself against the host.
    pub fn digest(&self) -> u32 {
        let mut d = crate::model::load::CRC32.digest();
        d.update(&(self.contacts.len() as u32).to_le_bytes());
        for c in &self.contacts {
            d.update(&c[0].to_le_bytes());
            d.update(&c[1].to_le_bytes());
        }
        d.update(&(self.waypoints.len() as u32).to_le_bytes());
        for w in &self.waypoints {
            d.update(&w.to_le_bytes());
        }
        d.update(&self.waypoint_scale.to_bits().to_le_bytes());
        d.update(&self.waypoint_zero_point.to_le_bytes());
        d.finalize()
    }
}

/// The arena split around an operator's writable ranges: the output, the
/// working memory, and the read-only rest (up to three gaps).
struct Views<'b> {
    output: &'b mut [u8],
    scratch: &'b mut [u8],
    gaps: [(usize, &'b [u8]); 3],
}

impl<'b> Views<'b> {
    fn split(arena: &'b mut [u8], output: Range<usize>, scratch: Range<usize>) -> Views<'b> {
        // Order the two writable ranges; an empty scratch sits at the end.
        let scratch = if scratch.is_empty() {
            arena.len()..arena.len()
        } else {
            scratch
        };
        let out_first = output.start <= scratch.start;
        let (first, second) = if out_first {
            (output, scratch)
        } else {
            (scratch, output)
        };
        let (g0, rest) = arena.split_at_mut(first.start);
        let (w0, rest) = rest.split_at_mut(first.end - first.start);
        let (g1, rest) = rest.split_at_mut(second.start - first.end);
        let (w1, g2) = rest.split_at_mut(second.end - second.start);
        let (output, scratch) = if out_first { (w0, w1) } else { (w1, w0) };
        Views {
            output,
            scratch,
            gaps: [(0, g0), (first.end, g1), (second.end, g2)],
        }
    }
}

/// An input's bytes: a constant, or the gap of the arena that holds it.
fn read<'s>(gaps: &'s [(usize, &'s [u8]); 3], loc: &'s Option<Loc<'_>>) -> &'s [i8] {
    let bytes: &[u8] = match loc {
        Some(Loc::Const(b)) => b,
        Some(Loc::Arena(r)) => gaps
            .iter()
            .find_map(|(base, g)| {
                r.start
                    .checked_sub(*base)
                    .and_then(|s| g.get(s..s + r.len()))
            })
            .unwrap_or(&[]),
        None => &[],
    };
    bytemuck::cast_slice(bytes)
}

fn words(b: &mut [u8]) -> &mut [i32] {
    // Offsets are multiples of 16 and the base is checked to be 4-aligned.
    bytemuck::try_cast_slice_mut(b).unwrap_or(&mut [])
}

/// The output rows of a kernel that can be split into shares, for an
/// operator of `work` multiply-accumulates whose output is `out_len` bytes.
fn split_rows(kernel: &Kernel<'_>, work: u64, out_len: usize) -> Option<Rows> {
    let channels = |count, elem, weight_row| {
        let block = nn::dot::block_rows(weight_row);
        Some(Channels { count, elem, block })
    };
    let (count, bytes, work, channels) = match kernel {
        Kernel::Conv2d(a, _) => {
            let c = a.output.c as usize;
            let ch = channels(c, 1, nn::conv2d::weight_row_len(a));
            (a.output.pixels(), c, work, ch)
        }
        Kernel::ConvTranspose(a, _) => {
            let row = a.output.w as usize * a.output.c as usize;
            (a.output.h as usize, row, work, None)
        }
        Kernel::Linear(a, _) => (a.rows, a.cout, work, channels(a.cout, 1, a.cin)),
        Kernel::LinearI32(a, _) => (a.rows, a.cout * 4, work, channels(a.cout, 4, a.cin)),
        Kernel::Attention(a) => (a.tokens, a.width, work, None),
        // No MACs: a normalised element (a 64-bit division and a
        // requantization) costs about 300 MACs' time, an added one about 30.
        Kernel::LayerNorm(a) => (a.rows, a.channels, out_len as u64 * 300, None),
        // Element-wise: cut anywhere.
        Kernel::Add(_) => (out_len, 1, out_len as u64 * 30, None),
        _ => return None,
    };
    Some(Rows {
        count,
        bytes,
        work,
        channels,
    })
}

/// One share of a splittable kernel ([`split_rows`]); `x`, `y` its inputs.
fn share_job(
    isa: Isa,
    kernel: &Kernel<'_>,
    x: &[i8],
    y: &[i8],
    s: &mut Share<'_>,
) -> Result<(), NnError> {
    let (rows, cols, scratch) = (s.rows.clone(), s.cols.clone(), &mut *s.scratch);
    let out: &mut [i8] = bytemuck::cast_slice_mut(&mut *s.out);
    match kernel {
        Kernel::Conv2d(a, w) => {
            let (a, w) = nn::conv2d::conv2d_channels(a, w, cols)?;
            nn::conv2d::conv2d_s8_rows(isa, &a, x, w, rows, out, scratch)
        }
        Kernel::ConvTranspose(a, w) => {
            nn::conv_transpose2d::conv_transpose2d_s8_rows(isa, a, x, w, rows, out, scratch)
        }
        Kernel::Linear(a, w) => {
            let (a, w) = nn::linear::linear_channels(a, w, cols)?;
            nn::linear::linear_rows(isa, &a, x, w, rows, out, scratch)
        }
        Kernel::LinearI32(a, w) => {
            let (a, w) = nn::linear::linear_channels(a, w, cols)?;
            let out = words(bytemuck::cast_slice_mut(out));
            nn::linear::linear_rows(isa, &a, x, w, rows, out, scratch)
        }
        Kernel::Attention(a) => nn::attention::attention_s8_rows(isa, a, x, rows, out, scratch),
        Kernel::LayerNorm(a) => {
            let x = x.get(rows.start * a.channels..rows.end * a.channels);
            let share = LayerNormArgs {
                rows: rows.len(),
                ..*a
            };
            nn::layer_norm::layer_norm_s8(isa, &share, x.ok_or(NnError::BufferSize)?, out)
        }
        Kernel::Add(a) => {
            let (x, y) = (x.get(rows.clone()), y.get(rows));
            let (x, y) = x.zip(y).ok_or(NnError::BufferSize)?;
            nn::add::add_s8(isa, a, x, y, out)
        }
        _ => Err(NnError::Param),
    }
}

/// Runs operator `op` on its prepared weights, in shares as `workers`
/// asks and `p.work` holds; `None` where it has none.
fn run_prepared_op(
    isa: Isa,
    p: &mut Prepared<'_>,
    (op, kernel, work): (usize, &Kernel<'_>, u64),
    x: &[i8],
    output: &mut [u8],
    workers: &dyn Workers,
) -> Option<Result<(), NnError>> {
    use nn::conv_transpose2d::winograd as transposed;
    let u = p.weights_of(op)?;
    let rows = |count, bytes| Rows {
        count,
        bytes,
        work,
        channels: None,
    };
    // Rows: output pixels of a convolution, output image rows of a
    // transposed one (as their direct kernels' shares).
    let (a, rows, chunk, transposed) = match kernel {
        Kernel::Conv2d(a, _) if nn::winograd::applies(isa, a) => {
            let rows = rows(a.output.pixels(), a.output.c as usize);
            (a, rows, nn::winograd::workspace_len(a), false)
        }
        Kernel::ConvTranspose(a, _) if transposed::applies(isa, a) => {
            let rows = rows(
                a.output.h as usize,
                a.output.w as usize * a.output.c as usize,
            );
            (a, rows, transposed::workspace_len(a), true)
        }
        _ => return None,
    };
    let Some((own, spare)) = p.work.split_at_mut_checked(chunk) else {
        return Some(Err(NnError::ScratchTooSmall));
    };
    let job = |s: &mut Share<'_>| {
        let (rows, out) = (s.rows.clone(), bytemuck::cast_slice_mut(&mut *s.out));
        match transposed {
            true => transposed::conv_transpose_rows(isa, a, x, u, rows, out, s.scratch),
            false => nn::winograd::conv2d_rows(isa, a, x, u, rows, out, s.scratch),
        }
    };
    Some(run_shares(workers, rows, output, own, spare, chunk, &job))
}

/// Runs one operator whole: `x` and `y` its inputs, `output` its bytes.
fn run_kernel(
    isa: Isa,
    kernel: &Kernel<'_>,
    x: &[i8],
    y: &[i8],
    output: &mut [u8],
    scratch: &mut [i32],
) -> Result<(), NnError> {
    let out: &mut [i8] = bytemuck::cast_slice_mut(output);
    match kernel {
        Kernel::Conv2d(a, w) => nn::conv2d::conv2d_s8(isa, a, x, w, out, scratch),
        Kernel::Depthwise(a, w) => nn::depthwise_conv2d::depthwise_conv2d_s8(a, x, w, out, scratch),
        Kernel::ConvTranspose(a, w) => {
            nn::conv_transpose2d::conv_transpose2d_s8(isa, a, x, w, out, scratch)
        }
        Kernel::Linear(a, w) => nn::linear::linear(isa, a, x, w, out, scratch),
        Kernel::LinearI32(a, w) => {
            let out = words(bytemuck::cast_slice_mut(out));
            nn::linear::linear(isa, a, x, w, out, scratch)
        }
        Kernel::Add(a) => nn::add::add_s8(isa, a, x, y, out),
        Kernel::MaxPool(di, dout, w, act) => nn::pool::max_pool_s8(*di, *dout, w, *act, x, out),
        Kernel::GlobalAvgPool(d, zi, zo, m) => {
            nn::pool::global_avg_pool_s8(*d, *zi, *zo, *m, x, out, scratch)
        }
        Kernel::LayerNorm(a) => nn::layer_norm::layer_norm_s8(isa, a, x, out),
        Kernel::Lut(t) => nn::lut::lut_s8(t, x, out),
        Kernel::Softmax(rows, cols, m, t) => {
            nn::softmax::softmax_s8(*rows, *cols, *m, t, x, out, scratch)
        }
        Kernel::Attention(a) => nn::attention::attention_s8(isa, a, x, out, scratch),
        Kernel::SoftArgmax(d, m, t) => {
            nn::soft_argmax::soft_argmax_s8(*d, *m, t, x, words(bytemuck::cast_slice_mut(out)))
        }
    }
}

impl<'a> Model<'a> {
    /// Run on an RGB image (`width * height * 3` bytes, row-major) using `arena`.
    pub fn run(&self, isa: Isa, image: &[u8], arena: &mut [u8]) -> Result<RawOutputs, RunError> {
        self.run_observed(isa, image, arena, &mut |_| {})
    }

    /// [`Model::run`], calling `after_op(i)` when operator `i` has finished
    /// (for profiling from the host; the core itself has no clock).
    pub fn run_observed(
        &self,
        isa: Isa,
        image: &[u8],
        arena: &mut [u8],
        after_op: &mut dyn FnMut(usize),
    ) -> Result<RawOutputs, RunError> {
        self.run_split(isa, image, arena, &Sequential, &mut [], after_op)
    }

    /// Working memory (i32 words) each share past the first needs when an
    /// operator is split ([`Model::run_split`]): the largest scratch of a
    /// splittable operator.
    pub fn share_scratch_words(&self) -> usize {
        let b = self.binder();
        self.graph
            .ops
            .iter()
            .filter_map(|op| b.bind(op).ok())
            .filter(|bound| split_rows(&bound.kernel, 0, 0).is_some())
            .map(|bound| bound.scratch.len() / 4)
            .max()
            .unwrap_or(0)
    }

    /// [`Model::run_observed`] with the convolutions, transposed
    /// convolutions, linear layers, attention, layer norms and additions
    /// cut into output-row shares that `workers` runs (the host's threads).
    /// `spare` is the extra shares' working memory, in chunks of
    /// [`Model::share_scratch_words`]; an operator gets as many shares as
    /// `workers` asks and `spare` holds. The outputs are bit-identical to
    /// [`Model::run`]'s.
    pub fn run_split(
        &self,
        isa: Isa,
        image: &[u8],
        arena: &mut [u8],
        workers: &dyn Workers,
        spare: &mut [i32],
        after_op: &mut dyn FnMut(usize),
    ) -> Result<RawOutputs, RunError> {
        self.run_with(isa, image, (arena, spare, None), workers, after_op)
    }

    /// [`Model::run_split`] with the operators `prepared` holds weights for
    /// ([`Model::prepare`]) on their faster kernels. Bit-identical to
    /// [`Model::run`]'s outputs.
    pub fn run_prepared(
        &self,
        isa: Isa,
        image: &[u8],
        (arena, spare): (&mut [u8], &mut [i32]),
        prepared: &mut Prepared<'_>,
        workers: &dyn Workers,
        after_op: &mut dyn FnMut(usize),
    ) -> Result<RawOutputs, RunError> {
        self.run_with(
            isa,
            image,
            (arena, spare, Some(prepared)),
            workers,
            after_op,
        )
    }

    fn run_with(
        &self,
        isa: Isa,
        image: &[u8],
        (arena, spare, mut prepared): (&mut [u8], &mut [i32], Option<&mut Prepared<'_>>),
        workers: &dyn Workers,
        after_op: &mut dyn FnMut(usize),
    ) -> Result<RawOutputs, RunError> {
        if !self.is_loaded() {
            return Err(RunError::NotLoaded);
        }
        let needed = self.arena_bytes();
        if arena.len() < needed {
            return Err(RunError::ArenaTooSmall { needed });
        }
        if !(arena.as_ptr() as usize).is_multiple_of(ARENA_BASE_ALIGN) {
            return Err(RunError::ArenaMisaligned);
        }
        let arena = &mut arena[..needed];
        let b = Binder {
            tensors: &self.graph.tensors,
            data: self.data,
            arena: needed,
        };
        self.write_input(&b, image, arena)?;
        let chunk = self.share_chunk(workers, spare.len());
        for (i, op) in self.graph.ops.iter().enumerate() {
            let kerr = |error| RunError::Kernel {
                op: i as u16,
                error,
            };
            let bound = b.bind(op).map_err(|_| kerr(NnError::Param))?;
            let Views {
                output,
                scratch,
                gaps,
            } = Views::split(arena, bound.output.clone(), bound.scratch.clone());
            let x = read(&gaps, &bound.inputs[0]);
            let scratch = words(scratch);
            let work = op.macs(&self.graph.tensors);
            let fast = prepared.as_deref_mut().and_then(|p| {
                run_prepared_op(isa, p, (i, &bound.kernel, work), x, output, workers)
            });
            let r = match (fast, split_rows(&bound.kernel, work, output.len())) {
                (Some(r), _) => r,
                (None, Some(rows)) if chunk > 0 => {
                    let y = read(&gaps, &bound.inputs[1]);
                    let job = |s: &mut Share<'_>| share_job(isa, &bound.kernel, x, y, s);
                    run_shares(workers, rows, output, scratch, spare, chunk, &job)
                }
                _ => run_kernel(
                    isa,
                    &bound.kernel,
                    x,
                    read(&gaps, &bound.inputs[1]),
                    output,
                    scratch,
                ),
            };
            r.map_err(kerr)?;
            after_op(i);
        }
        Ok(self.read_outputs(&b, arena))
    }

    /// Words per spare share, or 0 when operators run whole (one worker).
    fn share_chunk(&self, workers: &dyn Workers, spare: usize) -> usize {
        if workers.count(u64::MAX) < 2 {
            return 0;
        }
        let words = self.share_scratch_words().max(1);
        if spare >= words { words } else { 0 }
    }

    fn write_input(&self, b: &Binder, image: &[u8], arena: &mut [u8]) -> Result<(), RunError> {
        let spec = self.graph.input;
        let d = self.input_dims();
        let expected = d.pixels() * 3;
        if image.len() != expected {
            return Err(RunError::InputSize { expected });
        }
        let lut = b.section(spec.lut).unwrap_or(&[]);
        let Ok(Loc::Arena(r)) = b.loc(spec.tensor) else {
            return Err(RunError::InputSize { expected });
        };
        if lut.len() != 768 || r.len() != expected {
            return Err(RunError::InputSize { expected });
        }
        for (dst, px) in arena[r].chunks_exact_mut(3).zip(image.chunks_exact(3)) {
            for ch in 0..3 {
                dst[ch] = lut[ch * 256 + px[ch] as usize];
            }
        }
        Ok(())
    }

    fn read_outputs(&self, b: &Binder, arena: &[u8]) -> RawOutputs {
        let ints = |id| -> &[i32] {
            match b.loc(id) {
                Ok(Loc::Arena(r)) => bytemuck::try_cast_slice(&arena[r]).unwrap_or(&[]),
                _ => &[],
            }
        };
        let mut contacts = heapless::Vec::new();
        for p in ints(self.graph.contacts).chunks_exact(2) {
            let _ = contacts.push([p[0], p[1]]);
        }
        let mut waypoints = heapless::Vec::new();
        for &v in ints(self.graph.waypoints) {
            let _ = waypoints.push(v);
        }
        let wt = &self.graph.tensors[self.graph.waypoints as usize];
        RawOutputs {
            contacts,
            waypoints,
            waypoint_scale: wt.scale,
            waypoint_zero_point: wt.zero_point,
        }
    }
}
