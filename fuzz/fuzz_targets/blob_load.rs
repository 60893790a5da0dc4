//! Any bytes: loading never panics, and a blob that loads also runs without
//! panicking in an arena of the size it asks for, whole and with its
//! operators cut into shares (the host's threads), to the same outputs.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vrb_core::model::Model;
use vrb_core::model::workers::{Job, Share, Workers};
use vrb_core::nn::{Isa, NnError};

/// Three shares per operator, run last to first on this thread.
struct Three;

impl Workers for Three {
    fn count(&self, _: u64) -> usize {
        3
    }

    fn run(&self, shares: &mut [Share<'_>], job: &Job<'_>) -> Result<(), NnError> {
        shares.iter_mut().rev().try_for_each(job)
    }
}

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = Model::load(data) {
        // Keep the fuzzer's memory bounded: skip huge arenas and images.
        let (w, h) = model.input_size();
        if model.arena_bytes() > 8 << 20 || w * h > 1 << 20 || model.share_scratch_words() > 1 << 20
        {
            return;
        }
        let mut arena = vec![0u32; model.arena_bytes().div_ceil(4)];
        let image = vec![128u8; w * h * 3];
        let whole = model.run(Isa::Scalar, &image, bytemuck::cast_slice_mut(&mut arena));
        let mut spare = vec![0i32; 2 * model.share_scratch_words()];
        let arena = bytemuck::cast_slice_mut(&mut arena);
        let cut = model.run_split(Isa::Scalar, &image, arena, &Three, &mut spare, &mut |_| {});
        if let (Ok(a), Ok(b)) = (&whole, &cut) {
            assert_eq!(a, b, "cutting operators into shares changed the outputs");
        }
    }
});
