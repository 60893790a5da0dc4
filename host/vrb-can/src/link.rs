//! [`ArmLink`] over CAN: the host runs the impedance law (vrb-core's
//! controller, the firmware's code) at the SYNC rate on the drives'
//! feedback and sends the torques as CST targets. A control thread owns the
//! master; calls talk to it through a channel and time out.
//!
//! Safety: a lost heartbeat, an emergency or a bus error puts the
//! controller in safe stop and quick-stops every drive; each drive also
//! stops on its own when SYNC stops (abort-connection option 3, set at
//! boot). After a loss the next [`ArmLink::start`] reopens the bus and
//! boots the drives again. Bias torques are zero: the drives are taken to
//! compensate gravity themselves, as the Panda's joints do.

use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;
use vrb_core::control::{ArmState, CartesianGains, Config, Controller, Faults, Mode};
use vrb_core::kin::{Chain, JointVec};
use vrb_core::traj::Waypoint;
use vrb_robot::link::{ArmLink, LinkError, LinkState};

use crate::bus::Bus;
use crate::master::{Master, MasterConfig, MasterStats};

/// Link counters.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CanStats {
    /// The master's counters.
    pub master: MasterStats,
    /// Errors that stopped the arm, in order.
    pub stops: Vec<String>,
    /// Times the drives were booted.
    pub boots: u32,
    /// The rotational stiffness asked for and the one applied (Nm/rad),
    /// when the link's period made it lower ([`max_rotational_stiffness`]).
    pub capped_rotational: Option<(f32, f32)>,
}

/// What the link must know of the arm beyond its kinematics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dynamics {
    /// The smallest inertia a joint moves about its axis (the last wrist
    /// joint's, with the tool), kg m².
    pub min_axis_inertia: f64,
}

impl Dynamics {
    /// The Panda's last joint with its hand, roughly (as [`SimBus::panda`](crate::drive::SimBus::panda)).
    pub const PANDA: Self = Self {
        min_axis_inertia: 0.05,
    };
}

/// The stiffest rotational gain the law keeps stable at `period`: its
/// critical damping 2 sqrt(k) reaches the last joint whole and is applied a
/// period late (SYNC-sampled feedback), so 2 sqrt(k) T / I is held at 0.5;
/// near 1 the wrist rings (30 Nm/rad at 250 Hz on 0.05 kg m² did, at 1.5 rad/s).
pub fn max_rotational_stiffness(period: Duration, arm: Dynamics) -> f32 {
    let damping = 0.5 * arm.min_axis_inertia / period.as_secs_f64();
    (damping / 2.0).powi(2) as f32
}

#[derive(Default)]
struct Shared {
    state: Option<LinkState>,
    /// Cycles run (the bus clock's ticks, for settling).
    cycles: u64,
    /// Consecutive cycles, up to the last, with the queue empty and every
    /// joint slower than [`AT_REST`]: counted by the control thread, so
    /// "at rest" does not depend on when a caller happens to look (one
    /// slow sample is also an oscillation's turning point).
    rest_cycles: u64,
    stats: CanStats,
    stopped: bool,
}

enum Cmd {
    Start(Sender<Result<(), String>>),
    Push(Waypoint, Sender<Result<(), String>>),
    Gains(CartesianGains, Sender<Result<(), String>>),
    EStop(Sender<Result<(), String>>),
    ResetEStop(Sender<Result<(), String>>),
}

/// Joint drives on a CAN bus as one arm.
pub struct CanLink {
    name: String,
    chain: Chain,
    shared: Arc<(Mutex<Shared>, Condvar)>,
    cmd: Sender<Cmd>,
    thread: Option<JoinHandle<()>>,
    period: Duration,
    arm: Dynamics,
}

/// Controller settings for a CAN period: the Panda's, with the target
/// filter rescaled so it settles in the same time as at 1 kHz.
pub fn controller_config(period: Duration) -> Config {
    let mut c = Config::panda();
    let ratio = period.as_secs_f32() / c.dt;
    c.filter = 1.0 - (1.0 - c.filter).powf(ratio);
    c.dt = period.as_secs_f32();
    // The law runs in this process, beside the master: no wire to watch.
    c.watchdog_cycles = 0;
    c
}

