//! Time per control cycle of vrb-core's controller on this machine.

use serde::Serialize;
use std::time::Instant;
use vrb_core::kin::{Chain, JointVec, panda_ready};
use vrb_core::plant::Shuttle;
use vrb_core::stats::percentile;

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

impl std::fmt::Display for ControlBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let b = self;
        writeln!(
            f,
            "bench control ({} joints, {} cycles, Cartesian impedance + nullspace)",
            b.dof, b.cycles
        )?;
        writeln!(
            f,
            "  per cycle  {:.3} us median, {:.3} us p99, {:.3} us max",
            b.host_us_per_cycle, b.host_us_p99, b.host_us_max
        )
    }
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

/// Figures of the serial link to the firmware (part of `vrb-host bench link`).
#[derive(Clone, Debug, Serialize)]
pub struct UartBench {
    /// Acknowledged requests timed.
    pub requests: usize,
    /// Median host -> firmware -> host round trip of an acknowledged request, ms.
    pub uart_roundtrip_ms: f64,
    /// 99th percentile, ms.
    pub uart_roundtrip_p99_ms: f64,
    /// State reports received per second with one asked for every control cycle.
    pub state_rate_hz: f64,
    /// The rate asked for, Hz (the firmware's 1 kHz cycle).
    pub state_rate_asked_hz: f64,
}

/// Runs the firmware `elf` under QEMU, connects a [`crate::serial::SerialLink`]
/// over its emulated UART, times `requests` acknowledged requests, then
/// counts state reports for `seconds` with one asked for every cycle.
pub fn bench_uart(
    elf: &std::path::Path,
    requests: usize,
    seconds: f64,
) -> Result<UartBench, crate::firmware::FirmwareError> {
    use crate::link::ArmLink;
    use crate::serial::{SerialLink, SerialOpts};
    let qemu = crate::firmware::QemuServer::spawn(elf)?;
    let opts = SerialOpts {
        state_every: 1,
        ..SerialOpts::qemu()
    };
    let mut link = SerialLink::open(crate::transport::Endpoint::Tcp(qemu.addr.clone()), opts)?;
    link.start()?;
    let before = link.stats().states;
    let t0 = Instant::now();
    std::thread::sleep(std::time::Duration::from_secs_f64(seconds));
    let states = link.stats().states - before;
    let rate = states as f64 / t0.elapsed().as_secs_f64();
    // Round trips: an e-stop is acknowledged like any command and harmless
    // here; start clears it again.
    for _ in 0..requests {
        link.estop()?;
    }
    let mut rtt = link.stats().rtt_ms;
    let n = rtt.len();
    Ok(UartBench {
        requests: n,
        uart_roundtrip_p99_ms: percentile(&mut rtt, 0.99).unwrap_or(f64::NAN),
        uart_roundtrip_ms: percentile(&mut rtt, 0.5).unwrap_or(f64::NAN),
        state_rate_hz: rate,
        state_rate_asked_hz: 1000.0,
    })
}

/// Planning time of the execution primitive.
#[derive(Clone, Debug, Serialize)]
pub struct PlanBench {
    /// Plans timed (reachable targets around the Panda's workspace, all rotations).
    pub plans: usize,
    /// Of them, refused (unreachable for that rotation).
    pub refused: usize,
    /// Median time of one `plan` call, ms.
    pub plan_ms: f64,
    /// 99th percentile, ms.
    pub plan_p99_ms: f64,
}

/// Times `plan` for a grid of Panda targets under each of the paper's rotations.
pub fn bench_plan() -> PlanBench {
    use crate::camera::LiftedAffordance;
    use crate::primitive::{PrimitiveConfig, Robot, plan};
    use nalgebra::{Point3, Vector3};
    let robot = Robot::panda(vrb_core::kin::panda());
    let cfg = PrimitiveConfig::default();
    let mut times = Vec::new();
    let mut refused = 0;
    for x in [0.4, 0.5, 0.6] {
        for y in [-0.2, 0.0, 0.2] {
            for z in [0.3, 0.5] {
                let aff =
                    LiftedAffordance::straight(Point3::new(x, y, z), Vector3::new(0.0, 0.1, 0.05));
                for rot in robot.rotations() {
                    let t0 = Instant::now();
                    let r = plan(&robot, &robot.home, &aff, &rot, &cfg);
                    times.push(t0.elapsed().as_secs_f64() * 1e3);
                    refused += usize::from(r.is_err());
                }
            }
        }
    }
    PlanBench {
        plans: times.len(),
        refused,
        plan_p99_ms: percentile(&mut times, 0.99).unwrap_or(f64::NAN),
        plan_ms: percentile(&mut times, 0.5).unwrap_or(f64::NAN),
    }
}
