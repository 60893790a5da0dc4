//! The serial `ArmLink`: the host plans a primitive and runs it on the
//! controller firmware under QEMU (its built-in simulated Panda) over the
//! wire protocol on the emulated UART, as `vrb-host run --link serial:...`
//! does. The links' common scenario (`vrb_robot::conformance`): every
//! motion step ends within 1 cm of its target; a cut longer than the
//! watchdog makes the firmware stop on its own; after the reconnect the
//! host's latch refuses commands until re-armed, and the arm moves again
//! after that. Needs the firmware built (`make test` does).

use std::path::PathBuf;
use std::time::Duration;

use vrb_core::control::Faults;
use vrb_robot::conformance::{Scenario, primitive_runs, rearmed_arm_moves, stop_latches};
use vrb_robot::firmware::QemuServer;
use vrb_robot::link::{ArmLink, Guarded, LinkError};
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
    let s = Scenario::default();
    let ex = primitive_runs(&mut g, &s);
    eprintln!("errors (m): {:?}", ex.errors_m);

    // Pull the cable for longer than the 250 ms watchdog.
    g.inner_mut().cut(Duration::from_millis(800));
    std::thread::sleep(Duration::from_millis(100));
    assert!(matches!(
        g.inner_mut().state(),
        Err(LinkError::Disconnected { .. })
    ));
    let after = stop_latches(&mut g, Duration::from_secs(10));
    assert!(after.faults.has(Faults::WATCHDOG), "{:#x}", after.faults.0);

    rearmed_arm_moves(&mut g, &s, Duration::from_secs(5));
    let stats = g.inner_mut().stats();
    eprintln!("{stats:?}");
    assert_eq!(stats.losses, 1);
    assert_eq!(stats.reconnects, 1);
    assert_eq!(stats.bad_frames, 0);
}
