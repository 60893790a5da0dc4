//! The CANopen master for a chain of CiA 402 joint drives in cyclic
//! synchronous torque mode: boot (NMT reset, boot-up, SDO set-up, NMT
//! start), the controlword walk to operation enabled, then one
//! [`Master::cycle`] per control period (RPDO torque targets, SYNC, TPDO
//! feedback), with heartbeat supervision and EMCY handling throughout.
//! All times are the bus's clock.

use std::time::Duration;

use serde::Serialize;

use crate::bus::{Bus, BusError};
use crate::canopen::{
    self, Emcy, MODE_CST, NmtCommand, NmtState, NodeId, Object, SdoReply, Service, abort_text, od,
    service,
};
use crate::cia402::{State, controlword_toward, cw};
use crate::frame::Frame;
use crate::pdo::{Rpdo1, Tpdo1, Tpdo2, permille, rad_per_count};

/// Settings of a master.
#[derive(Clone, Debug)]
pub struct MasterConfig {
    /// The drives, in joint order.
    pub nodes: Vec<NodeId>,
    /// Control period (SYNC period).
    pub period: Duration,
    /// Heartbeat period the drives are set to produce, ms.
    pub heartbeat_ms: u16,
    /// A drive whose heartbeat is older than this is lost.
    pub heartbeat_timeout: Duration,
    /// Wait for an SDO answer.
    pub sdo_timeout: Duration,
    /// Wait for boot-up and NMT state changes.
    pub boot_timeout: Duration,
    /// Cycles in a row without every drive's two TPDOs before the feedback
    /// counts as frozen (the drives quick-stopped, an error). Longer than
    /// the heartbeat timeout, so that a node that is gone is named as lost.
    pub max_late_cycles: u32,
}

impl MasterConfig {
    /// Nodes `1..=n`, 4 ms cycle (250 Hz: 7 drives' RPDO, two TPDOs and the
    /// SYNC are 22 frames, about 60 % of a 1 Mbit/s bus), 20 ms heartbeats,
    /// lost after 3 missed.
    pub fn chain(n: u8) -> Self {
        Self {
            nodes: (1..=n).filter_map(|i| NodeId::new(i).ok()).collect(),
            period: Duration::from_millis(4),
            heartbeat_ms: 20,
            heartbeat_timeout: Duration::from_millis(70),
            sdo_timeout: Duration::from_millis(200),
            boot_timeout: Duration::from_secs(3),
            // 80 ms at 4 ms: after the 70 ms heartbeat timeout.
            max_late_cycles: 20,
        }
    }
}

/// What the master refuses to go on with.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)]
pub enum MasterError {
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// A drive aborted an SDO transfer.
    #[error("node {node}: SDO {index:#06x}:{sub} aborted: {code:#010x} ({text})")]
    SdoAbort {
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Abort code.
        code: u32,
        text: &'static str,
    },
    /// A drive did not answer in time.
    #[error("node {node}: no {what} within {after:?}")]
    Timeout {
        node: u8,
        /// What was awaited.
        what: String,
        /// How long.
        after: Duration,
    },
    /// A drive's heartbeat stopped.
    #[error("node {node}: heartbeat lost ({age:?} since the last one); all drives quick-stopped")]
    HeartbeatLost {
        node: u8,
        /// Age of its last heartbeat.
        age: Duration,
    },
    /// A drive sent an emergency.
    #[error("{}; all drives quick-stopped", .0.describe())]
    Emergency(Emcy),
    /// Some drive's TPDOs stopped arriving while its heartbeat goes on.
    #[error(
        "node {node}: feedback frozen ({cycles} cycles without its TPDOs); all drives quick-stopped"
    )]
    FeedbackFrozen {
        /// The first drive whose TPDOs are missing.
        node: u8,
        /// Cycles in a row.
        cycles: u32,
    },
    /// A drive reports a fault.
    #[error("node {node}: drive in {state:?}")]
    Fault { node: u8, state: State },
}

/// One drive as the master sees it.
#[derive(Clone, Debug, Serialize)]
pub struct DriveView {
    /// Node id.
    pub node: u8,
    /// Last heartbeat state.
    #[serde(skip)]
    pub nmt: Option<NmtState>,
    /// Bus time of the last heartbeat.
    #[serde(skip)]
    pub last_heartbeat: Option<Duration>,
    /// CiA 402 state from the statusword.
    pub state: State,
    /// Last statusword.
    pub statusword: u16,
    /// Position, rad.
    pub q: f64,
    /// Velocity, rad/s.
    pub dq: f64,
    /// Torque actual, Nm.
    pub tau: f64,
    /// Rated torque (read at boot), Nm.
    pub rated_nm: f64,
    /// Bus time of the last TPDO1.
    #[serde(skip)]
    pub last_tpdo: Option<Duration>,
    /// Emergencies received.
    #[serde(skip)]
    pub emcy: Vec<Emcy>,
    controlword: u16,
    fresh: u8,
}

