//! `ground_truth.jsonl`: what really happened in each synthetic segment, so
//! an extraction can be scored against it. One JSON object a line.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::EpicError;

/// The format version written in every line.
pub const TRUTH_VERSION: u32 = 3;

/// The oldest version [`read_jsonl`] reads: version 2 had no `outcome` (every
/// segment was a contact), so its lines read as contacts.
pub const OLDEST_TRUTH_VERSION: u32 = 2;

/// What the person in a segment did with the target part.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The hand reached the part, gripped it and moved it.
    #[default]
    Contact,
    /// The hands stayed idle: no reach, no contact.
    Idle,
    /// The hand reached toward the part, stopped short and withdrew.
    Missed,
}

impl Outcome {
    /// The name in `ground_truth.jsonl`.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Contact => "contact",
            Outcome::Idle => "idle",
            Outcome::Missed => "missed",
        }
    }
}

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
    /// What the person did (a version-2 line, without it, is a contact).
    #[serde(default)]
    pub outcome: Outcome,
    /// The first frame with the hand on the object (1-indexed); `null` when
    /// the outcome is not a contact.
    pub contact_frame: Option<u32>,
    /// The hand side in contact (`left` / `right`).
    pub hand_side: String,
    /// The five finger and thumb tips at the contact frame (the physical
    /// contact), in the reference frame's pixels; empty without contact.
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
            if !(OLDEST_TRUTH_VERSION..=TRUTH_VERSION).contains(&r.version) {
                return Err(EpicError::format(
                    path,
                    format!(
                        "line {}: version {} (this build reads {OLDEST_TRUTH_VERSION} to {TRUTH_VERSION})",
                        i + 1,
                        r.version
                    ),
                ));
            }
            if (r.outcome == Outcome::Contact) != r.contact_frame.is_some() {
                return Err(EpicError::format(
                    path,
                    format!(
                        "line {}: outcome `{}` with contact_frame {:?} (a contact has one, the others none)",
                        i + 1,
                        r.outcome.name(),
                        r.contact_frame
                    ),
                ));
            }
            Ok(r)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(version: u32, outcome: Option<&str>, contact_frame: &str) -> String {
        let outcome = outcome.map_or(String::new(), |o| format!(r#""outcome":"{o}","#));
        format!(
            r#"{{"version":{version},"narration_id":"P01_01_0","video_id":"P01_01","task":"drawer","scene_seed":1,"human_free_frame":null,{outcome}"contact_frame":{contact_frame},"hand_side":"right","contact_points":[],"contact_region":[],"hand_trajectory":[],"homographies_to_reference":[],"reference_frame":1,"fps":8.0,"intrinsics":[1.0,1.0,0.0,0.0],"camera_poses":[],"contact_points_world":[]}}"#
        )
    }

    fn read(text: &str) -> Result<Vec<SegmentTruth>, EpicError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ground_truth.jsonl");
        std::fs::write(&path, text).unwrap();
        read_jsonl(&path)
    }

    #[test]
    fn a_version_2_line_reads_as_a_contact() {
        let rows = read(&line(2, None, "16")).unwrap();
        assert_eq!(rows[0].outcome, Outcome::Contact);
        assert_eq!(rows[0].contact_frame, Some(16));
    }

    #[test]
    fn outcomes_round_trip_through_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ground_truth.jsonl");
        let mut rows = read(&line(3, Some("idle"), "null")).unwrap();
        rows.extend(read(&line(3, Some("missed"), "null")).unwrap());
        rows.extend(read(&line(3, Some("contact"), "9")).unwrap());
        write_jsonl(&path, &rows).unwrap();
        let back = read_jsonl(&path).unwrap();
        assert_eq!(back, rows);
        let outcomes: Vec<Outcome> = back.iter().map(|r| r.outcome).collect();
        assert_eq!(outcomes, [Outcome::Idle, Outcome::Missed, Outcome::Contact]);
    }

    #[test]
    fn a_contact_frame_that_disagrees_with_the_outcome_is_refused() {
        for bad in [
            line(3, Some("idle"), "12"),
            line(3, Some("contact"), "null"),
        ] {
            let e = read(&format!("{}\n{bad}\n", line(3, None, "4")))
                .unwrap_err()
                .to_string();
            assert!(e.contains("line 2") && e.contains("contact_frame"), "{e}");
        }
    }

    #[test]
    fn an_unknown_version_is_refused_naming_the_readable_ones() {
        let e = read(&line(1, None, "4")).unwrap_err().to_string();
        assert!(e.contains("version 1") && e.contains("2 to 3"), "{e}");
    }
}
