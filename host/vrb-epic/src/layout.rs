//! Where EPIC-KITCHENS-100 keeps things, and its video ids.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::EpicError;

/// A video id, `PXX_YY` (participant XX, video YY; YY may have 3 digits).
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct VideoId {
    participant: u16,
    video: u16,
    digits: u8,
}

impl VideoId {
    /// A video id from participant and video numbers (two digits each, more when needed).
    pub fn new(participant: u16, video: u16) -> Self {
        Self {
            participant,
            video,
            digits: if video > 99 { 3 } else { 2 },
        }
    }

    /// `PXX`.
    pub fn participant(&self) -> String {
        format!("P{:02}", self.participant)
    }

    /// The frame folder: `ROOT/PXX/rgb_frames/PXX_YY`.
    pub fn frames_dir(&self, root: &Path) -> PathBuf {
        root.join(self.participant())
            .join("rgb_frames")
            .join(self.to_string())
    }

    /// One frame (1-indexed): `ROOT/PXX/rgb_frames/PXX_YY/frame_0000000001.jpg`.
    pub fn frame_path(&self, root: &Path, frame_number: u32) -> PathBuf {
        self.frames_dir(root).join(frame_name(frame_number))
    }

    /// The detections pickle: `ROOT/PXX/PXX_YY.pkl`.
    pub fn detections_path(&self, root: &Path) -> PathBuf {
        root.join(self.participant()).join(format!("{self}.pkl"))
    }
}

/// `frame_%010d.jpg`.
pub fn frame_name(frame_number: u32) -> String {
    format!("frame_{frame_number:010}.jpg")
}

impl fmt::Display for VideoId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "P{:02}_{:0w$}",
            self.participant,
            self.video,
            w = self.digits as usize
        )
    }
}

impl FromStr for VideoId {
    type Err = EpicError;
    fn from_str(s: &str) -> Result<Self, EpicError> {
        let bad = || EpicError::Name(format!("video id `{s}`: expected PXX_YY (e.g. P01_01)"));
        let rest = s.strip_prefix('P').ok_or_else(bad)?;
        let (p, v) = rest.split_once('_').ok_or_else(bad)?;
        let digits = |x: &str| x.len() >= 2 && x.bytes().all(|b| b.is_ascii_digit());
        if !digits(p) || !digits(v) {
            return Err(bad());
        }
        Ok(Self {
            participant: p.parse().map_err(|_| bad())?,
            video: v.parse().map_err(|_| bad())?,
            digits: v.len().min(9) as u8,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_follow_the_epic_layout() {
        let v: VideoId = "P01_101".parse().unwrap();
        assert_eq!(v.to_string(), "P01_101");
        let r = Path::new("/d");
        assert_eq!(
            v.frame_path(r, 1),
            Path::new("/d/P01/rgb_frames/P01_101/frame_0000000001.jpg")
        );
        assert_eq!(v.detections_path(r), Path::new("/d/P01/P01_101.pkl"));
        assert_eq!(VideoId::new(3, 7).to_string(), "P03_07");
    }

    #[test]
    fn malformed_ids_are_refused_by_name() {
        for bad in ["", "P1_01", "01_01", "P01-01", "P01_x1", "P01_"] {
            let e = bad.parse::<VideoId>().unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
        }
    }
}
