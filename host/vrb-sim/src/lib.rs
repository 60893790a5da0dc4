//! vrb-sim: the Franka Kitchen in MuJoCo (mujoco-rs, libmujoco 3.17.0) as the
//! project's world. It owns loading the kitchen (assets from
//! gymnasium-robotics, made torque-driven), stepping it at 1 kHz under
//! vrb-core's controller, rendering RGB, depth and robot masks from named
//! cameras, the tasks and their success checks, scene variation. The human
//! videos are rendered elsewhere (`vrb-video`), in rooms that share nothing
//! with this kitchen.

pub mod assets;
pub mod bench;
pub mod camera;
pub mod detect;
pub mod hil;
pub mod images;
pub mod kitchen;
pub mod link;
pub mod observe;
pub mod render;
pub mod rig;
pub mod sensor;
pub mod snapshot;
pub mod tasks;
pub mod variation;

pub use camera::{CameraInfo, Intrinsics};
pub use kitchen::{Kitchen, Visual};
pub use render::{Layers, Renderer, Rendering};
pub use tasks::Task;
pub use variation::{Perturbation, SceneId, TrainSeed, UnknownScene, Variation};

/// What can go wrong in the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The kitchen assets are missing or not the expected version.
    #[error("kitchen assets: {0}")]
    Assets(String),
    /// MuJoCo refused the model, or a named object is missing.
    #[error("kitchen model: {0}")]
    Model(String),
    /// Offscreen rendering failed (EGL / OpenGL).
    #[error("renderer: {0}")]
    Render(String),
    /// A caller's argument is out of range.
    #[error("{0}")]
    Input(String),
    /// An EPIC-format file could not be written or read.
    #[error(transparent)]
    Epic(#[from] vrb_epic::EpicError),
    /// A file could not be read or written.
    #[error(transparent)]
    File(#[from] vrb_durable::FileError),
}

impl SimError {
    /// `path` could not be read or written.
    pub fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        vrb_durable::FileError::io(path, source).into()
    }
}
