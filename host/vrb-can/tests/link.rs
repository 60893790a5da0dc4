//! The CAN arm link: a primitive planned by vrb-robot runs on seven
//! simulated CiA 402 drives, the law on the host at 250 Hz. The links'
//! common scenario (`vrb_robot::conformance`): each motion step ends within
//! 1 cm of its target and the arm comes to rest (the rotational gain capped
//! for the bus period); a cut bus puts the arm in safe stop, the host latch
//! refuses commands until re-armed, and the re-arm boots the drives again
//! and moves.

use std::sync::atomic::Ordering;
use std::time::Duration;

use vrb_can::drive::SimBus;
use vrb_can::link::{CanLink, Dynamics};
use vrb_robot::conformance::{Scenario, primitive_runs, rearmed_arm_moves, stop_latches};
use vrb_robot::link::Guarded;

#[test]
fn a_primitive_runs_on_can_drives_and_a_cut_bus_stops_the_arm() {
    let ready: Vec<f64> = vrb_core::kin::panda_ready()
        .iter()
        .take(7)
        .map(|&v| v as f64)
        .collect();
    let bus = SimBus::panda(&ready);
    let cut = bus.cut.clone();
    let link = CanLink::open(bus, vrb_core::kin::panda(), Dynamics::PANDA).unwrap();
    let mut g = Guarded::new(link);
    let s = Scenario::default();
    let ex = primitive_runs(&mut g, &s);
    assert!(!ex.gripper, "no gripper on this link");
    // The plan's 30 Nm/rad made the wrist ring at 250 Hz: capped, it settles.
    let (asked, applied) = g.inner_mut().stats().capped_rotational.expect("capped");
    assert!(applied < asked, "{applied} >= {asked}");
    let fastest = ex.last.dq.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(fastest < 0.05, "a joint still moves at {fastest} rad/s");

    cut.store(true, Ordering::Relaxed);
    stop_latches(&mut g, Duration::from_secs(5));
    let stats = g.inner_mut().stats();
    assert!(
        stats.stops.iter().any(|s| s.contains("heartbeat lost")),
        "{:?}",
        stats.stops
    );

    cut.store(false, Ordering::Relaxed);
    rearmed_arm_moves(&mut g, &s, Duration::from_secs(10));
    assert_eq!(g.inner_mut().stats().boots, 2);
}
