//! The MPS2 AN386's CMSDK APB watchdog (QEMU emulates it): fed once per
//! control cycle, it resets the chip when the firmware stops running its
//! cycles (a hang, an endless loop, a panic's halt).
//!
//! The counter runs down from `LOAD` at the 25 MHz system clock; at zero it
//! raises its interrupt and reloads, and at zero again with the interrupt
//! still raised it resets the system. Feeding clears the interrupt and reloads.

use core::ptr::write_volatile;

const BASE: usize = 0x4000_8000;
const LOAD: *mut u32 = BASE as *mut u32;
const CTRL: *mut u32 = (BASE + 0x08) as *mut u32;
const INTCLR: *mut u32 = (BASE + 0x0c) as *mut u32;
const LOCK: *mut u32 = (BASE + 0xc00) as *mut u32;
const UNLOCK: u32 = 0x1ACC_E551;
/// CTRL: count and interrupt (INTEN), reset on the second time-out (RESEN).
const RUN_AND_RESET: u32 = 0b11;

/// Time-outs the watchdog takes, ms (the reset comes after two).
pub const TIMEOUT_MS: (u32, u32) = (1, 1000);

/// The watchdog, started.
pub struct Watchdog(());

impl Watchdog {
    /// Starts it with a time-out of `ms` (clamped to [`TIMEOUT_MS`]): the
    /// chip resets `2 * ms` after the last feed.
    pub fn start(ms: u32) -> Self {
        let ms = ms.clamp(TIMEOUT_MS.0, TIMEOUT_MS.1);
        let load = crate::clock::CORE_HZ / 1000 * ms;
        // SAFETY: MMIO registers of the watchdog on this board; only this
        // handle drives them.
        unsafe {
            write_volatile(LOCK, UNLOCK);
            write_volatile(LOAD, load);
            write_volatile(INTCLR, 1);
            write_volatile(CTRL, RUN_AND_RESET);
            write_volatile(LOCK, 0);
        }
        Watchdog(())
    }

    /// Feeds it (reloads the counter, clears a first time-out).
    pub fn feed(&mut self) {
        // SAFETY: as in `start`; INTCLR needs the lock open.
        unsafe {
            write_volatile(LOCK, UNLOCK);
            write_volatile(INTCLR, 1);
            write_volatile(LOCK, 0);
        }
    }
}
