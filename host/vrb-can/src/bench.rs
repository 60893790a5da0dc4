//! CAN figures for `vrb-host bench link`: frame encoding and decoding
//! throughput, the master's cycle on simulated drives, the bus load.

use std::time::{Duration, Instant};

use serde::Serialize;

use crate::canopen::NodeId;
use crate::drive::SimBus;
use crate::master::{Master, MasterConfig};
use crate::pdo::{Rpdo1, Tpdo1, Tpdo2};

/// Figures of the CAN side.
#[derive(Clone, Debug, Serialize)]
pub struct CanBench {
    /// PDO frames encoded and decoded per second (one thread).
    pub can_frames_per_s: f64,
    /// Master cycles per second of wall time with 7 simulated drives
    /// (RPDOs, SYNC, TPDOs, bookkeeping; the drives' simulation included).
    pub master_cycles_per_s: f64,
    /// Frames on the bus per control cycle for 7 drives.
    pub frames_per_cycle: f64,
    /// Bus load at the 250 Hz cycle on a 1 Mbit/s bus (no bit stuffing counted), 0..1.
    pub bus_load_1mbit: f64,
}

/// Runs the CAN benchmarks (`frames` encode/decode pairs, `cycles` master cycles).
pub fn bench_can(frames: usize, cycles: usize) -> CanBench {
    let n = NodeId::new(3).expect("3 is a node id");
    let t0 = Instant::now();
    let mut acc = 0i64;
    for k in 0..frames / 3 {
        let r = Rpdo1 {
            controlword: 0x0f,
            target_torque: k as i16,
        };
        let a = Tpdo1 {
            statusword: 0x1237,
            position: k as i32,
        };
        let b = Tpdo2 {
            velocity: -(k as i32),
            torque: 3,
        };
        let fr = std::hint::black_box(r.encode(n));
        let fa = std::hint::black_box(a.encode(n));
        let fb = std::hint::black_box(b.encode(n));
        acc += Rpdo1::decode(&fr).map_or(0, |x| x.target_torque as i64)
            + Tpdo1::decode(&fa).map_or(0, |x| x.position as i64)
            + Tpdo2::decode(&fb).map_or(0, |x| x.velocity as i64);
    }
    std::hint::black_box(acc);
    let can_frames_per_s = (frames / 3 * 3) as f64 / t0.elapsed().as_secs_f64();

    let cfg = MasterConfig::chain(7);
    let period = cfg.period;
    let mut m = Master::new(SimBus::panda(&[0.0; 7]), cfg);
    let ok = m.boot().is_ok() && m.enable(Duration::from_millis(200)).is_ok();
    let frames0 = m.bus_mut().frames;
    let t1 = Instant::now();
    let mut done = 0;
    for _ in 0..cycles {
        if !ok || m.cycle(&[0.1; 7], true, false).is_err() {
            break;
        }
        done += 1;
    }
    let wall = t1.elapsed().as_secs_f64();
    let frames_per_cycle = (m.bus_mut().frames - frames0) as f64 / done.max(1) as f64;
    // Bits per cycle: SYNC (0 bytes), 7 RPDO1 (4), 14 TPDO (6); heartbeats aside.
    let bits = 47.0 + 7.0 * (47.0 + 32.0) + 14.0 * (47.0 + 48.0);
    CanBench {
        can_frames_per_s,
        master_cycles_per_s: done as f64 / wall.max(1e-9),
        frames_per_cycle,
        bus_load_1mbit: bits / period.as_secs_f64() / 1e6,
    }
}

/// `vrb-host bench link`: the UART round trip to the firmware under QEMU,
/// CAN frame and master-cycle rates, and primitive planning.
#[derive(Clone, Debug, Serialize)]
pub struct LinkBench {
    /// UART round trip, ms (median).
    pub uart_roundtrip_ms: f64,
    /// State reports per second over the UART.
    pub state_rate_hz: f64,
    /// PDO frames encoded and decoded per second.
    pub can_frames_per_s: f64,
    /// Primitive planning, ms (median).
    pub plan_ms: f64,
    /// The UART figures.
    pub uart: vrb_robot::bench::UartBench,
    /// The CAN figures.
    pub can: CanBench,
    /// The planning figures.
    pub plan: vrb_robot::bench::PlanBench,
}

impl LinkBench {
    /// The report of the three parts.
    pub fn new(
        uart: vrb_robot::bench::UartBench,
        can: CanBench,
        plan: vrb_robot::bench::PlanBench,
    ) -> Self {
        Self {
            uart_roundtrip_ms: uart.uart_roundtrip_ms,
            state_rate_hz: uart.state_rate_hz,
            can_frames_per_s: can.can_frames_per_s,
            plan_ms: plan.plan_ms,
            uart,
            can,
            plan,
        }
    }
}

impl std::fmt::Display for LinkBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (uart, can, plan) = (&self.uart, &self.can, &self.plan);
        writeln!(f, "bench link")?;
        writeln!(
            f,
            "  UART (QEMU)   round trip {:.1} ms median, {:.1} ms p99 over {} requests; {:.0} state reports/s (asked {:.0})",
            uart.uart_roundtrip_ms,
            uart.uart_roundtrip_p99_ms,
            uart.requests,
            uart.state_rate_hz,
            uart.state_rate_asked_hz
        )?;
        writeln!(
            f,
            "  CAN           {:.2e} PDO frames encoded+decoded/s; master {:.0} cycles/s on 7 simulated drives; {:.0} frames/cycle, {:.0} % of 1 Mbit/s at 250 Hz",
            can.can_frames_per_s,
            can.master_cycles_per_s,
            can.frames_per_cycle,
            can.bus_load_1mbit * 100.0
        )?;
        writeln!(
            f,
            "  plan          {:.2} ms median, {:.2} ms p99 per primitive ({} plans, {} refused)",
            plan.plan_ms, plan.plan_p99_ms, plan.plans, plan.refused
        )
    }
}
