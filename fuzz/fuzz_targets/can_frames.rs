//! The master's CAN frame decoders (what the DBC describes: TPDO1/2 of the
//! drives, emergencies, SDO answers) on any frame: never a panic, and a
//! PDO that decodes encodes back to the same bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vrb_can::canopen::{Emcy, NodeId, Service, sdo_reply, service};
use vrb_can::frame::Frame;
use vrb_can::pdo::{Tpdo1, Tpdo2};

fuzz_target!(|data: &[u8]| {
    for rec in data.chunks(11) {
        if rec.len() < 3 {
            return;
        }
        let id = u16::from_le_bytes([rec[0], rec[1]]) & 0x7ff;
        let len = (rec[2] as usize % 9).min(rec.len() - 3);
        let Ok(f) = Frame::new(id, &rec[3..3 + len]) else {
            continue;
        };
        let n = NodeId::new((id & 0x7f) as u8).ok();
        match (service(f.id()), n) {
            (Service::Tpdo(1, _), Some(n)) => {
                if let Ok(p) = Tpdo1::decode(&f) {
                    assert_eq!(p.encode(n), f);
                }
            }
            (Service::Tpdo(2, _), Some(n)) => {
                if let Ok(p) = Tpdo2::decode(&f) {
                    assert_eq!(p.encode(n), f);
                }
            }
            (Service::Emcy(node), _) => {
                let _ = Emcy::decode(node, &f);
            }
            _ => {
                let _ = sdo_reply(&f);
            }
        }
    }
});
