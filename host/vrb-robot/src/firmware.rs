//! The host side of the firmware link: QEMU running the controller firmware
//! with its UART on a loopback TCP socket, the wire protocol over it, and a
//! scripted session (waypoints in, state out, then silence -> safe stop).

use std::path::Path;
use std::time::{Duration, Instant};

use serde::Serialize;
use vrb_core::control::{Config, Faults, Mode};
use vrb_core::wire::{CtrlMsg, Envelope, HostMsg, IMAGE_CHUNK, StateReport};

use crate::transport::{Framed, TcpTransport};

pub use vrb_qemu::{FIRMWARE_DIR, FIRMWARE_ELF, QemuServer, firmware_bin, qemu_command};

/// The watchdog while a session uploads a crop and waits for an inference, ms.
const QEMU_INFER_WATCHDOG_MS: u16 = 250;

/// What went wrong in a firmware session or benchmark under QEMU.
#[derive(Debug, thiserror::Error)]
pub enum FirmwareError {
    /// QEMU could not be started or reached (the ELF named when missing).
    #[error(transparent)]
    Start(#[from] vrb_qemu::QemuError),
    /// The serial link to it failed (the UART benchmark).
    #[error(transparent)]
    Serial(#[from] crate::link::LinkError),
    /// Socket trouble.
    #[error("link: {0}")]
    Io(#[from] std::io::Error),
    /// QEMU closed the connection, or a reply did not parse.
    #[error("QEMU: {0}")]
    Qemu(String),
    /// The firmware did not answer in time.
    #[error("no {what} from the firmware within {ms} ms")]
    Timeout {
        /// What was awaited.
        what: &'static str,
        /// How long.
        ms: u64,
    },
}

/// A running firmware under QEMU, connected: the wire protocol
/// ([`Framed`]) over its UART's stream, for lock-step and scripted use.
pub struct FirmwareLink {
    _qemu: vrb_qemu::QemuConnected,
    framed: Framed,
    seq: u16,
    pending: std::collections::VecDeque<Envelope<CtrlMsg>>,
}

impl FirmwareLink {
    /// Starts QEMU on `elf` with UART0 connected to a socket this process
    /// listens on, and waits for the connection.
    pub fn spawn(elf: &Path) -> Result<Self, FirmwareError> {
        let qemu = vrb_qemu::spawn_connected(elf)?;
        let stream = TcpTransport::from_stream(qemu.stream.try_clone()?)?;
        Ok(Self {
            _qemu: qemu,
            framed: Framed::new(Box::new(stream)),
            seq: 0,
            pending: Default::default(),
        })
    }

    /// Sends one message; returns its sequence number.
    pub fn send(&mut self, msg: &HostMsg) -> Result<u16, FirmwareError> {
        self.seq = self.seq.wrapping_add(1);
        self.framed.send(self.seq, msg)?;
        Ok(self.seq)
    }

    /// Frames the host decoder dropped as malformed.
    pub fn dropped(&self) -> u32 {
        self.framed.dropped()
    }

    /// The next frame from the firmware, waiting up to `timeout`.
    pub fn recv(&mut self, timeout: Duration) -> Result<Option<Envelope<CtrlMsg>>, FirmwareError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(f) = self.pending.pop_front() {
                return Ok(Some(f));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            let pending = &mut self.pending;
            match self.framed.receive(left, |f| pending.push_back(f)) {
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                    return Err(FirmwareError::Qemu("closed the connection".into()));
                }
                Err(e) => return Err(e.into()),
            }
        }
    }
}

/// Settings of [`run_session`].
#[derive(Clone, Debug)]
pub struct SessionOpts {
    /// Tool displacement to command, metres (base frame).
    pub offset: [f32; 3],
    /// Heartbeat-fed tracking time, seconds.
    pub track_s: f64,
    /// Heartbeat period, milliseconds.
    pub heartbeat_ms: u64,
    /// State report period, control cycles.
    pub state_every: u16,
    /// An int8 blob and crop to run on the firmware and compare with the host engine.
    pub infer: Option<(Vec<u8>, Vec<u8>)>,
}

impl Default for SessionOpts {
    fn default() -> Self {
        Self {
            offset: [0.05, -0.04, 0.03],
            track_s: 3.0,
            heartbeat_ms: 10,
            state_every: 10,
            infer: None,
        }
    }
}

/// What a session saw.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SessionReport {
    /// State reports received.
    pub states: usize,
    /// Reports missing from the sequence of ticks (lost frames).
    pub states_missing: u64,
    /// Acknowledgements received.
    pub acks: usize,
    /// Errors the firmware answered with.
    pub errors: Vec<String>,
    /// Commanded tool target, metres.
    pub target: [f32; 3],
    /// Tool position at the end of tracking, metres.
    pub final_position: [f32; 3],
    /// Distance to the target at the end of tracking, millimetres.
    pub final_error_mm: f32,
    /// Firmware milliseconds from the last heartbeat to the first safe-stop report.
    pub safe_stop_after_ms: Option<u32>,
    /// Faults latched at the end.
    pub faults: u16,
    /// Mode at the end.
    pub final_mode: String,
    /// Longest control cycle the firmware measured, microseconds.
    pub max_cycle_us: f32,
    /// Control cycles that started late.
    pub overruns: u32,
    /// Frames the firmware dropped as malformed.
    pub firmware_bad_frames: u32,
    /// Frames the host dropped as malformed.
    pub host_bad_frames: u32,
    /// Firmware inference output digest equals the host engine's (when asked).
    pub inference_matches: Option<bool>,
    /// Firmware microseconds per inference (its own clock under QEMU).
    pub inference_us: Option<u32>,
}

