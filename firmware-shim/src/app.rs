//! The firmware's behaviour, independent of interrupts and registers: the
//! control side ([`Control`], run once per tick) and the inference side
//! ([`Inference`], run from the main loop), each answering over a [`Tx`].

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use vrb_core::control::{
    ArmState, CartesianGains, CommandError, Config, Controller, JointGains, Mode, Output,
};
use vrb_core::kin::{JointVec, panda};
use vrb_core::model::{Model, RawOutputs};
use vrb_core::nn::Isa;
use vrb_core::plant::Plant;
use vrb_core::traj::{TrajError, Waypoint};
use vrb_core::wire::{
    self, CtrlMsg, CycleStats, Decoder, ErrorCode, HoldMode, HostMsg, MAX_FRAME, StateReport,
};

/// Where encoded frames go.
pub trait Tx {
    /// Sends one whole frame.
    fn send(&mut self, bytes: &[u8]);
    /// Sends a frame that the next one of its kind replaces (a periodic
    /// state report): a buffered sender drops these first, keeping room
    /// for replies and torques and the reports fresh.
    fn send_periodic(&mut self, bytes: &[u8]) {
        self.send(bytes);
    }
}

/// Encodes and sends `msg`; a message too large for a frame is a bug in this
/// firmware, not in the input, and is dropped.
pub fn send(tx: &mut dyn Tx, seq: u16, msg: &CtrlMsg) {
    let mut buf = [0u8; MAX_FRAME];
    if let Ok(n) = wire::encode(seq, msg, &mut buf) {
        match msg {
            CtrlMsg::State(_) => tx.send_periodic(&buf[..n]),
            _ => tx.send(&buf[..n]),
        }
    }
}

/// Bytes [`TxBuffer`] holds: about 13 state reports, or 50 torque
/// answers; at 921,600 baud 22 ms of output.
pub const TX_BYTES: usize = 2048;

/// Outgoing bytes waiting for the UART. Senders (the control cycle, the
/// main loop) put whole frames in without waiting; a frame that does not
/// fit is dropped and counted, never sent in part. [`TxBuffer::drain`]
/// hands bytes to the UART as fast as it takes them, without waiting.
pub struct TxBuffer {
    q: heapless::Deque<u8, TX_BYTES>,
    dropped: u32,
}

impl Default for TxBuffer {
    fn default() -> Self {
        Self::new()
    }
}

impl TxBuffer {
    /// An empty buffer.
    pub const fn new() -> Self {
        Self {
            q: heapless::Deque::new(),
            dropped: 0,
        }
    }

    /// Frames dropped for want of room.
    pub fn dropped(&self) -> u32 {
        self.dropped
    }

    /// Bytes waiting.
    pub fn len(&self) -> usize {
        self.q.len()
    }

    /// Whether nothing waits.
    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }

    /// Moves waiting bytes to `write` while it accepts them (it returns
    /// false when the transmitter is full); at most [`TX_BYTES`] per call.
    pub fn drain(&mut self, mut write: impl FnMut(u8) -> bool) {
        while let Some(&b) = self.q.front() {
            if !write(b) {
                return;
            }
            self.q.pop_front();
        }
    }
}

impl TxBuffer {
    fn push(&mut self, bytes: &[u8], keep_free: usize) {
        if TX_BYTES - self.q.len() < bytes.len() + keep_free {
            self.dropped = self.dropped.saturating_add(1);
            return;
        }
        for &b in bytes {
            // Cannot fail: the room was checked above.
            let _ = self.q.push_back(b);
        }
    }
}

/// Most bytes a periodic frame may find waiting: a state report is sent
/// only into a nearly empty buffer, so reports reach the host fresh (a
/// backlog of them on a slow UART is old news) and replies keep the room.
const PERIODIC_BACKLOG: usize = 256;

impl Tx for TxBuffer {
    fn send(&mut self, bytes: &[u8]) {
        self.push(bytes, 0);
    }

    fn send_periodic(&mut self, bytes: &[u8]) {
        self.push(bytes, TX_BYTES.saturating_sub(PERIODIC_BACKLOG));
    }
}

/// The frame a panic handler sends before it halts: zero torque, safe
/// stop, [`Faults::PANIC`], answering no particular state (stamp 0).
/// Returns its length in `buf`.
pub fn panic_frame(buf: &mut [u8; MAX_FRAME]) -> usize {
    let msg = CtrlMsg::Torques {
        stamp: 0,
        tau: [0.0; 8],
        mode: Mode::SafeStop,
        faults: vrb_core::control::Faults(vrb_core::control::Faults::PANIC),
    };
    wire::encode(0, &msg, buf).unwrap_or(0)
}

