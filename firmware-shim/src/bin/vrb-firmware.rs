//! The controller firmware: the wire protocol on UART0, the impedance law at
//! 1 kHz from SysTick, the affordance network on request.
#![no_std]
#![no_main]

use core::cell::RefCell;
use cortex_m::interrupt::{self, Mutex};
use cortex_m::peripheral::SCB;
use cortex_m_rt::{entry, exception};
use vrb_core::wire::{Decoder, HostMsg};
use vrb_firmware::app::{self, Arena, Control, Inference, Tx};
use vrb_firmware::clock::{self, RELOAD, WRAPS};
use vrb_firmware::uart::Uart;

static CONTROL: Mutex<RefCell<Option<Control>>> = Mutex::new(RefCell::new(None));
static mut ARENA: Arena = Arena([0; app::ARENA_BYTES]);

#[entry]
fn main() -> ! {
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        // Only reachable if taken twice; nothing to do without the core peripherals.
        loop {
            cortex_m::asm::wfi();
        }
    };
    let mut uart = Uart::init();
    interrupt::free(|cs| CONTROL.borrow(cs).replace(Some(Control::new())));
    // SAFETY: the only reference to ARENA, taken once here before any interrupt uses it.
    let arena = unsafe { &mut *core::ptr::addr_of_mut!(ARENA) };
    let mut infer = Inference::new(vrb_firmware::BLOB, arena);
    let mut decoder = Decoder::new();
    clock::start(&mut cp.SYST, RELOAD);
    let now_us = || clock::now(RELOAD) / (clock::CORE_HZ as u64 / 1_000_000);
    loop {
        let Some(byte) = uart.read() else { continue };
        let frame = decoder.feed::<HostMsg>(byte);
        let Some(frame) = frame else { continue };
        let dropped = decoder.stats().dropped();
        let Ok(env) = frame else {
            interrupt::free(|cs| {
                if let Some(c) = CONTROL.borrow(cs).borrow_mut().as_mut() {
                    c.bad_frames = dropped;
                }
            });
            continue;
        };
        // Inference runs here, preemptible by the control cycle.
        if let Some(reply) = infer.handle(env.seq, &env.msg, &now_us) {
            interrupt::free(|cs| {
                if let Some(c) = CONTROL.borrow(cs).borrow_mut().as_mut() {
                    let seq = c.seq();
                    app::send(&mut uart, seq, &reply);
                }
            });
            continue;
        }
        interrupt::free(|cs| {
            if let Some(c) = CONTROL.borrow(cs).borrow_mut().as_mut() {
                c.apply(env.seq, &env.msg, &mut uart as &mut dyn Tx);
            }
        });
    }
}

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, core::sync::atomic::Ordering::Release);
    let start = clock::within_period(RELOAD);
    interrupt::free(|cs| {
        if let Some(c) = CONTROL.borrow(cs).borrow_mut().as_mut() {
            let mut uart = Uart::shared();
            c.cycle(&mut uart);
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
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    // No panic is reachable from input; should one happen, stop commanding torque.
    interrupt::disable();
    loop {
        cortex_m::asm::wfi();
    }
}