/// A session in progress: the link, heartbeats on schedule, and what was seen.
struct Session<'a> {
    link: FirmwareLink,
    opts: &'a SessionOpts,
    report: SessionReport,
    last: Option<StateReport>,
    next_heartbeat: Instant,
    heartbeats: bool,
    /// A sequence number whose reply is awaited (cleared when it comes).
    awaiting: Option<u16>,
}

impl Session<'_> {
    /// Receives for up to `dur`, feeding the watchdog on schedule and noting
    /// states, acks and errors; returns the first other message, if any.
    fn pump(&mut self, dur: Duration) -> Result<Option<Envelope<CtrlMsg>>, FirmwareError> {
        let end = Instant::now() + dur;
        loop {
            if self.heartbeats && Instant::now() >= self.next_heartbeat {
                self.link.send(&HostMsg::Heartbeat)?;
                self.next_heartbeat += Duration::from_millis(self.opts.heartbeat_ms);
            }
            let left = end.saturating_duration_since(Instant::now());
            let Some(f) = self.link.recv(left.min(Duration::from_millis(2)))? else {
                if left.is_zero() {
                    return Ok(None);
                }
                continue;
            };
            match &f.msg {
                CtrlMsg::State(s) => {
                    let r = &mut self.report;
                    r.states += 1;
                    if let Some(prev) = &self.last {
                        let gap = s.tick.wrapping_sub(prev.tick) as u64;
                        r.states_missing +=
                            (gap / self.opts.state_every.max(1) as u64).saturating_sub(1);
                    }
                    self.last = Some(s.clone());
                }
                CtrlMsg::Ack { seq } => {
                    self.report.acks += 1;
                    if self.awaiting == Some(*seq) {
                        self.awaiting = None;
                    }
                }
                CtrlMsg::Error { seq, code } => {
                    self.report.errors.push(format!("message {seq}: {code:?}"));
                    if self.awaiting == Some(*seq) {
                        self.awaiting = None;
                    }
                }
                _ => return Ok(Some(f)),
            }
            if left.is_zero() {
                return Ok(None);
            }
        }
    }

    /// Pumps until the firmware acknowledges (or refuses) message `seq`.
    fn await_reply(&mut self, seq: u16, wait: Duration) -> Result<(), FirmwareError> {
        let t0 = Instant::now();
        self.awaiting = Some(seq);
        while t0.elapsed() < wait {
            self.pump(Duration::from_millis(1))?;
            if self.awaiting.is_none() {
                return Ok(());
            }
        }
        Err(FirmwareError::Timeout {
            what: "acknowledgement",
            ms: wait.as_millis() as u64,
        })
    }
}

