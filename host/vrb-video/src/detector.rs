//! What a 100DOH-style hand-object detector reports for a frame, given the
//! truth: box jitter, score noise, missed hands (more often when little of
//! the hand shows), contact flicker, spurious boxes.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use vrb_epic::detections::{
    BBox, Detections, FloatVector, HandDetection, HandSide, HandState, ObjectDetection,
};
use vrb_epic::layout::VideoId;
use vrb_epic::{FRAME_HEIGHT, FRAME_WIDTH};

use crate::hand::Side;

/// A zero-mean normal sample (Box-Muller).
pub fn gauss(r: &mut ChaCha8Rng, sigma: f64) -> f64 {
    let u1: f64 = r.random_range(1e-12..1.0);
    let u2: f64 = r.random();
    sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn jitter_box(r: &mut ChaCha8Rng, b: [f64; 4], sigma: f64) -> BBox {
    let (w, h) = (FRAME_WIDTH as f64, FRAME_HEIGHT as f64);
    let mut e = [
        b[0] + gauss(r, sigma),
        b[1] + gauss(r, sigma),
        b[2] + gauss(r, sigma),
        b[3] + gauss(r, sigma),
    ];
    e[0] = e[0].clamp(0.0, w - 1.0);
    e[1] = e[1].clamp(0.0, h - 1.0);
    e[2] = e[2].clamp(e[0] + 1.0, w);
    e[3] = e[3].clamp(e[1] + 1.0, h);
    BBox::from_pixels(e[0] as f32, e[1] as f32, e[2] as f32, e[3] as f32)
}

/// A box of random size and place inside the frame.
fn random_box(r: &mut ChaCha8Rng, w: std::ops::Range<f64>, h: std::ops::Range<f64>) -> BBox {
    let (w, h) = (r.random_range(w), r.random_range(h));
    let (x, y) = (
        r.random_range(0.0..FRAME_WIDTH as f64 - w),
        r.random_range(0.0..FRAME_HEIGHT as f64 - h),
    );
    BBox::from_pixels(x as f32, y as f32, (x + w) as f32, (y + h) as f32)
}

fn hand_side(s: Side) -> HandSide {
    match s {
        Side::Left => HandSide::Left,
        Side::Right => HandSide::Right,
    }
}

/// One true hand in a frame: its pixel box, side and contact state.
#[derive(Clone, Copy, Debug)]
pub struct TrueHand {
    /// Pixel box `[x0, y0, x1, y1]`.
    pub bbox: [f64; 4],
    /// Which hand.
    pub side: Side,
    /// The true contact state (`None`: no contact).
    pub contact: Option<HandState>,
}

fn report_hand(r: &mut ChaCha8Rng, h: &TrueHand, obj: Option<BBox>) -> Option<HandDetection> {
    // Missed detections: more often when only part of the hand is visible.
    let hb = h.bbox;
    let area = (hb[2] - hb[0]) * (hb[3] - hb[1]);
    let p_miss = if area < 600.0 { 0.25 } else { 0.05 };
    if r.random_bool(p_miss) {
        return None;
    }
    let bbox = jitter_box(r, hb, 2.5);
    let truth_state = h.contact.unwrap_or(HandState::NoContact);
    // Contact flicker.
    let state = if r.random_bool(0.05) {
        if truth_state == HandState::NoContact {
            HandState::StationaryObject
        } else {
            HandState::NoContact
        }
    } else {
        truth_state
    };
    let (hx, hy) = bbox.centre();
    let offset = match (state, obj) {
        (HandState::NoContact, _) | (_, None) => FloatVector {
            x: gauss(r, 0.05) as f32,
            y: gauss(r, 0.05) as f32,
        },
        (_, Some(ob)) => {
            let (ox, oy) = ob.centre();
            FloatVector {
                x: ox - hx + gauss(r, 0.01) as f32,
                y: oy - hy + gauss(r, 0.01) as f32,
            }
        }
    };
    Some(HandDetection {
        bbox: Some(bbox),
        score: (0.92 + gauss(r, 0.05)).clamp(0.3, 0.999) as f32,
        state: state as i32,
        object_offset: Some(offset),
        side: hand_side(h.side) as i32,
    })
}

/// What the detector reports for one frame, given the true hands and the
/// true object box.
pub fn detect(
    r: &mut ChaCha8Rng,
    video: &VideoId,
    frame: u32,
    hands: &[TrueHand],
    object: Option<[f64; 4]>,
) -> Detections {
    let obj_box = object.map(|b| {
        (
            jitter_box(r, b, 3.0),
            (0.82 + gauss(r, 0.07)).clamp(0.3, 0.99) as f32,
        )
    });
    let mut out_hands: Vec<HandDetection> = hands
        .iter()
        .filter_map(|h| report_hand(r, h, obj_box.map(|o| o.0)))
        .collect();
    let mut objects = Vec::new();
    let in_contact = hands.iter().any(|h| h.contact.is_some());
    if let Some((ob, score)) = obj_box {
        // Objects are reported with or without contact, though not always.
        if in_contact || r.random_bool(0.6) {
            objects.push(ObjectDetection {
                bbox: Some(ob),
                score,
            });
        }
    }
    // Spurious boxes.
    if r.random_bool(0.03) {
        out_hands.push(HandDetection {
            bbox: Some(random_box(r, 25.0..60.0, 25.0..60.0)),
            score: r.random_range(0.5..0.75),
            state: HandState::NoContact as i32,
            object_offset: Some(FloatVector::default()),
            side: if r.random_bool(0.5) {
                HandSide::Left
            } else {
                HandSide::Right
            } as i32,
        });
    }
    if r.random_bool(0.03) {
        objects.push(ObjectDetection {
            bbox: Some(random_box(r, 30.0..120.0, 30.0..90.0)),
            score: r.random_range(0.5..0.7),
        });
    }
    Detections {
        video_id: video.to_string(),
        frame_number: frame as i32,
        hands: out_hands,
        objects,
    }
}
