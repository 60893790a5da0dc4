//! CANopen (CiA 301) services the master uses: the predefined connection
//! set's COB-IDs, NMT commands, heartbeat states, expedited SDO transfers
//! and emergency messages. Pure encoding and decoding, no I/O.

use crate::frame::{DecodeError, Frame};

/// A node id, 1..=127.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(u8);

/// A number outside CANopen's node ids.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("CANopen node id {0}: must be 1..=127")]
pub struct BadNodeId(pub u8);

impl NodeId {
    /// Checks the range.
    pub fn new(n: u8) -> Result<Self, BadNodeId> {
        if (1..=127).contains(&n) {
            Ok(Self(n))
        } else {
            Err(BadNodeId(n))
        }
    }

    /// The id, 1 to 127.
    pub fn get(self) -> u8 {
        self.0
    }
}

/// COB-IDs of the predefined connection set.
pub mod cob {
    use super::NodeId;

    /// NMT node control (master to all).
    pub const NMT: u16 = 0x000;
    /// SYNC (master to all).
    pub const SYNC: u16 = 0x080;
    /// Emergency of a node.
    pub fn emcy(n: NodeId) -> u16 {
        0x080 + n.0 as u16
    }
    /// Transmit PDO 1..=4 of a node (drive to master).
    pub fn tpdo(k: u8, n: NodeId) -> u16 {
        0x080 + 0x100 * k as u16 + n.0 as u16
    }
    /// Receive PDO 1..=4 of a node (master to drive).
    pub fn rpdo(k: u8, n: NodeId) -> u16 {
        0x100 + 0x100 * k as u16 + n.0 as u16
    }
    /// SDO server to client (the node's answers).
    pub fn sdo_tx(n: NodeId) -> u16 {
        0x580 + n.0 as u16
    }
    /// SDO client to server (requests to the node).
    pub fn sdo_rx(n: NodeId) -> u16 {
        0x600 + n.0 as u16
    }
    /// Heartbeat / boot-up of a node.
    pub fn heartbeat(n: NodeId) -> u16 {
        0x700 + n.0 as u16
    }
}

/// What a frame from a node is, by its COB-ID.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Service {
    /// NMT command.
    Nmt,
    /// SYNC.
    Sync,
    /// Emergency from a node.
    Emcy(NodeId),
    /// Transmit PDO `k` of a node.
    Tpdo(u8, NodeId),
    /// Receive PDO `k` of a node.
    Rpdo(u8, NodeId),
    /// SDO answer from a node.
    SdoTx(NodeId),
    /// SDO request to a node.
    SdoRx(NodeId),
    /// Heartbeat of a node.
    Heartbeat(NodeId),
    /// Not in the predefined set.
    Other,
}

/// Classifies a COB-ID.
pub fn service(id: u16) -> Service {
    let node = NodeId::new((id & 0x7f) as u8);
    match (id & 0x780, node) {
        (0x000, _) if id == 0 => Service::Nmt,
        (0x080, _) if id == cob::SYNC => Service::Sync,
        (0x080, Ok(n)) => Service::Emcy(n),
        (0x180, Ok(n)) => Service::Tpdo(1, n),
        (0x200, Ok(n)) => Service::Rpdo(1, n),
        (0x280, Ok(n)) => Service::Tpdo(2, n),
        (0x300, Ok(n)) => Service::Rpdo(2, n),
        (0x380, Ok(n)) => Service::Tpdo(3, n),
        (0x400, Ok(n)) => Service::Rpdo(3, n),
        (0x480, Ok(n)) => Service::Tpdo(4, n),
        (0x500, Ok(n)) => Service::Rpdo(4, n),
        (0x580, Ok(n)) => Service::SdoTx(n),
        (0x600, Ok(n)) => Service::SdoRx(n),
        (0x700, Ok(n)) => Service::Heartbeat(n),
        _ => Service::Other,
    }
}