/// The Panda's ready pose (inside every joint's limits).
pub use vrb_core::kin::panda_ready as ready_pose;

fn arr(v: &JointVec) -> [f32; 8] {
    let mut a = [0.0; 8];
    a.copy_from_slice(v.as_slice());
    a
}

fn error_code(e: CommandError) -> ErrorCode {
    match e {
        CommandError::BadGains => ErrorCode::BadGains,
        CommandError::SafeStopped => ErrorCode::SafeStopped,
        CommandError::BadWatchdog => ErrorCode::BadWatchdog,
        CommandError::EStopLatched => ErrorCode::EStopLatched,
        CommandError::Traj(TrajError::OutOfWorkspace) => ErrorCode::OutOfWorkspace,
        CommandError::Traj(TrajError::QueueFull) => ErrorCode::QueueFull,
        CommandError::Traj(TrajError::NonFinite) => ErrorCode::NonFinite,
        CommandError::Traj(TrajError::TooLong) => ErrorCode::TooLong,
        CommandError::Traj(TrajError::OutOfLimits(j)) => ErrorCode::OutOfLimits(j as u8),
    }
}

/// The control side: controller, the arm it drives, state reporting.
pub struct Control {
    /// The impedance controller (Panda chain, 1 kHz).
    pub ctrl: Controller,
    /// The built-in simulated arm, used until an external state arrives.
    pub plant: Plant,
    external: Option<ArmState>,
    external_mode: bool,
    /// A state arrived that the law has not answered yet.
    external_fresh: bool,
    /// Ticks since the last external state.
    silent_ticks: u32,
    /// Control cycles run.
    pub tick: u32,
    state_every: u16,
    gripper_width: f32,
    /// Cycle timing (filled by whoever times the cycles).
    pub stats: CycleStats,
    /// Frames the decoder dropped (mirrored in state reports).
    pub bad_frames: u32,
    /// The last cycle's output.
    pub last: Option<Output>,
    seq: u16,
    decoder: Decoder,
}

impl Default for Control {
    fn default() -> Self {
        Self::new()
    }
}

impl Control {
    /// A Panda controller, its simulated arm at the ready pose, state every 20 cycles.
    pub fn new() -> Self {
        Self {
            ctrl: Controller::new(panda(), Config::panda()),
            plant: Plant::panda_like(ready_pose()),
            external: None,
            external_mode: false,
            external_fresh: false,
            silent_ticks: 0,
            tick: 0,
            state_every: 20,
            gripper_width: 0.08,
            stats: CycleStats::default(),
            bad_frames: 0,
            last: None,
            seq: 0,
            decoder: Decoder::new(),
        }
    }

    fn next_seq(&mut self) -> u16 {
        self.seq = self.seq.wrapping_add(1);
        self.seq
    }

    /// One control tick: state in, law, torques out (to the simulated arm,
    /// or back over the wire to an external one), and a state report when due.
    ///
    /// With an external arm the law runs once per received state, in lock
    /// step (the arm's state paces the loop, as libfranka's does; an
    /// emulator or a slow link then slows the loop instead of feeding the law
    /// repeated states); ticks without a new state only count silence, and
    /// silence longer than the watchdog time latches a watchdog safe stop.
    pub fn cycle(&mut self, tx: &mut dyn Tx) -> Output {
        let s = if self.external_mode {
            match self.external {
                Some(s) if self.external_fresh => {
                    self.external_fresh = false;
                    self.silent_ticks = 0;
                    s
                }
                last => return self.silent_tick(last, tx),
            }
        } else {
            self.plant.state(self.tick)
        };
        let out = self.ctrl.step(&s);
        if self.external_mode {
            let seq = self.next_seq();
            let msg = CtrlMsg::Torques {
                stamp: s.stamp,
                tau: arr(&out.tau),
                mode: out.mode,
                faults: out.faults,
            };
            send(tx, seq, &msg);
        } else {
            self.plant.apply(&out.tau, self.ctrl.config().dt);
        }
        self.tick = self.tick.wrapping_add(1);
        self.last = Some(out);
        if self.state_every > 0 && self.tick.is_multiple_of(self.state_every as u32) {
            let seq = self.next_seq();
            send(tx, seq, &CtrlMsg::State(self.report(&s, &out)));
        }
        out
    }

