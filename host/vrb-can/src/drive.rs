//! A simulated CiA 402 joint drive and a simulated bus of them, the
//! counterpart the master is tested against where no drive is attached
//! (and what recorded the fixture log). The drive implements the slave side
//! of what the master uses: NMT, boot-up and heartbeat, expedited SDO on
//! the objects of [`crate::canopen::od`], the state machine of
//! [`crate::cia402`], cyclic synchronous torque on SYNC, EMCY on faults, and
//! the abort-connection reaction (quick stop) when SYNC stops coming.
//! The joint is a rigid inertia with viscous friction, no gravity.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crate::bus::{Bus, BusError};
use crate::canopen::{
    self, Emcy, MODE_CST, NmtCommand, NmtState, NodeId, Object, Service, od, service,
};
use crate::cia402::{Command, State, sw, transition};
use crate::frame::Frame;
use crate::pdo::{Rpdo1, Tpdo1, Tpdo2, counts, permille, rad_per_count};

/// EMCY code a drive sends when SYNC stops (CiA 301: RPDO timeout).
pub const EMCY_SYNC_LOST: u16 = 0x8250;

/// One simulated drive.
#[derive(Clone, Debug)]
pub struct SimDrive {
    /// Node id.
    pub node: NodeId,
    /// NMT state.
    pub nmt: NmtState,
    /// CiA 402 state.
    pub state: State,
    controlword: u16,
    target_permille: i16,
    applied_nm: f64,
    /// Rated torque, Nm (object 0x6076).
    pub rated_nm: f64,
    /// Joint inertia, kg m².
    pub inertia: f64,
    /// Viscous friction, Nm s/rad.
    pub friction: f64,
    /// Position, rad.
    pub q: f64,
    /// Velocity, rad/s.
    pub dq: f64,
    mode: i8,
    heartbeat_ms: u16,
    cycle_us: u32,
    abort_option: i16,
    time: Duration,
    next_heartbeat: Duration,
    last_sync: Option<Duration>,
    booted: bool,
    pending_fault: Option<u16>,
}

impl SimDrive {
    /// A drive at position `q` (powered up, not yet booted: it sends its
    /// boot-up message at the first step).
    pub fn new(node: NodeId, rated_nm: f64, inertia: f64, q: f64) -> Self {
        Self {
            node,
            nmt: NmtState::PreOperational,
            state: State::NotReadyToSwitchOn,
            controlword: 0,
            target_permille: 0,
            applied_nm: 0.0,
            rated_nm,
            inertia,
            friction: 0.5,
            q,
            dq: 0.0,
            mode: 0,
            heartbeat_ms: 0,
            cycle_us: 0,
            abort_option: 1,
            time: Duration::ZERO,
            next_heartbeat: Duration::ZERO,
            last_sync: None,
            booted: false,
            pending_fault: None,
        }
    }

    /// Makes the drive fault at its next step with EMCY `code` (fault injection).
    pub fn inject_fault(&mut self, code: u16) {
        self.pending_fault = Some(code);
    }

    fn statusword(&self) -> u16 {
        let mut w = self.state.statusword_bits() | sw::REMOTE;
        if !matches!(
            self.state,
            State::NotReadyToSwitchOn | State::SwitchOnDisabled
        ) {
            w |= sw::VOLTAGE;
        }
        if self.state == State::OperationEnabled && self.mode == MODE_CST {
            w |= sw::FOLLOWING;
        }
        w
    }

    fn fault(&mut self, code: u16, out: &mut Vec<Frame>) {
        self.state = State::Fault;
        out.push(
            Emcy {
                node: self.node,
                code,
                register: 0x01,
                vendor: [0; 5],
            }
            .encode(),
        );
    }

    /// Handles a frame on the bus; answers go to `out`.
    pub fn on_frame(&mut self, f: &Frame, out: &mut Vec<Frame>) {
        match service(f.id()) {
            Service::Nmt => {
                let d = f.data();
                if d.len() != 2 || (d[1] != 0 && d[1] != self.node.get()) {
                    return;
                }
                match NmtCommand::from_byte(d[0]) {
                    Some(NmtCommand::Start) => self.nmt = NmtState::Operational,
                    Some(NmtCommand::Stop) => self.nmt = NmtState::Stopped,
                    Some(NmtCommand::PreOperational) => self.nmt = NmtState::PreOperational,
                    Some(NmtCommand::ResetNode | NmtCommand::ResetCommunication) => {
                        self.nmt = NmtState::PreOperational;
                        self.state = State::NotReadyToSwitchOn;
                        self.heartbeat_ms = 0;
                        self.last_sync = None;
                        self.booted = false;
                    }
                    None => {}
                }
            }
            Service::SdoRx(n) if n == self.node && self.nmt != NmtState::Stopped => {
                out.push(self.sdo(f));
            }
            Service::Rpdo(1, n) if n == self.node && self.nmt == NmtState::Operational => {
                if let Ok(r) = Rpdo1::decode(f) {
                    let cmd = Command::from_controlword(r.controlword, self.controlword);
                    self.controlword = r.controlword;
                    self.target_permille = r.target_torque;
                    if self.mode == MODE_CST || cmd != Command::EnableOperation {
                        self.state = transition(self.state, cmd, false);
                    }
                }
            }
            Service::Sync if self.nmt == NmtState::Operational => {
                self.last_sync = Some(self.time);
                // Cyclic synchronous torque: the last target takes effect now.
                self.applied_nm = if self.state == State::OperationEnabled {
                    self.target_permille as f64 / 1000.0 * self.rated_nm
                } else {
                    0.0
                };
                let p = Tpdo1 {
                    statusword: self.statusword(),
                    position: counts(self.q),
                };
                let v = Tpdo2 {
                    velocity: counts(self.dq),
                    torque: permille(self.applied_nm, self.rated_nm),
                };
                out.push(p.encode(self.node));
                out.push(v.encode(self.node));
            }
            _ => {}
        }
    }

