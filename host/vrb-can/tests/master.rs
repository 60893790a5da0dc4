//! The CANopen master against simulated CiA 402 drives, a recorded log
//! replayed into it, and the log decoded by cantools with the DBC.

use std::path::{Path, PathBuf};
use std::time::Duration;

use vrb_can::bus::{Bus, ReplayBus, from_master};
use vrb_can::candump;
use vrb_can::canopen::{Service, service};
use vrb_can::cia402::State;
use vrb_can::drive::SimBus;
use vrb_can::master::{Master, MasterConfig, MasterError};
use vrb_can::pdo::{Rpdo1, Tpdo1};
use vrb_can::session::{INJECTED_FAULT, record};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/can")
}

#[test]
fn seven_drives_boot_enable_follow_torque_and_stop_on_a_lost_heartbeat() {
    let q0 = [0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.8];
    let mut m = Master::new(SimBus::panda(&q0), MasterConfig::chain(7));
    m.boot().unwrap();
    assert!(
        m.drives
            .iter()
            .all(|d| (d.rated_nm - if d.node <= 4 { 87.0 } else { 12.0 }).abs() < 1e-9)
    );
    m.enable(Duration::from_millis(200)).unwrap();
    assert!(m.drives.iter().all(|d| d.state == State::OperationEnabled));
    for (d, q) in m.drives.iter().zip(q0) {
        assert!((d.q - q).abs() < 1e-4, "node {} at {} not {q}", d.node, d.q);
    }
    // A constant 1 Nm on joint 7 for 0.2 s accelerates it (J = 0.05).
    let mut tau = [0.0; 7];
    tau[6] = 1.0;
    for _ in 0..50 {
        m.cycle(&tau, true, false).unwrap();
    }
    let d7 = &m.drives[6];
    assert!(
        d7.dq > 1.0 && d7.q > q0[6] + 0.1,
        "{} rad/s, {} rad",
        d7.dq,
        d7.q
    );
    assert!((d7.tau - 1.0).abs() < 0.02, "torque actual {}", d7.tau);
    assert!(m.drives[..6].iter().all(|d| d.dq.abs() < 1e-6));
    assert_eq!(m.stats.late_cycles, 0);
    // Drive 3 goes silent (heartbeats, PDOs: its node is gone).
    m.bus_mut().drives.remove(2);
    let e = (0..40)
        .find_map(|_| m.cycle(&[0.0; 7], true, false).err())
        .expect("the loss is noticed");
    assert!(
        matches!(e, MasterError::HeartbeatLost { node: 3, .. }),
        "{e}"
    );
    // The others were quick-stopped and brake to switch-on disabled.
    for _ in 0..100 {
        let bus = m.bus_mut();
        let t = bus.now() + Duration::from_millis(1);
        let _ = bus.recv_until(t);
    }
    assert!(
        m.bus_mut()
            .drives
            .iter()
            .all(|d| matches!(d.state, State::QuickStopActive | State::SwitchOnDisabled))
    );
}

#[test]
fn frozen_feedback_with_live_heartbeats_stops_the_drives() {
    let q0 = [0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.8];
    let mut m = Master::new(SimBus::panda(&q0), MasterConfig::chain(7));
    m.boot().unwrap();
    m.enable(Duration::from_millis(200)).unwrap();
    m.cycle(&[0.0; 7], true, false).unwrap();
    assert!(m.feedback_complete());
    let freeze = m.bus_mut().freeze_feedback.clone();
    freeze.store(true, std::sync::atomic::Ordering::Relaxed);
    // The heartbeats go on: the TPDOs' absence must be what stops it,
    // after max_late_cycles + 1 cycles.
    let max = MasterConfig::chain(7).max_late_cycles as usize;
    let mut errs = (0..=max).map(|_| m.cycle(&[0.0; 7], true, false));
    let first_err = errs.by_ref().position(|r| r.is_err());
    drop(errs);
    assert_eq!(first_err, Some(max), "stopped after {first_err:?} cycles");
    assert!(!m.feedback_complete());
    assert!(m.stats.late_cycles as usize > max);
}

