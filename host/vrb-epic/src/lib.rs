//! vrb-epic: EPIC-KITCHENS-100 as it lies on disk, read and written.
//!
//! - [`layout`]: `PXX/rgb_frames/PXX_YY/frame_%010d.jpg` and `PXX/PXX_YY.pkl`,
//!   video ids.
//! - [`detections`]: the 100DOH hand-object detections (`proto/detections.proto`
//!   as prost messages) and the pickle of serialized messages around them.
//! - [`annotations`]: the `EPIC_100_train.csv` action segments.
//! - [`nesting`]: how deep a pickle nests, before it is parsed.
//! - [`truth`]: the ground truth the synthetic generator writes beside its videos.

pub mod annotations;
pub mod detections;
pub mod layout;
pub mod nesting;
pub mod truth;

/// The frame size of EPIC-KITCHENS-100's `rgb_frames` (and the detections' normaliser).
pub const FRAME_WIDTH: u32 = 456;
/// See [`FRAME_WIDTH`].
pub const FRAME_HEIGHT: u32 = 256;

/// What can go wrong reading or writing EPIC files; each names its file.
#[derive(Debug, thiserror::Error)]
pub enum EpicError {
    /// A file could not be read or written, or is malformed.
    #[error(transparent)]
    File(#[from] vrb_durable::FileError),
    /// A video id or other name is malformed.
    #[error("{0}")]
    Name(String),
}

impl EpicError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        vrb_durable::FileError::io(path, source).into()
    }
    pub(crate) fn format(path: &std::path::Path, what: impl Into<String>) -> Self {
        vrb_durable::FileError::format(path, what).into()
    }
}

/// [`vrb_durable::write_atomic`] with this crate's error (naming `path`).
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), EpicError> {
    vrb_durable::write_atomic(path, bytes).map_err(|e| EpicError::io(path, e))
}
