//! The host <-> controller protocol: postcard messages ([`msg`]) in frames
//! ([`frame`]) of `COBS(postcard(Envelope) ++ CRC-32 LE) 0x00`.
//!
//! Every frame carries [`PROTOCOL_VERSION`] and a sequence number the
//! controller echoes in its acknowledgements and errors. A frame with a bad
//! COBS code, CRC, version or body is counted and dropped; the decoder then
//! resynchronises on the next `0x00`.

pub mod frame;
pub mod msg;

pub use frame::{DecodeStats, Decoder, FrameError, MAX_FRAME, encode};
pub use msg::*;

/// Version of the message set; a frame with another version is refused.
pub const PROTOCOL_VERSION: u8 = 2;