/// NMT node-control commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum NmtCommand {
    /// To operational (PDOs run).
    Start = 0x01,
    /// To stopped.
    Stop = 0x02,
    /// To pre-operational (SDO only).
    PreOperational = 0x80,
    /// Reset the application.
    ResetNode = 0x81,
    ResetCommunication = 0x82,
}

impl NmtCommand {
    /// From the command byte.
    pub fn from_byte(b: u8) -> Option<Self> {
        use NmtCommand::*;
        [Start, Stop, PreOperational, ResetNode, ResetCommunication]
            .into_iter()
            .find(|c| *c as u8 == b)
    }
}

/// The NMT frame addressing `node` (None: all nodes).
pub fn nmt(cmd: NmtCommand, node: Option<NodeId>) -> Frame {
    Frame::new(cob::NMT, &[cmd as u8, node.map_or(0, |n| n.0)]).expect("2 bytes fit")
}

/// The SYNC frame (no data).
pub fn sync() -> Frame {
    Frame::new(cob::SYNC, &[]).expect("empty fits")
}

/// A node's NMT state as its heartbeat reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum NmtState {
    /// Boot-up message (sent once after reset).
    BootUp = 0x00,
    Stopped = 0x04,
    Operational = 0x05,
    PreOperational = 0x7f,
}

impl NmtState {
    /// From the heartbeat byte (the toggle bit ignored).
    pub fn from_byte(b: u8) -> Option<Self> {
        use NmtState::*;
        [BootUp, Stopped, Operational, PreOperational]
            .into_iter()
            .find(|s| *s as u8 == b & 0x7f)
    }
}

/// A node's heartbeat frame.
pub fn heartbeat(n: NodeId, s: NmtState) -> Frame {
    Frame::new(cob::heartbeat(n), &[s as u8]).expect("1 byte fits")
}

/// An object dictionary entry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(missing_docs)]
pub struct Object {
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
}

/// The objects this master writes or reads.
pub mod od {
    use super::Object;
    /// Producer heartbeat time, ms (u16).
    pub const HEARTBEAT_PRODUCER: Object = Object {
        index: 0x1017,
        sub: 0,
    };
    /// Abort connection option code (i16): what the drive does on a
    /// communication loss (2 = disable voltage, 3 = quick stop).
    pub const ABORT_CONNECTION: Object = Object {
        index: 0x6007,
        sub: 0,
    };
    /// Controlword (u16).
    pub const CONTROLWORD: Object = Object {
        index: 0x6040,
        sub: 0,
    };
    /// Statusword (u16).
    pub const STATUSWORD: Object = Object {
        index: 0x6041,
        sub: 0,
    };
    /// Modes of operation (i8); 10 = cyclic synchronous torque.
    pub const MODES_OF_OPERATION: Object = Object {
        index: 0x6060,
        sub: 0,
    };
    /// Modes of operation display (i8).
    pub const MODES_DISPLAY: Object = Object {
        index: 0x6061,
        sub: 0,
    };
    /// Position actual value (i32, counts).
    pub const POSITION_ACTUAL: Object = Object {
        index: 0x6064,
        sub: 0,
    };
    /// Velocity actual value (i32, counts/s).
    pub const VELOCITY_ACTUAL: Object = Object {
        index: 0x606c,
        sub: 0,
    };
    /// Target torque (i16, per mille of the rated torque).
    pub const TARGET_TORQUE: Object = Object {
        index: 0x6071,
        sub: 0,
    };
    /// Rated torque (u32, mNm).
    pub const RATED_TORQUE: Object = Object {
        index: 0x6076,
        sub: 0,
    };
    /// Torque actual value (i16, per mille).
    pub const TORQUE_ACTUAL: Object = Object {
        index: 0x6077,
        sub: 0,
    };
    /// Communication cycle period (u32, µs).
    pub const CYCLE_PERIOD: Object = Object {
        index: 0x1006,
        sub: 0,
    };
}

