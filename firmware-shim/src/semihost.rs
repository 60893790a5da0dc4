//! Ending a run under QEMU: semihosting carries the verdict as the exit code.

use cortex_m_semihosting::{debug, hprintln};

/// Ends the emulator with success or failure; never returns.
pub fn exit(ok: bool) -> ! {
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    // Not reached under QEMU; on hardware without a debugger, idle.
    loop {
        cortex_m::asm::wfi();
    }
}

/// The panic handler of the test binaries: report, then fail the run.
pub fn panic(info: &core::panic::PanicInfo) -> ! {
    hprintln!("panic: {}", info);
    exit(false)
}
