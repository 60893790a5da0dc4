//! `ground_truth.jsonl`: what really happened in each synthetic segment, so
//! an extraction can be scored against it. One JSON object a line.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::EpicError;

/// The format version written in every line.
pub const TRUTH_VERSION: u32 = 2;

/// The truth of one action segment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SegmentTruth {
    /// [`TRUTH_VERSION`].
    pub version: u32,
    /// `PXX_YY_N`, as in the annotation CSV.
    pub narration_id: String,
    /// `PXX_YY`.
    pub video_id: String,
    /// The task performed (`microwave`, `light`, ...).
    pub task: String,
    /// The scene's training seed.
    pub scene_seed: u64,
    /// The last frame before contact with no hand in view (1-indexed), if any.
    pub human_free_frame: Option<u32>,
    /// The first frame with the hand on the object (1-indexed).
    pub contact_frame: u32,
    /// The hand side in contact (`left` / `right`).
    pub hand_side: String,
    /// The five finger and thumb tips at the contact frame (the physical
    /// contact), in the reference frame's pixels.
    pub contact_points: Vec<[f64; 2]>,
    /// The contact region as the labels define it: the true hand
    /// silhouette's boundary pixels inside the true object box at the
    /// contact frame, mapped into the reference frame (at most 256, subsampled).
    pub contact_region: Vec<[f64; 2]>,
    /// The true hand-box centre (of the visible hand, as a perfect detector
    /// would box it) per frame from the contact frame to the last, mapped
    /// into the reference frame; `null` where the hand is out of view.
    pub hand_trajectory: Vec<Option<[f64; 2]>>,
    /// Per frame (index i = frame i + 1): the homography (row-major 3x3)
    /// mapping that frame's pixels to the reference frame's, induced by the
    /// plane through the handle facing the person (exact for that plane; the
    /// full camera motion is in `camera_poses`).
    pub homographies_to_reference: Vec<[f64; 9]>,
    /// The reference frame the points are in (1-indexed).
    pub reference_frame: u32,
    /// Frames per second of the video.
    pub fps: f64,
    /// Pinhole intrinsics of every frame: fx, fy, cx, cy (pixels).
    pub intrinsics: [f64; 4],
    /// Per frame (index i = frame i + 1): world from camera, OpenCV axes
    /// (x right, y down, z forward), as x, y, z (metres), qw, qx, qy, qz.
    pub camera_poses: Vec<[f64; 7]>,
    /// The contact points in the world (metres), at the contact frame.
    pub contact_points_world: Vec<[f64; 3]>,
}

/// Writes all lines atomically.
pub fn write_jsonl(path: &Path, rows: &[SegmentTruth]) -> Result<(), EpicError> {
    let mut out = Vec::new();
    for r in rows {
        serde_json::to_writer(&mut out, r).map_err(|e| EpicError::format(path, e.to_string()))?;
        out.push(b'\n');
    }
    crate::write_atomic(path, &out)
}

/// Reads every line; an error names the line.
pub fn read_jsonl(path: &Path) -> Result<Vec<SegmentTruth>, EpicError> {
    let text = std::fs::read_to_string(path).map_err(|e| EpicError::io(path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let r: SegmentTruth = serde_json::from_str(l)
                .map_err(|e| EpicError::format(path, format!("line {}: {e}", i + 1)))?;
            if r.version != TRUTH_VERSION {
                return Err(EpicError::format(
                    path,
                    format!(
                        "line {}: version {} (this build reads {TRUTH_VERSION})",
                        i + 1,
                        r.version
                    ),
                ));
            }
            Ok(r)
        })
        .collect()
}
