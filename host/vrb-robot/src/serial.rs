//! [`ArmLink`] over the wire protocol to the controller firmware, on a
//! serial port or TCP ([`crate::transport`]).
//!
//! An I/O thread owns the transport: it feeds the firmware's watchdog with
//! heartbeats on a fixed period whatever the caller is doing (planning,
//! inference), writes queued messages, decodes state reports and replies,
//! and on a loss reopens the endpoint with back-off. While the link is down
//! the firmware's watchdog stops the arm on its own; after a reconnect the
//! state shows the safe stop, so a [`Guarded`](crate::link::Guarded) link
//! stays latched until re-armed. Calls time out rather than block.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::Serialize;
use vrb_core::control::{CartesianGains, Mode};
use vrb_core::kin::Chain;
use vrb_core::traj::Waypoint;
use vrb_core::wire::{self, CtrlMsg, ErrorCode, HostMsg, StateReport};

use crate::link::{ArmLink, LinkError, LinkState};
use crate::transport::{Endpoint, Framed, Transport};

/// Timing of a serial link.
#[derive(Clone, Debug)]
pub struct SerialOpts {
    /// Heartbeat period.
    pub heartbeat: Duration,
    /// Firmware watchdog time set on [`ArmLink::start`] (its safe stop on silence).
    pub watchdog_ms: u16,
    /// State report period, control cycles.
    pub state_every: u16,
    /// How long to wait for an acknowledgement.
    pub reply_timeout: Duration,
    /// A state older than this counts as a lost link.
    pub stale_after: Duration,
    /// First reconnect delay (doubles up to 1 s).
    pub reconnect_backoff: Duration,
    /// How many times slower than real time the controller may run: waits
    /// for a motion are stretched by it (1 on hardware; under QEMU a busy
    /// host makes the emulated control loop fall behind its timer).
    pub slowdown: f64,
}

impl Default for SerialOpts {
    /// 10 ms heartbeats and a 100 ms watchdog: a real UART at 921600 baud
    /// carries a heartbeat in 0.1 ms. Under QEMU (about 2 bytes per ms into
    /// the guest) use [`SerialOpts::qemu`].
    fn default() -> Self {
        Self {
            heartbeat: Duration::from_millis(10),
            watchdog_ms: 100,
            state_every: 10,
            reply_timeout: Duration::from_secs(1),
            stale_after: Duration::from_millis(500),
            reconnect_backoff: Duration::from_millis(50),
            slowdown: 1.0,
        }
    }
}

impl SerialOpts {
    /// For QEMU's slow emulated UART: 20 ms heartbeats, 250 ms watchdog,
    /// motions up to 4 times slower than planned (a CI run on a loaded
    /// 2-core machine gave up on a motion after the plain 7.6 s).
    pub fn qemu() -> Self {
        Self {
            heartbeat: Duration::from_millis(20),
            watchdog_ms: 250,
            reply_timeout: Duration::from_secs(2),
            slowdown: 4.0,
            ..Self::default()
        }
    }
}

/// Link counters.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SerialStats {
    /// Frames sent (heartbeats included).
    pub sent: u64,
    /// State reports received.
    pub states: u64,
    /// Frames the host decoder dropped as malformed.
    pub bad_frames: u32,
    /// Times the link was lost.
    pub losses: u32,
    /// Times it was reopened.
    pub reconnects: u32,
    /// Acknowledgement round trips, milliseconds (the last 1000).
    pub rtt_ms: Vec<f64>,
}

#[derive(Default)]
struct Shared {
    last: Option<(Instant, StateReport)>,
    replies: HashMap<u16, Result<(), ErrorCode>>,
    sent_at: HashMap<u16, Instant>,
    down: Option<String>,
    stats: SerialStats,
}

struct Inner {
    shared: Mutex<Shared>,
    changed: Condvar,
    stop: AtomicBool,
    /// Set to drop the connection (tests and fault drills), with how long
    /// to stay off before reconnecting.
    cut: Mutex<Option<Duration>>,
}

/// The firmware over a serial line.
pub struct SerialLink {
    endpoint: Endpoint,
    opts: SerialOpts,
    inner: Arc<Inner>,
    out: Sender<(u16, HostMsg)>,
    seq: u16,
    /// Joints of the firmware's arm.
    dof: usize,
    thread: Option<JoinHandle<()>>,
}

