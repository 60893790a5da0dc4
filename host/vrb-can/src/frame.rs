//! Classic CAN data frames with 11-bit identifiers: all CANopen uses.

use std::fmt;

/// Why a frame could not be built.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The identifier does not fit 11 bits.
    #[error("CAN id {0:#x} does not fit 11 bits")]
    Id(u32),
    /// More than 8 data bytes.
    #[error("{0} data bytes: a classic CAN frame carries at most 8")]
    Len(usize),
}

/// Why a frame is not the message it was read as.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Its data is not the message's length.
    #[error("{what} {frame:?}: {got} bytes, expected {expected}")]
    Length {
        /// The message it was read as (`TPDO1`, `SDO answer`).
        what: &'static str,
        /// The frame.
        frame: Frame,
        /// Its data bytes.
        got: usize,
        /// The message's.
        expected: usize,
    },
    /// An SDO answer whose command byte is no expedited reply.
    #[error("SDO answer {frame:?}: command {command:#04x} is not an expedited reply")]
    SdoCommand {
        /// The frame.
        frame: Frame,
        /// Its command specifier byte.
        command: u8,
    },
}

/// A data frame: identifier (COB-ID) and up to 8 bytes.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

impl Frame {
    /// A frame with `id` and `data`.
    pub fn new(id: u16, data: &[u8]) -> Result<Self, FrameError> {
        if id > 0x7ff {
            return Err(FrameError::Id(id as u32));
        }
        if data.len() > 8 {
            return Err(FrameError::Len(data.len()));
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Ok(Self {
            id,
            len: data.len() as u8,
            data: d,
        })
    }

    /// The 11-bit identifier.
    pub fn id(&self) -> u16 {
        self.id
    }

    /// The data bytes.
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    /// The data as exactly `N` bytes; the error names the frame as `what`.
    pub fn payload<const N: usize>(&self, what: &'static str) -> Result<[u8; N], DecodeError> {
        self.data().try_into().map_err(|_| DecodeError::Length {
            what,
            frame: *self,
            got: self.len as usize,
            expected: N,
        })
    }

    /// Bits on the wire without stuffing (SOF, id, control, data, CRC, ACK, EOF, IFS).
    pub fn wire_bits(&self) -> u32 {
        47 + 8 * self.len as u32
    }
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_payload_of_the_wrong_length_is_refused_naming_the_frame() {
        let f = Frame::new(0x181, &[1, 2, 3]).unwrap();
        assert_eq!(f.payload::<3>("TPDO1"), Ok([1, 2, 3]));
        let e = f.payload::<6>("TPDO1").unwrap_err().to_string();
        assert!(
            e.starts_with("TPDO1 ") && e.ends_with(": 3 bytes, expected 6"),
            "{e}"
        );
    }

    #[test]
    fn ids_and_lengths_are_checked() {
        assert_eq!(Frame::new(0x800, &[]), Err(FrameError::Id(0x800)));
        assert_eq!(Frame::new(1, &[0; 9]), Err(FrameError::Len(9)));
        let f = Frame::new(0x181, &[1, 2, 3]).unwrap();
        assert_eq!(f.data(), &[1, 2, 3]);
        assert_eq!(format!("{f:?}"), "181#010203");
    }
}
