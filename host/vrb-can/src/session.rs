//! A scripted drive session on the simulated bus, recorded as a candump
//! log: how the committed `fixtures/can/drive_session.log` was made and
//! what the replay and cantools tests check against.

use std::time::Duration;

use crate::bus::Recorder;
use crate::candump::Entry;
use crate::drive::{SimBus, SimDrive};
use crate::master::{Master, MasterConfig, MasterError};

/// What the scripted session did.
#[derive(Clone, Debug)]
pub struct Session {
    /// Every frame, both directions.
    pub log: Vec<Entry>,
    /// Torque commanded in each torque cycle, Nm.
    pub torques_nm: Vec<f64>,
    /// The drive's position after each torque cycle as the master read it, rad.
    pub positions_rad: Vec<f64>,
    /// The error that ended it (the injected fault's emergency).
    pub ended_by: String,
}

/// EMCY code injected at the end of the session (continuous over-current).
pub const INJECTED_FAULT: u16 = 0x2310;

/// Boots one drive (node 1, rated 12 Nm), enables it, runs `cycles` torque
/// cycles of a ±0.6 Nm square wave, then injects an over-current fault and
/// cycles until the master stops on the emergency.
pub fn record(cycles: usize) -> Session {
    let bus = SimBus::new(vec![SimDrive::new(
        crate::canopen::NodeId::new(1).expect("1 is a node id"),
        12.0,
        0.05,
        0.1,
    )]);
    // A fixed epoch so the committed log is reproducible.
    let mut m = Master::new(
        Recorder::new(bus, "can0", 1_765_000_000.0),
        MasterConfig::chain(1),
    );
    let mut torques = Vec::new();
    let mut positions = Vec::new();
    let mut run = || -> Result<(), MasterError> {
        m.boot()?;
        m.enable(Duration::from_millis(200))?;
        for k in 0..cycles {
            let tau = if (k / 25) % 2 == 0 { 0.6 } else { -0.6 };
            m.cycle(&[tau], true, false)?;
            torques.push(tau);
            positions.push(m.drives[0].q);
        }
        m.bus_mut().inner_mut().drives[0].inject_fault(INJECTED_FAULT);
        for _ in 0..10 {
            m.cycle(&[0.0], true, false)?;
        }
        Ok(())
    };
    let ended_by = match run() {
        Ok(()) => "no fault seen".to_string(),
        Err(e) => e.to_string(),
    };
    Session {
        log: m.bus_mut().entries.clone(),
        torques_nm: torques,
        positions_rad: positions,
        ended_by,
    }
}