/// Runs the scripted session on `elf`: start, one Cartesian waypoint at
/// `opts.offset` from the start pose, heartbeats for `opts.track_s`, an
/// optional inference (the crop uploaded chunk by chunk, each acknowledged
/// before the next, with heartbeats in between), then silence until the
/// firmware reports a watchdog safe stop.
pub fn run_session(
    elf: &Path,
    opts: &SessionOpts,
    progress: &dyn Fn(&str),
) -> Result<SessionReport, FirmwareError> {
    let link = FirmwareLink::spawn(elf)?;
    progress("connected");
    let mut s = Session {
        link,
        opts,
        report: SessionReport {
            final_error_mm: f32::NAN,
            ..SessionReport::default()
        },
        last: None,
        next_heartbeat: Instant::now(),
        heartbeats: true,
        awaiting: None,
    };
    s.track()?;
    progress("tracked");
    if let Some((blob, image)) = &opts.infer {
        s.infer(blob, image)?;
        progress("inference done");
    }
    s.fall_silent()?;
    Ok(s.finish())
}

impl Session<'_> {
    /// Starts the firmware, pushes the waypoint and tracks it for `track_s`.
    fn track(&mut self) -> Result<(), FirmwareError> {
        let opts = self.opts;
        self.link.send(&HostMsg::SetStateRate {
            every_cycles: opts.state_every,
        })?;
        self.link.send(&HostMsg::Start)?;
        let t0 = Instant::now();
        while self.last.is_none() && t0.elapsed() < Duration::from_secs(10) {
            self.pump(Duration::from_millis(10))?;
        }
        let s0 = self.last.clone().ok_or(FirmwareError::Timeout {
            what: "state report",
            ms: 10_000,
        })?;
        let p = s0.tool_position;
        let target = [0, 1, 2].map(|i| p[i] + opts.offset[i]);
        self.report.target = target;
        self.link.send(&HostMsg::PushCartesian {
            position: target,
            quaternion_wxyz: s0.tool_quaternion_wxyz,
            min_duration: 1.0,
        })?;
        self.pump(Duration::from_secs_f64(opts.track_s))?;
        let last = self.last.clone().unwrap_or(s0);
        self.report.final_position = last.tool_position;
        let d: f32 = (0..3)
            .map(|i| (last.tool_position[i] - target[i]).powi(2))
            .sum::<f32>()
            .sqrt();
        self.report.final_error_mm = d * 1e3;
        Ok(())
    }

    /// Sets the firmware's watchdog and waits for the acknowledgement.
    fn set_watchdog(&mut self, timeout_ms: u16) -> Result<(), FirmwareError> {
        let seq = self.link.send(&HostMsg::SetWatchdog { timeout_ms })?;
        self.await_reply(seq, Duration::from_secs(5))
    }

    /// Uploads `image`, runs the firmware's inference and compares its
    /// output digest with this host's engine on `blob`.
    fn infer(&mut self, blob: &[u8], image: &[u8]) -> Result<(), FirmwareError> {
        // The upload and the inference run under a longer watchdog: under
        // QEMU (TCG, SysTick on the wall clock) the 50 ms one tripped during
        // them, the busy guest falling behind and catching up ticks faster
        // than the emulated UART delivers. Restored afterwards.
        self.set_watchdog(QEMU_INFER_WATCHDOG_MS)?;
        let want = host_digest(blob, image);
        for (i, chunk) in image.chunks(IMAGE_CHUNK).enumerate() {
            let data = heapless::Vec::from_slice(chunk)
                .map_err(|_| FirmwareError::Qemu("chunk".into()))?;
            let seq = self.link.send(&HostMsg::ImageChunk {
                offset: (i * IMAGE_CHUNK) as u32,
                data,
            })?;
            self.await_reply(seq, Duration::from_secs(5))?;
        }
        self.link.send(&HostMsg::Infer)?;
        let (digest, us) = self.await_affordance(Duration::from_secs(60))?;
        self.report.inference_matches = Some(want.ok() == Some(digest));
        self.report.inference_us = Some(us);
        // The firmware boots with the Panda's (cycles at its 1 kHz = ms).
        let boot_ms = Config::panda().watchdog_cycles;
        self.set_watchdog(u16::try_from(boot_ms).unwrap_or(u16::MAX))?;
        self.pump(Duration::from_millis(200))?;
        Ok(())
    }

    /// The next `Affordance` message's output digest and inference time.
    fn await_affordance(&mut self, wait: Duration) -> Result<(u32, u32), FirmwareError> {
        let t1 = Instant::now();
        while t1.elapsed() < wait {
            if let Some(Envelope {
                msg:
                    CtrlMsg::Affordance {
                        contacts,
                        waypoints,
                        waypoint_scale,
                        waypoint_zero_point,
                        elapsed_us,
                    },
                ..
            }) = self.pump(Duration::from_millis(5))?
            {
                let raw = vrb_core::model::RawOutputs {
                    contacts,
                    waypoints,
                    waypoint_scale,
                    waypoint_zero_point,
                };
                return Ok((raw.digest(), elapsed_us));
            }
        }
        Err(FirmwareError::Timeout {
            what: "inference result",
            ms: wait.as_millis() as u64,
        })
    }

    /// Stops the heartbeats: the watchdog must stop the arm (within 5 s).
    fn fall_silent(&mut self) -> Result<(), FirmwareError> {
        let before = self.last.clone().map(|l| (l.mode, l.faults));
        if before.is_some_and(|(m, _)| m == Mode::SafeStop) {
            self.report
                .errors
                .push("safe stop before the host went silent".into());
        }
        self.heartbeats = false;
        let silent_from = self.last.as_ref().map(|l| l.tick).unwrap_or(0);
        let t2 = Instant::now();
        while t2.elapsed() < Duration::from_secs(5) {
            self.pump(Duration::from_millis(5))?;
            if let Some(l) = &self.last
                && l.mode == Mode::SafeStop
                && l.faults.has(Faults::WATCHDOG)
            {
                self.report.safe_stop_after_ms = Some(l.tick.wrapping_sub(silent_from));
                break;
            }
        }
        Ok(())
    }

    /// The report, with the last state's figures.
    fn finish(mut self) -> SessionReport {
        if let Some(l) = &self.last {
            self.report.faults = l.faults.0;
            self.report.final_mode = format!("{:?}", l.mode);
            self.report.max_cycle_us = l.cycle.max_us;
            self.report.overruns = l.cycle.overruns;
            self.report.firmware_bad_frames = l.bad_frames;
        }
        self.report.host_bad_frames = self.link.dropped();
        self.report
    }
}

