//! Built-in scenario, reported over semihosting, exit code pass/fail:
//! every message goes through the real encoder and stream decoder.
//!
//! 1. start, Cartesian and joint waypoints on the built-in simulated arm: converge;
//! 2. a malformed frame is counted and dropped, the next frame still works;
//! 3. a full queue answers `QueueFull`;
//! 4. the watchdog trips without heartbeats and safe stop brings the arm to
//!    rest; the watchdog cannot be turned off, and `Start` does not clear an
//!    e-stop (only `ResetEStop` does);
//! 5. the tiny network in flash gives the host engine's output bit for bit,
//!    called directly and through uploaded image chunks;
//! 6. the control cycle runs from the real SysTick interrupt at 1 kHz;
//! 7. the transmit buffer drops whole frames when full and counts them, and
//!    the panic handler's frame commands zero torque;
//! 0. (first, across a reset) the hardware watchdog resets a hung firmware.
#![no_std]
#![no_main]

use core::cell::RefCell;
use core::sync::atomic::Ordering;
use cortex_m::interrupt::{self, Mutex};
use cortex_m_rt::{entry, exception};
use cortex_m_semihosting::hprintln;
use vrb_core::control::{Faults, Mode};
use vrb_core::model::Model;
use vrb_core::wire::{self, CtrlMsg, Decoder, ErrorCode, HostMsg, IMAGE_CHUNK, MAX_FRAME};
use vrb_firmware::app::{self, Arena, Control, ImageSlot, Inference, Tx, TxBuffer};
use vrb_firmware::clock::{self, RELOAD, WRAPS};

/// Decodes what the firmware sends, as a host would.
#[derive(Default)]
struct Host {
    dec: Decoder,
    acks: u32,
    errors: heapless::Vec<ErrorCode, 8>,
    states: u32,
    last: Option<CtrlMsg>,
}

impl Tx for Host {
    fn send(&mut self, bytes: &[u8]) {
        for &b in bytes {
            if let Some(Ok(env)) = self.dec.feed::<CtrlMsg>(b) {
                match &env.msg {
                    CtrlMsg::Ack { .. } => self.acks += 1,
                    CtrlMsg::Error { code, .. } => {
                        let _ = self.errors.push(*code);
                    }
                    CtrlMsg::State(_) => self.states += 1,
                    _ => {}
                }
                self.last = Some(env.msg);
            }
        }
    }
}

static IMAGE: ImageSlot = ImageSlot::new();
/// Crop bytes of the model in flash (set once in main).
static CROP: core::sync::atomic::AtomicUsize = core::sync::atomic::AtomicUsize::new(0);

/// Encodes `msg` as a host frame and pushes it through the firmware's receive path.
fn deliver(c: &mut Control, host: &mut Host, seq: u16, msg: &HostMsg) {
    let mut buf = [0u8; MAX_FRAME];
    let Ok(n) = wire::encode(seq, msg, &mut buf) else {
        return;
    };
    feed(c, host, &buf[..n]);
}

fn feed(c: &mut Control, host: &mut Host, mut bytes: &[u8]) {
    let crop = CROP.load(Ordering::Relaxed);
    c.poll(&mut bytes, host, &IMAGE, crop, usize::MAX);
}

fn check(ok: &mut bool, cond: bool, what: &str) {
    hprintln!("  [{}] {}", if cond { "ok" } else { "FAIL" }, what);
    *ok &= cond;
}

static mut ARENA: Arena = Arena([0; app::ARENA_BYTES]);
/// The model slot: loaded in place at start-up, so its tables are not on the stack.
static mut MODEL: Model<'static> = Model::empty();

/// Survives a reset (not zeroed by the runtime): says the watchdog test ran.
#[unsafe(link_section = ".uninit.WDOG")]
static mut WDOG_MARK: core::mem::MaybeUninit<u32> = core::mem::MaybeUninit::uninit();
const WDOG_MAGIC: u32 = 0x5744_4f47;

/// Step 0: on the first boot, start the watchdog and hang (never feed it):
/// the reset must come and boot this again, which then sees the mark.
fn watchdog_resets_a_hang(ok: &mut bool) {
    hprintln!("0. hardware watchdog");
    let mark = core::ptr::addr_of_mut!(WDOG_MARK).cast::<u32>();
    // SAFETY: single-threaded here, before any interrupt is enabled; a
    // never-written word reads as whatever RAM held.
    if unsafe { mark.read_volatile() } == WDOG_MAGIC {
        unsafe { mark.write_volatile(0) };
        check(ok, true, "the watchdog reset the hung firmware");
        return;
    }
    unsafe { mark.write_volatile(WDOG_MAGIC) };
    let _w = vrb_firmware::watchdog::Watchdog::start(2);
    // Hang: 4 ms of time-out are about 100k cycles; wait far longer.
    for _ in 0..50_000_000u32 {
        cortex_m::asm::nop();
    }
    unsafe { mark.write_volatile(0) };
    check(ok, false, "the watchdog reset the hung firmware");
}

