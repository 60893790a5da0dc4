//! The host drives the real controller firmware under QEMU over its UART
//! (loopback TCP): waypoints in, converging state out, an inference over the
//! wire equal to the host engine's, then a silent host makes the firmware stop
//! safely. Needs the firmware built (`make test` builds it first; the ELF and
//! blob paths can be set with VRB_FIRMWARE_ELF and VRB_BLOB).

use std::path::PathBuf;
use vrb_robot::firmware::{SessionOpts, run_session};

fn path(var: &str, default: &str) -> PathBuf {
    std::env::var_os(var).map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join(default)
    })
}

/// One QEMU at a time on 2 cores: the session is timed on the wall clock and
/// the bench's instruction-counting guest would load it. (This alone did
/// not stop the session's watchdog trips; `run_session`'s longer watchdog
/// during the inference did.)
static QEMU: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn firmware_tracks_waypoints_and_stops_when_the_host_falls_silent() {
    let _one = QEMU.lock().unwrap_or_else(|e| e.into_inner());
    let elf = path("VRB_FIRMWARE_ELF", vrb_robot::firmware::FIRMWARE_ELF);
    let blob_path = path("VRB_BLOB", "target/firmware/tiny.vrbq");
    assert!(
        elf.is_file() && blob_path.is_file(),
        "{} or {} missing: run `make test` (it builds the firmware first)",
        elf.display(),
        blob_path.display()
    );
    let blob = std::fs::read(&blob_path).unwrap();
    let model = vrb_core::model::Model::load(&blob).unwrap();
    let image = vrb_model::bench::demo_image(model.input_size().0, 7);
    let opts = SessionOpts {
        infer: Some((blob.clone(), image)),
        ..Default::default()
    };
    let r = run_session(&elf, &opts, &|s| eprintln!("[firmware] {s}")).unwrap();
    eprintln!("{r:#?}");
    // Stated tolerance: 5 mm after 3 s of tracking a 7 cm move.
    assert!(
        r.final_error_mm < 5.0,
        "final error {} mm",
        r.final_error_mm
    );
    assert!(r.errors.is_empty(), "{:?}", r.errors);
    // No frame lost either way over the run.
    assert_eq!(r.states_missing, 0);
    assert_eq!(r.firmware_bad_frames, 0);
    assert_eq!(r.host_bad_frames, 0);
    assert!(r.states > 250, "{} states", r.states);
    assert_eq!(r.inference_matches, Some(true));
    // Watchdog 50 ms, state every 10 ms, plus the last heartbeat's age.
    let ms = r
        .safe_stop_after_ms
        .expect("no safe stop after the host fell silent");
    assert!((40..=200).contains(&ms), "safe stop after {ms} ms");
    assert_eq!(r.final_mode, "SafeStop");
}

#[test]
fn firmware_bench_reports_its_figures() {
    let _one = QEMU.lock().unwrap_or_else(|e| e.into_inner());
    let elf = path(
        "VRB_FIRMWARE_BENCH_ELF",
        &format!("{}/bench", vrb_robot::firmware::FIRMWARE_DIR),
    );
    assert!(elf.is_file(), "{} missing: run `make test`", elf.display());
    let b = vrb_robot::firmware::run_bench(&elf).unwrap();
    // Figures, not targets: they must exist and be plausible.
    assert!((b.insns_per_count - 40.0).abs() < 1.0, "{b:?}");
    assert!(b.insns_per_cycle > 1000.0 && b.cycles > 0);
    assert!(b.insns_per_inference > b.macs as f64 * 0.5 && b.conv_macs <= b.macs);
    assert!(b.flash_bytes > 1_000_000, "the tiny blob is in flash");
    assert!(b.ram_bytes > 85_504, "the arena is in RAM");
    // The breakdown by operator kind covers the inference: every MAC, and
    // all but the hooks' own few instructions.
    let (insns, macs) = b
        .by_op
        .values()
        .fold((0.0, 0), |(i, m), o| (i + o.insns, m + o.macs));
    assert_eq!(macs, b.macs, "{:?}", b.by_op);
    assert!(insns <= b.insns_per_inference && insns > 0.95 * b.insns_per_inference);
    assert!(b.by_op["conv2d"].macs > 0 && b.by_op.contains_key("attention"));
}
