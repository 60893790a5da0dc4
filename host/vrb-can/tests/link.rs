//! The CAN arm link: a primitive planned by vrb-robot runs on seven
//! simulated CiA 402 drives, the law on the host at 250 Hz. Stated: each
//! motion step ends within 1 cm of its target; a cut bus puts the arm in
//! safe stop, the host latch refuses commands until re-armed, and the
//! re-arm boots the drives again and moves.

use std::sync::atomic::Ordering;
use std::time::Duration;

use nalgebra::{Point3, Vector3};
use vrb_can::drive::SimBus;
use vrb_can::link::CanLink;
use vrb_core::control::Mode;
use vrb_core::traj::Waypoint;
use vrb_robot::camera::LiftedAffordance;
use vrb_robot::link::{ArmLink, Guarded, LinkError, execute};
use vrb_robot::primitive::{PrimitiveConfig, Robot, plan};

#[test]
fn a_primitive_runs_on_can_drives_and_a_cut_bus_stops_the_arm() {
    let ready: Vec<f64> = vrb_core::kin::panda_ready()
        .iter()
        .take(7)
        .map(|&v| v as f64)
        .collect();
    let bus = SimBus::panda(&ready);
    let cut = bus.cut.clone();
    let link = CanLink::open(bus, vrb_core::kin::panda()).unwrap();
    let mut g = Guarded::new(link);
    g.start().unwrap();
    let s0 = g.state().unwrap();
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
    let ex = execute(&mut g, &p).unwrap();
    eprintln!("errors (m): {:?}", ex.errors_m);
    assert!(!ex.gripper);
    assert_eq!(ex.steps_done, p.steps.len());
    for e in &ex.errors_m {
        assert!(*e < 0.01, "a step ended {e} m from its target");
    }

    cut.store(true, Ordering::Relaxed);
    let t0 = std::time::Instant::now();
    let stopped = loop {
        let s = g.state().unwrap();
        if s.mode == Mode::SafeStop {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "no safe stop after the cut"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    assert!(g.is_latched());
    let w = Waypoint::Cartesian {
        pose: stopped.tool.cast::<f32>(),
        min_duration: 0.5,
    };
    assert!(matches!(g.push(w), Err(LinkError::EStopped)));
    let stats = g.inner_mut().stats();
    assert!(
        stats.stops.iter().any(|s| s.contains("heartbeat lost")),
        "{:?}",
        stats.stops
    );

    cut.store(false, Ordering::Relaxed);
    g.rearm().unwrap();
    assert_eq!(g.inner_mut().stats().boots, 2);
    let mut target = g.state().unwrap().tool;
    target.translation.vector.z -= 0.04;
    g.push(Waypoint::Cartesian {
        pose: target.cast::<f32>(),
        min_duration: 0.5,
    })
    .unwrap();
    let end = g.wait_idle(Duration::from_secs(10)).unwrap();
    let err = (end.tool.translation.vector - target.translation.vector).norm();
    assert!(err < 0.01, "{err} m after the re-armed move");
}
