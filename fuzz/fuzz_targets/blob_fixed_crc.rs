//! Like `blob_load`, but the header's length and CRC are recomputed for
//! whatever body the fuzzer made, so mutations reach the graph validation
//! instead of stopping at the checksum. Seeds are ordinary blobs.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vrb_core::model::format::{Header, BODY_OFFSET, HEADER_SLOT, MAGIC};
use vrb_core::model::load::CRC32;
use vrb_core::model::Model;
use vrb_core::nn::Isa;

fuzz_target!(|data: &[u8]| {
    let mut blob = data.to_vec();
    if blob.len() > BODY_OFFSET && blob[..4] == MAGIC {
        if let Ok((mut h, _)) = postcard::take_from_bytes::<Header>(&blob[4..BODY_OFFSET]) {
            let body = &blob[BODY_OFFSET..];
            h.body_len = body.len() as u32;
            h.body_crc = CRC32.checksum(body);
            let mut slot = [0u8; HEADER_SLOT];
            if postcard::to_slice(&h, &mut slot).is_ok() {
                blob[4..BODY_OFFSET].copy_from_slice(&slot);
            }
        }
    }
    if let Ok(model) = Model::load(&blob) {
        let (w, h) = model.input_size();
        if model.arena_bytes() > 8 << 20 || w * h > 1 << 20 {
            return;
        }
        let mut arena = vec![0u32; model.arena_bytes().div_ceil(4)];
        let image = vec![128u8; w * h * 3];
        let _ = model.run(Isa::Scalar, &image, bytemuck::cast_slice_mut(&mut arena));
        let _ = model.run(Isa::detect(), &image, bytemuck::cast_slice_mut(&mut arena));
    }
});
