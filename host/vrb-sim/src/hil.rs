//! Hardware in the loop: the controller firmware (under QEMU, its UART on a
//! loopback socket) runs the impedance law; this process runs the MuJoCo
//! Panda. Every cycle the host sends the arm's state (`HostMsg::ArmState`,
//! stamped), waits for the firmware's torques for that stamp
//! (`CtrlMsg::Torques`), applies them and integrates. The firmware's clock
//! paces the loop (1 kHz of its time), so simulated time runs at the
//! firmware's speed. At the end the host goes silent: the firmware's
//! watchdog must stop the arm.
//!
//! The firmware uses its own chain (vrb-core's Panda table): targets and
//! errors are computed with that chain on the simulated joint positions.

use std::time::{Duration, Instant};

use serde::Serialize;
use vrb_core::control::{Faults, Mode};
use vrb_core::kin::{self, MAX_JOINTS};
use vrb_core::stats::percentile;
use vrb_core::wire::{CtrlMsg, HostMsg, Joints};
use vrb_robot::firmware::{FirmwareError, FirmwareLink};

use crate::kitchen::Kitchen;

/// The Panda's ready pose, where hardware-in-the-loop runs start.
pub const READY: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

/// Settings of a hardware-in-the-loop run.
#[derive(Clone, Copy, Debug)]
pub struct HilConfig {
    /// Target offset from the start tool position (firmware chain, base frame), metres.
    pub offset: [f32; 3],
    /// Segment duration, seconds.
    pub move_s: f32,
    /// Cycles to run with the link up.
    pub cycles: u32,
    /// Firmware watchdog, ms.
    pub watchdog_ms: u16,
    /// Silence after the run, ms (the cut link).
    pub silence_ms: u64,
    /// Longest wait for one cycle's torques before the cycle counts as lost.
    pub reply_timeout: Duration,
}

impl Default for HilConfig {
    fn default() -> Self {
        Self {
            offset: [0.05, -0.05, -0.05],
            move_s: 1.5,
            cycles: 3000,
            // Longer than a real Panda's 20 ms: QEMU's UART takes ~50 ms per state.
            watchdog_ms: 250,
            silence_ms: 600,
            reply_timeout: Duration::from_millis(200),
        }
    }
}

/// What a run measured.
#[derive(Clone, Debug, Default, Serialize)]
pub struct HilReport {
    /// Cycles exchanged.
    pub cycles: u32,
    /// Cycles whose torques never came (the run stops at the first).
    pub lost: u32,
    /// Torque frames for an older stamp (the firmware cycled before the state arrived).
    pub repeats: u32,
    /// Frames the host's decoder dropped as malformed.
    pub host_bad_frames: u32,
    /// Commands the firmware refused.
    pub errors: Vec<String>,
    /// The firmware's mode (and faults) in the last cycle with the link up.
    pub mode_at_end: String,
    /// The target (firmware chain), metres.
    pub target: [f32; 3],
    /// Final tool position error, metres.
    pub final_error_m: f32,
    /// Final joint positions of the simulated arm.
    pub final_q: Vec<f32>,
    /// Median host round trip (state sent -> torques back), ms.
    pub roundtrip_ms_median: f64,
    /// 99th percentile round trip, ms.
    pub roundtrip_ms_p99: f64,
    /// Cycles per second of wall time (= state rate).
    pub state_rate_hz: f64,
    /// Mode the firmware reported after the silence.
    pub mode_after_cut: String,
    /// Faults latched after the silence.
    pub faults_after_cut: u16,
    /// Whether the firmware stopped the arm on its own (watchdog safe stop).
    pub stopped_safely: bool,
}

fn joints(v: &kin::JointVec) -> Joints {
    let mut j = [0.0; MAX_JOINTS];
    j.copy_from_slice(v.as_slice());
    j
}