/// Modes of operation value of cyclic synchronous torque.
pub const MODE_CST: i8 = 10;

/// An expedited SDO download (write) request of `data` (1..=4 bytes).
pub fn sdo_write(n: NodeId, o: Object, data: &[u8]) -> Frame {
    let len = data.len().clamp(1, 4);
    // ccs = 1, e = 1, s = 1, n = 4 - len.
    let cmd = 0x23 | (((4 - len) as u8) << 2);
    let mut d = [0u8; 8];
    d[0] = cmd;
    d[1..3].copy_from_slice(&o.index.to_le_bytes());
    d[3] = o.sub;
    d[4..4 + len].copy_from_slice(&data[..len]);
    Frame::new(cob::sdo_rx(n), &d).expect("8 bytes fit")
}

/// An expedited SDO upload (read) request.
pub fn sdo_read(n: NodeId, o: Object) -> Frame {
    let mut d = [0u8; 8];
    d[0] = 0x40;
    d[1..3].copy_from_slice(&o.index.to_le_bytes());
    d[3] = o.sub;
    Frame::new(cob::sdo_rx(n), &d).expect("8 bytes fit")
}

/// A node's answer to an SDO request.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoReply {
    /// Download (write) confirmed.
    Written(Object),
    /// Upload (read) answered with up to 4 bytes.
    Read(Object, [u8; 4], u8),
    /// Transfer aborted with the CiA 301 abort code.
    Abort(Object, u32),
}

/// Decodes an SDO server-to-client frame.
pub fn sdo_reply(f: &Frame) -> Result<SdoReply, DecodeError> {
    let d: [u8; 8] = f.payload("SDO answer")?;
    let o = Object {
        index: u16::from_le_bytes([d[1], d[2]]),
        sub: d[3],
    };
    let payload = [d[4], d[5], d[6], d[7]];
    match d[0] {
        0x60 => Ok(SdoReply::Written(o)),
        0x80 => Ok(SdoReply::Abort(o, u32::from_le_bytes(payload))),
        c if c & 0xe0 == 0x40 && c & 0x02 != 0 => {
            let n = if c & 0x01 != 0 { 4 - ((c >> 2) & 3) } else { 4 };
            Ok(SdoReply::Read(o, payload, n))
        }
        command => Err(DecodeError::SdoCommand { frame: *f, command }),
    }
}

/// Words for the common SDO abort codes.
pub fn abort_text(code: u32) -> &'static str {
    match code {
        0x0504_0000 => "SDO protocol timed out",
        0x0601_0002 => "attempt to write a read-only object",
        0x0602_0000 => "object does not exist",
        0x0604_0043 => "general parameter incompatibility",
        0x0609_0011 => "sub-index does not exist",
        0x0609_0030 => "value range of parameter exceeded",
        0x0800_0022 => "data cannot be stored because of the present device state",
        _ => "abort",
    }
}

/// An emergency message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(missing_docs)]
pub struct Emcy {
    pub node: NodeId,
    /// Error code (CiA 301 / 402; 0 = error reset).
    pub code: u16,
    /// Error register (object 0x1001).
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub vendor: [u8; 5],
}

impl Emcy {
    /// Decodes an EMCY frame of `node`.
    pub fn decode(node: NodeId, f: &Frame) -> Result<Self, DecodeError> {
        let d: [u8; 8] = f.payload("EMCY")?;
        Ok(Self {
            node,
            code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            vendor: [d[3], d[4], d[5], d[6], d[7]],
        })
    }

    /// Encodes it.
    pub fn encode(&self) -> Frame {
        let c = self.code.to_le_bytes();
        let v = self.vendor;
        Frame::new(
            cob::emcy(self.node),
            &[c[0], c[1], self.register, v[0], v[1], v[2], v[3], v[4]],
        )
        .expect("8 bytes fit")
    }

