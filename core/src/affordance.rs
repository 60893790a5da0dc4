//! The network's outputs as an affordance: contact points and a post-contact
//! trajectory, in pixels of the crop the network saw.

use crate::model::RawOutputs;

pub use crate::model::{MAX_CONTACTS, MAX_WAYPOINTS};

/// A position in crop pixels (origin at the crop's top-left corner, x right, y down).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropPx {
    /// Column.
    pub x: f32,
    /// Row.
    pub y: f32,
}

/// A displacement in crop pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PxOffset {
    /// Along x.
    pub dx: f32,
    /// Along y.
    pub dy: f32,
}

/// A position in normalised crop coordinates (`0..1` on both axes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalized {
    /// Fraction of the width.
    pub x: f32,
    /// Fraction of the height.
    pub y: f32,
}

impl Normalized {
    /// From the soft-argmax's Q16 output.
    pub fn from_q16(p: [i32; 2]) -> Self {
        let s = 1.0 / (1u32 << crate::nn::soft_argmax::COORD_FRAC_BITS) as f32;
        Self {
            x: p[0] as f32 * s,
            y: p[1] as f32 * s,
        }
    }

    /// In pixels of a `width x height` crop.
    pub fn to_px(self, width: f32, height: f32) -> CropPx {
        CropPx {
            x: self.x * width,
            y: self.y * height,
        }
    }
}

/// Contact points and waypoints (offsets from the contact, the first being 0).
#[derive(Clone, Debug, PartialEq)]
pub struct Affordance {
    /// Contact points (GMM means of the training labels).
    pub contacts: heapless::Vec<CropPx, MAX_CONTACTS>,
    /// Post-contact trajectory as offsets.
    pub waypoints: heapless::Vec<PxOffset, MAX_WAYPOINTS>,
}

impl Affordance {
    /// Decode a run's outputs for a `width x height` crop.
    pub fn decode(raw: &RawOutputs, width: f32, height: f32) -> Self {
        let mut contacts = heapless::Vec::new();
        for &p in &raw.contacts {
            let _ = contacts.push(Normalized::from_q16(p).to_px(width, height));
        }
        let mut waypoints = heapless::Vec::new();
        let deq = |q: i32| raw.waypoint_scale * (q - raw.waypoint_zero_point) as f32;
        for w in raw.waypoints.chunks_exact(2) {
            let _ = waypoints.push(PxOffset {
                dx: deq(w[0]),
                dy: deq(w[1]),
            });
        }
        Self {
            contacts,
            waypoints,
        }
    }
}