/// Why a blob has no firmware test input or expectation.
#[derive(Debug, thiserror::Error)]
pub enum ExpectError {
    /// The blob does not load.
    #[error("blob: {0:?}")]
    Blob(vrb_core::model::LoadError),
    /// Its input is not square.
    #[error("a {w}x{h} input: the test crop is square")]
    NotSquare {
        /// Input width, pixels.
        w: usize,
        /// Input height, pixels.
        h: usize,
    },
    /// The engine refused the crop.
    #[error("run: {0:?}")]
    Run(vrb_core::model::RunError),
}

/// The host engine's output digest for `image` on `blob` (scalar path).
pub fn host_digest(blob: &[u8], image: &[u8]) -> Result<u32, ExpectError> {
    let model = vrb_core::model::Model::load(blob).map_err(ExpectError::Blob)?;
    let mut arena = vec![0u8; model.arena_bytes() + 16];
    let off = arena.as_ptr().align_offset(16);
    let out = model
        .run(vrb_core::nn::Isa::Scalar, image, &mut arena[off..])
        .map_err(ExpectError::Run)?;
    Ok(out.digest())
}

/// The seed of the firmware's test crop ([`vrb_core::model::card`]).
pub const CARD_SEED: u32 = 99;

/// The test crop for `blob`'s (square) input: card [`CARD_SEED`].
pub fn test_crop(blob: &[u8]) -> Result<Vec<u8>, ExpectError> {
    let model = vrb_core::model::Model::load(blob).map_err(ExpectError::Blob)?;
    let (w, h) = model.input_size();
    if w != h {
        return Err(ExpectError::NotSquare { w, h });
    }
    let mut crop = vec![0; w * h * 3];
    vrb_core::model::card::test_card(w, CARD_SEED, &mut crop);
    Ok(crop)
}