    /// A tick without a new external state: count it, trip the watchdog
    /// when the silence is too long, keep reporting.
    fn silent_tick(&mut self, last: Option<ArmState>, tx: &mut dyn Tx) -> Output {
        self.silent_ticks = self.silent_ticks.saturating_add(1);
        let w = self.ctrl.config().watchdog_cycles;
        if w > 0 && self.silent_ticks > w && self.ctrl.mode() != Mode::SafeStop {
            self.ctrl.trip_watchdog();
        }
        self.tick = self.tick.wrapping_add(1);
        let out = Output {
            tau: JointVec::zeros(),
            mode: self.ctrl.mode(),
            faults: self.ctrl.faults(),
            tool: self
                .last
                .map_or(vrb_core::kin::Pose::identity(), |o| o.tool),
        };
        if let Some(s) = last
            && self.state_every > 0
            && self.tick.is_multiple_of(self.state_every as u32)
        {
            let seq = self.next_seq();
            send(tx, seq, &CtrlMsg::State(self.report(&s, &out)));
        }
        out
    }

    /// The state report for a cycle.
    pub fn report(&self, s: &ArmState, out: &Output) -> StateReport {
        let t = out.tool.translation.vector;
        let r = out.tool.rotation.into_inner();
        StateReport {
            tick: self.tick,
            q: arr(&s.q),
            dq: arr(&s.dq),
            tau: arr(&out.tau),
            tool_position: [t.x, t.y, t.z],
            tool_quaternion_wxyz: [r.w, r.i, r.j, r.k],
            mode: out.mode,
            faults: out.faults,
            queue_depth: self.ctrl.queue_depth().min(255) as u8,
            gripper_width: self.gripper_width,
            cycle: self.stats,
            bad_frames: self.bad_frames,
        }
    }

    /// The gain and waypoint messages (the others are [`Control::apply`]'s).
    fn motion(&mut self, msg: &HostMsg) -> Result<(), ErrorCode> {
        match msg {
            HostMsg::SetJointGains { k, d } => self
                .ctrl
                .set_joint_gains(JointGains {
                    k: JointVec::from(*k),
                    d: JointVec::from(*d),
                })
                .map_err(error_code),
            HostMsg::SetCartesianGains {
                translational,
                rotational,
                nullspace,
            } => self
                .ctrl
                .set_cartesian_gains(CartesianGains {
                    translational: *translational,
                    rotational: *rotational,
                    nullspace: *nullspace,
                })
                .map_err(error_code),
            HostMsg::PushJoint { q, min_duration } => self
                .ctrl
                .push(Waypoint::Joint {
                    q: JointVec::from(*q),
                    min_duration: *min_duration,
                })
                .map_err(error_code),
            HostMsg::PushCartesian {
                position,
                quaternion_wxyz,
                min_duration,
            } => match vrb_core::kin::pose_from_wxyz(position, quaternion_wxyz) {
                Some(pose) => self
                    .ctrl
                    .push(Waypoint::Cartesian {
                        pose,
                        min_duration: *min_duration,
                    })
                    .map_err(error_code),
                None => Err(ErrorCode::NonFinite),
            },
            _ => Ok(()),
        }
    }

    /// Applies a control message and acknowledges it (or says why not).
    /// Image and inference messages belong to [`Inference`] and are ignored here.
    pub fn apply(&mut self, seq: u16, msg: &HostMsg, tx: &mut dyn Tx) {
        let r: Result<(), ErrorCode> = match msg {
            HostMsg::Heartbeat => {
                self.ctrl.heartbeat();
                Ok(())
            }
            HostMsg::SetHoldMode(m) => {
                self.ctrl.set_hold_mode(match m {
                    HoldMode::Joint => Mode::Joint,
                    HoldMode::Cartesian => Mode::Cartesian,
                });
                Ok(())
            }
            HostMsg::SetJointGains { .. }
            | HostMsg::SetCartesianGains { .. }
            | HostMsg::PushJoint { .. }
            | HostMsg::PushCartesian { .. } => self.motion(msg),
            HostMsg::Gripper { width, force } => {
                if width.is_finite() && force.is_finite() && *width >= 0.0 && *force >= 0.0 {
                    self.gripper_width = width.min(0.08);
                    Ok(())
                } else {
                    Err(ErrorCode::NonFinite)
                }
            }
            HostMsg::Start => self.ctrl.start().map_err(error_code),
            HostMsg::ResetEStop => {
                self.ctrl.reset_estop();
                Ok(())
            }
            HostMsg::Stop => {
                self.ctrl.stop();
                Ok(())
            }
            HostMsg::EStop => {
                self.ctrl.estop();
                Ok(())
            }
            HostMsg::ArmState {
                q,
                dq,
                coriolis,
                stamp,
            } => {
                self.external_mode = true;
                self.external_fresh = true;
                self.ctrl.heartbeat();
                self.external = Some(ArmState {
                    q: JointVec::from(*q),
                    dq: JointVec::from(*dq),
                    coriolis: JointVec::from(*coriolis),
                    stamp: *stamp,
                });
                // Torques answer it; no separate acknowledgement at 1 kHz.
                return;
            }
            HostMsg::SetWatchdog { timeout_ms } => self
                .ctrl
                .set_watchdog(f32::from(*timeout_ms) * 1e-3)
                .map_err(error_code),
            HostMsg::SetStateRate { every_cycles } => {
                self.state_every = *every_cycles;
                Ok(())
            }
            HostMsg::ImageChunk { .. } | HostMsg::Infer => return,
        };
        let reply = match r {
            Ok(()) => CtrlMsg::Ack { seq },
            Err(code) => CtrlMsg::Error { seq, code },
        };
        let s = self.next_seq();
        send(tx, s, &reply);
    }