    fn sdo(&mut self, f: &Frame) -> Frame {
        let d = f.data();
        let node = self.node;
        let reply = |cmd: u8, o: Object, data: [u8; 4]| {
            let i = o.index.to_le_bytes();
            Frame::new(
                canopen::cob::sdo_tx(node),
                &[cmd, i[0], i[1], o.sub, data[0], data[1], data[2], data[3]],
            )
            .expect("8 bytes fit")
        };
        if d.len() != 8 {
            return reply(
                0x80,
                Object { index: 0, sub: 0 },
                0x0504_0001u32.to_le_bytes(),
            );
        }
        let o = Object {
            index: u16::from_le_bytes([d[1], d[2]]),
            sub: d[3],
        };
        let v = [d[4], d[5], d[6], d[7]];
        let abort = |code: u32| reply(0x80, o, code.to_le_bytes());
        match d[0] & 0xe0 {
            0x20 => match self.sdo_write(o, v) {
                Ok(()) => reply(0x60, o, [0; 4]),
                Err(c) => abort(c),
            },
            0x40 => match self.sdo_read(o) {
                // Upload (read), expedited: the size in the command byte.
                Some((n, data)) => reply(0x43 | ((4 - n) << 2), o, data),
                None => abort(0x0602_0000),
            },
            _ => abort(0x0504_0001), // command specifier not valid
        }
    }

    /// An SDO download (write) of `v` to `o`; the abort code when refused.
    fn sdo_write(&mut self, o: Object, v: [u8; 4]) -> Result<(), u32> {
        match o {
            od::HEARTBEAT_PRODUCER => {
                self.heartbeat_ms = u16::from_le_bytes([v[0], v[1]]);
                self.next_heartbeat = self.time;
                Ok(())
            }
            od::MODES_OF_OPERATION => {
                let m = v[0] as i8;
                if m == MODE_CST || m == 0 {
                    self.mode = m;
                    Ok(())
                } else {
                    Err(0x0609_0030) // value range exceeded: only CST here
                }
            }
            od::CYCLE_PERIOD => {
                self.cycle_us = u32::from_le_bytes(v);
                Ok(())
            }
            od::ABORT_CONNECTION => {
                self.abort_option = i16::from_le_bytes([v[0], v[1]]);
                Ok(())
            }
            od::STATUSWORD | od::POSITION_ACTUAL | od::VELOCITY_ACTUAL | od::RATED_TORQUE => {
                Err(0x0601_0002) // read-only
            }
            _ => Err(0x0602_0000), // no such object
        }
    }

    /// An SDO upload (read) of `o`: its size in bytes and value; `None` for
    /// an object this drive does not have.
    fn sdo_read(&self, o: Object) -> Option<(u8, [u8; 4])> {
        Some(match o {
            od::STATUSWORD => {
                let w = self.statusword().to_le_bytes();
                (2, [w[0], w[1], 0, 0])
            }
            od::MODES_DISPLAY => (1, [self.mode as u8, 0, 0, 0]),
            od::RATED_TORQUE => (4, ((self.rated_nm * 1000.0).round() as u32).to_le_bytes()),
            od::POSITION_ACTUAL => (4, counts(self.q).to_le_bytes()),
            od::HEARTBEAT_PRODUCER => {
                let h = self.heartbeat_ms.to_le_bytes();
                (2, [h[0], h[1], 0, 0])
            }
            _ => return None,
        })
    }

