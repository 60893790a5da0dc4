//! The label format the extraction writes and the trainer reads:
//! `labels.jsonl`, one sample a line, every coordinate in pixels of the
//! stated image (origin at the top-left corner, x right, y down).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::ExtractError;

/// The format version written in every line.
pub const LABELS_VERSION: u32 = 1;
/// Contact points per sample (the GMM's components).
pub const CONTACTS: usize = 5;
/// Waypoints per sample.
pub const WAYPOINTS: usize = 5;

/// How the camera motion back to the labelled frame was estimated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChainQuality {
    /// Consecutive-frame homographies chained.
    pub pairs: u32,
    /// The fewest RANSAC inliers of any pair.
    pub min_inliers: u32,
    /// Mean inlier RMS transfer error over the pairs, pixels.
    pub mean_rms_px: f64,
    /// The chained homography from the contact frame to the labelled frame (row major).
    pub contact_to_frame: [f64; 9],
}

/// One crop of the labelled frame with its labels in crop pixels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Crop {
    /// JPEG file, relative to the labels folder.
    pub file: String,
    /// Top-left corner in the labelled frame, pixels.
    pub origin: [u32; 2],
    /// Side, pixels (square).
    pub size: u32,
    /// Contact points in crop pixels.
    pub contacts: Vec<[f64; 2]>,
    /// Waypoints in crop pixels.
    pub waypoints: Vec<[f64; 2]>,
}

impl Crop {
    /// How far the last waypoint lies from the first, as a fraction of the
    /// side; none without waypoints or side.
    pub fn travel(&self) -> Option<f64> {
        let (f, l) = (self.waypoints.first()?, self.waypoints.last()?);
        let d = ((l[0] - f[0]).powi(2) + (l[1] - f[1]).powi(2)).sqrt();
        (self.size > 0).then(|| d / self.size as f64)
    }
}

/// One affordance sample.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// [`LABELS_VERSION`].
    pub version: u32,
    /// `PXX_YY`.
    pub video_id: String,
    /// The annotation's `narration_id`.
    pub segment_id: String,
    /// The labelled frame (1-indexed): hand-free, before contact.
    pub frame: u32,
    /// Its image, relative to the frames root.
    pub image: String,
    /// Its size, pixels.
    pub image_size: [u32; 2],
    /// Whether the frame has no hand in it (else the hand box is `hand_box`
    /// and crops avoid it).
    pub hand_free: bool,
    /// The hand's box in the labelled frame when it is not hand-free.
    pub hand_box: Option<[f64; 4]>,
    /// The first contact frame (1-indexed).
    pub contact_frame: u32,
    /// `left` or `right`.
    pub hand_side: String,
    /// Contact points (GMM means), labelled-frame pixels.
    pub contacts: Vec<[f64; 2]>,
    /// Post-contact waypoints, labelled-frame pixels.
    pub waypoints: Vec<[f64; 2]>,
    /// The (fractional) frame number each waypoint samples the hand at.
    pub waypoint_frames: Vec<f64>,
    /// The homography chain.
    pub chain: ChainQuality,
    /// Random crops around the contacts.
    pub crops: Vec<Crop>,
}

impl Sample {
    /// Checks the sample's shape and numbers; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.version != LABELS_VERSION {
            return Err(format!(
                "version {} (this build reads {LABELS_VERSION})",
                self.version
            ));
        }
        if self.contacts.len() != CONTACTS {
            return Err(format!(
                "contacts: {} points, {CONTACTS} expected",
                self.contacts.len()
            ));
        }
        if self.waypoints.len() != WAYPOINTS {
            return Err(format!(
                "waypoints: {} points, {WAYPOINTS} expected",
                self.waypoints.len()
            ));
        }
        let [w, h] = self.image_size;
        for (name, pts) in [("contacts", &self.contacts), ("waypoints", &self.waypoints)] {
            for p in pts.iter() {
                if !p.iter().all(|x| x.is_finite())
                    || p[0] < 0.0
                    || p[1] < 0.0
                    || p[0] > w as f64
                    || p[1] > h as f64
                {
                    return Err(format!("{name}: point {p:?} outside the {w}x{h} image"));
                }
            }
        }
        for c in &self.crops {
            if c.contacts.len() != CONTACTS || c.waypoints.len() != WAYPOINTS {
                return Err(format!("crop {}: wrong number of points", c.file));
            }
        }
        Ok(())
    }
}