#[test]
fn a_tpdo_of_the_wrong_length_is_counted_not_taken() {
    let q0 = [0.0; 7];
    let mut m = Master::new(SimBus::panda(&q0), MasterConfig::chain(7));
    m.boot().unwrap();
    m.enable(Duration::from_millis(200)).unwrap();
    let before = m.stats.malformed_pdos;
    // A TPDO1 of node 2 with 3 bytes instead of 6, as a faulty drive would send.
    let bad = vrb_can::frame::Frame::new(0x182, &[1, 2, 3]).unwrap();
    m.bus_mut().inject(bad);
    m.cycle(&[0.0; 7], true, false).unwrap();
    assert_eq!(m.stats.malformed_pdos, before + 1);
    assert!(m.drives[1].q.abs() < 1e-6, "the bad frame moved joint 2");
}

#[test]
fn a_drive_stops_itself_when_the_master_goes_silent() {
    let mut m = Master::new(SimBus::panda(&[0.0; 7]), MasterConfig::chain(7));
    m.boot().unwrap();
    m.enable(Duration::from_millis(200)).unwrap();
    let mut tau = [0.0; 7];
    tau[0] = 20.0;
    for _ in 0..25 {
        m.cycle(&tau, true, false).unwrap();
    }
    // No more SYNC: each drive's abort-connection reaction (quick stop) runs.
    let bus = m.bus_mut();
    let mut emcy = 0;
    let until = bus.now() + Duration::from_millis(300);
    while let Some(f) = bus.recv_until(until).unwrap() {
        if matches!(service(f.id()), Service::Emcy(_)) {
            emcy += 1;
        }
    }
    assert_eq!(emcy, 7);
    for d in &bus.drives {
        assert_eq!(d.state, State::SwitchOnDisabled, "node {:?}", d.node);
        assert!(d.dq.abs() < 1e-2);
    }
}

#[test]
fn a_faulted_drive_is_reported_and_can_be_reset() {
    let mut m = Master::new(SimBus::panda(&[0.0; 7]), MasterConfig::chain(7));
    m.boot().unwrap();
    m.enable(Duration::from_millis(200)).unwrap();
    m.bus_mut().drives[4].inject_fault(INJECTED_FAULT);
    let e = (0..5)
        .find_map(|_| m.cycle(&[0.0; 7], true, false).err())
        .unwrap();
    match e {
        MasterError::Emergency(x) => {
            assert_eq!(x.node.get(), 5);
            assert_eq!(x.code, INJECTED_FAULT);
            assert!(e.to_string().contains("over-current"), "{e}");
        }
        e => panic!("{e}"),
    }
    for _ in 0..3 {
        m.cycle(&[0.0; 7], false, false).unwrap();
    }
    assert_eq!(m.drives[4].state, State::Fault);
    // Fault reset and the walk back up (transition 15, then 2, 3, 4).
    m.enable(Duration::from_millis(200)).unwrap();
    assert!(m.drives.iter().all(|d| d.state == State::OperationEnabled));
}

#[test]
fn the_committed_drive_log_is_the_recorded_session() {
    let s = record(100);
    assert!(s.ended_by.contains("0x2310"), "{}", s.ended_by);
    let p = fixtures().join("drive_session.log");
    if std::env::var_os("VRB_WRITE_FIXTURES").is_some() {
        candump::write(&p, &s.log).unwrap();
    }
    let committed = candump::read(&p).unwrap();
    assert_eq!(
        committed.len(),
        s.log.len(),
        "regenerate with VRB_WRITE_FIXTURES=1"
    );
    for (a, b) in committed.iter().zip(&s.log) {
        assert_eq!(a.frame, b.frame);
        assert!((a.t - b.t).abs() < 2e-6);
    }
}

