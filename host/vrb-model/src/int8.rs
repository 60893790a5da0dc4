//! The int8 engine on the host: a `.vrbq` blob checked and loaded once, its
//! arena allocated once, and optionally each operator with enough work cut
//! into output-row shares run on a pool of threads (the core's kernels stay
//! single-threaded and allocation-free; see `vrb_core::model::workers`).

use std::ops::Range;
use std::sync::Mutex;

use vrb_core::model::workers::{Job, MAX_SHARES, Sequential, Share, Workers};
use vrb_core::model::{LoadError, Model, Prepared, RawOutputs, RunError};
use vrb_core::nn::{Isa, NnError};

use crate::spin_pool::SpinPool;

self_cell::self_cell!(
    /// A blob and the model that borrows it.
    struct Loaded {
        owner: Vec<u8>,
        #[covariant]
        dependent: Model,
    }
);

/// Threads that run the shares of one operator at once: the caller's and
/// `n - 1` helpers.
pub struct Threads {
    pool: SpinPool,
    n: usize,
}

impl Threads {
    /// A pool of `n` threads (2 ..= [`MAX_SHARES`]).
    pub fn new(n: usize) -> Result<Self, vrb_choice::InvalidValue> {
        let bad = |why: String| vrb_choice::InvalidValue::new("--threads", &n.to_string(), why);
        if !(2..=MAX_SHARES).contains(&n) {
            return Err(bad(format!("expected 1 to {MAX_SHARES}")));
        }
        let pool = SpinPool::new(n).map_err(|e| bad(format!("cannot start the threads: {e}")))?;
        Ok(Self { pool, n })
    }
}

/// Least work (multiply-accumulates, or their time's worth for element-wise
/// operators) worth a share of its own: handing a share to an awake helper
/// costs about a microsecond, some 10 k multiply-accumulates.
pub const MIN_SHARE_WORK: u64 = 100_000;

impl Workers for Threads {
    fn count(&self, work: u64) -> usize {
        let fit = (work / MIN_SHARE_WORK).max(1);
        self.n.min(usize::try_from(fit).unwrap_or(usize::MAX))
    }

    fn run(&self, shares: &mut [Share<'_>], job: &Job<'_>) -> Result<(), NnError> {
        self.pool.run(shares, job)
    }
}

/// The memory one run writes: the arena, the extra shares' scratch and the
/// prepared kernels' working memory.
struct Buffers {
    arena: Vec<u32>,
    spare: Vec<i32>,
    work: Vec<i32>,
}

/// Weights laid out at load for the kernels faster than the blob's layout
/// allows on the engine's path ([`vrb_core::model::Prepared`]).
#[derive(Default)]
struct PreparedWeights {
    spans: Vec<Range<usize>>,
    weights: Vec<i16>,
    /// Working memory of one share.
    work_words: usize,
}

/// A loaded blob, ready to run many times.
pub struct Int8Engine {
    loaded: Loaded,
    isa: Isa,
    threads: Option<Threads>,
    prepared: PreparedWeights,
    buffers: Mutex<Buffers>,
}

impl Int8Engine {
    /// Checks and loads `blob` (CRC, graph, every operator's binding) once,
    /// with the fastest kernels this CPU has, on one thread.
    pub fn new(blob: Vec<u8>) -> Result<Self, LoadError> {
        let loaded = Loaded::try_new(blob, |b| Model::load(b))?;
        let arena = vec![0u32; loaded.borrow_dependent().arena_bytes().div_ceil(4)];
        let engine = Self {
            loaded,
            isa: Isa::detect(),
            threads: None,
            prepared: PreparedWeights::default(),
            buffers: Mutex::new(Buffers {
                arena,
                spare: Vec::new(),
                work: Vec::new(),
            }),
        };
        Ok(engine.prepare())
    }

    /// Lays out the prepared weights for the engine's path and the working
    /// memory of as many shares as threads.
    fn prepare(mut self) -> Self {
        let model = self.model();
        let sizes = model.prepared_sizes(self.isa);
        let mut p = PreparedWeights {
            spans: vec![0..0; sizes.ops],
            weights: vec![0; sizes.weights],
            work_words: sizes.work_words,
        };
        if model
            .prepare(self.isa, &mut p.spans, &mut p.weights)
            .is_err()
        {
            // Cannot happen for a loaded model; running from the blob is
            // always right.
            p = PreparedWeights::default();
        }
        let words = self.threads() * p.work_words;
        self.prepared = p;
        self.buffers_mut().work = vec![0; words];
        self
    }

    /// Runs on `n` threads (1: the calling thread alone).
    pub fn with_threads(mut self, n: usize) -> Result<Self, vrb_choice::InvalidValue> {
        self.threads = match n {
            0 => {
                let why = "expected at least 1";
                return Err(vrb_choice::InvalidValue::new("--threads", "0", why));
            }
            1 => None,
            n => Some(Threads::new(n)?),
        };
        let words = (n - 1) * self.model().share_scratch_words();
        self.buffers_mut().spare = vec![0; words];
        Ok(self.prepare())
    }

    /// With this kernel path instead of the detected one.
    pub fn with_isa(mut self, isa: Isa) -> Self {
        self.isa = isa;
        self.prepare()
    }

    /// Bytes of the weights laid out at load for faster kernels (0 where
    /// the path has none).
    pub fn prepared_bytes(&self) -> usize {
        self.prepared.weights.len() * 2
    }