    /// Advances the drive by `dt`: boot-up, heartbeats, faults, the SYNC
    /// watchdog, and the joint's motion.
    pub fn step(&mut self, dt: Duration, out: &mut Vec<Frame>) {
        if !self.booted {
            self.booted = true;
            self.state = State::SwitchOnDisabled; // transition 1
            out.push(canopen::heartbeat(self.node, NmtState::BootUp));
        }
        self.time += dt;
        if let Some(code) = self.pending_fault.take() {
            self.fault(code, out);
        }
        // Communication loss: three cycle periods (at least 20 ms) without SYNC.
        if let (Some(t), true) = (self.last_sync, self.state.powered()) {
            let limit = Duration::from_micros((3 * self.cycle_us as u64).max(20_000));
            if self.time.saturating_sub(t) > limit {
                out.push(
                    Emcy {
                        node: self.node,
                        code: EMCY_SYNC_LOST,
                        register: 0x11,
                        vendor: [0; 5],
                    }
                    .encode(),
                );
                self.last_sync = None;
                match self.abort_option {
                    1 => self.fault(EMCY_SYNC_LOST, out),
                    3 if self.state == State::OperationEnabled => {
                        self.state = State::QuickStopActive
                    }
                    _ => self.state = State::SwitchOnDisabled,
                }
            }
        }
        if self.heartbeat_ms > 0 && self.time >= self.next_heartbeat {
            out.push(canopen::heartbeat(self.node, self.nmt));
            self.next_heartbeat += Duration::from_millis(self.heartbeat_ms as u64);
        }
        let h = dt.as_secs_f64();
        let tau = match self.state {
            State::OperationEnabled => self.applied_nm,
            // Quick stop: brake with the rated torque against the motion.
            State::QuickStopActive => {
                (-self.dq * self.inertia / h).clamp(-self.rated_nm, self.rated_nm)
            }
            _ => 0.0,
        };
        self.dq += h * (tau - self.friction * self.dq) / self.inertia;
        self.q += h * self.dq;
        if self.state == State::QuickStopActive && self.dq.abs() < 1e-3 {
            self.state = transition(self.state, Command::QuickStop, true);
        }
        if self.state != State::OperationEnabled {
            self.applied_nm = 0.0;
        }
    }

    /// Position resolution of the feedback, rad.
    pub fn resolution() -> f64 {
        rad_per_count()
    }
}

/// Drives on a simulated bus, stepped in simulated time (1 ms steps): what
/// the master sends reaches every drive at once, their answers queue up.
#[allow(missing_docs)]
pub struct SimBus {
    pub drives: Vec<SimDrive>,
    inbox: VecDeque<Frame>,
    now: Duration,
    /// Frames carried (both directions).
    pub frames: u64,
    /// Set to make the bus drop everything (a cut cable); shareable with
    /// whoever holds the bus's master.
    pub cut: Arc<AtomicBool>,
    /// Set to drop the drives' TPDOs only (heartbeats go on): frozen feedback.
    pub freeze_feedback: Arc<AtomicBool>,
}

/// Simulation step of [`SimBus`].
pub const SIM_STEP: Duration = Duration::from_millis(1);

impl SimBus {
    /// A bus with `drives`.
    pub fn new(drives: Vec<SimDrive>) -> Self {
        Self {
            drives,
            inbox: VecDeque::new(),
            now: Duration::ZERO,
            frames: 0,
            cut: Arc::new(AtomicBool::new(false)),
            freeze_feedback: Arc::new(AtomicBool::new(false)),
        }
    }

    /// Seven drives shaped like the Panda's joints (rated 87 Nm on joints
    /// 1-4, 12 Nm on 5-7), nodes 1..=7, at `q`.
    pub fn panda(q: &[f64]) -> Self {
        let inertia = [0.6, 0.6, 0.4, 0.4, 0.15, 0.1, 0.05];
        Self::new(
            (0..7)
                .map(|i| {
                    SimDrive::new(
                        NodeId::new(i as u8 + 1).expect("1..=7"),
                        if i < 4 { 87.0 } else { 12.0 },
                        inertia[i],
                        q.get(i).copied().unwrap_or(0.0),
                    )
                })
                .collect(),
        )
    }

    /// Puts the drives' answers on the bus, unless it is cut (or, with
    /// frozen feedback, without the TPDOs).
    fn deliver(&mut self, mut out: Vec<Frame>) {
        if self.cut.load(Ordering::Relaxed) {
            return;
        }
        if self.freeze_feedback.load(Ordering::Relaxed) {
            out.retain(|f| !matches!(service(f.id()), Service::Tpdo(..)));
        }
        self.frames += out.len() as u64;
        self.inbox.extend(out);
    }

    /// Queues `f` as if a node had sent it (a faulty drive's frame).
    pub fn inject(&mut self, f: Frame) {
        self.inbox.push_back(f);
    }

    fn advance(&mut self) {
        let mut out = Vec::new();
        for d in &mut self.drives {
            d.step(SIM_STEP, &mut out);
        }
        self.now += SIM_STEP;
        self.deliver(out);
    }
}

impl Bus for SimBus {
    fn name(&self) -> String {
        "sim-can".into()
    }
    fn now(&self) -> Duration {
        self.now
    }
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        if self.cut.load(Ordering::Relaxed) {
            return Ok(());
        }
        self.frames += 1;
        let mut out = Vec::new();
        for d in &mut self.drives {
            d.on_frame(f, &mut out);
        }
        self.deliver(out);
        Ok(())
    }
    fn recv_until(&mut self, deadline: Duration) -> Result<Option<Frame>, BusError> {
        loop {
            if let Some(f) = self.inbox.pop_front() {
                return Ok(Some(f));
            }
            if self.now >= deadline {
                return Ok(None);
            }
            self.advance();
        }
    }
}
