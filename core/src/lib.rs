//! vrb-core: everything a robot controller runs of VRB, `#![no_std]`, no heap.
//!
//! - [`fixed`]: fixed-point arithmetic (TFLite's requantization rules).
//! - [`quant`]: how real ranges map to int8 (used by the host builder and tests).
//! - [`nn`]: int8 kernels with a scalar reference and AVX2 / Arm DSP fast paths.
//! - [`model`]: the `.vrbq` blob (borrowed zero-copy), its validation and executor.
//! - [`affordance`]: network outputs as contact points and waypoints in crop pixels.
//! - [`fmath`]: f32 sqrt and sin/cos fast on FPUs without f64.
//! - [`kin`]: serial-chain forward kinematics and the geometric Jacobian.
//! - [`traj`]: the waypoint queue and min-jerk interpolation.
//! - [`control`]: joint and Cartesian impedance, limits, safe stop.
//! - [`wire`]: host <-> controller messages, COBS + CRC-32 framing.
//! - [`plant`]: a simple simulated arm to close the loop in tests.
//! - [`stats`]: median and percentile of benchmark samples.
//!
//! Nothing here allocates; the optional `alloc` feature adds the blob writer
//! for host tools, and `std` adds run-time CPU feature detection.
#![no_std]

#[cfg(feature = "alloc")]
extern crate alloc;
#[cfg(all(test, not(feature = "alloc")))]
extern crate alloc;
#[cfg(any(test, feature = "std"))]
extern crate std;

pub mod affordance;
pub mod control;
pub mod fixed;
pub mod fmath;
pub mod kin;
pub mod model;
pub mod nn;
pub mod plant;
pub mod quant;
pub mod stats;
pub mod traj;
pub mod wire;