/// The firmware self-test's expectation for `blob` (`VRB_EXPECT`): the test
/// crop followed by the host engine's output digest for it (4 bytes LE).
pub fn expectation(blob: &[u8]) -> Result<(Vec<u8>, u32), ExpectError> {
    let mut bytes = test_crop(blob)?;
    let digest = host_digest(blob, &bytes)?;
    bytes.extend_from_slice(&digest.to_le_bytes());
    Ok((bytes, digest))
}

impl std::fmt::Display for SessionReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = self;
        writeln!(f, "firmware run")?;
        writeln!(
            f,
            "  states {} (missing {}), acks {}, errors {:?}",
            r.states, r.states_missing, r.acks, r.errors
        )?;
        writeln!(
            f,
            "  target {:?} m, final {:?} m, error {:.2} mm",
            r.target, r.final_position, r.final_error_mm
        )?;
        match r.safe_stop_after_ms {
            Some(ms) => writeln!(
                f,
                "  silent host -> safe stop after {ms} ms (faults {:#x})",
                r.faults
            )?,
            None => writeln!(
                f,
                "  silent host -> NO safe stop (mode {}, faults {:#x})",
                r.final_mode, r.faults
            )?,
        }
        writeln!(
            f,
            "  cycle max {:.1} us, overruns {}, bad frames fw {} host {}",
            r.max_cycle_us, r.overruns, r.firmware_bad_frames, r.host_bad_frames
        )?;
        if let Some(m) = r.inference_matches {
            writeln!(
                f,
                "  inference over the wire: {} us, equals host engine: {m}",
                r.inference_us.unwrap_or(0)
            )?;
        }
        Ok(())
    }
}

/// Figures printed by the firmware benchmark.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct FirmwareBench {
    /// Instructions per SysTick count (measured: 40 at 25 MHz, 1 ns per instruction).
    pub insns_per_count: f64,
    /// Median instructions of a full 7-DoF Cartesian control cycle.
    pub insns_per_cycle: f64,
    /// Most instructions of one cycle.
    pub insns_per_cycle_max: f64,
    /// Cycles measured.
    pub cycles: u64,
    /// Instructions of one `tiny` inference (DSP path).
    pub insns_per_inference: f64,
    /// MACs of the model.
    pub macs: u64,
    /// Instructions per MAC over the whole inference.
    pub insns_per_mac: f64,
    /// MACs of the convolution layers.
    pub conv_macs: u64,
    /// Instructions per MAC over the convolution layers.
    pub conv_insns_per_mac: f64,
    /// Flash used: code, constants and the initial values of data (the model blob included).
    pub flash_bytes: u64,
    /// Static RAM: data, bss (the inference arena included).
    pub ram_bytes: u64,
    /// Peak stack measured by painting (the larger of the two below).
    pub stack_bytes: u64,
    /// Peak stack of the control cycle.
    pub stack_control_bytes: u64,
    /// Peak stack of loading and running the model.
    pub stack_inference_bytes: u64,
    /// Instructions per MAC of the DSP 3 x 1 multiply-accumulate alone (3x3x64 -> 64 shape):
    /// the fallback for rows not in whole quads; convolutions run the interleaved groups.
    pub kernel_insns_per_mac: f64,
    /// The inference by operator kind (`conv2d`, `linear`, ...).
    pub by_op: std::collections::BTreeMap<String, OpInsns>,
    /// Each layer with multiply-accumulates, in graph order.
    pub layers: Vec<LayerInsns>,
}

