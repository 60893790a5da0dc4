//! Time per control cycle of vrb-core's controller on this machine.

use serde::Serialize;
use std::time::Instant;
use vrb_core::kin::{Chain, JointVec, panda_ready};
use vrb_core::plant::Shuttle;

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

/// Runs `cycles` Cartesian cycles of `chain` (from the Panda's ready pose,
/// or mid-range for other arms) closed over the test plant, with a waypoint
/// always running, and times each one.
pub fn bench_control(chain: &Chain, cycles: usize) -> ControlBench {
    let q0 = if chain.dof() == 7 {
        panda_ready()
    } else {
        let mut q = JointVec::zeros();
        for (i, l) in chain.limits().iter().enumerate() {
            q[i] = if l.lower.is_finite() && l.upper.is_finite() {
                0.5 * (l.lower + l.upper)
            } else {
                0.0
            };
        }
        q
    };
    let mut sh = Shuttle::new(chain.clone(), q0);
    let mut times = Vec::with_capacity(cycles);
    for _ in 0..cycles {
        let s = sh.next_state();
        let t0 = Instant::now();
        let out = std::hint::black_box(sh.ctrl.step(std::hint::black_box(&s)));
        times.push(t0.elapsed().as_secs_f64() * 1e6);
        sh.finish(&out);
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
