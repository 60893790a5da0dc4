//! When the hand touches: per frame and hand side, contact = 1 when the best
//! detection of that side is in PORTABLE_OBJECT or STATIONARY_OBJECT state
//! with a score above the threshold, else 0 (a missed hand is 0);
//! Savitzky-Golay smoothing (window 7, order 2), threshold 0.75; the first
//! frame of the segment above it is the contact frame, its side the active hand.

use vrb_epic::detections::{Detections, HandDetection, HandSide, HandState};

use crate::savgol;

/// Detection score thresholds (100DOH's suggestion) and the contact threshold.
#[derive(Clone, Copy, Debug)]
pub struct ContactParams {
    /// Minimum hand score.
    pub hand_score: f32,
    /// Minimum object score.
    pub object_score: f32,
    /// Threshold on the smoothed contact signal.
    pub threshold: f64,
}

impl Default for ContactParams {
    fn default() -> Self {
        Self {
            hand_score: 0.5,
            object_score: 0.5,
            threshold: 0.75,
        }
    }
}

/// The best-scoring hand of a side in a frame, above the score threshold.
pub fn best_hand(d: &Detections, side: HandSide, min_score: f32) -> Option<&HandDetection> {
    d.hands
        .iter()
        .filter(|h| h.hand_side() == Some(side) && h.score >= min_score && h.score.is_finite())
        .filter(|h| h.bbox.is_some_and(valid_box))
        .max_by(|a, b| a.score.total_cmp(&b.score))
}

/// A box with finite, ordered edges.
pub fn valid_box(b: vrb_epic::detections::BBox) -> bool {
    let e = [b.left, b.top, b.right, b.bottom];
    e.iter().all(|x| x.is_finite()) && b.right > b.left && b.bottom > b.top
}

fn in_contact(h: &HandDetection) -> bool {
    matches!(
        h.hand_state(),
        Some(HandState::PortableObject | HandState::StationaryObject)
    )
}

/// The smoothed contact signal of one side over a range of frames (0-based
/// indices into `dets`).
pub fn signal(dets: &[Detections], side: HandSide, p: &ContactParams) -> Vec<f64> {
    let raw: Vec<f64> = dets
        .iter()
        .map(|d| best_hand(d, side, p.hand_score).is_some_and(in_contact) as u8 as f64)
        .collect();
    savgol::smooth(&raw, savgol::WINDOW, savgol::ORDER)
}

/// The first contact in frames `start..=stop` (1-indexed): frame and side.
pub fn first_contact(
    dets: &[Detections],
    start: u32,
    stop: u32,
    p: &ContactParams,
) -> Option<(u32, HandSide)> {
    let sides = [HandSide::Right, HandSide::Left];
    let signals: Vec<Vec<f64>> = sides.iter().map(|s| signal(dets, *s, p)).collect();
    let lo = start.max(1) as usize - 1;
    let hi = (stop as usize).min(dets.len());
    (lo..hi).find_map(|i| {
        let (best, v) = signals
            .iter()
            .enumerate()
            .map(|(k, s)| (k, s[i]))
            .max_by(|a, b| a.1.total_cmp(&b.1))?;
        (v >= p.threshold).then_some((i as u32 + 1, sides[best]))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use vrb_epic::detections::{BBox, FloatVector};

    fn frame(n: i32, state: Option<HandState>) -> Detections {
        Detections {
            video_id: "P01_01".into(),
            frame_number: n,
            hands: state
                .map(|s| HandDetection {
                    bbox: Some(BBox {
                        left: 0.1,
                        top: 0.1,
                        right: 0.2,
                        bottom: 0.3,
                    }),
                    score: 0.9,
                    state: s as i32,
                    object_offset: Some(FloatVector::default()),
                    side: HandSide::Right as i32,
                })
                .into_iter()
                .collect(),
            objects: vec![],
        }
    }

    #[test]
    fn single_frame_flickers_do_not_start_a_contact_and_a_run_does() {
        let mut dets: Vec<_> = (1..=40)
            .map(|i| frame(i, Some(HandState::NoContact)))
            .collect();
        dets[5] = frame(6, Some(HandState::StationaryObject));
        for (i, d) in dets.iter_mut().enumerate().skip(20) {
            *d = frame(i as i32 + 1, Some(HandState::PortableObject));
        }
        dets[27] = frame(28, None); // a missed detection inside the contact run
        let (f, side) = first_contact(&dets, 1, 40, &ContactParams::default()).unwrap();
        assert_eq!(side, HandSide::Right);
        // The run starts at frame 21; the smoothed signal crosses 0.75 one frame in.
        assert_eq!(f, 22);
        assert!(first_contact(&dets, 1, 19, &ContactParams::default()).is_none());
    }
}