#[test]
fn the_recorded_drive_replays_into_the_master() {
    let log = candump::read(&fixtures().join("drive_session.log")).unwrap();
    let mut m = Master::new(ReplayBus::new(&log), MasterConfig::chain(1));
    m.boot().unwrap();
    assert!((m.drives[0].rated_nm - 12.0).abs() < 1e-9);
    m.enable(Duration::from_millis(200)).unwrap();
    // The same torque script as the recording; the positions are the recorded drive's.
    let recorded: Vec<f64> = log
        .iter()
        .filter(|e| matches!(service(e.frame.id()), Service::Tpdo(1, _)))
        .map(|e| Tpdo1::decode(&e.frame).unwrap().position as f64 * vrb_can::pdo::rad_per_count())
        .collect();
    let mut seen = Vec::new();
    let mut end = None;
    for k in 0..200 {
        let tau = if k < 100 {
            if (k / 25) % 2 == 0 { 0.6 } else { -0.6 }
        } else {
            0.0
        };
        match m.cycle(&[tau], true, false) {
            Ok(()) => seen.push(m.drives[0].q),
            Err(e) => {
                end = Some(e);
                break;
            }
        }
    }
    let e = end.expect("the recorded emergency ends the replay");
    assert!(
        matches!(e, MasterError::Emergency(x) if x.code == INJECTED_FAULT),
        "{e}"
    );
    assert!(seen.len() >= 100, "{} cycles", seen.len());
    for q in &seen {
        assert!(recorded.iter().any(|r| (r - q).abs() < 1e-12));
    }
    let bus = m.bus_mut();
    assert!(
        bus.mismatches.is_empty(),
        "the master sent other frames: {:?}",
        &bus.mismatches[..bus.mismatches.len().min(3)]
    );
}

#[test]
fn cantools_decodes_the_log_with_the_dbc() {
    let dir = fixtures();
    let out = std::process::Command::new("python3")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/can_decode.py"))
        .arg(dir.join("vrb_cia402.dbc"))
        .arg(dir.join("drive_session.log"))
        .output()
        .expect("python3 runs (make setup installs cantools)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let log = candump::read(&dir.join("drive_session.log")).unwrap();
    let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), log.len(), "cantools decoded every frame");
    let mut checked = [0usize; 4];
    for (e, v) in log.iter().zip(&lines) {
        assert_eq!(v["id"].as_u64().unwrap(), e.frame.id() as u64);
        let s = &v["signals"];
        match service(e.frame.id()) {
            Service::Rpdo(1, _) => {
                let r = Rpdo1::decode(&e.frame).unwrap();
                assert_eq!(s["Controlword"].as_u64().unwrap(), r.controlword as u64);
                assert!(
                    (s["TargetTorque"].as_f64().unwrap() - r.target_torque as f64 / 10.0).abs()
                        < 1e-9
                );
                checked[0] += 1;
            }
            Service::Tpdo(1, _) => {
                let t = Tpdo1::decode(&e.frame).unwrap();
                assert_eq!(s["Statusword"].as_u64().unwrap(), t.statusword as u64);
                let q = t.position as f64 * vrb_can::pdo::rad_per_count();
                assert!((s["PositionActual"].as_f64().unwrap() - q).abs() < 1e-9);
                checked[1] += 1;
            }
            Service::Emcy(_) => {
                assert_eq!(s["ErrorCode"].as_u64().unwrap(), INJECTED_FAULT as u64);
                checked[2] += 1;
            }
            Service::Heartbeat(_) => {
                let want = match e.frame.data()[0] {
                    0 => "BootUp",
                    5 => "Operational",
                    0x7f => "PreOperational",
                    _ => "Stopped",
                };
                assert_eq!(s["NmtState"], want);
                checked[3] += 1;
            }
            _ => assert!(from_master(&e.frame) || v["name"].as_str().is_some()),
        }
    }
    assert!(checked.iter().all(|&c| c > 0), "{checked:?}");
}

mod garbage {
    use super::*;
    use proptest::prelude::*;
    use vrb_can::Frame;
    use vrb_can::candump::Entry;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Whatever a bus carries, the master answers with an error or goes
        /// on; it never panics (frames are decoded from untrusted bytes).
        #[test]
        fn the_master_survives_any_frames(frames in proptest::collection::vec((0u16..0x800, proptest::collection::vec(any::<u8>(), 0..=8)), 0..200)) {
            let log: Vec<Entry> = frames
                .iter()
                .enumerate()
                .map(|(i, (id, d))| Entry { t: i as f64 * 1e-3, iface: "can0".into(), frame: Frame::new(*id, d).unwrap() })
                .collect();
            let mut cfg = MasterConfig::chain(3);
            cfg.boot_timeout = Duration::from_millis(50);
            let mut m = Master::new(ReplayBus::new(&log), cfg);
            if m.boot().is_ok() {
                for _ in 0..20 {
                    if m.cycle(&[1.0, -1.0, 0.5], true, true).is_err() {
                        break;
                    }
                }
            }
        }
    }
}