fn tx_buffer_and_panic_frame(ok: &mut bool) {
    hprintln!("7. transmit buffer, panic frame");
    let mut tx = TxBuffer::new();
    let frame = [7u8; 100];
    for _ in 0..30 {
        tx.send(&frame);
    }
    check(
        ok,
        tx.len() == 2000 && tx.dropped() == 10,
        "20 frames of 100 bytes kept, 10 dropped whole and counted",
    );
    let mut taken = 0;
    tx.drain(|_| {
        taken += 1;
        taken <= 150
    });
    check(ok, tx.len() == 1850, "drain stops when the UART is full");
    // State reports go only into a nearly empty buffer; a reply still fits.
    let dropped = tx.dropped();
    tx.send_periodic(&[1u8; 100]);
    tx.send(&[2u8; 100]);
    check(
        ok,
        tx.dropped() == dropped + 1 && tx.len() == 1950,
        "a state report is dropped behind a backlog, a reply still goes in",
    );
    tx.drain(|_| true);
    tx.send_periodic(&[1u8; 100]);
    check(
        ok,
        tx.len() == 100,
        "a state report goes into an empty buffer",
    );
    let mut buf = [0u8; MAX_FRAME];
    let n = app::panic_frame(&mut buf);
    let mut dec = Decoder::new();
    let got = buf[..n].iter().find_map(|&b| dec.feed::<CtrlMsg>(b));
    let zero = matches!(
        got,
        Some(Ok(wire::Envelope { msg: CtrlMsg::Torques { tau, mode: Mode::SafeStop, faults, .. }, .. }))
            if tau == [0.0; 8] && faults.has(Faults::PANIC)
    );
    check(ok, zero, "the panic frame is zero torque, safe stop, PANIC");
}
static LIVE: Mutex<RefCell<Option<Control>>> = Mutex::new(RefCell::new(None));

/// The controller under test, the host that reads its replies, and the
/// host's sequence numbers.
struct Rig {
    c: Control,
    host: Host,
    seq: u16,
}

impl Rig {
    /// Sends `msg` with the next sequence number.
    fn send(&mut self, msg: &HostMsg) {
        self.seq = self.seq.wrapping_add(1);
        deliver(&mut self.c, &mut self.host, self.seq, msg);
    }

    /// Runs `cycles` control cycles with a heartbeat every 10.
    fn run_with_heartbeats(&mut self, cycles: u32) {
        for t in 0..cycles {
            if t % 10 == 0 {
                self.send(&HostMsg::Heartbeat);
            }
            self.c.cycle(&mut self.host);
        }
    }
}

#[entry]
fn main() -> ! {
    let mut ok = true;
    watchdog_resets_a_hang(&mut ok);
    let mut r = Rig {
        c: Control::new(),
        host: Host::default(),
        seq: 0,
    };
    let q = waypoints(&mut r, &mut ok);
    malformed_frames(&mut r, &mut ok);
    full_queue(&mut r, q, &mut ok);
    watchdog_and_estop(&mut r, &mut ok);
    network(&mut r, &mut ok);
    systick(&mut ok);
    tx_buffer_and_panic_frame(&mut ok);
    hprintln!("self-test {}", if ok { "passed" } else { "FAILED" });
    vrb_firmware::semihost::exit(ok)
}