impl CanLink {
    /// Boots the drives on `bus` (one per joint of `chain`, nodes 1..=dof)
    /// and starts the control thread; the arm is held disabled until `start`.
    pub fn open<B: Bus + 'static>(bus: B, chain: Chain, arm: Dynamics) -> Result<Self, LinkError> {
        let name = bus.name();
        let cfg = MasterConfig::chain(chain.dof() as u8);
        let period = cfg.period;
        let mut master = Master::new(bus, cfg);
        master.boot().map_err(|e| LinkError::Disconnected {
            link: name.clone(),
            why: format!("booting the drives: {e}"),
        })?;
        let shared = Arc::new((Mutex::new(Shared::default()), Condvar::new()));
        shared
            .0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .stats
            .boots = 1;
        let (tx, rx) = mpsc::channel();
        let thread = {
            let shared = shared.clone();
            let chain = chain.clone();
            std::thread::Builder::new()
                .name("vrb-can".into())
                .spawn(move || control_loop(master, chain, arm, shared, rx))
                .map_err(|e| LinkError::Disconnected {
                    link: name.clone(),
                    why: format!("control thread: {e}"),
                })?
        };
        let link = Self {
            name,
            chain,
            shared,
            cmd: tx,
            thread: Some(thread),
            period,
            arm,
        };
        link.wait_state(Duration::from_secs(1))?;
        Ok(link)
    }

    /// The rotational stiffness above which gains are capped on this link
    /// ([`max_rotational_stiffness`] at its period), Nm/rad.
    pub fn max_rotational_stiffness(&self) -> f32 {
        max_rotational_stiffness(self.period, self.arm)
    }

    /// Counters so far.
    pub fn stats(&self) -> CanStats {
        self.lock().stats.clone()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Shared> {
        self.shared.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn wait_state(&self, timeout: Duration) -> Result<LinkState, LinkError> {
        let deadline = Instant::now() + timeout;
        let mut g = self.lock();
        loop {
            if let Some(s) = &g.state {
                return Ok(s.clone());
            }
            if g.stopped {
                return Err(self.gone());
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(LinkError::Timeout {
                    link: self.name.clone(),
                    what: "drive feedback".into(),
                    after: timeout,
                });
            }
            g = self
                .shared
                .1
                .wait_timeout(g, left)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    fn gone(&self) -> LinkError {
        LinkError::Disconnected {
            link: self.name.clone(),
            why: "the control thread stopped".into(),
        }
    }

    fn request(
        &self,
        make: impl FnOnce(Sender<Result<(), String>>) -> Cmd,
        what: &str,
    ) -> Result<(), LinkError> {
        let (tx, rx) = mpsc::channel();
        self.cmd.send(make(tx)).map_err(|_| self.gone())?;
        match rx.recv_timeout(Duration::from_secs(5)) {
            Ok(Ok(())) => Ok(()),
            Ok(Err(why)) => Err(LinkError::Refused {
                link: self.name.clone(),
                why: format!("{what}: {why}"),
            }),
            Err(_) => Err(LinkError::Timeout {
                link: self.name.clone(),
                what: format!("the answer to {what}"),
                after: Duration::from_secs(5),
            }),
        }
    }
}

impl Drop for CanLink {
    fn drop(&mut self) {
        // Closing the channel ends the loop, which disables the drives.
        let (tx, _) = mpsc::channel();
        self.cmd = tx;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Settling after the queue drains: up to this long on the bus clock.
const SETTLE: Duration = Duration::from_millis(1500);
/// Joint speed below which the arm counts as at rest, rad/s.
const AT_REST: f64 = 0.02;
/// How long every joint must stay below [`AT_REST`] for the arm to be at rest.
const REST_FOR: Duration = Duration::from_millis(100);

impl ArmLink for CanLink {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn chain(&self) -> Chain {
        self.chain.clone()
    }

    fn state(&mut self) -> Result<LinkState, LinkError> {
        let g = self.lock();
        if g.stopped {
            drop(g);
            return Err(self.gone());
        }
        g.state.clone().ok_or_else(|| LinkError::Timeout {
            link: self.name.clone(),
            what: "drive feedback".into(),
            after: Duration::ZERO,
        })
    }

    fn start(&mut self) -> Result<(), LinkError> {
        self.request(Cmd::Start, "enabling the drives")
    }

    fn push(&mut self, w: Waypoint) -> Result<(), LinkError> {
        self.request(|tx| Cmd::Push(w, tx), "a waypoint")
    }

    fn set_cartesian_gains(&mut self, g: CartesianGains) -> Result<(), LinkError> {
        self.request(|tx| Cmd::Gains(g, tx), "the Cartesian gains")
    }

    fn has_gripper(&self) -> bool {
        false
    }

    fn gripper(&mut self, _open: bool, _timeout: Duration) -> Result<(), LinkError> {
        Err(LinkError::Refused {
            link: self.name.clone(),
            why: "no gripper on this link (the drives are the arm's joints)".into(),
        })
    }

    fn wait_idle(&mut self, timeout: Duration) -> Result<LinkState, LinkError> {
        let t0 = Instant::now();
        let settle_cycles = (SETTLE.as_secs_f64() / self.period.as_secs_f64()) as u64;
        let rest_cycles = (REST_FOR.as_secs_f64() / self.period.as_secs_f64()).ceil() as u64;
        let mut idle_since: Option<u64> = None;
        let mut g = self.lock();
        // The snapshot at entry may predate the last push: wait for a newer one.
        let entry = g.cycles;
        loop {
            if g.stopped {
                drop(g);
                return Err(self.gone());
            }
            if let (Some(s), true) = (&g.state, g.cycles > entry + 1) {
                if s.mode == Mode::SafeStop {
                    return Ok(s.clone());
                }
                if s.queue_depth == 0 {
                    let since = *idle_since.get_or_insert(g.cycles);
                    if g.rest_cycles >= rest_cycles || g.cycles >= since + settle_cycles {
                        return Ok(s.clone());
                    }
                } else {
                    idle_since = None;
                }
            }
            if t0.elapsed() > timeout {
                let depth = g.state.as_ref().map_or(0, |s| s.queue_depth);
                drop(g);
                return Err(LinkError::Timeout {
                    link: self.name.clone(),
                    what: format!("the queue to drain ({depth} waypoints left)"),
                    after: timeout,
                });
            }
            g = self
                .shared
                .1
                .wait_timeout(g, Duration::from_millis(20))
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    fn estop(&mut self) -> Result<(), LinkError> {
        self.request(Cmd::EStop, "the e-stop")
    }

    fn reset_estop(&mut self) -> Result<(), LinkError> {
        self.request(Cmd::ResetEStop, "the e-stop reset")
    }
}

/// The control thread's state.
struct Control<B: Bus> {
    master: Master<B>,
    chain: Chain,
    ctrl: Controller,
    shared: Arc<(Mutex<Shared>, Condvar)>,
    enable: bool,
    needs_boot: bool,
    /// A start waiting for every drive to be enabled, with its deadline.
    pending_start: Option<(Sender<Result<(), String>>, Duration)>,
    stamp: u32,
    /// [`max_rotational_stiffness`] at the bus period.
    max_rotational: f32,
}

fn control_loop<B: Bus>(
    master: Master<B>,
    chain: Chain,
    arm: Dynamics,
    shared: Arc<(Mutex<Shared>, Condvar)>,
    rx: Receiver<Cmd>,
) {
    let period = master.config().period;
    let ctrl = Controller::new(chain.clone(), controller_config(period));
    let mut c = Control {
        max_rotational: max_rotational_stiffness(period, arm),
        master,
        chain,
        ctrl,
        shared,
        enable: false,
        needs_boot: false,
        pending_start: None,
        stamp: 0,
    };
    while c.commands(&rx) {
        let (tau, measured) = c.law();
        if let Err(e) = c.master.cycle(&tau, c.enable, c.pending_start.is_some()) {
            c.stop(e.to_string());
            c.needs_boot = true;
            if let Some((reply, _)) = c.pending_start.take() {
                let _ = reply.send(Err(e.to_string()));
            }
        }
        // A start completes when every drive is enabled; it is answered once
        // the state that shows it is published (else the host can read the
        // safe stop from before and latch again).
        let started = c.check_start();
        if measured {
            c.publish();
        }
        if let Some(reply) = started {
            let _ = reply.send(Ok(()));
        }
    }
}

impl<B: Bus> Control<B> {
    fn lock(&self) -> std::sync::MutexGuard<'_, Shared> {
        self.shared.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A lost bus stops the arm as a lost host does (a watchdog fault, which
    /// `start` clears after the reboot); only an asked-for e-stop latches ESTOP.
    fn stop(&mut self, why: String) {
        if self.ctrl.mode() != Mode::SafeStop {
            self.ctrl.trip_watchdog();
        }
        self.enable = false;
        let _ = self.master.quick_stop_all();
        self.lock().stats.stops.push(why);
    }

    /// Handles the queued commands; false when the link is gone (the drives
    /// are then disabled).
    fn commands(&mut self, rx: &Receiver<Cmd>) -> bool {
        loop {
            match rx.try_recv() {
                Ok(Cmd::Start(reply)) => self.start(reply),
                Ok(Cmd::Push(w, reply)) => {
                    let _ = reply.send(self.ctrl.push(w).map_err(|e| format!("{e:?}")));
                }
                Ok(Cmd::Gains(mut g, reply)) => {
                    if g.rotational > self.max_rotational {
                        self.lock().stats.capped_rotational =
                            Some((g.rotational, self.max_rotational));
                        g.rotational = self.max_rotational;
                    }
                    let r = self
                        .ctrl
                        .set_cartesian_gains(g)
                        .map_err(|e| format!("{e:?}"));
                    let _ = reply.send(r);
                }
                Ok(Cmd::EStop(reply)) => {
                    self.ctrl.estop();
                    self.stop("e-stop asked for".into());
                    let _ = reply.send(Ok(()));
                }
                Ok(Cmd::ResetEStop(reply)) => {
                    self.ctrl.reset_estop();
                    let _ = reply.send(Ok(()));
                }
                Err(mpsc::TryRecvError::Empty) => return true,
                Err(mpsc::TryRecvError::Disconnected) => {
                    let _ = self.master.disable();
                    self.lock().stopped = true;
                    self.shared.1.notify_all();
                    return false;
                }
            }
        }
    }

    /// Boots the drives again if a loss needs it, then waits (1 s) for them
    /// to be enabled; refused while the e-stop is latched.
    fn start(&mut self, reply: Sender<Result<(), String>>) {
        if self.ctrl.faults().has(Faults::ESTOP) {
            let _ = reply.send(Err("the e-stop is latched: reset it first".into()));
            return;
        }
        if self.needs_boot {
            if let Err(e) = self.master.boot() {
                let _ = reply.send(Err(format!("booting the drives: {e}")));
                return;
            }
            self.needs_boot = false;
            self.lock().stats.boots += 1;
        }
        self.enable = true;
        let deadline = self.master.bus_mut().now() + Duration::from_secs(1);
        self.pending_start = Some((reply, deadline));
    }

    /// The law's torques on the latest feedback (zeros before every drive
    /// has reported a position), and whether it ran.
    fn law(&mut self) -> (Vec<f64>, bool) {
        let n = self.chain.dof();
        let mut q = JointVec::zeros();
        let mut dq = JointVec::zeros();
        for (i, d) in self.master.drives.iter().enumerate().take(n) {
            q[i] = d.q as f32;
            dq[i] = d.dq as f32;
        }
        // A repeated stamp tells the law the feedback is old (its stale
        // check stops the arm); only a complete TPDO set is a new state.
        if self.master.feedback_complete() {
            self.stamp = self.stamp.wrapping_add(1);
        }
        let s = ArmState {
            q,
            dq,
            coriolis: JointVec::zeros(),
            stamp: self.stamp,
        };
        if !self.master.drives.iter().all(|d| d.q.is_finite()) {
            return (vec![0.0; n], false);
        }
        self.ctrl.heartbeat();
        let out = self.ctrl.step(&s);
        ((0..n).map(|i| out.tau[i] as f64).collect(), true)
    }

    /// The pending start's reply once every drive is enabled; a start past
    /// its deadline is refused naming the drive that is not.
    fn check_start(&mut self) -> Option<Sender<Result<(), String>>> {
        let deadline = self.pending_start.as_ref()?.1;
        let off = self
            .master
            .drives
            .iter()
            .find(|d| d.state != crate::cia402::State::OperationEnabled)
            .map(|d| format!("node {} stays in {:?}", d.node, d.state));
        match off {
            None => {
                // Cannot fail: a latched e-stop refused the request.
                let _ = self.ctrl.start();
                self.pending_start.take().map(|(reply, _)| reply)
            }
            Some(why) if self.master.bus_mut().now() > deadline => {
                if let Some((reply, _)) = self.pending_start.take() {
                    let _ = reply.send(Err(why));
                }
                self.enable = false;
                None
            }
            Some(_) => None,
        }
    }

    /// Publishes the state for the link's callers.
    fn publish(&mut self) {
        let n = self.chain.dof();
        let drives = &self.master.drives;
        let mut q = JointVec::zeros();
        for (i, d) in drives.iter().enumerate().take(n) {
            q[i] = d.q as f32;
        }
        let k = self.chain.fk(&q);
        let state = LinkState {
            q: (0..n).map(|i| drives[i].q).collect(),
            dq: (0..n).map(|i| drives[i].dq).collect(),
            tool: k.tool.cast::<f64>(),
            mode: self.ctrl.mode(),
            faults: self.ctrl.faults(),
            queue_depth: self.ctrl.queue_depth(),
            gripper_m: f64::NAN,
        };
        let stats = self.master.stats.clone();
        let rest = state.queue_depth == 0 && state.dq.iter().all(|v| v.abs() < AT_REST);
        let mut g = self.lock();
        g.rest_cycles = if rest { g.rest_cycles + 1 } else { 0 };
        g.state = Some(state);
        g.cycles += 1;
        g.stats.master = stats;
        drop(g);
        self.shared.1.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rotational_cap_scales_with_the_period_squared() {
        let at = |ms| max_rotational_stiffness(Duration::from_millis(ms), Dynamics::PANDA);
        // 0.5 I / T = 6.25 Nm s/rad at 4 ms: k = (6.25 / 2)^2.
        assert!((at(4) - 9.765_625).abs() < 1e-4, "{}", at(4));
        assert!((at(1) / at(4) - 16.0).abs() < 1e-3);
    }
}
