//! vrb-model: the affordance network in burn and its int8 export.
//!
//! - [`config`]: the `paper` and `tiny` sizes.
//! - [`net`]: the f32 network (burn), the twin of the core's int8 graph.
//! - [`official`]: the released VRB network and its PyTorch checkpoint loader.
//! - [`official_quant`]: the released network to an int8 blob.
//! - [`calib`]: activation ranges recorded on calibration images.
//! - [`quantize`]: batch-norm folding, per-channel int8 weights and the `.vrbq` blob.
//! - [`export`]: f32 weights as SafeTensors, with the configuration in the metadata.
//! - [`predict`]: a model (int8 or f32) on a whole image, mapped back to its pixels.
//! - [`batch`]: a model over a folder of images, resumable.
//! - [`overlay`]: a prediction drawn over its image.
//! - [`train`]: training on extracted labels (Adam, cosine, matched loss, checkpoints).

pub mod batch;
pub mod bench;
pub mod calib;
pub mod ceiling;
pub mod config;
pub mod export;
pub mod int8;
pub mod net;
pub mod official;
pub mod official_quant;
pub mod overlay;
pub mod predict;
pub mod quantize;
pub mod spin_pool;
pub mod train;

/// What can go wrong in training; each error names its file or value.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)]
pub enum TrainError {
    /// Labels or crops that cannot be used.
    #[error("training data: {0}")]
    Data(String),
    /// An input image, box or file a user gave that cannot be used (the
    /// message names it).
    #[error("{0}")]
    Input(String),
    /// A setting that does not parse or is out of range.
    #[error(transparent)]
    Value(#[from] vrb_choice::InvalidValue),
    /// A checkpoint that cannot be written or read, or is of another configuration.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// The loss became NaN or infinite.
    #[error("training diverged at epoch {epoch}, step {step} (loss not finite)")]
    Diverged { epoch: usize, step: usize },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
}

impl TrainError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        TrainError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}
