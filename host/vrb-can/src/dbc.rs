//! The DBC description of every frame the master and its drives exchange
//! (so candump logs can be read by cantools, SavvyCAN, Vector tools). The
//! committed `fixtures/can/vrb_cia402.dbc` is [`dbc`] for 7 drives; a test
//! keeps the two equal.

use std::fmt::Write;

use crate::pdo::rad_per_count;

/// Drives described in the committed file (the Panda's 7 joints).
pub const FIXTURE_NODES: u8 = 7;

/// DBC text for drives `1..=nodes`.
pub fn dbc(nodes: u8) -> String {
    let mut s = String::new();
    let drives: Vec<String> = (1..=nodes).map(|n| format!("Drive{n}")).collect();
    let all = drives.join(",");
    let rpc = rad_per_count();
    s.push_str("VERSION \"vrb-cia402 1\"\n\nNS_ :\n\nBS_:\n\n");
    writeln!(s, "BU_: Master {}\n", drives.join(" ")).ok();
    writeln!(s, "BO_ 0 NMT: 2 Master").ok();
    writeln!(s, " SG_ Command : 0|8@1+ (1,0) [0|255] \"\" {all}").ok();
    writeln!(s, " SG_ Node : 8|8@1+ (1,0) [0|127] \"\" {all}\n").ok();
    writeln!(s, "BO_ 128 SYNC: 0 Master\n").ok();
    for n in 1..=nodes as u32 {
        drive_frames(&mut s, n, rpc);
    }
    writeln!(
        s,
        "CM_ BO_ 128 \"SYNC: drives sample and send their TPDOs, apply their last RPDO.\";"
    )
    .ok();
    writeln!(s, "CM_ SG_ 513 TargetTorque \"Object 0x6071, per mille of the rated torque 0x6076 (cantools shows percent).\";").ok();
    writeln!(
        s,
        "CM_ SG_ 385 PositionActual \"Object 0x6064, 524288 counts per revolution.\";"
    )
    .ok();
    s.push('\n');
    writeln!(s, "VAL_ 0 Command 1 \"Start\" 2 \"Stop\" 128 \"PreOperational\" 129 \"ResetNode\" 130 \"ResetCommunication\" ;").ok();
    for n in 1..=nodes as u32 {
        writeln!(
            s,
            "VAL_ {} NmtState 0 \"BootUp\" 4 \"Stopped\" 5 \"Operational\" 127 \"PreOperational\" ;",
            0x700 + n
        )
        .ok();
    }
    s
}

/// The frames of drive `n`: EMCY, the PDOs, the SDO pair, the heartbeat.
fn drive_frames(s: &mut String, n: u32, rpc: f64) {
    let d = format!("Drive{n}");
    writeln!(s, "BO_ {} EMCY_{n}: 8 {d}", 0x80 + n).ok();
    writeln!(s, " SG_ ErrorCode : 0|16@1+ (1,0) [0|65535] \"\" Master").ok();
    writeln!(s, " SG_ ErrorRegister : 16|8@1+ (1,0) [0|255] \"\" Master").ok();
    writeln!(
        s,
        " SG_ Vendor : 24|40@1+ (1,0) [0|1099511627775] \"\" Master\n"
    )
    .ok();
    writeln!(s, "BO_ {} TPDO1_{n}: 6 {d}", 0x180 + n).ok();
    writeln!(s, " SG_ Statusword : 0|16@1+ (1,0) [0|65535] \"\" Master").ok();
    writeln!(
        s,
        " SG_ PositionActual : 16|32@1- ({rpc:e},0) [{:e}|{:e}] \"rad\" Master\n",
        rpc * i32::MIN as f64,
        rpc * i32::MAX as f64
    )
    .ok();
    writeln!(s, "BO_ {} RPDO1_{n}: 4 Master", 0x200 + n).ok();
    writeln!(s, " SG_ Controlword : 0|16@1+ (1,0) [0|65535] \"\" {d}").ok();
    writeln!(
        s,
        " SG_ TargetTorque : 16|16@1- (0.1,0) [-3276.8|3276.7] \"%\" {d}\n"
    )
    .ok();
    writeln!(s, "BO_ {} TPDO2_{n}: 6 {d}", 0x280 + n).ok();
    writeln!(
        s,
        " SG_ VelocityActual : 0|32@1- ({rpc:e},0) [{:e}|{:e}] \"rad/s\" Master",
        rpc * i32::MIN as f64,
        rpc * i32::MAX as f64
    )
    .ok();
    writeln!(
        s,
        " SG_ TorqueActual : 32|16@1- (0.1,0) [-3276.8|3276.7] \"%\" Master\n"
    )
    .ok();
    for (name, base, from, to) in [
        ("SDO_TX", 0x580, d.as_str(), "Master"),
        ("SDO_RX", 0x600, "Master", d.as_str()),
    ] {
        writeln!(s, "BO_ {} {name}_{n}: 8 {from}", base + n).ok();
        writeln!(s, " SG_ Command : 0|8@1+ (1,0) [0|255] \"\" {to}").ok();
        writeln!(s, " SG_ Index : 8|16@1+ (1,0) [0|65535] \"\" {to}").ok();
        writeln!(s, " SG_ SubIndex : 24|8@1+ (1,0) [0|255] \"\" {to}").ok();
        writeln!(s, " SG_ Data : 32|32@1+ (1,0) [0|4294967295] \"\" {to}\n").ok();
    }
    writeln!(s, "BO_ {} HEARTBEAT_{n}: 1 {d}", 0x700 + n).ok();
    writeln!(s, " SG_ NmtState : 0|7@1+ (1,0) [0|127] \"\" Master\n").ok();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_committed_dbc_is_the_generated_one() {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../fixtures/can/vrb_cia402.dbc");
        let want = dbc(FIXTURE_NODES);
        if std::env::var_os("VRB_WRITE_FIXTURES").is_some() {
            std::fs::write(&p, &want).unwrap();
        }
        let got = std::fs::read_to_string(&p).unwrap_or_default();
        assert!(
            got == want,
            "{} differs from dbc({FIXTURE_NODES}): regenerate with VRB_WRITE_FIXTURES=1 cargo test -p vrb-can dbc",
            p.display()
        );
    }
}
