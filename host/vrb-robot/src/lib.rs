//! vrb-robot: robots as data for VRB's controllers. Today: URDF to the core's
//! chain table ([`urdf`]), forward-kinematics reports ([`fk`]), the
//! control-cycle benchmark ([`bench`]), and the link to the controller
//! firmware under QEMU ([`firmware`]).

pub mod bench;
pub mod firmware;
pub mod fk;
pub mod urdf;

pub use fk::{FkError, FkReport, fk_report};
pub use urdf::{RobotChain, UrdfError};
