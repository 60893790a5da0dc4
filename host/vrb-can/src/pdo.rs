//! The process data this project maps (the same on every drive, set up by
//! the master over SDO in a real deployment or fixed in the drive's
//! defaults): units and scaling included. Written down once more, for
//! tools, in `fixtures/can/vrb_cia402.dbc` ([`crate::dbc`]).
//!
//! | PDO | COB-ID | bytes | content |
//! |---|---|---|---|
//! | RPDO1 | 0x200+n | 4 | controlword 0x6040 (u16), target torque 0x6071 (i16, ‰ of rated) |
//! | TPDO1 | 0x180+n | 6 | statusword 0x6041 (u16), position actual 0x6064 (i32, counts) |
//! | TPDO2 | 0x280+n | 6 | velocity actual 0x606C (i32, counts/s), torque actual 0x6077 (i16, ‰) |
//!
//! TPDOs are synchronous (sent after each SYNC), RPDOs take effect at the next SYNC.

use crate::canopen::{NodeId, cob};
use crate::frame::{DecodeError, Frame};

/// Encoder counts per revolution (a 19-bit absolute encoder on the output side).
pub const COUNTS_PER_REV: f64 = 524_288.0;

/// Radians per count.
pub fn rad_per_count() -> f64 {
    std::f64::consts::TAU / COUNTS_PER_REV
}

/// Counts for an angle (saturating).
pub fn counts(rad: f64) -> i32 {
    (rad / rad_per_count())
        .round()
        .clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

/// Torque in per mille of `rated_nm` (saturating at the i16 range; 0 for a non-finite torque or a bad rating).
pub fn permille(tau_nm: f64, rated_nm: f64) -> i16 {
    if rated_nm.is_nan() || rated_nm <= 0.0 || !tau_nm.is_finite() {
        return 0;
    }
    (tau_nm / rated_nm * 1000.0)
        .round()
        .clamp(-32768.0, 32767.0) as i16
}

/// RPDO1: the master's command to a drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(missing_docs)]
pub struct Rpdo1 {
    pub controlword: u16,
    /// Target torque, ‰ of rated.
    pub target_torque: i16,
}

impl Rpdo1 {
    /// The frame for node `n`.
    pub fn encode(&self, n: NodeId) -> Frame {
        let c = self.controlword.to_le_bytes();
        let t = self.target_torque.to_le_bytes();
        Frame::new(cob::rpdo(1, n), &[c[0], c[1], t[0], t[1]]).expect("4 bytes fit")
    }

    /// Decodes (a drive's view).
    pub fn decode(f: &Frame) -> Result<Self, DecodeError> {
        let d: [u8; 4] = f.payload("RPDO1")?;
        Ok(Self {
            controlword: u16::from_le_bytes([d[0], d[1]]),
            target_torque: i16::from_le_bytes([d[2], d[3]]),
        })
    }
}

/// TPDO1: status and position.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(missing_docs)]
pub struct Tpdo1 {
    pub statusword: u16,
    /// Position actual, counts.
    pub position: i32,
}

impl Tpdo1 {
    /// The frame for node `n`.
    pub fn encode(&self, n: NodeId) -> Frame {
        let s = self.statusword.to_le_bytes();
        let p = self.position.to_le_bytes();
        Frame::new(cob::tpdo(1, n), &[s[0], s[1], p[0], p[1], p[2], p[3]]).expect("6 bytes fit")
    }

    /// From its frame; the error names what is wrong with it.
    pub fn decode(f: &Frame) -> Result<Self, DecodeError> {
        let d: [u8; 6] = f.payload("TPDO1")?;
        Ok(Self {
            statusword: u16::from_le_bytes([d[0], d[1]]),
            position: i32::from_le_bytes([d[2], d[3], d[4], d[5]]),
        })
    }
}

/// TPDO2: velocity and torque.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tpdo2 {
    /// Velocity actual, counts/s.
    pub velocity: i32,
    /// Torque actual, ‰ of rated.
    pub torque: i16,
}

impl Tpdo2 {
    /// The frame for node `n`.
    pub fn encode(&self, n: NodeId) -> Frame {
        let v = self.velocity.to_le_bytes();
        let t = self.torque.to_le_bytes();
        Frame::new(cob::tpdo(2, n), &[v[0], v[1], v[2], v[3], t[0], t[1]]).expect("6 bytes fit")
    }

    /// From its frame; the error names what is wrong with it.
    pub fn decode(f: &Frame) -> Result<Self, DecodeError> {
        let d: [u8; 6] = f.payload("TPDO2")?;
        Ok(Self {
            velocity: i32::from_le_bytes([d[0], d[1], d[2], d[3]]),
            torque: i16::from_le_bytes([d[4], d[5]]),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn pdos_round_trip(cw in any::<u16>(), t in any::<i16>(), p in any::<i32>(), n in 1u8..=127) {
            let n = NodeId::new(n).unwrap();
            let r = Rpdo1 { controlword: cw, target_torque: t };
            prop_assert_eq!(Rpdo1::decode(&r.encode(n)).unwrap(), r);
            let a = Tpdo1 { statusword: cw, position: p };
            prop_assert_eq!(Tpdo1::decode(&a.encode(n)).unwrap(), a);
            let b = Tpdo2 { velocity: p, torque: t };
            prop_assert_eq!(Tpdo2::decode(&b.encode(n)).unwrap(), b);
        }
    }

    #[test]
    fn scaling_saturates_and_refuses_nonsense() {
        assert_eq!(permille(43.5, 87.0), 500);
        assert_eq!(permille(1e9, 87.0), i16::MAX);
        assert_eq!(permille(f64::NAN, 87.0), 0);
        assert_eq!(permille(1.0, 0.0), 0);
        assert_eq!(counts(std::f64::consts::PI), 262_144);
        assert_eq!(counts(1e12), i32::MAX);
    }
}