/// Serialises samples as JSON lines.
pub fn to_jsonl(samples: &[Sample]) -> String {
    let mut s = String::new();
    for x in samples {
        // Samples hold only finite numbers (validated), so this cannot fail.
        s.push_str(&serde_json::to_string(x).unwrap_or_default());
        s.push('\n');
    }
    s
}

/// A labels folder as the trainer sees it.
#[derive(Clone, Debug)]
pub struct Labels {
    /// The folder (crops are relative to it).
    pub dir: PathBuf,
    /// Every sample.
    pub samples: Vec<Sample>,
}

impl Labels {
    /// Reads `DIR/labels.jsonl`; an error names the file, line and field.
    pub fn read(dir: &Path) -> Result<Self, ExtractError> {
        let path = dir.join("labels.jsonl");
        let text = std::fs::read_to_string(&path).map_err(|e| ExtractError::io(&path, e))?;
        let samples = parse_jsonl(&path, &text)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            samples,
        })
    }

    /// A crop's JPEG path.
    pub fn crop_path(&self, c: &Crop) -> PathBuf {
        self.dir.join(&c.file)
    }

    /// The nearest-rank percentile `p` (0.5: the upper median) of every
    /// crop's [`Crop::travel`] (the lengths of motion the model was taught);
    /// none without crops.
    pub fn travel_percentile(&self, p: f64) -> Option<f64> {
        let mut t: Vec<f64> = self
            .samples
            .iter()
            .flat_map(|s| &s.crops)
            .filter_map(Crop::travel)
            .collect();
        vrb_core::stats::percentile(&mut t, p)
    }
}

/// Parses JSON lines of samples; `path` names them in errors.
pub fn parse_jsonl(path: &Path, text: &str) -> Result<Vec<Sample>, ExtractError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let s: Sample = serde_json::from_str(l)
                .map_err(|e| ExtractError::format(path, format!("line {}: {e}", i + 1)))?;
            s.validate().map_err(|e| {
                ExtractError::format(path, format!("line {} ({}): {e}", i + 1, s.segment_id))
            })?;
            Ok(s)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn crop(size: u32, first: [f64; 2], last: [f64; 2]) -> Crop {
        Crop {
            file: "c.jpg".into(),
            origin: [0, 0],
            size,
            contacts: vec![first; CONTACTS],
            waypoints: vec![first, first, first, first, last],
        }
    }

    fn sample(crops: Vec<Crop>) -> Sample {
        Sample {
            version: LABELS_VERSION,
            video_id: "P01_01".into(),
            segment_id: "P01_01_0".into(),
            frame: 1,
            image: "f.jpg".into(),
            image_size: [456, 256],
            hand_free: true,
            hand_box: None,
            contact_frame: 2,
            hand_side: "right".into(),
            contacts: vec![[1.0, 1.0]; CONTACTS],
            waypoints: vec![[1.0, 1.0]; WAYPOINTS],
            waypoint_frames: vec![2.0; WAYPOINTS],
            chain: ChainQuality {
                pairs: 1,
                min_inliers: 10,
                mean_rms_px: 0.5,
                contact_to_frame: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            },
            crops,
        }
    }

    #[test]
    fn a_crops_travel_is_its_first_to_last_waypoint_over_its_side() {
        let t = crop(100, [10.0, 10.0], [40.0, 50.0]).travel().unwrap();
        assert!((t - 0.5).abs() < 1e-12, "{t}");
        assert_eq!(crop(0, [0.0, 0.0], [1.0, 1.0]).travel(), None);
    }

    #[test]
    fn the_travel_percentile_runs_over_every_crop_of_every_sample() {
        let labels = Labels {
            dir: PathBuf::from("."),
            samples: vec![
                sample(vec![crop(100, [0.0; 2], [10.0, 0.0])]),
                sample(vec![
                    crop(100, [0.0; 2], [0.0, 30.0]),
                    crop(200, [0.0; 2], [40.0, 0.0]),
                ]),
            ],
        };
        // 0.1, 0.3, 0.2: the median is 0.2, of the second sample's second
        // crop; the upper end 0.3, of its first.
        let m = labels.travel_percentile(0.5).unwrap();
        assert!((m - 0.2).abs() < 1e-12, "{m}");
        let top = labels.travel_percentile(1.0).unwrap();
        assert!((top - 0.3).abs() < 1e-12, "{top}");
        let none = Labels {
            dir: PathBuf::from("."),
            samples: vec![sample(vec![])],
        };
        assert_eq!(none.travel_percentile(0.5), None);
    }
}
