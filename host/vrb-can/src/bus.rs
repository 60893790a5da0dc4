//! Where frames go: one [`Bus`] trait with the bus's own clock (so the
//! master's timeouts hold the same in real time, in simulated time and in a
//! replayed log), implemented by a Linux SocketCAN interface
//! ([`SocketBus`]), a recording wrapper writing candump logs
//! ([`Recorder`]) and a replay of a recorded drive ([`ReplayBus`]).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::candump::Entry;
use crate::canopen::{Service, service};
use crate::frame::Frame;

/// Bus trouble.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)]
pub enum BusError {
    /// The interface could not be opened.
    #[error(
        "CAN interface {iface}: {err} (is it up? `ip link set {iface} up type can bitrate 1000000`)"
    )]
    Open {
        /// Interface name.
        iface: String,
        err: std::io::Error,
    },
    /// Reading or writing failed.
    #[error("CAN interface {iface}: {err}")]
    Io {
        /// Interface name.
        iface: String,
        err: std::io::Error,
    },
}

/// A CAN bus as the master sees it.
pub trait Bus: Send {
    /// For messages.
    fn name(&self) -> String;
    /// The bus's clock (monotonic, from an arbitrary origin).
    fn now(&self) -> Duration;
    /// Sends one frame.
    fn send(&mut self, f: &Frame) -> Result<(), BusError>;
    /// The next frame received before `deadline` (bus clock); `None` once
    /// the deadline has passed.
    fn recv_until(&mut self, deadline: Duration) -> Result<Option<Frame>, BusError>;
}

/// A SocketCAN interface (`can0`, `vcan0`). Only 11-bit data frames are
/// passed up; remote, error and extended frames are skipped.
pub struct SocketBus {
    iface: String,
    sock: socketcan::CanSocket,
    t0: Instant,
}

impl SocketBus {
    /// Opens `iface`.
    pub fn open(iface: &str) -> Result<Self, BusError> {
        use socketcan::Socket;
        let sock = socketcan::CanSocket::open(iface).map_err(|err| BusError::Open {
            iface: iface.to_string(),
            err,
        })?;
        Ok(Self {
            iface: iface.to_string(),
            sock,
            t0: Instant::now(),
        })
    }

    fn io(&self, err: std::io::Error) -> BusError {
        BusError::Io {
            iface: self.iface.clone(),
            err,
        }
    }
}

impl Bus for SocketBus {
    fn name(&self) -> String {
        format!("can:{}", self.iface)
    }

    fn now(&self) -> Duration {
        self.t0.elapsed()
    }

    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        use socketcan::{EmbeddedFrame, Socket, StandardId};
        let id = StandardId::new(f.id()).ok_or_else(|| {
            self.io(std::io::Error::other(format!(
                "id {:#x} is not 11-bit",
                f.id()
            )))
        })?;
        let frame = socketcan::CanFrame::new(id, f.data())
            .ok_or_else(|| self.io(std::io::Error::other("more than 8 bytes")))?;
        self.sock.write_frame_insist(&frame).map_err(|e| self.io(e))
    }

    fn recv_until(&mut self, deadline: Duration) -> Result<Option<Frame>, BusError> {
        use socketcan::{EmbeddedFrame, Id, Socket};
        loop {
            let left = deadline.saturating_sub(self.now());
            if left.is_zero() {
                return Ok(None);
            }
            match self.sock.read_frame_timeout(left) {
                Ok(socketcan::CanFrame::Data(d)) => {
                    if let Id::Standard(id) = d.id()
                        && let Ok(f) = Frame::new(id.as_raw(), d.data())
                    {
                        return Ok(Some(f));
                    }
                }
                Ok(_) => {}
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(None);
                }
                Err(e) => return Err(self.io(e)),
            }
        }
    }
}

/// Any bus, with every frame sent and received appended to a candump log
/// (timestamps: the bus clock plus `epoch_s`).
pub struct Recorder<B: Bus> {
    inner: B,
    iface: String,
    epoch_s: f64,
    /// The log so far.
    pub entries: Vec<Entry>,
}

