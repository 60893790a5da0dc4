//! Any byte stream into the firmware's receive path, interleaved with
//! control cycles: never panics, and every cycle's torques are finite and
//! within the arm's effort limits (zero beyond its joints).
#![no_main]

use libfuzzer_sys::fuzz_target;
use vrb_firmware::app::{Control, ImageSlot, TxBuffer};

static IMAGE: ImageSlot = ImageSlot::new();

fuzz_target!(|data: &[u8]| {
    let mut c = Control::new();
    let mut tx = TxBuffer::new();
    let limits: Vec<f32> = c.ctrl.chain().limits().iter().map(|l| l.effort).collect();
    // The first byte sets the chunking: how many bytes arrive per cycle.
    let step = 1 + data.first().copied().unwrap_or(0) as usize % 64;
    for chunk in data.chunks(step) {
        let mut rx = chunk;
        c.poll(&mut rx, &mut tx, &IMAGE, 96 * 96 * 3, usize::MAX);
        let out = c.cycle(&mut tx);
        for (j, &lim) in limits.iter().enumerate() {
            assert!(out.tau[j].is_finite() && out.tau[j].abs() <= lim, "joint {j}: {}", out.tau[j]);
        }
        assert!(out.tau.iter().skip(limits.len()).all(|&t| t == 0.0));
        tx.drain(|_| true);
    }
});