/// One layer's share of an inference.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct LayerInsns {
    /// Its operator kind.
    pub op: String,
    /// Its instructions.
    pub insns: f64,
    /// Its multiply-accumulates.
    pub macs: u64,
}

/// One operator kind's share of an inference.
#[derive(Clone, Copy, Debug, Serialize, serde::Deserialize)]
pub struct OpInsns {
    /// Instructions of all its layers.
    pub insns: f64,
    /// Their multiply-accumulates (0 for kinds without).
    pub macs: u64,
}

impl std::fmt::Display for FirmwareBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let b = self;
        writeln!(
            f,
            "firmware bench (QEMU mps2-an386 Cortex-M4F, -icount shift=0)"
        )?;
        writeln!(
            f,
            "  control cycle   {:8.0} instructions median, {:.0} max (7-DoF Cartesian + nullspace)",
            b.insns_per_cycle, b.insns_per_cycle_max
        )?;
        writeln!(
            f,
            "  tiny inference  {:8.1} M instructions, {:.2} per MAC ({:.2} per MAC in conv layers)",
            b.insns_per_inference / 1e6,
            b.insns_per_mac,
            b.conv_insns_per_mac
        )?;
        writeln!(
            f,
            "  3 x 1 kernel    {:8.2} instructions per MAC (DSP fallback for rows not in whole quads, 3x3x64 -> 64 shape)",
            b.kernel_insns_per_mac
        )?;
        for (name, op) in &b.by_op {
            let share = 100.0 * op.insns / b.insns_per_inference.max(1.0);
            write!(f, "    {name:<18} {:8.2} M ({share:4.1} %)", op.insns / 1e6)?;
            if op.macs > 0 {
                write!(f, ", {:.2} per MAC", op.insns / op.macs as f64)?;
            }
            writeln!(f)?;
        }
        writeln!(
            f,
            "  layers with MACs (graph order): instructions per MAC, M MACs"
        )?;
        for (i, l) in self.layers.iter().enumerate() {
            let per_mac = l.insns / l.macs.max(1) as f64;
            writeln!(
                f,
                "    {i:3} {:<18} {per_mac:5.2} {:7.3}",
                l.op,
                l.macs as f64 / 1e6
            )?;
        }
        writeln!(
            f,
            "  flash {} B, static RAM {} B, peak stack {} B (control {} B, inference {} B)",
            b.flash_bytes,
            b.ram_bytes,
            b.stack_bytes,
            b.stack_control_bytes,
            b.stack_inference_bytes
        )
    }
}

/// Runs the benchmark ELF under QEMU with `-icount shift=0` and parses its figures.
pub fn run_bench(elf: &Path) -> Result<FirmwareBench, FirmwareError> {
    let (status, text) = vrb_qemu::run_to_end(elf)?;
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix("BENCH "))
        .ok_or_else(|| FirmwareError::Qemu(format!("no BENCH line ({status}): {}", text.trim())))?;
    serde_json::from_str(line)
        .map_err(|e| FirmwareError::Qemu(format!("bad BENCH line {line:?}: {e}")))
}
