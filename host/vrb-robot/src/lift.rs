//! An affordance in image pixels lifted to 3D for people who execute with
//! their own robot stack (`vrb-host lift`): each contact at its own depth,
//! the trajectory by the rule `run` uses (its first waypoint's depth, onto
//! the image-parallel or the horizontal plane), in the camera's frame or the
//! robot base's.

use std::path::Path;

use image::RgbImage;
use nalgebra::Point3;
use serde::Serialize;

use crate::act::ImageAffordance;
use crate::camera::{
    Calibration, CameraError, DepthImage, DepthRule, Pixel, TrajectoryPlane, lift_affordance_by,
};

/// The frame `lift` reports positions in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputFrame {
    /// The camera's optical frame (x right, y down, z forward).
    Camera,
    /// The robot base, through the calibration's `base_from_camera`.
    Base,
}

/// An RGB image, its depth and the calibration, checked to agree in size.
pub struct Rgbd {
    /// The colour image.
    pub rgb: RgbImage,
    /// Depth in metres.
    pub depth: DepthImage,
    /// Intrinsics and hand-eye pose.
    pub calib: Calibration,
}

impl Rgbd {
    /// Reads the three files; a size mismatch names the calibration file.
    pub fn load(image: &Path, depth: &Path, camera: &Path) -> Result<Self, CameraError> {
        let calib = Calibration::load(camera)?;
        let depth = DepthImage::load_png(depth, calib.depth_unit_m)?;
        let rgb = image::open(image)
            .map_err(|e| CameraError::Format {
                path: image.to_path_buf(),
                what: format!("cannot decode image: {e}"),
            })?
            .to_rgb8();
        let k = calib.intrinsics;
        let want = (k.width, k.height);
        if rgb.dimensions() != want || (depth.width, depth.height) != want {
            return Err(CameraError::Format {
                path: camera.to_path_buf(),
                what: format!(
                    "image {}x{}, depth {}x{}, calibration {}x{}: they must agree",
                    rgb.width(),
                    rgb.height(),
                    depth.width,
                    depth.height,
                    k.width,
                    k.height
                ),
            });
        }
        Ok(Self { rgb, depth, calib })
    }
}

/// One contact point in 3D, or why it has none.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LiftedContact {
    /// Image pixel `[u, v]`.
    pub pixel: [f64; 2],
    /// Depth read there, metres.
    pub depth_m: Option<f64>,
    /// Position in the report's frame, metres.
    pub position_m: Option<[f64; 3]>,
    /// Why there is no position (no valid depth near the pixel).
    pub error: Option<String>,
}

/// An affordance in 3D.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[allow(missing_docs)]
pub struct LiftReport {
    /// The frame of every position.
    pub frame: OutputFrame,
    /// The plane the trajectory was lifted onto.
    pub plane: TrajectoryPlane,
    pub contacts: Vec<LiftedContact>,
    /// The trajectory's depth (read at its first waypoint), metres.
    pub trajectory_depth_m: f64,
    /// The waypoints, metres.
    pub waypoints_m: Vec<[f64; 3]>,
}

impl std::fmt::Display for LiftReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let xyz = |p: &[f64; 3]| format!("({:.3}, {:.3}, {:.3})", p[0], p[1], p[2]);
        writeln!(f, "positions in the {:?} frame, metres", self.frame)?;
        for (i, c) in self.contacts.iter().enumerate() {
            let at = format!(
                "contact {i} at pixel ({:.1}, {:.1})",
                c.pixel[0], c.pixel[1]
            );
            match (&c.position_m, &c.error) {
                (Some(p), _) => writeln!(
                    f,
                    "  {at}: {} (depth {:.3} m)",
                    xyz(p),
                    c.depth_m.unwrap_or(0.0)
                )?,
                (None, e) => writeln!(f, "  {at}: none ({})", e.as_deref().unwrap_or("?"))?,
            }
        }
        let w: Vec<String> = self.waypoints_m.iter().map(xyz).collect();
        write!(
            f,
            "  trajectory on the {:?} plane at {:.3} m: {}",
            self.plane,
            self.trajectory_depth_m,
            w.join(" ")
        )
    }
}

