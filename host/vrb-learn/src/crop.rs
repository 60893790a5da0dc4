//! From a detector's box to the model's crop: squared as the released VRB
//! demo squares it, or sized by depth to the training videos' scale; the
//! random sub-crops the paper passes; a stored proposal carried into
//! another trial's crop.

use rand::Rng;
use serde::{Deserialize, Serialize};
use vrb_core::stats::median;
use vrb_model::predict::PixelBox;
use vrb_robot::camera::DepthImage;
use vrb_sim::observe::Observation;

/// Smallest crop side, pixels: a detector box smaller than the model's
/// input is cropped at this size around its centre.
pub const MIN_CROP: u32 = 96;
/// Random sub-crops keep this fraction of the squared box's side, at least.
pub const SUB_CROP_MIN: f32 = 0.8;

/// How many metres a training crop's side spans at the contact: the video
/// world's median (150-px crops of 456 x 256 head-camera frames, focal
/// length 160-210 px, contacts 0.58-0.84 m away; quartiles 0.48 and
/// 0.65 m over 40 clips of `fixtures human-videos --seed 11`).
pub const TRAINING_CROP_SPAN_M: f64 = 0.575;

/// How the detector's box becomes the model's crop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CropRule {
    /// The box squared to its shorter side, as the released demo squares it.
    #[default]
    Box,
    /// A square about the box's centre spanning [`TRAINING_CROP_SPAN_M`]
    /// at the object's measured depth: objects at the scale the model
    /// learnt them.
    Metric,
}

impl CropRule {
    /// Every rule, for help texts.
    pub const ALL: [CropRule; 2] = [CropRule::Box, CropRule::Metric];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            CropRule::Box => "box",
            CropRule::Metric => "metric",
        }
    }
}

vrb_choice::named!(CropRule, "crop rule", &CropRule::ALL);

/// The detector's box made square about its centre, inside the image. The
/// side is the box's *shorter* side (at least [`MIN_CROP`]): the released
/// VRB demo squares a box by trimming its longer side, so the crop holds
/// the object's front rather than the context around it.
pub fn square_crop(b: [u32; 4], image: (u32, u32)) -> PixelBox {
    square_about(centre(b), b[2].min(b[3]), image)
}

/// A square whose side spans [`TRAINING_CROP_SPAN_M`] at the depth of the
/// box's object (the median valid depth over the box's central half),
/// about the box's centre; the squared box where no depth is valid there.
pub fn metric_crop(b: [u32; 4], depth: &DepthImage, fx: f64) -> PixelBox {
    let image = (depth.width, depth.height);
    match object_depth(b, depth) {
        Some(z) => {
            let side = (TRAINING_CROP_SPAN_M * fx / z as f64).round();
            square_about(centre(b), side.clamp(0.0, u32::MAX as f64) as u32, image)
        }
        None => square_crop(b, image),
    }
}

/// The object's depth: the median valid depth over the box's central
/// half, metres; none where no depth there is valid.
pub fn object_depth(b: [u32; 4], depth: &DepthImage) -> Option<f32> {
    let (x0, y0) = (b[0] + b[2] / 4, b[1] + b[3] / 4);
    let (x1, y1) = (
        (x0 + b[2] / 2).min(depth.width),
        (y0 + b[3] / 2).min(depth.height),
    );
    let mut z: Vec<f32> = (y0..y1)
        .flat_map(|y| (x0..x1).map(move |x| (x, y)))
        .filter_map(|(x, y)| depth.metres.get((y * depth.width + x) as usize).copied())
        .filter(|z| z.is_finite() && *z > 0.0)
        .collect();
    median(&mut z)
}

/// Image pixels per metre at the depth of box `b`'s object (focal length
/// `fx` over [`object_depth`]).
pub fn pixels_per_metre(b: [u32; 4], depth: &DepthImage, fx: f64) -> Option<f64> {
    object_depth(b, depth).map(|z| fx / z as f64)
}

/// The crop `rule` makes of the detector's box `b` in observation `obs`.
pub fn detector_crop(rule: CropRule, b: [u32; 4], obs: &Observation) -> PixelBox {
    match rule {
        CropRule::Box => square_crop(b, (obs.rgb.width(), obs.rgb.height())),
        CropRule::Metric => metric_crop(b, &obs.depth, obs.calibration.intrinsics.fx),
    }
}

