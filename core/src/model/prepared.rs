//! Weights the host lays out once per model for kernels faster than the
//! blob's layout allows, and those kernels' working memory.
//!
//! Today: Winograd's transformed weights of the 3x3 stride-1 convolutions
//! ([`crate::nn::winograd`]) and of the decoder's transposed convolutions
//! ([`crate::nn::conv_transpose2d::winograd`]) on AVX2. They take more room
//! than the blob's int8 taps (in i16), so they are not in the blob, which
//! firmware flashes as it is; the host computes them at load. The outputs
//! stay bit-identical to [`Model::run`]'s.

use super::bind::Kernel;
use super::load::Model;
use crate::nn::conv_transpose2d::winograd as transposed;
use crate::nn::conv2d::ConvArgs;
use crate::nn::{Isa, NnError, winograd};
use core::ops::Range;

/// The host's buffers for [`Model::run_prepared`], laid out by
/// [`Model::prepare`].
#[derive(Debug)]
pub struct Prepared<'p> {
    /// Per operator (graph order): its range of `weights`, empty where the
    /// operator runs from the blob.
    pub spans: &'p [Range<usize>],
    /// Every prepared operator's weights, one after the other.
    pub weights: &'p [i16],
    /// Working memory: [`PreparedSizes::work_words`] for each share.
    pub work: &'p mut [i32],
}

/// What [`Model::prepare`] needs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PreparedSizes {
    /// Spans: one per operator.
    pub ops: usize,
    /// i16 of prepared weights.
    pub weights: usize,
    /// Words of working memory one share of a prepared operator needs.
    pub work_words: usize,
}

impl<'p> Prepared<'p> {
    /// Operator `op`'s prepared weights, if any (borrowed from the host's
    /// buffer, not from `self`, so the working memory stays free to lend).
    pub(crate) fn weights_of(&self, op: usize) -> Option<&'p [i16]> {
        let (spans, weights): (&'p [Range<usize>], &'p [i16]) = (self.spans, self.weights);
        let span = spans.get(op)?.clone();
        if span.is_empty() {
            return None;
        }
        weights.get(span)
    }
}

impl Model<'_> {
    /// The operators whose kernel on `isa` runs from prepared weights, with
    /// their weights' length and working memory.
    fn prepared_ops(&self, isa: Isa) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
        let b = self.binder();
        let ops = self.graph.ops.iter().enumerate();
        ops.filter_map(move |(i, op)| match b.bind(op).ok()?.kernel {
            Kernel::Conv2d(a, _) if winograd::applies(isa, &a) => {
                let (cin, cout) = channels(&a);
                Some((
                    i,
                    winograd::weights_len(cin, cout),
                    winograd::workspace_len(&a),
                ))
            }
            Kernel::ConvTranspose(a, _) if transposed::applies(isa, &a) => {
                let (cin, cout) = channels(&a);
                Some((
                    i,
                    transposed::weights_len(cin, cout),
                    transposed::workspace_len(&a),
                ))
            }
            _ => None,
        })
    }

    /// Multiply-accumulates operator `op` issues on `isa`: fewer than
    /// [`crate::model::format::Op::macs`] where it runs from prepared
    /// weights (Winograd), the same elsewhere; 0 for an operator not in
    /// the graph.
    pub fn issued_macs(&self, isa: Isa, op: usize) -> u64 {
        let Some(o) = self.graph.ops.get(op) else {
            return 0;
        };
        match self.binder().bind(o).map(|b| b.kernel) {
            Ok(Kernel::Conv2d(a, _)) if winograd::applies(isa, &a) => winograd::issued_macs(&a),
            Ok(Kernel::ConvTranspose(a, _)) if transposed::applies(isa, &a) => {
                transposed::issued_macs(&a)
            }
            _ => o.macs(&self.graph.tensors),
        }
    }

    /// The buffers [`Model::prepare`] fills for `isa` (all zero where no
    /// operator has a faster kernel there).
    pub fn prepared_sizes(&self, isa: Isa) -> PreparedSizes {
        let mut s = PreparedSizes {
            ops: self.graph.ops.len(),
            ..PreparedSizes::default()
        };
        for (_, weights, work) in self.prepared_ops(isa) {
            s.weights += weights;
            s.work_words = s.work_words.max(work);
        }
        s
    }

    /// Lays out the prepared weights for `isa` into `weights` and their
    /// ranges into `spans` (lengths of [`Model::prepared_sizes`]).
    pub fn prepare(
        &self,
        isa: Isa,
        spans: &mut [Range<usize>],
        weights: &mut [i16],
    ) -> Result<(), NnError> {
        let sizes = self.prepared_sizes(isa);
        if spans.len() != sizes.ops || weights.len() != sizes.weights {
            return Err(NnError::BufferSize);
        }
        spans.fill(0..0);
        let b = self.binder();
        let mut at = 0;
        for (i, len, _) in self.prepared_ops(isa) {
            let bound = b.bind(&self.graph.ops[i]).map_err(|_| NnError::Param)?;
            let out = &mut weights[at..at + len];
            match bound.kernel {
                Kernel::Conv2d(a, w) => winograd::transform_weights(&a, w, out)?,
                Kernel::ConvTranspose(a, w) => transposed::transform_weights(&a, w, out)?,
                _ => return Err(NnError::Param),
            }
            spans[i] = at..at + len;
            at += len;
        }
        Ok(())
    }
}

/// Input and output channels of a convolution.
fn channels(a: &ConvArgs) -> (usize, usize) {
    (a.input.c as usize, a.output.c as usize)
}
