//! Any bytes: loading never panics, and a blob that loads also runs without
//! panicking in an arena of the size it asks for.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vrb_core::model::Model;
use vrb_core::nn::Isa;

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = Model::load(data) {
        // Keep the fuzzer's memory bounded: skip huge arenas and images.
        let (w, h) = model.input_size();
        if model.arena_bytes() > 8 << 20 || w * h > 1 << 20 {
            return;
        }
        let mut arena = vec![0u32; model.arena_bytes().div_ceil(4)];
        let image = vec![128u8; w * h * 3];
        let _ = model.run(Isa::Scalar, &image, bytemuck::cast_slice_mut(&mut arena));
    }
});
