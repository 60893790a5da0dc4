//! Time per control cycle of vrb-core's controller on this machine.

use serde::Serialize;
use std::time::Instant;
use vrb_core::control::{Config, Controller};
use vrb_core::kin::{Chain, JointVec, Pose, joint_vec};
use vrb_core::plant::Plant;
use vrb_core::traj::Waypoint;

/// Figures of `vrb-host bench control`.
#[derive(Clone, Debug, Serialize)]
pub struct ControlBench {
    /// Joints of the chain.
    pub dof: usize,
    /// Cycles timed.
    pub cycles: usize,
    /// Median time of one full Cartesian cycle (FK, Jacobian, interpolation,
    /// impedance with nullspace, limits), microseconds.
    pub host_us_per_cycle: f64,
    /// 99th percentile, microseconds.
    pub host_us_p99: f64,
    /// Slowest cycle, microseconds.
    pub host_us_max: f64,
}

/// A Panda-like ready pose inside every joint's limits.
pub fn ready_pose() -> JointVec {
    joint_vec(&[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
}

/// Runs `cycles` Cartesian cycles of `chain` closed over the test plant, with
/// a waypoint always running, and times each one.
pub fn bench_control(chain: &Chain, cycles: usize) -> ControlBench {
    let mut c = Controller::new(chain.clone(), Config::panda());
    let q0 = ready_pose();
    let mut arm = Plant::panda_like(q0);
    let home = chain.fk(&q0).tool;
    let away = Pose::from_parts(
        (home.translation.vector + nalgebra::Vector3::new(0.05, 0.05, -0.05)).into(),
        home.rotation,
    );
    c.start();
    let mut times = Vec::with_capacity(cycles);
    let mut flip = false;
    for tick in 0..cycles as u32 {
        if c.queue_depth() == 0 {
            let pose = if flip { home } else { away };
            flip = !flip;
            let _ = c.push(Waypoint::Cartesian {
                pose,
                min_duration: 0.2,
            });
        }
        c.heartbeat();
        let s = arm.state(tick);
        let t0 = Instant::now();
        let out = std::hint::black_box(c.step(std::hint::black_box(&s)));
        times.push(t0.elapsed().as_secs_f64() * 1e6);
        arm.apply(&out.tau, 1e-3);
    }
    times.sort_by(f64::total_cmp);
    let at = |p: f64| times[((times.len() - 1) as f64 * p).round() as usize];
    ControlBench {
        dof: chain.dof(),
        cycles,
        host_us_per_cycle: at(0.5),
        host_us_p99: at(0.99),
        host_us_max: at(1.0),
    }
}
