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
    /// Segments in the ground truth where the hand touched the part.
    pub segments: usize,
    /// Samples that match one of those segments.
    pub samples: usize,
    /// samples / segments.
    pub kept_fraction: f64,
    /// Segments in the ground truth without contact (idle hands, a missed reach).
    pub no_contact_segments: usize,
    /// Samples extracted from those: false contacts, each one a wrong label.
    pub no_contact_kept: usize,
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
    /// A model's contacts on the label crops against the same truth
    /// ([`score_predictions`]), when one was asked for.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<PredictionScore>,
}

/// A contact within this distance of the true contact region (reference
/// frame pixels of 456 x 256: about 4 cm at the videos' median 0.7 m) is on it.
pub const HIT_PX: f64 = 10.0;

/// A predictor's contact points on the label crops against the truth:
/// where the model looks on held-out videos, before any robot runs.
#[derive(Clone, Debug, Serialize)]
pub struct PredictionScore {
    /// Crops predicted on (of samples that match a truth segment).
    pub crops: usize,
    /// Contact points predicted.
    pub contacts: usize,
    /// Of them, within [`HIT_PX`] of the true contact region.
    pub hits: usize,
    /// `hits / contacts`.
    pub hit_rate: f64,
    /// Median distance of a predicted contact to the region, pixels.
    pub contact_px_median: f64,
}

impl std::fmt::Display for Score {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} of {} segments kept ({:.1} %); {} of {} without contact kept (false contacts)",
            self.samples,
            self.segments,
            100.0 * self.kept_fraction,
            self.no_contact_kept,
            self.no_contact_segments
        )?;
        writeln!(
            f,
            "  contact points  {:6.2} px median, {:.2} p90 (to the true contact region; {:.2} to the nearest finger tip)",
            self.contact_px_median, self.contact_px_p90, self.contact_tip_px_median
        )?;
        writeln!(
            f,
            "  waypoints       {:6.2} px median, {:.2} p90",
            self.waypoint_px_median, self.waypoint_px_p90
        )?;
        writeln!(
            f,
            "  homography      {:6.2} px median (contact frame to labelled frame)",
            self.homography_px_median
        )?;
        if let Some(m) = &self.model {
            writeln!(
                f,
                "  model contacts  {:6.2} px median to the true region; {} of {} within {HIT_PX} px ({:.1} %), {} crops",
                m.contact_px_median,
                m.hits,
                m.contacts,
                100.0 * m.hit_rate,
                m.crops
            )?;
        }
        Ok(())
    }
}

fn mat(h: &[f64; 9]) -> Matrix3<f64> {
    Matrix3::from_row_slice(h)
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// The true hand centre at a fractional frame, by linear interpolation.
fn truth_at(t: &SegmentTruth, frame: f64) -> Option<[f64; 2]> {
    let i = frame - f64::from(t.contact_frame?);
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
    let (mut samples, mut no_contact_kept) = (0, 0);
    for s in &labels.samples {
        let Some(t) = by_id.get(s.segment_id.as_str()) else {
            continue;
        };
        if t.contact_frame.is_none() {
            no_contact_kept += 1;
            continue;
        }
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
            ce.extend(nearest(p, &t.contact_region));
            te.extend(nearest(p, &t.contact_points));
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
    let no_contact_segments = truth.iter().filter(|t| t.contact_frame.is_none()).count();
    let segments = truth.len() - no_contact_segments;
    Ok(Score {
        segments,
        samples,
        no_contact_segments,
        no_contact_kept,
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
        model: None,
    })
}

/// Contact points predicted on one label crop (its file), in crop pixels.
pub type CropPredictor<'a> = dyn FnMut(&Path) -> Result<Vec<[f64; 2]>, ExtractError> + 'a;

/// The distance of `p` to the nearest point of `region`.
fn nearest(p: [f64; 2], region: &[[f64; 2]]) -> Option<f64> {
    region.iter().map(|q| dist(p, *q)).min_by(f64::total_cmp)
}

/// Scores a predictor on every crop of a labels folder: `predict` gets a
/// crop's file and returns its contact points in that crop's pixels; they
/// are carried to the truth's reference frame (crop origin, then the true
/// homography of the labelled frame) and measured against the true
/// contact region.
pub fn score_predictions(
    labels_dir: &Path,
    truth_path: &Path,
    predict: &mut CropPredictor,
) -> Result<PredictionScore, ExtractError> {
    let labels = Labels::read(labels_dir)?;
    let truth = vrb_epic::truth::read_jsonl(truth_path).map_err(ExtractError::Epic)?;
    let by_id: std::collections::HashMap<&str, &SegmentTruth> =
        truth.iter().map(|t| (t.narration_id.as_str(), t)).collect();
    let (mut crops, mut hits, mut ds) = (0, 0, Vec::new());
    for s in &labels.samples {
        let Some(t) = by_id
            .get(s.segment_id.as_str())
            .filter(|t| t.contact_frame.is_some())
        else {
            continue;
        };
        let Some(h_e) = s
            .frame
            .checked_sub(1)
            .and_then(|i| t.homographies_to_reference.get(i as usize))
            .map(mat)
        else {
            continue;
        };
        for c in &s.crops {
            crops += 1;
            for p in predict(&labels_dir.join(&c.file))? {
                let frame = [c.origin[0] as f64 + p[0], c.origin[1] as f64 + p[1]];
                if let Some(d) = nearest(apply(&h_e, frame), &t.contact_region) {
                    hits += (d <= HIT_PX) as usize;
                    ds.push(d);
                }
            }
        }
    }
    let contacts = ds.len();
    Ok(PredictionScore {
        crops,
        contacts,
        hits,
        hit_rate: hits as f64 / contacts.max(1) as f64,
        contact_px_median: percentile(&mut ds, 0.5).unwrap_or(f64::NAN),
    })
}
