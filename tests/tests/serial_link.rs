//! The serial `ArmLink`: the host plans a primitive and runs it on the
//! controller firmware under QEMU (its built-in simulated Panda) over the
//! wire protocol on the emulated UART, as `vrb-host run --link serial:...`
//! does. Stated: every motion step ends within 1 cm of its target; a cut
//! longer than the watchdog makes the firmware stop on its own; after the
//! reconnect the host's latch refuses commands until re-armed, and the arm
//! moves again after that. Needs the firmware built (`make test` does).

use std::path::PathBuf;
use std::time::Duration;

use nalgebra::{Point3, Vector3};
use vrb_core::control::{Faults, Mode};
use vrb_core::traj::Waypoint;
use vrb_robot::camera::LiftedAffordance;
use vrb_robot::firmware::QemuServer;
use vrb_robot::link::{ArmLink, Guarded, LinkError, execute};
use vrb_robot::primitive::{PrimitiveConfig, Robot, plan};
use vrb_robot::serial::{SerialLink, SerialOpts};
use vrb_robot::transport::Endpoint;

fn elf() -> PathBuf {
    std::env::var_os("VRB_FIRMWARE_ELF")
        .map(PathBuf::from)
        .unwrap_or_else(|| vrb_robot::firmware::firmware_bin("vrb-firmware"))
}

#[test]
fn a_primitive_runs_on_the_firmware_over_serial_and_a_cut_link_stops_it() {
    let elf = elf();
    assert!(elf.is_file(), "{} missing: run `make test`", elf.display());
    let qemu = QemuServer::spawn(&elf).unwrap();
    let link = SerialLink::open(Endpoint::Tcp(qemu.addr.clone()), SerialOpts::qemu()).unwrap();
    let mut g = Guarded::new(link);
    g.start().unwrap();
    let s0 = g.state().unwrap();
    assert_eq!(s0.q.len(), 7);

    let robot = Robot::panda(g.inner_mut().chain());
    let aff = LiftedAffordance::straight(Point3::new(0.5, 0.1, 0.4), Vector3::new(0.0, 0.12, 0.0));
    let p = plan(
        &robot,
        &s0.q,
        &aff,
        &robot.rotations()[0],
        &PrimitiveConfig::default(),
    )
    .unwrap();
    eprintln!("plan: {} steps, {:.1} s", p.steps.len(), p.duration_s());
    let ex = execute(&mut g, &p).unwrap();
    eprintln!("errors (m): {:?}", ex.errors_m);
    assert_eq!(ex.steps_done, p.steps.len());
    for e in &ex.errors_m {
        assert!(*e < 0.01, "a step ended {e} m from its target");
    }
    assert_ne!(ex.last.mode, Mode::SafeStop);

    // Pull the cable for longer than the 250 ms watchdog.
    g.inner_mut().cut(Duration::from_millis(800));
    std::thread::sleep(Duration::from_millis(100));
    assert!(matches!(
        g.inner_mut().state(),
        Err(LinkError::Disconnected { .. })
    ));
    let t0 = std::time::Instant::now();
    let after = loop {
        match g.state() {
            Ok(s) => break s,
            Err(_) if t0.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => panic!("no state after the reconnect: {e}"),
        }
    };
    assert_eq!(after.mode, Mode::SafeStop);
    assert!(after.faults.has(Faults::WATCHDOG), "{:#x}", after.faults.0);
    assert!(g.is_latched());
    let w = Waypoint::Cartesian {
        pose: after.tool.cast::<f32>(),
        min_duration: 0.5,
    };
    assert!(matches!(g.push(w), Err(LinkError::EStopped)));

    g.rearm().unwrap();
    let mut target = g.state().unwrap().tool;
    target.translation.vector.z -= 0.04;
    g.push(Waypoint::Cartesian {
        pose: target.cast::<f32>(),
        min_duration: 0.5,
    })
    .unwrap();
    let end = g.wait_idle(Duration::from_secs(5)).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let end = g.state().unwrap_or(end);
    let err = (end.tool.translation.vector - target.translation.vector).norm();
    assert!(err < 0.01, "{err} m after the re-armed move");
    let stats = g.inner_mut().stats();
    eprintln!("{stats:?}");
    assert_eq!(stats.losses, 1);
    assert_eq!(stats.reconnects, 1);
    assert_eq!(stats.bad_frames, 0);
}
