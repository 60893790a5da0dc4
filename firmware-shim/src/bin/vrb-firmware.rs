//! The controller firmware: the wire protocol on UART0, the impedance law at
//! 1 kHz from SysTick, the affordance network on request.
//!
//! The SysTick handler runs the control cycle, feeds the watchdog and then
//! drains the UART both ways, so heartbeats and commands are handled every
//! millisecond even while the main loop is busy with an inference; the main
//! loop drains it too when idle. Output goes through a buffer (whole frames
//! or none, drops counted in the state report): no handler waits on the UART.
#![no_std]
#![no_main]

use core::cell::RefCell;
use core::sync::atomic::{AtomicUsize, Ordering};
use cortex_m::interrupt::{self, Mutex};
use cortex_m::peripheral::SCB;
use cortex_m_rt::{entry, exception};
use vrb_core::model::Model;
use vrb_firmware::app::{self, Arena, Control, ImageSlot, Inference, TxBuffer};
use vrb_firmware::clock::{self, RELOAD, WRAPS};
use vrb_firmware::uart::Uart;
use vrb_firmware::watchdog::Watchdog;

static CONTROL: Mutex<RefCell<Option<Control>>> = Mutex::new(RefCell::new(None));
static TX: Mutex<RefCell<TxBuffer>> = Mutex::new(RefCell::new(TxBuffer::new()));
static WATCHDOG: Mutex<RefCell<Option<Watchdog>>> = Mutex::new(RefCell::new(None));
/// The hardware watchdog's time-out: the chip resets 2 s after the last
/// control cycle. It is the last resort for a hung firmware (the link's
/// 10-250 ms watchdog stops the arm first), and generous because QEMU's
/// ticks come late on a loaded host.
const WATCHDOG_MS: u32 = 1000;
static IMAGE: ImageSlot = ImageSlot::new();
static CROP_BYTES: AtomicUsize = AtomicUsize::new(0);
static mut ARENA: Arena = Arena([0; app::ARENA_BYTES]);
/// The model slot: loaded in place at start-up, so its tables are not on the stack.
static mut MODEL: Model<'static> = Model::empty();

/// Bytes the control handler decodes per cycle (about 100 us at 168 MHz).
const ISR_BUDGET: usize = 256;
/// Bytes the idle main loop decodes per critical section.
const MAIN_BUDGET: usize = 64;

fn poll(budget: usize) {
    interrupt::free(|cs| {
        let mut tx = TX.borrow(cs).borrow_mut();
        if let Some(c) = CONTROL.borrow(cs).borrow_mut().as_mut() {
            let crop = CROP_BYTES.load(Ordering::Relaxed);
            c.poll(&mut Uart::shared(), &mut *tx, &IMAGE, crop, budget);
        }
        tx.drain(|b| Uart::shared().try_write(b));
    });
}

#[entry]
fn main() -> ! {
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        // Only reachable if taken twice; nothing to do without the core peripherals.
        loop {
            cortex_m::asm::wfi();
        }
    };
    let _uart = Uart::init();
    interrupt::free(|cs| {
        CONTROL.borrow(cs).replace(Some(Control::new()));
        WATCHDOG
            .borrow(cs)
            .replace(Some(Watchdog::start(WATCHDOG_MS)));
    });
    // SAFETY: the only reference to ARENA, taken once here before any interrupt uses it.
    let arena = unsafe { &mut *core::ptr::addr_of_mut!(ARENA) };
    // SAFETY: likewise the only reference to MODEL.
    let slot = unsafe { &mut *core::ptr::addr_of_mut!(MODEL) };
    let mut infer = Inference::new(vrb_firmware::BLOB, slot, arena);
    CROP_BYTES.store(infer.crop_bytes(), Ordering::Relaxed);
    clock::start(&mut cp.SYST, RELOAD);
    let now_us = || clock::now(RELOAD) / (clock::CORE_HZ as u64 / 1_000_000);
    loop {
        poll(MAIN_BUDGET);
        // Inference runs here, preemptible by the control cycle.
        if let Some(reply) = IMAGE.serve(|seq, image| infer.reply(seq, image, &now_us)) {
            interrupt::free(|cs| {
                if let Some(c) = CONTROL.borrow(cs).borrow_mut().as_mut() {
                    let seq = c.seq();
                    app::send(&mut *TX.borrow(cs).borrow_mut(), seq, &reply);
                }
            });
        }
    }
}

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Release);
    let start = clock::within_period(RELOAD);
    interrupt::free(|cs| {
        let mut tx = TX.borrow(cs).borrow_mut();
        if let Some(c) = CONTROL.borrow(cs).borrow_mut().as_mut() {
            c.cycle(&mut *tx);
            if let Some(w) = WATCHDOG.borrow(cs).borrow_mut().as_mut() {
                w.feed();
            }
            c.stats.tx_dropped = tx.dropped();
            let end = clock::within_period(RELOAD);
            let us = end.saturating_sub(start) as f32 / (clock::CORE_HZ / 1_000_000) as f32;
            c.stats.last_us = us;
            c.stats.max_us = c.stats.max_us.max(us);
            // A tick that fell due while this cycle ran is an overrun.
            if SCB::is_pendst_pending() {
                c.stats.overruns = c.stats.overruns.saturating_add(1);
            }
        }
    });
    poll(ISR_BUDGET);
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    // No panic is reachable from input; should one happen, command zero
    // torque once (past whatever is buffered), then halt: the watchdog,
    // no longer fed, resets the chip.
    interrupt::disable();
    let mut buf = [0u8; vrb_core::wire::MAX_FRAME];
    let n = app::panic_frame(&mut buf);
    Uart::shared().write(&buf[..n]);
    loop {
        cortex_m::asm::wfi();
    }
}
