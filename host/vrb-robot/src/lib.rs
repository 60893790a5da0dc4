//! vrb-robot: from an affordance in pixels to robot motion. URDF to the
//! core's chain table ([`urdf`]), forward-kinematics reports ([`fk`]),
//! cameras, calibration and lifting ([`camera`]; a whole affordance to 3D:
//! [`lift`]), handle bars seen in depth
//! ([`handle`]), the execution primitive with IK and plan checks
//! ([`primitive`]) and the choice of contact, rotation and plane ([`act`]), the control-cycle benchmark
//! ([`bench`]), the link to the controller firmware under QEMU ([`firmware`]), and
//! the arm links ([`link`]; the wire protocol over a serial port or TCP:
//! [`serial`], [`transport`]).

pub mod act;
pub mod bench;
pub mod camera;
#[cfg(feature = "conformance")]
pub mod conformance;
pub mod firmware;
pub mod fk;
pub mod handle;
pub mod ik;
pub mod lift;
pub mod link;
pub mod primitive;
pub mod serial;
pub mod transport;
pub mod urdf;

pub use fk::{FkError, FkReport, fk_report};
pub use urdf::{RobotChain, UrdfError};