/// Master counters.
#[derive(Clone, Debug, Default, Serialize)]
pub struct MasterStats {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles in which some drive's TPDOs did not arrive in time.
    pub late_cycles: u64,
    /// Frames sent.
    pub sent: u64,
    /// Frames received.
    pub received: u64,
    /// Frames not understood.
    pub unknown: u64,
    /// TPDOs from a known drive that did not decode (wrong length).
    pub malformed_pdos: u64,
}

/// The CANopen master of the arm's drives: NMT, SYNC, PDO exchange and
/// the heartbeat watch, one cycle at a time.
#[allow(missing_docs)]
pub struct Master<B: Bus> {
    bus: B,
    cfg: MasterConfig,
    /// The drives, in joint order.
    pub drives: Vec<DriveView>,
    pub stats: MasterStats,
    next_cycle: Duration,
    /// Cycles in a row that ended without a complete TPDO set.
    late_in_a_row: u32,
}

impl<B: Bus> Master<B> {
    /// A master on `bus`; nothing is sent until [`Master::boot`].
    pub fn new(bus: B, cfg: MasterConfig) -> Self {
        let drives = cfg
            .nodes
            .iter()
            .map(|n| DriveView {
                node: n.get(),
                nmt: None,
                last_heartbeat: None,
                state: State::NotReadyToSwitchOn,
                statusword: 0,
                q: f64::NAN,
                dq: 0.0,
                tau: 0.0,
                rated_nm: 0.0,
                last_tpdo: None,
                emcy: Vec::new(),
                controlword: 0,
                fresh: 0,
            })
            .collect();
        Self {
            bus,
            cfg,
            drives,
            stats: MasterStats::default(),
            next_cycle: Duration::ZERO,
            late_in_a_row: 0,
        }
    }

    /// The bus, for frames outside the cycle (SDO, tests).
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// The settings it was made with.
    pub fn config(&self) -> &MasterConfig {
        &self.cfg
    }

    fn send(&mut self, f: &Frame) -> Result<(), MasterError> {
        self.stats.sent += 1;
        Ok(self.bus.send(f)?)
    }

    /// Takes in one received frame; an emergency is returned as an error.
    fn absorb(&mut self, f: &Frame) -> Result<Option<SdoReplyFrom>, MasterError> {
        self.stats.received += 1;
        let now = self.bus.now();
        let idx = |n: NodeId, drives: &[DriveView]| drives.iter().position(|d| d.node == n.get());
        match service(f.id()) {
            Service::Heartbeat(n) => {
                if let Some(i) = idx(n, &self.drives) {
                    let d = &mut self.drives[i];
                    d.nmt = f.data().first().and_then(|&b| NmtState::from_byte(b));
                    d.last_heartbeat = Some(now);
                }
            }
            Service::Tpdo(1, n) => match (idx(n, &self.drives), Tpdo1::decode(f)) {
                (Some(i), Ok(p)) => {
                    let d = &mut self.drives[i];
                    d.statusword = p.statusword;
                    d.state = State::from_statusword(p.statusword);
                    d.q = p.position as f64 * rad_per_count();
                    d.last_tpdo = Some(now);
                    d.fresh |= 1;
                }
                (Some(_), Err(_)) => self.stats.malformed_pdos += 1,
                (None, _) => self.stats.unknown += 1,
            },
            Service::Tpdo(2, n) => match (idx(n, &self.drives), Tpdo2::decode(f)) {
                (Some(i), Ok(p)) => {
                    let d = &mut self.drives[i];
                    d.dq = p.velocity as f64 * rad_per_count();
                    d.tau = p.torque as f64 / 1000.0 * d.rated_nm;
                    d.fresh |= 2;
                }
                (Some(_), Err(_)) => self.stats.malformed_pdos += 1,
                (None, _) => self.stats.unknown += 1,
            },
            Service::Emcy(n) => {
                if let (Some(i), Ok(e)) = (idx(n, &self.drives), Emcy::decode(n, f)) {
                    self.drives[i].emcy.push(e);
                    if e.code != 0 {
                        self.quick_stop_all()?;
                        return Err(MasterError::Emergency(e));
                    }
                }
            }
            Service::SdoTx(n) => {
                if let Ok(r) = canopen::sdo_reply(f) {
                    return Ok(Some(SdoReplyFrom(n, r)));
                }
                self.stats.unknown += 1;
            }
            _ => self.stats.unknown += 1,
        }
        Ok(None)
    }

