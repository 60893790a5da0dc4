//! Hardware in the loop: the controller firmware under QEMU runs the
//! impedance law on the MuJoCo Panda's state, exchanged every cycle over the
//! emulated UART. Stated: the tool ends within 10 mm of a 5 cm Cartesian
//! target after 1.5 s of simulated time, no cycle loses its torques, no
//! frame is malformed, and when the host falls silent the firmware's
//! watchdog stops the arm. Needs the firmware built (`make test` does).

use std::path::PathBuf;

use vrb_sim::hil::{HilConfig, READY, run_hil};
use vrb_sim::{Kitchen, SceneId};

#[test]
fn the_firmware_drives_the_simulated_panda_and_stops_when_the_link_is_cut() {
    let elf = std::env::var_os("VRB_FIRMWARE_ELF")
        .map(PathBuf::from)
        .unwrap_or_else(|| vrb_robot::firmware::firmware_bin("vrb-firmware"));
    assert!(elf.is_file(), "{} missing: run `make test`", elf.display());
    let mut k = Kitchen::new().unwrap();
    k.reset(SceneId::Default);
    k.set_arm(&READY);
    let mut fw = vrb_robot::firmware::FirmwareLink::spawn(&elf).unwrap();
    let cfg = HilConfig {
        offset: [0.05, 0.0, -0.02],
        move_s: 0.5,
        cycles: 1500,
        // Wall time under an emulator: a loaded machine stalls QEMU for a
        // few hundred ms now and then; a late reply is not a lost one.
        reply_timeout: std::time::Duration::from_millis(1000),
        ..Default::default()
    };
    let r = run_hil(&mut k, &mut fw, &cfg).unwrap();
    eprintln!("{r:#?}");
    assert_eq!(r.lost, 0);
    assert_eq!(r.cycles, 1500);
    assert_eq!(r.host_bad_frames, 0);
    assert!(r.errors.is_empty(), "{:?}", r.errors);
    assert!(r.mode_at_end.starts_with("Cartesian"), "{}", r.mode_at_end);
    assert!(
        r.final_error_m < 0.010,
        "{} m from the target",
        r.final_error_m
    );
    assert!(
        r.stopped_safely,
        "after the cut: {} {:#x}",
        r.mode_after_cut, r.faults_after_cut
    );
}