/// Step 1: a Cartesian then a joint waypoint converge; returns the joint target.
fn waypoints(r: &mut Rig, ok: &mut bool) -> [f32; 8] {
    hprintln!("1. waypoints on the simulated arm");
    r.send(&HostMsg::Start);
    let start = r.c.ctrl.chain().fk(&app::ready_pose()).tool;
    let p = start.translation.vector;
    let target = [p.x + 0.05, p.y - 0.04, p.z + 0.03];
    let rot = start.rotation.into_inner();
    r.send(&HostMsg::PushCartesian {
        position: target,
        quaternion_wxyz: [rot.w, rot.i, rot.j, rot.k],
        min_duration: 0.5,
    });
    r.run_with_heartbeats(3000);
    let out = r.c.last.unwrap_or_else(|| r.c.cycle(&mut r.host));
    let e = out.tool.translation.vector - nalgebra::Vector3::new(target[0], target[1], target[2]);
    hprintln!("  tool error {} mm after 3 s", e.norm() * 1e3);
    check(ok, e.norm() < 5e-3, "Cartesian target reached within 5 mm");
    check(
        ok,
        out.faults.is_empty() && out.mode == Mode::Cartesian,
        "no fault, Cartesian law",
    );
    let mut q = [0.0f32; 8];
    q.copy_from_slice(app::ready_pose().as_slice());
    q[0] += 0.3;
    r.send(&HostMsg::PushJoint {
        q,
        min_duration: 0.2,
    });
    r.run_with_heartbeats(2500);
    let err = (r.c.plant.q[0] - q[0]).abs();
    hprintln!("  joint 1 error {} mrad", err * 1e3);
    check(
        ok,
        err < 2e-3 && r.c.ctrl.mode() == Mode::Joint,
        "joint waypoint reached within 2 mrad",
    );
    check(
        ok,
        r.host.states >= 250,
        "state reports streamed (every 20 cycles)",
    );
    q
}

/// Step 2: malformed frames are counted and dropped, the next one works.
fn malformed_frames(r: &mut Rig, ok: &mut bool) {
    hprintln!("2. malformed frame");
    let mut buf = [0u8; MAX_FRAME];
    r.seq = r.seq.wrapping_add(1);
    let n = wire::encode(r.seq, &HostMsg::Heartbeat, &mut buf).unwrap_or(0);
    if n > 2 {
        buf[1] ^= 0x5a;
    }
    let acks = r.host.acks;
    feed(&mut r.c, &mut r.host, &buf[..n]);
    feed(&mut r.c, &mut r.host, &[0x13, 0x37, 0x00]);
    r.send(&HostMsg::Heartbeat);
    check(
        ok,
        r.c.decode_stats().malformed == 2,
        "two malformed frames counted",
    );
    check(
        ok,
        r.host.acks == acks + 1,
        "the next good frame is acknowledged",
    );
}

/// Step 3: one waypoint past the queue's capacity is refused by name.
fn full_queue(r: &mut Rig, q: [f32; 8], ok: &mut bool) {
    hprintln!("3. full queue");
    for _ in 0..=vrb_core::traj::QUEUE_CAPACITY {
        r.send(&HostMsg::PushJoint {
            q,
            min_duration: 0.1,
        });
    }
    check(
        ok,
        r.host.errors.contains(&ErrorCode::QueueFull),
        "QueueFull reported, nothing dropped silently",
    );
    r.send(&HostMsg::Stop);
}

/// Step 4: the watchdog trips at 50 ms and safe stop rests the arm; the
/// watchdog cannot be turned off; only `ResetEStop` clears an e-stop.
fn watchdog_and_estop(r: &mut Rig, ok: &mut bool) {
    hprintln!("4. watchdog");
    for _ in 0..49 {
        r.c.cycle(&mut r.host);
    }
    check(ok, r.c.ctrl.faults().is_empty(), "no trip within 49 ms");
    for _ in 0..2 {
        r.c.cycle(&mut r.host);
    }
    check(
        ok,
        r.c.ctrl.faults().has(Faults::WATCHDOG),
        "watchdog trips after 50 ms",
    );
    check(ok, r.c.ctrl.mode() == Mode::SafeStop, "safe stop");
    for _ in 0..500 {
        r.c.cycle(&mut r.host);
    }
    let speed = r.c.plant.dq.norm();
    check(ok, speed < 1e-3, "arm at rest under safe-stop damping");
    let refused = |host: &Host, code| host.errors.last() == Some(&code);
    r.send(&HostMsg::SetWatchdog { timeout_ms: 0 });
    check(
        ok,
        refused(&r.host, ErrorCode::BadWatchdog) && r.c.ctrl.config().watchdog_cycles == 50,
        "SetWatchdog 0 refused (BadWatchdog), 50 ms kept",
    );
    r.send(&HostMsg::EStop);
    r.send(&HostMsg::Start);
    check(
        ok,
        refused(&r.host, ErrorCode::EStopLatched) && r.c.ctrl.faults().has(Faults::ESTOP),
        "Start after an e-stop refused (EStopLatched), ESTOP still reported",
    );
    let acks = r.host.acks;
    r.send(&HostMsg::ResetEStop);
    r.send(&HostMsg::Start);
    check(
        ok,
        r.host.acks == acks + 2 && r.c.ctrl.faults().is_empty(),
        "ResetEStop, then Start, clears it",
    );
    r.send(&HostMsg::EStop);
    r.send(&HostMsg::ResetEStop);
}