/// Runs the loop on a connected firmware; the kitchen should be freshly reset.
pub fn run_hil(
    kitchen: &mut Kitchen,
    fw: &mut FirmwareLink,
    cfg: &HilConfig,
) -> Result<HilReport, FirmwareError> {
    let chain = kin::panda();
    // The first state switches the firmware to the external arm; Start then
    // snaps its filters to this state.
    let s0 = kitchen.begin_cycle();
    fw.send(&HostMsg::SetWatchdog {
        timeout_ms: cfg.watchdog_ms,
    })?;
    fw.send(&HostMsg::SetStateRate { every_cycles: 100 })?;
    send_state(fw, &s0)?;
    fw.send(&HostMsg::Start)?;
    let start = chain.fk(&s0.q).tool;
    let p = start.translation.vector;
    let target = [0, 1, 2].map(|i| p[i] + cfg.offset[i]);
    let mut r = HilReport {
        target,
        final_error_m: f32::NAN,
        roundtrip_ms_median: f64::NAN,
        roundtrip_ms_p99: f64::NAN,
        ..HilReport::default()
    };
    let t0 = Instant::now();
    let mut rtt = lock_step(kitchen, fw, cfg, s0, &mut r)?;
    let wall = t0.elapsed().as_secs_f64();
    r.state_rate_hz = r.cycles as f64 / wall.max(1e-9);
    let q_end = kitchen.arm_state().q;
    r.final_q = q_end.iter().take(7).copied().collect();
    let e = chain.fk(&q_end).tool.translation.vector;
    r.final_error_m =
        ((e.x - target[0]).powi(2) + (e.y - target[1]).powi(2) + (e.z - target[2]).powi(2)).sqrt();
    r.roundtrip_ms_median = percentile(&mut rtt, 0.5).unwrap_or(f64::NAN);
    r.roundtrip_ms_p99 = percentile(&mut rtt, 0.99).unwrap_or(f64::NAN);
    let last = after_the_cut(fw, cfg)?;
    r.host_bad_frames = fw.dropped();
    if let Some((mode, faults)) = last {
        r.mode_after_cut = format!("{mode:?}");
        r.faults_after_cut = faults.0;
        r.stopped_safely = mode == Mode::SafeStop && faults.has(Faults::WATCHDOG);
    }
    Ok(r)
}

fn send_state(
    fw: &mut FirmwareLink,
    s: &vrb_core::control::ArmState,
) -> Result<u16, FirmwareError> {
    fw.send(&HostMsg::ArmState {
        q: joints(&s.q),
        dq: joints(&s.dq),
        coriolis: joints(&s.coriolis),
        stamp: s.stamp,
    })
}

/// Up to `cfg.cycles` lock-step cycles from the first state `s0`: a state
/// out, the firmware's torques for its stamp back, 1 ms integrated; the
/// waypoint is pushed after the first. Returns the round trips (ms).
fn lock_step(
    kitchen: &mut Kitchen,
    fw: &mut FirmwareLink,
    cfg: &HilConfig,
    s0: vrb_core::control::ArmState,
    r: &mut HilReport,
) -> Result<Vec<f64>, FirmwareError> {
    let q = kin::panda().fk(&s0.q).tool.rotation.into_inner();
    // Queued after the first cycle: `Start` drops what is queued and the
    // first cycle after it snaps the law to the measured state.
    let push = HostMsg::PushCartesian {
        position: r.target,
        quaternion_wxyz: [q.w, q.i, q.j, q.k],
        min_duration: cfg.move_s,
    };
    let mut rtt = Vec::with_capacity(cfg.cycles as usize);
    let mut s = s0;
    'cycles: for c in 0..cfg.cycles {
        if c > 0 {
            s = kitchen.begin_cycle();
            send_state(fw, &s)?;
        }
        let sent = Instant::now();
        loop {
            let left = cfg.reply_timeout.saturating_sub(sent.elapsed());
            let Some(f) = fw.recv(left)? else {
                r.lost += 1;
                break 'cycles;
            };
            match f.msg {
                CtrlMsg::Torques {
                    stamp,
                    tau,
                    mode,
                    faults,
                } if stamp == s.stamp => {
                    r.mode_at_end = format!("{mode:?} faults {:#06x}", faults.0);
                    rtt.push(sent.elapsed().as_secs_f64() * 1e3);
                    kitchen.end_cycle(&tau[..7]);
                    r.cycles += 1;
                    if r.cycles == 1 {
                        fw.send(&push)?;
                    }
                    break;
                }
                CtrlMsg::Torques { .. } => r.repeats += 1,
                CtrlMsg::Error { seq, code } => r.errors.push(format!("message {seq}: {code:?}")),
                _ => {}
            }
        }
    }
    Ok(rtt)
}

/// The cut: no more states (no heartbeats). The firmware keeps cycling on
/// the last state; its watchdog must trip and its reports say so. Returns
/// the last mode and faults it reported within `cfg.silence_ms`.
fn after_the_cut(
    fw: &mut FirmwareLink,
    cfg: &HilConfig,
) -> Result<Option<(Mode, Faults)>, FirmwareError> {
    let cut = Instant::now();
    let mut last = None;
    while cut.elapsed() < Duration::from_millis(cfg.silence_ms) {
        if let Some(f) = fw.recv(Duration::from_millis(5))? {
            match f.msg {
                CtrlMsg::Torques { mode, faults, .. } => last = Some((mode, faults)),
                CtrlMsg::State(st) => last = Some((st.mode, st.faults)),
                _ => {}
            }
        }
    }
    Ok(last)
}
