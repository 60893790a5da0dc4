//! Scores extracted labels against the synthetic videos' ground truth.
//!
//! Everything is compared in the truth's reference frame: an extracted
//! point in its own labelled frame e is carried there by the true
//! homography of frame e.
//! - contact error: distance of each extracted contact point to the nearest
//!   point of the true contact region (the hand's boundary inside the
//!   object box at contact, as the labels define contact);
//! - waypoint error: distance to the true hand-box centre at the same frame
//!   (interpolated), per waypoint;
//! - homography error: the estimated contact-to-labelled-frame homography
//!   against the true one, at the true finger-tip points.

use std::path::Path;

use nalgebra::Matrix3;
use serde::Serialize;
use vrb_core::stats::percentile;
use vrb_epic::truth::SegmentTruth;

use crate::ExtractError;
use crate::homography::apply;
use crate::labels::Labels;

/// The figures.
#[derive(Clone, Debug, Serialize)]
pub struct Score {
    /// Segments in the ground truth.
    pub segments: usize,
    /// Samples that match a truth segment.
    pub samples: usize,
    /// samples / segments.
    pub kept_fraction: f64,
    /// Median contact-point error, pixels.
    pub contact_px_median: f64,
    /// Median distance of contact points to the nearest true finger tip, pixels.
    pub contact_tip_px_median: f64,
    /// Median waypoint error, pixels.
    pub waypoint_px_median: f64,
    /// Median homography transfer error at the contact points, pixels.
    pub homography_px_median: f64,
    /// 90th percentile of the contact error, pixels.
    pub contact_px_p90: f64,
    /// 90th percentile of the waypoint error, pixels.
    pub waypoint_px_p90: f64,
}

fn mat(h: &[f64; 9]) -> Matrix3<f64> {
    Matrix3::from_row_slice(h)
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// The true hand centre at a fractional frame, by linear interpolation.
fn truth_at(t: &SegmentTruth, frame: f64) -> Option<[f64; 2]> {
    let i = frame - t.contact_frame as f64;
    if i < 0.0 {
        return None;
    }
    let (a, f) = (i.floor() as usize, i.fract());
    let pa = (*t.hand_trajectory.get(a)?)?;
    match t.hand_trajectory.get(a + 1).copied().flatten() {
        Some(pb) if f > 0.0 => Some([pa[0] + (pb[0] - pa[0]) * f, pa[1] + (pb[1] - pa[1]) * f]),
        _ => Some(pa),
    }
}

/// Scores a labels folder against a `ground_truth.jsonl`.
pub fn score(labels_dir: &Path, truth_path: &Path) -> Result<Score, ExtractError> {
    let labels = Labels::read(labels_dir)?;
    let truth = vrb_epic::truth::read_jsonl(truth_path).map_err(ExtractError::Epic)?;
    let by_id: std::collections::HashMap<&str, &SegmentTruth> =
        truth.iter().map(|t| (t.narration_id.as_str(), t)).collect();
    let (mut ce, mut te, mut we, mut he) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut samples = 0;
    for s in &labels.samples {
        let Some(t) = by_id.get(s.segment_id.as_str()) else {
            continue;
        };
        let Some(h_e) = t
            .homographies_to_reference
            .get(s.frame as usize - 1)
            .map(mat)
        else {
            continue;
        };
        let Some(h_c) = t
            .homographies_to_reference
            .get(s.contact_frame as usize - 1)
            .map(mat)
        else {
            continue;
        };
        samples += 1;
        for c in &s.contacts {
            let p = apply(&h_e, *c);
            if let Some(d) = t
                .contact_region
                .iter()
                .map(|q| dist(p, *q))
                .min_by(f64::total_cmp)
            {
                ce.push(d);
            }
            if let Some(d) = t
                .contact_points
                .iter()
                .map(|q| dist(p, *q))
                .min_by(f64::total_cmp)
            {
                te.push(d);
            }
        }
        for (wp, fr) in s.waypoints.iter().zip(&s.waypoint_frames) {
            if let Some(q) = truth_at(t, *fr) {
                we.push(dist(apply(&h_e, *wp), q));
            }
        }
        // True contact-frame -> labelled-frame homography vs the estimate.
        let (Some(h_e_inv), Some(h_c_inv)) = (h_e.try_inverse(), h_c.try_inverse()) else {
            continue;
        };
        let truth_ce = h_e_inv * h_c;
        let est = mat(&s.chain.contact_to_frame);
        for tip in &t.contact_points {
            let pc = apply(&h_c_inv, *tip);
            he.push(dist(apply(&est, pc), apply(&truth_ce, pc)));
        }
    }
    let segments = truth.len();
    Ok(Score {
        segments,
        samples,
        kept_fraction: if segments == 0 {
            0.0
        } else {
            samples as f64 / segments as f64
        },
        contact_px_median: percentile(&mut ce, 0.5).unwrap_or(f64::NAN),
        contact_tip_px_median: percentile(&mut te, 0.5).unwrap_or(f64::NAN),
        waypoint_px_median: percentile(&mut we, 0.5).unwrap_or(f64::NAN),
        homography_px_median: percentile(&mut he, 0.5).unwrap_or(f64::NAN),
        contact_px_p90: percentile(&mut ce, 0.9).unwrap_or(f64::NAN),
        waypoint_px_p90: percentile(&mut we, 0.9).unwrap_or(f64::NAN),
    })
}