fn centre(b: [u32; 4]) -> (f32, f32) {
    (
        b[0] as f32 + b[2] as f32 / 2.0,
        b[1] as f32 + b[3] as f32 / 2.0,
    )
}

/// The square of side `s` (at least [`MIN_CROP`], at most the image's
/// shorter side) about `c`, moved inside the image.
fn square_about(c: (f32, f32), s: u32, image: (u32, u32)) -> PixelBox {
    let s = s.max(MIN_CROP).min(image.0.min(image.1));
    let x = (c.0 - s as f32 / 2.0)
        .round()
        .clamp(0.0, (image.0 - s) as f32) as u32;
    let y = (c.1 - s as f32 / 2.0)
        .round()
        .clamp(0.0, (image.1 - s) as f32) as u32;
    PixelBox { x, y, w: s, h: s }
}

/// A random square sub-crop of `b` (side [`SUB_CROP_MIN`] to 1 of its own,
/// anywhere inside it): the paper passes random sub-crops of the task's box.
pub fn sub_crop(b: PixelBox, rng: &mut impl Rng) -> PixelBox {
    let side = b.w.min(b.h);
    let s = ((side as f32 * rng.random_range(SUB_CROP_MIN..=1.0)).round() as u32)
        .clamp(16.min(side), side);
    let x = b.x + rng.random_range(0..=b.w - s);
    let y = b.y + rng.random_range(0..=b.h - s);
    PixelBox { x, y, w: s, h: s }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wide_box_is_squared_to_its_height_about_its_centre() {
        // The microwave's box in the left rig camera: 320 x 249.
        let c = square_crop([31, 111, 320, 249], (640, 360));
        assert_eq!((c.w, c.h), (249, 249));
        assert_eq!(c.x, 31 + (320 - 249) / 2 + 1); // 71 / 2 = 35.5 rounds up
        assert_eq!(c.y, 111);
    }

    #[test]
    fn a_small_box_gets_the_smallest_crop_and_every_crop_stays_in_the_image() {
        let c = square_crop([620, 340, 30, 10], (640, 360));
        assert_eq!((c.w, c.h), (MIN_CROP, MIN_CROP));
        assert!(c.x + c.w <= 640 && c.y + c.h <= 360);
        let tall = square_crop([0, 0, 600, 500], (640, 360));
        assert_eq!((tall.w, tall.h), (360, 360));
        assert!(tall.x + tall.w <= 640);
    }

    #[test]
    fn a_metric_crop_spans_the_training_span_at_the_measured_depth() {
        let (w, h) = (640u32, 360u32);
        let depth = DepthImage {
            width: w,
            height: h,
            metres: vec![1.15; (w * h) as usize],
        };
        let c = metric_crop([300, 20, 50, 40], &depth, 460.0);
        // 0.575 m at 1.15 m through a 460 px focal length: 230 px.
        assert_eq!((c.w, c.h), (230, 230));
        assert!(c.x <= 300 && c.x + c.w >= 350 && c.y == 0);
    }

    #[test]
    fn pixels_per_metre_are_the_focal_length_over_the_central_halfs_median_depth() {
        let (w, h) = (100u32, 80u32);
        // 2 m everywhere but the box's central half, which is 1 m with a hole.
        let mut metres = vec![2.0f32; (w * h) as usize];
        for y in 30..40 {
            for x in 25..45 {
                metres[(y * w + x) as usize] = if x == 30 { 0.0 } else { 1.0 };
            }
        }
        let depth = DepthImage {
            width: w,
            height: h,
            metres,
        };
        let b = [15, 25, 40, 20];
        assert_eq!(object_depth(b, &depth), Some(1.0));
        assert_eq!(pixels_per_metre(b, &depth, 460.0), Some(460.0));
        let none = DepthImage {
            width: w,
            height: h,
            metres: vec![0.0; (w * h) as usize],
        };
        assert_eq!(pixels_per_metre(b, &none, 460.0), None);
    }

    #[test]
    fn a_metric_crop_without_depth_is_the_squared_box() {
        let depth = DepthImage {
            width: 640,
            height: 360,
            metres: vec![0.0; 640 * 360],
        };
        let b = [31, 111, 320, 249];
        assert_eq!(metric_crop(b, &depth, 460.0), square_crop(b, (640, 360)));
    }
}
