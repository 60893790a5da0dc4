//! The scenario every [`ArmLink`] is tested with (the simulator, the serial
//! link to the firmware, the CAN drives), so the links keep one behaviour:
//! a planned primitive runs with each step near its target; after a stop
//! (a lost link, or an e-stop) the host's latch refuses commands; once
//! re-armed, the arm moves again. Each step panics with what failed: these
//! are test assertions (feature `conformance`, for the links' tests).

use std::time::{Duration, Instant};

use nalgebra::{Point3, Vector3};
use vrb_core::control::Mode;
use vrb_core::traj::Waypoint;

use crate::camera::LiftedAffordance;
use crate::link::{ArmLink, Execution, Guarded, LinkError, LinkState, execute};
use crate::primitive::{PrimitiveConfig, Robot, plan};

/// Where the primitive goes and how close each step must end.
#[derive(Clone, Copy, Debug)]
pub struct Scenario {
    /// The contact (base frame, m).
    pub contact: Point3<f64>,
    /// The straight push after contact (m).
    pub push: Vector3<f64>,
    /// The largest distance a step may end from its target (m).
    pub step_tolerance_m: f64,
}

impl Default for Scenario {
    /// A 12 cm push in free space in front of a Panda at its ready pose.
    fn default() -> Self {
        Self {
            contact: Point3::new(0.5, 0.1, 0.4),
            push: Vector3::new(0.0, 0.12, 0.0),
            step_tolerance_m: 0.01,
        }
    }
}

/// Starts the link, plans the paper's first rotation from the arm's pose
/// and executes it: every step done, each within the tolerance.
pub fn primitive_runs<L: ArmLink>(g: &mut Guarded<L>, s: &Scenario) -> Execution {
    g.start().expect("start");
    let s0 = g.state().expect("a state after start");
    let mut robot = Robot::panda(g.inner_mut().chain());
    robot.home = s0.q.clone();
    let aff = LiftedAffordance::straight(s.contact, s.push);
    let cfg = PrimitiveConfig::default();
    let p = plan(&robot, &s0.q, &aff, &robot.rotations()[0], &cfg).expect("a plan");
    let ex = execute(g, &p).expect("the plan runs");
    assert_eq!(ex.steps_done, p.steps.len(), "steps done");
    for e in &ex.errors_m {
        assert!(
            *e < s.step_tolerance_m,
            "a step ended {e} m from its target"
        );
    }
    assert_ne!(ex.last.mode, Mode::SafeStop, "safe stop after the plan");
    ex
}

/// After a stop the caller caused: within `wait`, a state in safe stop
/// (errors while the link is down are retried), the latch set, and a
/// waypoint refused. Returns that state.
pub fn stop_latches<L: ArmLink>(g: &mut Guarded<L>, wait: Duration) -> LinkState {
    let t0 = Instant::now();
    let stopped = loop {
        match g.state() {
            Ok(s) if s.mode == Mode::SafeStop => break s,
            Ok(_) | Err(_) if t0.elapsed() < wait => std::thread::sleep(Duration::from_millis(5)),
            Ok(s) => panic!("no safe stop within {wait:?}: {:?}", s.mode),
            Err(e) => panic!("no state within {wait:?}: {e}"),
        }
    };
    assert!(g.is_latched(), "the host's latch is not set");
    let w = Waypoint::Cartesian {
        pose: stopped.tool.cast::<f32>(),
        min_duration: 0.5,
    };
    assert!(
        matches!(g.push(w), Err(LinkError::EStopped)),
        "a waypoint got through the latch"
    );
    stopped
}

/// Re-arms and moves the tool 4 cm down: it ends within the tolerance
/// (waiting up to `wait`). Returns the distance.
pub fn rearmed_arm_moves<L: ArmLink>(g: &mut Guarded<L>, s: &Scenario, wait: Duration) -> f64 {
    g.rearm().expect("re-arm");
    let mut target = g.state().expect("a state after re-arming").tool;
    target.translation.vector.z -= 0.04;
    g.push(Waypoint::Cartesian {
        pose: target.cast::<f32>(),
        min_duration: 0.5,
    })
    .expect("a waypoint after re-arming");
    let end = g.wait_idle(wait).expect("the move ends");
    // Links that report at a low rate: the latest state, if there is one.
    std::thread::sleep(Duration::from_millis(200));
    let end = g.state().unwrap_or(end);
    let err = (end.tool.translation.vector - target.translation.vector).norm();
    assert!(err < s.step_tolerance_m, "{err} m after the re-armed move");
    err
}
