//! vrb-model: the affordance network in burn and its int8 export.
//!
//! - [`config`]: the `paper` and `tiny` sizes.
//! - [`net`]: the f32 network (burn), the twin of the core's int8 graph.
//! - [`calib`]: activation ranges recorded on calibration images.
//! - [`quantize`]: batch-norm folding, per-channel int8 weights and the `.vrbq` blob.

pub mod bench;
pub mod calib;
pub mod config;
pub mod net;
pub mod quantize;