/// Lifts `aff` (image pixels) with `rule` for depth and `plane` for the
/// trajectory; a contact without depth is reported, a trajectory without it
/// is an error.
pub fn lift(
    rgbd: &Rgbd,
    aff: &ImageAffordance,
    rule: DepthRule,
    plane: TrajectoryPlane,
    frame: OutputFrame,
) -> Result<LiftReport, CameraError> {
    let cal = &rgbd.calib;
    let to_frame = |p: Point3<f64>| -> [f64; 3] {
        let q = match frame {
            OutputFrame::Base => p,
            OutputFrame::Camera => cal.base_from_camera.inverse() * p,
        };
        [q.x, q.y, q.z]
    };
    let contacts = aff
        .contacts
        .iter()
        .map(
            |&px| match lift_affordance_by(cal, &rgbd.depth, px, &[], rule, plane) {
                Ok(l) => LiftedContact {
                    pixel: [px.u, px.v],
                    depth_m: Some(l.depth_m),
                    position_m: Some(to_frame(l.contact)),
                    error: None,
                },
                Err(e) => LiftedContact {
                    pixel: [px.u, px.v],
                    depth_m: None,
                    position_m: None,
                    error: Some(e.to_string()),
                },
            },
        )
        .collect();
    let anchor = aff
        .waypoints
        .first()
        .copied()
        .unwrap_or(Pixel { u: 0.0, v: 0.0 });
    let t = lift_affordance_by(cal, &rgbd.depth, anchor, &aff.waypoints, rule, plane)?;
    Ok(LiftReport {
        frame,
        plane,
        contacts,
        trajectory_depth_m: t.depth_m,
        waypoints_m: t.waypoints.into_iter().map(to_frame).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::test_calibration;

    fn depth(width: u32, height: u32, metres: Vec<f32>) -> DepthImage {
        DepthImage {
            width,
            height,
            metres,
        }
    }

    #[test]
    fn a_wall_lifts_to_its_depth_in_both_frames() {
        // Camera 0.5 m above the base, looking along base +z (identity rotation).
        let calib = test_calibration(64, 48, 50.0, [0.0, 0.0, 0.5], [1.0, 0.0, 0.0, 0.0]);
        let rgbd = Rgbd {
            rgb: RgbImage::new(64, 48),
            depth: depth(64, 48, vec![2.0; 64 * 48]),
            calib,
        };
        let aff = ImageAffordance {
            contacts: vec![Pixel { u: 32.0, v: 24.0 }, Pixel { u: 57.0, v: 24.0 }],
            waypoints: vec![Pixel { u: 32.0, v: 24.0 }, Pixel { u: 42.0, v: 24.0 }],
        };
        let rule = DepthRule::default();
        let cam = lift(
            &rgbd,
            &aff,
            rule,
            TrajectoryPlane::Image,
            OutputFrame::Camera,
        )
        .unwrap();
        let p = cam.contacts[0].position_m.unwrap();
        assert!((p[0]).abs() < 1e-9 && (p[2] - 2.0).abs() < 1e-9, "{p:?}");
        // 25 px right at f = 50 px and 2 m: 1 m.
        assert!((cam.contacts[1].position_m.unwrap()[0] - 1.0).abs() < 1e-9);
        assert!(
            (cam.waypoints_m[1][0] - 0.4).abs() < 1e-9,
            "{:?}",
            cam.waypoints_m
        );
        let base = lift(&rgbd, &aff, rule, TrajectoryPlane::Image, OutputFrame::Base).unwrap();
        assert!((base.contacts[0].position_m.unwrap()[2] - 2.5).abs() < 1e-9);
        assert!(base.to_string().contains("Base frame"));
    }

    #[test]
    fn a_contact_without_depth_is_reported_not_fatal() {
        let calib = test_calibration(32, 32, 30.0, [0.0; 3], [1.0, 0.0, 0.0, 0.0]);
        let mut d = vec![1.5; 32 * 32];
        for y in 0..10 {
            for x in 0..10 {
                d[y * 32 + x] = 0.0;
            }
        }
        let rgbd = Rgbd {
            rgb: RgbImage::new(32, 32),
            depth: depth(32, 32, d),
            calib,
        };
        let aff = ImageAffordance {
            contacts: vec![Pixel { u: 2.0, v: 2.0 }, Pixel { u: 20.0, v: 20.0 }],
            waypoints: vec![Pixel { u: 20.0, v: 20.0 }, Pixel { u: 24.0, v: 20.0 }],
        };
        let r = lift(
            &rgbd,
            &aff,
            DepthRule::default(),
            TrajectoryPlane::Image,
            OutputFrame::Camera,
        )
        .unwrap();
        assert!(r.contacts[0].position_m.is_none());
        assert!(
            r.contacts[0]
                .error
                .as_deref()
                .unwrap()
                .contains("no valid depth")
        );
        assert!(r.contacts[1].position_m.is_some());
    }
}
