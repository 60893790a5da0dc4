//! vrb-robot: robots as data for VRB's controllers. Today: URDF to the core's
//! chain table ([`urdf`]) and forward-kinematics reports ([`fk`]), and the
//! control-cycle benchmark ([`bench`]).

pub mod bench;
pub mod fk;
pub mod urdf;

pub use fk::{FkError, FkReport, fk_report};
pub use urdf::{RobotChain, UrdfError};
