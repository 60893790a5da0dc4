//! CMSDK APB UART0 of the MPS2 boards (QEMU's `-serial` 0), polled.

use core::ptr::{read_volatile, write_volatile};

const BASE: usize = 0x4000_4000;
const DATA: *mut u32 = BASE as *mut u32;
const STATE: *mut u32 = (BASE + 0x04) as *mut u32;
const CTRL: *mut u32 = (BASE + 0x08) as *mut u32;
const BAUDDIV: *mut u32 = (BASE + 0x10) as *mut u32;
const TX_FULL: u32 = 1 << 0;
const RX_FULL: u32 = 1 << 1;

/// A handle to UART0 (the registers are global; the handle only marks use).
pub struct Uart(());

impl Uart {
    /// Enables transmit and receive. QEMU ignores the baud rate but refuses
    /// to run the UART with a divider below 16.
    pub fn init() -> Self {
        // SAFETY: MMIO registers of UART0 on this board; nothing else drives them.
        unsafe {
            write_volatile(BAUDDIV, 16);
            write_volatile(CTRL, 0b11);
        }
        Uart(())
    }

    /// A second handle for an interrupt handler, after [`Uart::init`]. Frames
    /// from two contexts must not interleave: send inside a critical section.
    pub fn shared() -> Self {
        Uart(())
    }

    /// The next received byte, if one is waiting.
    pub fn read(&mut self) -> Option<u8> {
        // SAFETY: as in `init`.
        unsafe {
            if read_volatile(STATE) & RX_FULL != 0 {
                Some(read_volatile(DATA) as u8)
            } else {
                None
            }
        }
    }

    /// Writes `b` if the transmitter has room; false (nothing written) if not.
    pub fn try_write(&mut self, b: u8) -> bool {
        // SAFETY: as in `init`.
        unsafe {
            if read_volatile(STATE) & TX_FULL != 0 {
                return false;
            }
            write_volatile(DATA, b as u32);
        }
        true
    }

    /// Sends `bytes`, waiting while the transmitter is full (for the panic
    /// handler only: everything else goes through [`crate::app::TxBuffer`]).
    pub fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            // SAFETY: as in `init`. The wait is bounded by the UART draining.
            unsafe {
                while read_volatile(STATE) & TX_FULL != 0 {}
                write_volatile(DATA, b as u32);
            }
        }
    }
}

impl crate::app::Rx for Uart {
    fn read(&mut self) -> Option<u8> {
        Uart::read(self)
    }
}

impl crate::app::Tx for Uart {
    fn send(&mut self, bytes: &[u8]) {
        self.write(bytes);
    }
}