impl<B: Bus> Recorder<B> {
    /// Records `inner` as interface `iface`, timestamps offset by `epoch_s`.
    pub fn new(inner: B, iface: &str, epoch_s: f64) -> Self {
        Self {
            inner,
            iface: iface.to_string(),
            epoch_s,
            entries: Vec::new(),
        }
    }

    /// The wrapped bus.
    pub fn inner_mut(&mut self) -> &mut B {
        &mut self.inner
    }

    fn log(&mut self, f: &Frame) {
        self.entries.push(Entry {
            t: self.epoch_s + self.inner.now().as_secs_f64(),
            iface: self.iface.clone(),
            frame: *f,
        });
    }
}

impl<B: Bus> Bus for Recorder<B> {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn now(&self) -> Duration {
        self.inner.now()
    }
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        self.inner.send(f)?;
        self.log(f);
        Ok(())
    }
    fn recv_until(&mut self, deadline: Duration) -> Result<Option<Frame>, BusError> {
        let r = self.inner.recv_until(deadline)?;
        if let Some(f) = &r {
            self.log(f);
        }
        Ok(r)
    }
}

/// Whether a frame comes from the master (NMT, SYNC, RPDO, SDO requests).
pub fn from_master(f: &Frame) -> bool {
    matches!(
        service(f.id()),
        Service::Nmt | Service::Sync | Service::Rpdo(..) | Service::SdoRx(_)
    )
}

/// Plays a recorded bus back to a master: the drives' frames come in their
/// recorded order and timing, each only after the master has sent as many
/// frames as preceded it in the recording (so a master that stops talking
/// stops the replay, as real drives would stop answering). What the master
/// sends is compared with what was recorded.
pub struct ReplayBus {
    log: VecDeque<(Duration, Frame)>,
    master_ahead: usize,
    now: Duration,
    /// Master frames that differed from the recording: (index, recorded, sent).
    pub mismatches: Vec<(usize, Frame, Frame)>,
    recorded_master: VecDeque<Frame>,
    sent: usize,
}

impl ReplayBus {
    /// A replay of `entries` (a candump log), its clock starting at the first entry.
    pub fn new(entries: &[Entry]) -> Self {
        let t0 = entries.first().map_or(0.0, |e| e.t);
        Self {
            log: entries
                .iter()
                .map(|e| (Duration::from_secs_f64((e.t - t0).max(0.0)), e.frame))
                .collect(),
            master_ahead: 0,
            now: Duration::ZERO,
            mismatches: Vec::new(),
            recorded_master: entries
                .iter()
                .filter(|e| from_master(&e.frame))
                .map(|e| e.frame)
                .collect(),
            sent: 0,
        }
    }

    /// Recorded frames not yet played.
    pub fn remaining(&self) -> usize {
        self.log.len()
    }
}

impl Bus for ReplayBus {
    fn name(&self) -> String {
        "replay".into()
    }
    fn now(&self) -> Duration {
        self.now
    }
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        if let Some(want) = self.recorded_master.pop_front()
            && want != *f
        {
            self.mismatches.push((self.sent, want, *f));
        }
        self.sent += 1;
        self.master_ahead += 1;
        Ok(())
    }
    fn recv_until(&mut self, deadline: Duration) -> Result<Option<Frame>, BusError> {
        // Master frames in the log are matched by the master's sends.
        while let Some((_, f)) = self.log.front() {
            if !from_master(f) || self.master_ahead == 0 {
                break;
            }
            self.master_ahead -= 1;
            self.log.pop_front();
        }
        match self.log.front() {
            Some(&(t, f)) if !from_master(&f) && t <= deadline => {
                self.log.pop_front();
                self.now = self.now.max(t);
                Ok(Some(f))
            }
            _ => {
                self.now = self.now.max(deadline);
                Ok(None)
            }
        }
    }
}