    /// The next outgoing sequence number (for frames the caller sends).
    pub fn seq(&mut self) -> u16 {
        self.next_seq()
    }
}

/// Arena for the `tiny` network (it needs 85,504 bytes; 96 KiB leaves room), 16-byte aligned.
#[repr(C, align(16))]
pub struct Arena(pub [u8; ARENA_BYTES]);
/// Bytes of [`Arena`].
pub const ARENA_BYTES: usize = 96 * 1024;
/// Largest input crop the firmware accepts (96 x 96 RGB for `tiny`).
pub const IMAGE_BYTES: usize = 96 * 96 * 3;

/// The crop buffer, shared between the receive path (which writes chunks,
/// inside a critical section) and the main loop (which reads it during an
/// inference). `busy` hands it over: chunks are refused while it is set.
pub struct ImageSlot {
    busy: AtomicBool,
    requested: AtomicBool,
    seq: AtomicU32,
    buf: UnsafeCell<[u8; IMAGE_BYTES]>,
}

// SAFETY: single core. Writes happen only with `busy` clear and inside a
// critical section; the reader sets `busy` before reading, so no write can
// start after that, and a write in progress cannot be preempted by the reader.
unsafe impl Sync for ImageSlot {}

impl Default for ImageSlot {
    fn default() -> Self {
        Self::new()
    }
}

impl ImageSlot {
    /// An empty slot.
    pub const fn new() -> Self {
        Self {
            busy: AtomicBool::new(false),
            requested: AtomicBool::new(false),
            seq: AtomicU32::new(0),
            buf: UnsafeCell::new([0; IMAGE_BYTES]),
        }
    }

    /// Copies a chunk in at `offset` (below `limit`); refused while an inference reads the crop.
    pub fn write(&self, offset: usize, data: &[u8], limit: usize) -> Result<(), ErrorCode> {
        if self.busy.load(Ordering::Acquire) || self.requested.load(Ordering::Acquire) {
            return Err(ErrorCode::Busy);
        }
        let end = offset
            .checked_add(data.len())
            .ok_or(ErrorCode::ImageBounds)?;
        if end > limit.min(IMAGE_BYTES) {
            return Err(ErrorCode::ImageBounds);
        }
        // SAFETY: see the `Sync` impl: no reader while `busy` is clear.
        unsafe { (&mut *self.buf.get())[offset..end].copy_from_slice(data) };
        Ok(())
    }

    /// Asks the main loop to run the model on the crop (answering `seq`).
    pub fn request(&self, seq: u16) -> Result<(), ErrorCode> {
        if self.busy.load(Ordering::Acquire) || self.requested.load(Ordering::Acquire) {
            return Err(ErrorCode::Busy);
        }
        self.seq.store(seq as u32, Ordering::Release);
        self.requested.store(true, Ordering::Release);
        Ok(())
    }

    /// For the main loop: if an inference was requested, marks the crop busy
    /// and runs `f` on the request's sequence number and the crop.
    pub fn serve<R>(&self, f: impl FnOnce(u16, &[u8; IMAGE_BYTES]) -> R) -> Option<R> {
        if !self.requested.load(Ordering::Acquire) {
            return None;
        }
        self.busy.store(true, Ordering::Release);
        self.requested.store(false, Ordering::Release);
        let seq = self.seq.load(Ordering::Acquire) as u16;
        // SAFETY: `busy` is set, so no writer touches the buffer until it is cleared.
        let r = f(seq, unsafe { &*self.buf.get() });
        self.busy.store(false, Ordering::Release);
        Some(r)
    }
}

