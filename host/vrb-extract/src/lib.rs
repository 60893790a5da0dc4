//! vrb-extract: affordance labels from egocentric videos, the data pipeline
//! of VRB (built on hoi-forecast's recipe). It owns: contact detection on
//! 100DOH detections ([`contact`], [`savgol`]), skin segmentation
//! ([`skin`]), the contact-point mixture ([`gmm`]), camera motion
//! ([`homography`]), the per-video pipeline with sharding and resume
//! ([`pipeline`], [`shard`]), the label format and its loader ([`labels`]),
//! and scoring against synthetic ground truth ([`score`]).

pub mod contact;
pub mod gmm;
pub mod homography;
pub mod labels;
pub mod pipeline;
pub mod savgol;
pub mod score;
pub mod shard;
pub mod skin;

pub use labels::{Labels, Sample};
pub use pipeline::{Config, Summary};
pub use shard::Shard;

/// What can go wrong; each error names its file.
#[derive(Debug, thiserror::Error)]
pub enum ExtractError {
    /// An EPIC input or an output could not be read or written.
    #[error(transparent)]
    Epic(#[from] vrb_epic::EpicError),
    /// A file could not be read or written, or is malformed.
    #[error(transparent)]
    File(#[from] vrb_durable::FileError),
}

impl ExtractError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        vrb_durable::FileError::io(path, source).into()
    }
    pub(crate) fn format(path: &std::path::Path, what: impl Into<String>) -> Self {
        vrb_durable::FileError::format(path, what).into()
    }
}
