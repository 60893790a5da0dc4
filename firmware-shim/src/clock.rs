//! SysTick: the 1 kHz control tick, and a wrap-extended counter for benchmarks.
//!
//! The MPS2 boards clock the core (and SysTick) at 25 MHz. Under QEMU with
//! `-icount shift=0` one instruction takes 1 ns, so one SysTick count is 40
//! instructions; the benchmark measures that ratio instead of trusting it.

use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::SYST;
use cortex_m::peripheral::syst::SystClkSource;

/// Core clock of the MPS2 AN386, Hz.
pub const CORE_HZ: u32 = 25_000_000;
/// Control rate, Hz.
pub const CONTROL_HZ: u32 = 1_000;
/// SysTick counts per control period.
pub const RELOAD: u32 = CORE_HZ / CONTROL_HZ;

/// SysTick periods elapsed (incremented by the handler the binary installs).
pub static WRAPS: AtomicU32 = AtomicU32::new(0);

/// Starts SysTick with `period` counts per interrupt.
pub fn start(syst: &mut SYST, period: u32) {
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(period.clamp(2, 1 << 24) - 1);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();
    // The cleared counter reads 0 until the first reload; wait for it so the
    // first reading does not look like the end of a period (a few counts).
    for _ in 0..10_000 {
        if SYST::get_current() != 0 {
            break;
        }
    }
}

/// Counts elapsed within the current period (SysTick counts down).
pub fn within_period(period: u32) -> u32 {
    (period - 1).saturating_sub(SYST::get_current())
}

/// A monotonic count: wraps x period + counts within the period. Reads the
/// wrap counter on both sides of the register to avoid a torn read.
pub fn now(period: u32) -> u64 {
    loop {
        let w0 = WRAPS.load(Ordering::Acquire);
        let c = within_period(period);
        let w1 = WRAPS.load(Ordering::Acquire);
        if w0 == w1 {
            return w0 as u64 * period as u64 + c as u64;
        }
    }
}