    /// Receives until `deadline`, handling everything; stops early at an
    /// SDO answer from `want` (returned).
    fn pump(
        &mut self,
        deadline: Duration,
        want: Option<NodeId>,
    ) -> Result<Option<SdoReply>, MasterError> {
        while let Some(f) = self.bus.recv_until(deadline)? {
            if let Some(SdoReplyFrom(n, r)) = self.absorb(&f)?
                && Some(n) == want
            {
                return Ok(Some(r));
            }
        }
        Ok(None)
    }

    fn sdo(&mut self, n: NodeId, req: Frame, o: Object) -> Result<SdoReply, MasterError> {
        self.send(&req)?;
        let deadline = self.bus.now() + self.cfg.sdo_timeout;
        match self.pump(deadline, Some(n))? {
            Some(SdoReply::Abort(ao, code)) => Err(MasterError::SdoAbort {
                node: n.get(),
                index: ao.index,
                sub: ao.sub,
                code,
                text: abort_text(code),
            }),
            Some(r) => Ok(r),
            None => Err(MasterError::Timeout {
                node: n.get(),
                what: format!("SDO answer for {:#06x}:{}", o.index, o.sub),
                after: self.cfg.sdo_timeout,
            }),
        }
    }

    /// Writes an object with an expedited SDO download.
    pub fn sdo_write(&mut self, n: NodeId, o: Object, data: &[u8]) -> Result<(), MasterError> {
        self.sdo(n, canopen::sdo_write(n, o, data), o).map(|_| ())
    }

    /// Reads an object (up to 4 bytes, little endian, zero-padded).
    pub fn sdo_read(&mut self, n: NodeId, o: Object) -> Result<u32, MasterError> {
        match self.sdo(n, canopen::sdo_read(n, o), o)? {
            SdoReply::Read(_, d, _) => Ok(u32::from_le_bytes(d)),
            _ => Err(MasterError::Timeout {
                node: n.get(),
                what: format!("upload answer for {:#06x}:{}", o.index, o.sub),
                after: self.cfg.sdo_timeout,
            }),
        }
    }

    fn wait_nmt(&mut self, want: NmtState, what: &str) -> Result<(), MasterError> {
        let deadline = self.bus.now() + self.cfg.boot_timeout;
        loop {
            if let Some(d) = self.drives.iter().find(|d| d.nmt != Some(want)) {
                if self.bus.now() >= deadline {
                    return Err(MasterError::Timeout {
                        node: d.node,
                        what: what.to_string(),
                        after: self.cfg.boot_timeout,
                    });
                }
            } else {
                return Ok(());
            }
            let step = self.bus.now() + Duration::from_millis(5);
            self.pump(step.min(deadline), None)?;
        }
    }

    /// Resets communication, waits for every boot-up, sets each drive up over
    /// SDO (heartbeat, cycle period, quick stop on communication loss, CST
    /// mode, read back the mode and the rated torque) and starts them.
    pub fn boot(&mut self) -> Result<(), MasterError> {
        for d in &mut self.drives {
            d.nmt = None;
            d.last_heartbeat = None;
            d.emcy.clear();
        }
        self.send(&canopen::nmt(NmtCommand::ResetCommunication, None))?;
        self.wait_nmt(NmtState::BootUp, "boot-up message")?;
        let nodes = self.cfg.nodes.clone();
        for (i, &n) in nodes.iter().enumerate() {
            self.sdo_write(
                n,
                od::HEARTBEAT_PRODUCER,
                &self.cfg.heartbeat_ms.to_le_bytes(),
            )?;
            let us = self.cfg.period.as_micros() as u32;
            self.sdo_write(n, od::CYCLE_PERIOD, &us.to_le_bytes())?;
            self.sdo_write(n, od::ABORT_CONNECTION, &3i16.to_le_bytes())?;
            self.sdo_write(n, od::MODES_OF_OPERATION, &[MODE_CST as u8])?;
            let mode = self.sdo_read(n, od::MODES_DISPLAY)? as u8 as i8;
            if mode != MODE_CST {
                return Err(MasterError::Timeout {
                    node: n.get(),
                    what: format!("cyclic synchronous torque mode (mode display says {mode})"),
                    after: self.cfg.sdo_timeout,
                });
            }
            self.drives[i].rated_nm = self.sdo_read(n, od::RATED_TORQUE)? as f64 / 1000.0;
        }
        self.send(&canopen::nmt(NmtCommand::Start, None))?;
        self.wait_nmt(NmtState::Operational, "heartbeat in operational")?;
        self.next_cycle = self.bus.now();
        Ok(())
    }