/// Step 5: the network in flash gives the host engine's digest, directly
/// and through uploaded chunks; chunks are refused while busy or past the crop.
fn network(r: &mut Rig, ok: &mut bool) {
    hprintln!("5. affordance network");
    // SAFETY: the only reference to ARENA, taken once here.
    let arena = unsafe { &mut *core::ptr::addr_of_mut!(ARENA) };
    // SAFETY: likewise the only reference to MODEL.
    let slot = unsafe { &mut *core::ptr::addr_of_mut!(MODEL) };
    let mut inf = Inference::new(vrb_firmware::BLOB, slot, arena);
    let n = inf.crop_bytes();
    CROP.store(n, Ordering::Relaxed);
    let ex = vrb_firmware::EXPECT;
    if inf.model().is_none() || ex.len() != n + 4 {
        let what = "model in flash loads and the expectation matches its input size";
        return check(ok, false, what);
    }
    let want = u32::from_le_bytes([ex[n], ex[n + 1], ex[n + 2], ex[n + 3]]);
    let direct = inf.run(&ex[..n]);
    let got = direct.as_ref().map(|o| o.digest()).unwrap_or(0);
    hprintln!("  digest firmware {:08x}, host {:08x}", got, want);
    check(
        ok,
        got == want,
        "firmware output == host engine output, bit for bit",
    );
    // The same through the wire: chunks, Infer, then the main loop serves it.
    let acks = r.host.acks;
    for (i, chunk) in ex[..n].chunks(IMAGE_CHUNK).enumerate() {
        let data = heapless::Vec::from_slice(chunk).unwrap_or_default();
        let offset = (i * IMAGE_CHUNK) as u32;
        r.send(&HostMsg::ImageChunk { offset, data });
    }
    let chunks = n.div_ceil(IMAGE_CHUNK) as u32;
    r.send(&HostMsg::Infer);
    let one = || heapless::Vec::from_slice(&[1]).unwrap_or_default();
    r.send(&HostMsg::ImageChunk {
        offset: 0,
        data: one(),
    });
    check(
        ok,
        r.host.errors.contains(&ErrorCode::Busy),
        "chunk refused while an inference is pending",
    );
    let reply = IMAGE.serve(|seq, img| inf.reply(seq, img, &|| 0));
    let same = match (reply, direct) {
        (
            Some(CtrlMsg::Affordance {
                contacts,
                waypoints,
                ..
            }),
            Ok(d),
        ) => contacts == d.contacts && waypoints == d.waypoints,
        _ => false,
    };
    check(
        ok,
        r.host.acks == acks + chunks && same,
        "uploaded crop gives the same output",
    );
    r.send(&HostMsg::ImageChunk {
        offset: n as u32,
        data: one(),
    });
    check(
        ok,
        r.host.errors.contains(&ErrorCode::ImageBounds),
        "chunk past the crop refused",
    );
}

/// Step 6: the control cycle runs from the real SysTick interrupt.
fn systick(ok: &mut bool) {
    hprintln!("6. SysTick at 1 kHz");
    let mut live = Control::new();
    let mut h2 = Host::default();
    // The longest watchdog outlasts the 200 ms below without heartbeats.
    live.apply(1, &HostMsg::SetWatchdog { timeout_ms: 250 }, &mut h2);
    live.apply(2, &HostMsg::Start, &mut h2);
    interrupt::free(|cs| LIVE.borrow(cs).replace(Some(live)));
    if let Some(mut cp) = cortex_m::Peripherals::take() {
        clock::start(&mut cp.SYST, RELOAD);
        while WRAPS.load(Ordering::Acquire) < 200 {
            cortex_m::asm::wfi();
        }
        cp.SYST.disable_interrupt();
    }
    let ticks = interrupt::free(|cs| {
        LIVE.borrow(cs)
            .borrow()
            .as_ref()
            .map(|c| c.tick)
            .unwrap_or(0)
    });
    check(
        ok,
        ticks >= 200,
        "200 control cycles ran from the SysTick handler",
    );
}

struct Discard;
impl Tx for Discard {
    fn send(&mut self, _: &[u8]) {}
}

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Release);
    interrupt::free(|cs| {
        if let Some(c) = LIVE.borrow(cs).borrow_mut().as_mut() {
            c.cycle(&mut Discard);
        }
    });
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    vrb_firmware::semihost::panic(info)
}