    /// Whether operator `op` runs from weights laid out at load.
    pub fn is_prepared(&self, op: usize) -> bool {
        self.prepared.spans.get(op).is_some_and(|s| !s.is_empty())
    }

    fn buffers_mut(&mut self) -> &mut Buffers {
        self.buffers.get_mut().unwrap_or_else(|p| p.into_inner())
    }

    /// The loaded model.
    pub fn model(&self) -> &Model<'_> {
        self.loaded.borrow_dependent()
    }

    /// The blob's bytes.
    pub fn blob(&self) -> &[u8] {
        self.loaded.borrow_owner()
    }

    /// The kernel path.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Threads an operator is split over.
    pub fn threads(&self) -> usize {
        self.threads.as_ref().map_or(1, |t| t.n)
    }

    /// Input `(width, height)` in pixels.
    pub fn input_size(&self) -> (usize, usize) {
        self.model().input_size()
    }

    /// Runs on an RGB8 image of [`Int8Engine::input_size`].
    pub fn run(&self, rgb: &[u8]) -> Result<RawOutputs, RunError> {
        self.run_observed(rgb, &mut |_| {})
    }

    /// [`Int8Engine::run`], calling `after_op(i)` when operator `i` is done.
    pub fn run_observed(
        &self,
        rgb: &[u8],
        after_op: &mut dyn FnMut(usize),
    ) -> Result<RawOutputs, RunError> {
        // A run that panicked left nothing the next one reads: the arena is
        // rewritten from the input on.
        let mut guard = self.buffers.lock().unwrap_or_else(|p| p.into_inner());
        let Buffers { arena, spare, work } = &mut *guard;
        let arena: &mut [u8] = bytemuck::cast_slice_mut(arena);
        let mut prepared = Prepared {
            spans: &self.prepared.spans,
            weights: &self.prepared.weights,
            work,
        };
        let model = self.model();
        let io = (arena, &mut spare[..]);
        match &self.threads {
            Some(t) => model.run_prepared(self.isa, rgb, io, &mut prepared, t, after_op),
            None => model.run_prepared(self.isa, rgb, io, &mut prepared, &Sequential, after_op),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_blob() -> Vec<u8> {
        let p = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../fixtures/models/tiny/model.vrbq"
        );
        std::fs::read(p).unwrap()
    }

    #[test]
    fn threads_give_bit_identical_outputs_on_every_isa() {
        let blob = tiny_blob();
        let one = Int8Engine::new(blob.clone()).unwrap().with_isa(Isa::Scalar);
        let (w, h) = one.input_size();
        for seed in 0..3 {
            let img = crate::bench::demo_image(w.max(h), seed);
            let want = one.run(&img).unwrap();
            for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
                for n in [1, 2, 3, 5] {
                    let e = Int8Engine::new(blob.clone())
                        .unwrap()
                        .with_isa(isa)
                        .with_threads(n)
                        .unwrap();
                    assert_eq!(e.run(&img).unwrap(), want, "{isa:?}, {n} threads");
                    assert_eq!(e.run(&img).unwrap(), want, "{isa:?}, {n} threads, again");
                }
            }
        }
    }

    #[test]
    fn avx2_runs_the_wide_3x3_and_transposed_layers_from_prepared_weights() {
        let e = Int8Engine::new(tiny_blob()).unwrap();
        let scalar = Int8Engine::new(tiny_blob()).unwrap().with_isa(Isa::Scalar);
        assert_eq!(scalar.prepared_bytes(), 0);
        assert!((0..200).all(|i| !scalar.is_prepared(i)));
        if !Isa::Avx2.available() {
            return;
        }
        let e = e.with_isa(Isa::Avx2);
        // The 3x3 stride-1 layers of tiny's stages of 32 and 64 channels
        // (three each; the 16-channel stage's are too narrow, the
        // 128-channel stage's 3x3 pixels too few), then the decoder's
        // three transposed convolutions.
        let prepared: Vec<usize> = (0..200).filter(|&i| e.is_prepared(i)).collect();
        assert_eq!(prepared, [9, 12, 13, 16, 19, 20, 29, 30, 31]);
        // Those issue at most the direct count of products (3x3 inputs of
        // the first transposed layer fill 4x4 tiles: as many), the others
        // exactly it.
        let (m, ops) = (e.model(), &e.model().graph().ops);
        let mut fewer = 0;
        for (i, op) in ops.iter().enumerate() {
            let (issued, direct) = (m.issued_macs(Isa::Avx2, i), op.macs(&m.graph().tensors));
            match prepared.contains(&i) {
                true => assert!(
                    issued > 0 && issued <= direct,
                    "op {i}: {issued} of {direct}"
                ),
                false => assert_eq!(issued, direct, "op {i}"),
            }
            fewer += usize::from(issued < direct);
        }
        assert_eq!(fewer, prepared.len() - 1);
        assert!(e.prepared_bytes() > 0);
    }

    #[test]
    fn a_damaged_blob_is_refused_at_load() {
        let mut blob = tiny_blob();
        let last = blob.len() - 1;
        blob[last] ^= 1;
        assert!(matches!(
            Int8Engine::new(blob),
            Err(LoadError::CrcMismatch { .. })
        ));
    }

    #[test]
    fn thread_counts_out_of_range_are_refused() {
        let e = || Int8Engine::new(tiny_blob()).unwrap();
        assert!(e().with_threads(0).is_err());
        assert!(e().with_threads(MAX_SHARES + 1).is_err());
        assert_eq!(e().with_threads(1).unwrap().threads(), 1);
    }
}