/// The model in flash and its arena (main loop only).
pub struct Inference {
    model: Option<&'static Model<'static>>,
    arena: &'static mut Arena,
}

impl Inference {
    /// Loads `blob` into `slot` in place (a `static`: the graph's tables
    /// stay off the stack); a bad or missing blob leaves inference refusing
    /// with `Model`.
    pub fn new(
        blob: &'static [u8],
        slot: &'static mut Model<'static>,
        arena: &'static mut Arena,
    ) -> Self {
        let model = match slot.load_into(blob) {
            Ok(()) => Some(&*slot),
            Err(_) => None,
        };
        Self { model, arena }
    }

    /// The loaded model, if the blob was valid.
    pub fn model(&self) -> Option<&Model<'static>> {
        self.model
    }

    /// Bytes of the model's input crop (0 without a model).
    pub fn crop_bytes(&self) -> usize {
        self.model
            .map(|m| {
                let (w, h) = m.input_size();
                w * h * 3
            })
            .unwrap_or(0)
    }

    /// Runs the model on `image` with the DSP path (when compiled in).
    pub fn run(&mut self, image: &[u8]) -> Result<RawOutputs, ErrorCode> {
        let n = self.crop_bytes();
        let model = self.model.ok_or(ErrorCode::Model)?;
        let image = image.get(..n).ok_or(ErrorCode::Model)?;
        let isa = if Isa::Dsp.available() {
            Isa::Dsp
        } else {
            Isa::Scalar
        };
        model
            .run(isa, image, &mut self.arena.0)
            .map_err(|_| ErrorCode::Model)
    }

    /// The reply to an inference request.
    pub fn reply(&mut self, seq: u16, image: &[u8], now_us: &dyn Fn() -> u64) -> CtrlMsg {
        let t0 = now_us();
        match self.run(image) {
            Ok(o) => CtrlMsg::Affordance {
                contacts: o.contacts,
                waypoints: o.waypoints,
                waypoint_scale: o.waypoint_scale,
                waypoint_zero_point: o.waypoint_zero_point,
                elapsed_us: now_us().saturating_sub(t0).min(u32::MAX as u64) as u32,
            },
            Err(code) => CtrlMsg::Error { seq, code },
        }
    }
}

/// Where received bytes come from.
pub trait Rx {
    /// The next byte, if one is waiting.
    fn read(&mut self) -> Option<u8>;
}

impl Rx for &[u8] {
    fn read(&mut self) -> Option<u8> {
        let (&b, rest) = self.split_first()?;
        *self = rest;
        Some(b)
    }
}

impl Control {
    /// Decodes waiting bytes (at most `budget`, so a flood cannot stall a
    /// cycle) and handles each frame: control messages here, image chunks
    /// into `image`, inference requests handed to the main loop through
    /// `image`. `crop_bytes` bounds chunks.
    pub fn poll(
        &mut self,
        rx: &mut dyn Rx,
        tx: &mut dyn Tx,
        image: &ImageSlot,
        crop_bytes: usize,
        budget: usize,
    ) {
        for _ in 0..budget {
            let Some(b) = rx.read() else { return };
            let Some(frame) = self.decoder.feed::<HostMsg>(b) else {
                continue;
            };
            self.bad_frames = self.decoder.stats().dropped();
            let Ok(env) = frame else { continue };
            let r = match &env.msg {
                HostMsg::ImageChunk { offset, data } => {
                    image.write(*offset as usize, data, crop_bytes)
                }
                HostMsg::Infer => match image.request(env.seq) {
                    // The result answers it.
                    Ok(()) => continue,
                    Err(e) => Err(e),
                },
                _ => {
                    self.apply(env.seq, &env.msg, tx);
                    continue;
                }
            };
            let reply = match r {
                Ok(()) => CtrlMsg::Ack { seq: env.seq },
                Err(code) => CtrlMsg::Error { seq: env.seq, code },
            };
            let s = self.next_seq();
            send(tx, s, &reply);
        }
    }

    /// What the decoder has seen.
    pub fn decode_stats(&self) -> vrb_core::wire::DecodeStats {
        self.decoder.stats()
    }
}