impl SerialLink {
    /// Opens `endpoint` and starts the I/O thread. The first open must
    /// succeed; later losses are reconnected in the background.
    pub fn open(endpoint: Endpoint, opts: SerialOpts) -> Result<Self, LinkError> {
        let name = format!("serial:{endpoint}");
        let transport = endpoint.open().map_err(|e| LinkError::Disconnected {
            link: name.clone(),
            why: format!("cannot open: {e}"),
        })?;
        let inner = Arc::new(Inner {
            shared: Mutex::new(Shared::default()),
            changed: Condvar::new(),
            stop: AtomicBool::new(false),
            cut: Mutex::new(None),
        });
        let (out, rx) = mpsc::channel();
        let thread = {
            let inner = inner.clone();
            let endpoint = endpoint.clone();
            let opts = opts.clone();
            std::thread::Builder::new()
                .name("vrb-serial".into())
                .spawn(move || io_loop(transport, endpoint, opts, inner, rx))
                .map_err(|e| LinkError::Disconnected {
                    link: name,
                    why: format!("I/O thread: {e}"),
                })?
        };
        Ok(Self {
            endpoint,
            opts,
            inner,
            out,
            seq: 0,
            dof: vrb_core::kin::panda().dof(),
            thread: Some(thread),
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> SerialStats {
        self.lock().stats.clone()
    }

    /// Drops the connection as a pulled cable would, for `off` (the I/O
    /// thread then reconnects). For tests and fault drills.
    pub fn cut(&self, off: Duration) {
        *self.inner.cut.lock().unwrap_or_else(|p| p.into_inner()) = Some(off);
    }

    /// The latest raw state report and its age.
    pub fn report(&self) -> Option<(Duration, StateReport)> {
        self.lock()
            .last
            .as_ref()
            .map(|(t, s)| (t.elapsed(), s.clone()))
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Shared> {
        self.inner.shared.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn disconnected(&self, why: String) -> LinkError {
        LinkError::Disconnected {
            link: self.name(),
            why,
        }
    }

    /// Queues `msg` for the I/O thread; returns its sequence number.
    fn post(&mut self, msg: HostMsg) -> Result<u16, LinkError> {
        // Sequence numbers 1..=0x7fff are the caller's; the I/O thread's
        // heartbeats use the upper half, so replies never collide.
        self.seq = self.seq % 0x7fff + 1;
        let seq = self.seq;
        self.lock().replies.remove(&seq);
        self.out
            .send((seq, msg))
            .map_err(|_| self.disconnected("I/O thread stopped".into()))?;
        Ok(seq)
    }

    /// Sends `msg` and waits for its acknowledgement.
    fn request(&mut self, msg: HostMsg, what: &str) -> Result<(), LinkError> {
        let seq = self.post(msg)?;
        let deadline = Instant::now() + self.opts.reply_timeout;
        let mut g = self.lock();
        loop {
            if let Some(r) = g.replies.remove(&seq) {
                drop(g);
                return r.map_err(|code| LinkError::Refused {
                    link: self.name(),
                    why: format!("{what}: {}", describe(code)),
                });
            }
            if let Some(why) = &g.down {
                let why = why.clone();
                drop(g);
                return Err(self.disconnected(why));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                drop(g);
                return Err(LinkError::Timeout {
                    link: self.name(),
                    what: format!("the acknowledgement of {what}"),
                    after: self.opts.reply_timeout,
                });
            }
            g = self.wait(g, left);
        }
    }

    /// Waits up to `left` for the I/O thread's next change.
    fn wait<'a>(
        &'a self,
        g: std::sync::MutexGuard<'a, Shared>,
        left: Duration,
    ) -> std::sync::MutexGuard<'a, Shared> {
        let woken = self.inner.changed.wait_timeout(g, left);
        woken.unwrap_or_else(|p| p.into_inner()).0
    }

    /// Waits for a state report received after `since`.
    fn fresh_state(&self, since: Instant, wait: Duration) -> Result<StateReport, LinkError> {
        let deadline = since.max(Instant::now()) + wait;
        let mut g = self.lock();
        loop {
            if let Some((t, s)) = &g.last
                && *t > since
            {
                return Ok(s.clone());
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                let why = g.down.clone();
                drop(g);
                return Err(match why {
                    Some(why) => self.disconnected(why),
                    None => LinkError::Timeout {
                        link: self.name(),
                        what: "a state report".into(),
                        after: wait,
                    },
                });
            }
            g = self.wait(g, left);
        }
    }
}

impl Drop for SerialLink {
    fn drop(&mut self) {
        self.inner.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Words for the firmware's refusal codes.
fn describe(code: ErrorCode) -> String {
    match code {
        ErrorCode::QueueFull => "the waypoint queue is full".into(),
        ErrorCode::OutOfLimits(j) => format!("joint {} is outside its limits", j as usize + 1),
        ErrorCode::NonFinite => "a value is not finite (or a duration is negative)".into(),
        ErrorCode::TooLong => "the segment is longer than the planner allows".into(),
        ErrorCode::BadGains => "a gain is negative or not finite".into(),
        ErrorCode::SafeStopped => "the controller is in safe stop".into(),
        other => format!("{other:?}"),
    }
}

/// The firmware's state report as a link state (its joint vectors hold the
/// Panda's 7 joints; the wire pads them to 8).
pub fn link_state(s: &StateReport, dof: usize) -> LinkState {
    let p = s.tool_position;
    let [w, x, y, z] = s.tool_quaternion_wxyz;
    let rot = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z).cast::<f64>());
    LinkState {
        q: s.q[..dof].iter().map(|&v| v as f64).collect(),
        dq: s.dq[..dof].iter().map(|&v| v as f64).collect(),
        tool: Isometry3::from_parts(
            Translation3::new(p[0] as f64, p[1] as f64, p[2] as f64),
            rot,
        ),
        mode: s.mode,
        faults: s.faults,
        queue_depth: s.queue_depth as usize,
        gripper_m: f64::NAN,
    }
}

fn joints(q: &[f32]) -> wire::Joints {
    let mut a = [0.0; 8];
    for (d, s) in a.iter_mut().zip(q) {
        *d = *s;
    }
    a
}

/// After the queue drains, how long the arm may take to come to rest.
const SETTLE: Duration = Duration::from_millis(1500);
/// Joint speed below which the arm counts as at rest, rad/s.
const AT_REST: f32 = 0.02;

impl SerialLink {
    /// Waits (up to [`SETTLE`]) for the impedance law to pull the arm onto the
    /// last reference: the reference ends on time, the arm lags it.
    fn settle(&self, mut s: StateReport, mut since: Instant) -> Result<LinkState, LinkError> {
        let t0 = Instant::now();
        while t0.elapsed() < SETTLE && s.mode != Mode::SafeStop {
            if s.dq.iter().all(|v| v.abs() < AT_REST) {
                break;
            }
            s = self.fresh_state(since, self.opts.stale_after)?;
            since = Instant::now();
        }
        Ok(link_state(&s, self.dof))
    }
}

impl ArmLink for SerialLink {
    fn name(&self) -> String {
        format!("serial:{}", self.endpoint)
    }

    /// The firmware's chain: the Panda of `vrb_core::kin::panda`.
    fn chain(&self) -> Chain {
        vrb_core::kin::panda()
    }

    fn state(&mut self) -> Result<LinkState, LinkError> {
        let g = self.lock();
        if let Some(why) = &g.down {
            let why = why.clone();
            drop(g);
            return Err(self.disconnected(why));
        }
        match &g.last {
            Some((t, s)) if t.elapsed() <= self.opts.stale_after => Ok(link_state(s, self.dof)),
            Some((t, _)) => {
                let age = t.elapsed();
                drop(g);
                Err(LinkError::Timeout {
                    link: self.name(),
                    what: "a fresh state report".into(),
                    after: age,
                })
            }
            None => {
                drop(g);
                self.fresh_state(Instant::now(), self.opts.reply_timeout)
                    .map(|s| link_state(&s, self.dof))
            }
        }
    }

    fn start(&mut self) -> Result<(), LinkError> {
        self.request(
            HostMsg::SetStateRate {
                every_cycles: self.opts.state_every,
            },
            "the state rate",
        )?;
        self.request(
            HostMsg::SetWatchdog {
                timeout_ms: self.opts.watchdog_ms,
            },
            "the watchdog time",
        )?;
        self.request(HostMsg::Start, "start")?;
        // The state after the start: safe stop cleared, queue empty.
        self.fresh_state(Instant::now(), self.opts.reply_timeout)?;
        Ok(())
    }

    fn push(&mut self, w: Waypoint) -> Result<(), LinkError> {
        let msg = match w {
            Waypoint::Joint { q, min_duration } => HostMsg::PushJoint {
                q: joints(q.as_slice()),
                min_duration,
            },
            Waypoint::Cartesian { pose, min_duration } => {
                let t = pose.translation.vector;
                let r = pose.rotation.into_inner();
                HostMsg::PushCartesian {
                    position: [t.x, t.y, t.z],
                    quaternion_wxyz: [r.w, r.i, r.j, r.k],
                    min_duration,
                }
            }
        };
        self.request(msg, "a waypoint")
    }

    fn set_cartesian_gains(&mut self, g: CartesianGains) -> Result<(), LinkError> {
        self.request(
            HostMsg::SetCartesianGains {
                translational: g.translational,
                rotational: g.rotational,
                nullspace: g.nullspace,
            },
            "the Cartesian gains",
        )
    }

    /// The firmware takes the gripper target and reports it back; it has no
    /// finger feedback, so this returns once the target is acknowledged and
    /// the fingers' travel time (0.5 s, the Panda hand's) has passed.
    fn gripper(&mut self, open: bool, timeout: Duration) -> Result<(), LinkError> {
        let (width, force) = if open { (0.08, 0.0) } else { (0.0, 40.0) };
        self.request(HostMsg::Gripper { width, force }, "the gripper target")?;
        std::thread::sleep(timeout.min(Duration::from_millis(500)));
        Ok(())
    }

    fn wait_idle(&mut self, timeout: Duration) -> Result<LinkState, LinkError> {
        let slowdown = self.opts.slowdown;
        let stretch = if slowdown.is_finite() {
            slowdown.clamp(1.0, 100.0)
        } else {
            1.0
        };
        let timeout = timeout.mul_f64(stretch);
        let t0 = Instant::now();
        // Reports from before the last push may still say "idle".
        let mut since = t0;
        loop {
            let s = self.fresh_state(since, self.opts.stale_after)?;
            since = Instant::now();
            if s.mode == Mode::SafeStop {
                return Ok(link_state(&s, self.dof));
            }
            if s.queue_depth == 0 {
                return self.settle(s, since);
            }
            if t0.elapsed() > timeout {
                return Err(LinkError::Timeout {
                    link: self.name(),
                    what: format!("the queue to drain ({} waypoints left)", s.queue_depth),
                    after: timeout,
                });
            }
        }
    }

    fn estop(&mut self) -> Result<(), LinkError> {
        self.request(HostMsg::EStop, "the e-stop")
    }

    fn reset_estop(&mut self) -> Result<(), LinkError> {
        self.request(HostMsg::ResetEStop, "the e-stop reset")
    }
}

/// Heartbeats use sequence numbers from here up (the caller's stay below).
const HEARTBEAT_SEQ: u16 = 0x8000;

/// The I/O thread's state: the port (none while down) and its schedule.
struct Io {
    framed: Option<Framed>,
    endpoint: Endpoint,
    opts: SerialOpts,
    inner: Arc<Inner>,
    rx: Receiver<(u16, HostMsg)>,
    hb_seq: u16,
    next_hb: Instant,
    backoff: Duration,
    retry_at: Instant,
}

fn io_loop(
    first: Box<dyn Transport>,
    endpoint: Endpoint,
    opts: SerialOpts,
    inner: Arc<Inner>,
    rx: Receiver<(u16, HostMsg)>,
) {
    let mut io = Io {
        framed: Some(Framed::new(first)),
        endpoint,
        backoff: opts.reconnect_backoff,
        opts,
        inner,
        rx,
        hb_seq: HEARTBEAT_SEQ,
        next_hb: Instant::now(),
        retry_at: Instant::now(),
    };
    while !io.inner.stop.load(Ordering::SeqCst) {
        let cut = io
            .inner
            .cut
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take();
        if let Some(off) = cut {
            io.mark_down("connection cut".into(), off);
        }
        if io.framed.is_none() {
            io.reconnect();
            continue;
        }
        if let Err(why) = io.exchange() {
            let retry = io.backoff;
            io.mark_down(why, retry);
        }
    }
}

impl Io {
    fn lock(&self) -> std::sync::MutexGuard<'_, Shared> {
        self.inner.shared.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The link is lost (`why`); the next try to reopen is `retry` from now.
    fn mark_down(&mut self, why: String, retry: Duration) {
        self.framed = None;
        let mut g = self.lock();
        g.down = Some(why);
        g.stats.losses += 1;
        drop(g);
        self.inner.changed.notify_all();
        self.retry_at = Instant::now() + retry;
    }

    /// Down: drop what callers queued (they see `down`), retry with back-off
    /// (doubling to 1 s).
    fn reconnect(&mut self) {
        while self.rx.try_recv().is_ok() {}
        if Instant::now() >= self.retry_at {
            match self.endpoint.open() {
                Ok(t) => {
                    self.framed = Some(Framed::new(t));
                    self.backoff = self.opts.reconnect_backoff;
                    let mut g = self.lock();
                    g.down = None;
                    g.last = None;
                    g.stats.reconnects += 1;
                }
                Err(_) => {
                    self.backoff = (self.backoff * 2).min(Duration::from_secs(1));
                    self.retry_at = Instant::now() + self.backoff;
                }
            }
            self.inner.changed.notify_all();
        }
        std::thread::sleep(Duration::from_millis(2));
    }

    fn send(&mut self, seq: u16, msg: &HostMsg) -> Result<(), String> {
        let f = self.framed.as_mut().ok_or("no port")?;
        f.send(seq, msg).map_err(|e| format!("write: {e}"))
    }

    /// One round on an open port: the heartbeat when due, the callers'
    /// messages, then what arrives until the next heartbeat (2 ms at most).
    fn exchange(&mut self) -> Result<(), String> {
        if Instant::now() >= self.next_hb {
            self.hb_seq = self.hb_seq.wrapping_add(1).max(HEARTBEAT_SEQ);
            let r = self.send(self.hb_seq, &HostMsg::Heartbeat);
            self.lock().stats.sent += 1;
            self.next_hb += self.opts.heartbeat;
            if self.next_hb < Instant::now() {
                self.next_hb = Instant::now() + self.opts.heartbeat;
            }
            r?;
        }
        while let Ok((seq, msg)) = self.rx.try_recv() {
            let r = self.send(seq, &msg);
            let mut g = self.lock();
            g.stats.sent += 1;
            g.sent_at.insert(seq, Instant::now());
            drop(g);
            r?;
        }
        self.receive()
    }

    fn receive(&mut self) -> Result<(), String> {
        let wait = self.next_hb.saturating_duration_since(Instant::now());
        let f = self.framed.as_mut().ok_or("no port")?;
        let mut frames = Vec::new();
        let n = f
            .receive(wait.min(Duration::from_millis(2)), |e| frames.push(e.msg))
            .map_err(|e| format!("read: {e}"))?;
        if n == 0 {
            return Ok(());
        }
        let dropped = f.dropped();
        let mut g = self.inner.shared.lock().unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        for msg in frames {
            match msg {
                CtrlMsg::State(s) => {
                    g.stats.states += 1;
                    g.last = Some((now, s));
                }
                CtrlMsg::Ack { seq } => reply(&mut g, seq, Ok(()), now),
                CtrlMsg::Error { seq, code } => reply(&mut g, seq, Err(code), now),
                _ => {}
            }
        }
        g.stats.bad_frames = dropped;
        drop(g);
        self.inner.changed.notify_all();
        Ok(())
    }
}

fn reply(g: &mut Shared, seq: u16, r: Result<(), ErrorCode>, now: Instant) {
    if seq >= HEARTBEAT_SEQ {
        return; // heartbeats are acknowledged too; nobody waits for them
    }
    if let Some(t) = g.sent_at.remove(&seq) {
        let rtt = &mut g.stats.rtt_ms;
        if rtt.len() >= 1000 {
            rtt.remove(0);
        }
        rtt.push((now - t).as_secs_f64() * 1e3);
    }
    g.replies.insert(seq, r);
}