    /// Sends quick stop to every drive (best effort).
    pub fn quick_stop_all(&mut self) -> Result<(), MasterError> {
        for i in 0..self.drives.len() {
            let n = self.cfg.nodes[i];
            let r = Rpdo1 {
                controlword: cw::QUICK_STOP,
                target_torque: 0,
            };
            self.drives[i].controlword = cw::QUICK_STOP;
            self.send(&r.encode(n))?;
        }
        self.send(&canopen::sync())
    }

    fn supervise(&mut self) -> Result<(), MasterError> {
        let now = self.bus.now();
        for d in &self.drives {
            let age = d
                .last_heartbeat
                .map_or(Duration::MAX, |t| now.saturating_sub(t));
            if age > self.cfg.heartbeat_timeout {
                let node = d.node;
                let age = if age == Duration::MAX { now } else { age };
                self.quick_stop_all()?;
                return Err(MasterError::HeartbeatLost { node, age });
            }
        }
        Ok(())
    }

    /// One control period: RPDOs (controlword toward `enable`, torques in
    /// Nm, sent only to drives in operation enabled), SYNC, then the TPDOs
    /// until the period ends. `reset_faults` lets the walk reset a fault.
    pub fn cycle(
        &mut self,
        torques: &[f64],
        enable: bool,
        reset_faults: bool,
    ) -> Result<(), MasterError> {
        self.supervise()?;
        let start = self.next_cycle.max(self.bus.now());
        for i in 0..self.drives.len() {
            let n = self.cfg.nodes[i];
            let d = &mut self.drives[i];
            let w = controlword_toward(d.state, enable, reset_faults, d.controlword);
            let tau = if d.state == State::OperationEnabled && enable {
                torques.get(i).copied().unwrap_or(0.0)
            } else {
                0.0
            };
            d.controlword = w;
            d.fresh = 0;
            let r = Rpdo1 {
                controlword: w,
                target_torque: permille(tau, d.rated_nm),
            };
            self.send(&r.encode(n))?;
        }
        self.send(&canopen::sync())?;
        let end = start + self.cfg.period;
        self.pump(end, None)?;
        self.next_cycle = end;
        self.stats.cycles += 1;
        match self.drives.iter().find(|d| d.fresh != 3) {
            None => self.late_in_a_row = 0,
            Some(d) => {
                let node = d.node;
                self.stats.late_cycles += 1;
                self.late_in_a_row = self.late_in_a_row.saturating_add(1);
                // Only once the drives run: before that no TPDO is due.
                let running = self.drives.iter().any(|d| d.last_tpdo.is_some());
                if running && self.late_in_a_row > self.cfg.max_late_cycles {
                    self.quick_stop_all()?;
                    return Err(MasterError::FeedbackFrozen {
                        node,
                        cycles: self.late_in_a_row,
                    });
                }
            }
        }
        Ok(())
    }

    /// Whether the last cycle received every drive's two TPDOs (fresh
    /// feedback for the law; otherwise the feedback is the last one again).
    pub fn feedback_complete(&self) -> bool {
        self.late_in_a_row == 0
    }

    /// Cycles (zero torque) until every drive is in operation enabled.
    pub fn enable(&mut self, timeout: Duration) -> Result<(), MasterError> {
        let deadline = self.bus.now() + timeout;
        let zeros = vec![0.0; self.drives.len()];
        while self
            .drives
            .iter()
            .any(|d| d.state != State::OperationEnabled)
        {
            if self.bus.now() >= deadline {
                let d = self
                    .drives
                    .iter()
                    .find(|d| d.state != State::OperationEnabled)
                    .expect("one is not enabled");
                return Err(MasterError::Fault {
                    node: d.node,
                    state: d.state,
                });
            }
            self.cycle(&zeros, true, true)?;
        }
        Ok(())
    }

    /// Cycles with the drives walked down to switch-on disabled.
    pub fn disable(&mut self) -> Result<(), MasterError> {
        let zeros = vec![0.0; self.drives.len()];
        for _ in 0..3 {
            self.cycle(&zeros, false, false)?;
        }
        Ok(())
    }
}

struct SdoReplyFrom(NodeId, SdoReply);
