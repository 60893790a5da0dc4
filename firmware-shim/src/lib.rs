//! vrb-firmware: vrb-core as Cortex-M4F firmware for QEMU's `mps2-an386`.
//!
//! - [`uart`]: the board's CMSDK APB UART0 (polled), where the wire protocol runs.
//! - [`watchdog`]: the board's CMSDK APB watchdog, fed by every control cycle.
//! - [`clock`]: SysTick as the 1 kHz control tick and as a cycle counter.
//! - [`semihost`]: ending a QEMU test run with its verdict (self-test, checks, bench).
//! - [`app`]: what the firmware does with messages and ticks: the controller,
//!   its simulated arm (or an external one over the wire), state reports and
//!   the affordance network. Shared by the firmware, its self-test and benchmark.
//!
//! The control cycle runs in the SysTick handler, above the main loop that
//! decodes frames and runs inference, so a long inference never delays a cycle.
#![no_std]

pub mod app;
pub mod clock;
pub mod semihost;
pub mod uart;
pub mod watchdog;

/// The model blob the firmware was built with (`VRB_BLOB`: `make firmware`
/// passes the committed trained tiny model; empty if none).
pub static BLOB: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/model.vrbq"));
/// The self-test's input crop followed by the host engine's output digest
/// (`VRB_EXPECT`, written by `vrb-host expect`; empty if none).
pub static EXPECT: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/expect.bin"));