    /// Words for the error code's class (CiA 301 table 21, CiA 402 codes).
    pub fn describe(&self) -> String {
        let class = match self.code {
            0x0000 => "error reset / no error",
            0x2310 => "continuous over-current (motor)",
            0x2000..=0x2fff => "current",
            0x3210 => "DC link over-voltage",
            0x3000..=0x3fff => "voltage",
            0x4310 => "drive temperature",
            0x4000..=0x4fff => "temperature",
            0x5000..=0x5fff => "device hardware",
            0x7305 => "incremental sensor 1 fault",
            0x7000..=0x7fff => "additional modules",
            0x8130 => "heartbeat / life guard error",
            0x8611 => "following error",
            0x8000..=0x8fff => "monitoring",
            0xff00..=0xffff => "device specific",
            _ => "generic",
        };
        format!(
            "node {}: EMCY {:#06x} ({class}), error register {:#04x}",
            self.node.0, self.code, self.register
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cob_ids_classify_back() {
        let n = NodeId::new(5).unwrap();
        assert_eq!(service(cob::tpdo(1, n)), Service::Tpdo(1, n));
        assert_eq!(service(cob::tpdo(2, n)), Service::Tpdo(2, n));
        assert_eq!(service(cob::rpdo(1, n)), Service::Rpdo(1, n));
        assert_eq!(service(cob::emcy(n)), Service::Emcy(n));
        assert_eq!(service(cob::SYNC), Service::Sync);
        assert_eq!(service(cob::NMT), Service::Nmt);
        assert_eq!(service(cob::heartbeat(n)), Service::Heartbeat(n));
        assert_eq!(service(cob::sdo_tx(n)), Service::SdoTx(n));
        assert_eq!(cob::tpdo(1, n), 0x185);
        assert_eq!(cob::rpdo(1, n), 0x205);
        assert!(NodeId::new(0).is_err() && NodeId::new(128).is_err());
    }

    #[test]
    fn sdo_frames_follow_cia301() {
        let n = NodeId::new(1).unwrap();
        let f = sdo_write(n, od::MODES_OF_OPERATION, &[MODE_CST as u8]);
        assert_eq!(f.id(), 0x601);
        assert_eq!(f.data(), &[0x2f, 0x60, 0x60, 0, 10, 0, 0, 0]);
        let f = sdo_write(n, od::HEARTBEAT_PRODUCER, &20u16.to_le_bytes());
        assert_eq!(f.data()[0], 0x2b);
        let f = sdo_write(n, od::CYCLE_PERIOD, &4000u32.to_le_bytes());
        assert_eq!(f.data()[0], 0x23);
        let ok = Frame::new(0x581, &[0x60, 0x60, 0x60, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(
            sdo_reply(&ok),
            Ok(SdoReply::Written(od::MODES_OF_OPERATION))
        );
        let ab = Frame::new(0x581, &[0x80, 0x60, 0x60, 0, 0x30, 0, 0x09, 0x06]).unwrap();
        assert_eq!(
            sdo_reply(&ab),
            Ok(SdoReply::Abort(od::MODES_OF_OPERATION, 0x0609_0030))
        );
        let rd = Frame::new(0x581, &[0x4b, 0x41, 0x60, 0, 0x37, 0x02, 0, 0]).unwrap();
        assert_eq!(
            sdo_reply(&rd),
            Ok(SdoReply::Read(od::STATUSWORD, [0x37, 0x02, 0, 0], 2))
        );
    }

    #[test]
    fn emcy_round_trips_and_is_described() {
        let e = Emcy {
            node: NodeId::new(3).unwrap(),
            code: 0x2310,
            register: 0x03,
            vendor: [1, 2, 3, 4, 5],
        };
        let f = e.encode();
        assert_eq!(f.id(), 0x83);
        assert_eq!(Emcy::decode(e.node, &f), Ok(e));
        assert!(e.describe().contains("over-current"));
    }
}
