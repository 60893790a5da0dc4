//! Cameras for execution: pinhole intrinsics, the camera's pose in the robot
//! base frame (hand-eye calibration), depth images in metres, and lifting an
//! affordance from pixels into the base frame.
//!
//! Conventions: pixel (u, v) = (0, 0) is the top-left corner of the top-left
//! pixel (a pixel's centre is at (i + 0.5, j + 0.5)); camera axes are
//! OpenCV's (x right, y down, z forward along the optical axis); depth is
//! the z coordinate in the camera frame, in metres (not the ray length).
//!
//! **Lifting rule.** The contact pixel is lifted with the median of the
//! valid depths (finite, within [`MIN_DEPTH_M`, `MAX_DEPTH_M`]) in a square
//! window around it (holes and flying pixels are common at handle edges).
//! The waypoints are image-plane offsets from the contact: each is lifted at
//! the contact's depth, i.e. on the plane through the contact parallel to
//! the image plane, so a trajectory the network drew in pixels becomes a
//! motion of the same apparent size in metres. Everything is then mapped
//! into the base frame with the calibration.
//!
//! A 2D trajectory has lost its motion along the viewing ray, and the image
//! plane puts none back. [`TrajectoryPlane::Horizontal`] is the second rule:
//! each waypoint's ray meets the horizontal plane (base frame) through the
//! contact. Seen from above, a door swinging about a vertical hinge or a
//! drawer on its rails moves in that plane, and the downward pixel motion of
//! a pull becomes the pull toward the camera the image plane cannot give.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Point3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// Nearest depth accepted, metres.
pub const MIN_DEPTH_M: f64 = 0.05;
/// Farthest depth accepted, metres.
pub const MAX_DEPTH_M: f64 = 10.0;
/// Calibration file format version.
pub const CALIBRATION_VERSION: u32 = 1;

/// A position in image pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pixel {
    /// Column (x right).
    pub u: f64,
    /// Row (y down).
    pub v: f64,
}

/// Pinhole intrinsics in pixels (no distortion: rectify first).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// Square pixels, `fovy` degrees across the image height, principal
    /// point at the centre (MuJoCo's cameras).
    pub fn from_fovy(width: u32, height: u32, fovy_deg: f64) -> Self {
        let f = 0.5 * height as f64 / (0.5 * fovy_deg.to_radians()).tan();
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: 0.5 * width as f64,
            cy: 0.5 * height as f64,
        }
    }

    /// The 3x3 matrix K.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// The camera-frame point seen at `px` with depth `z` metres.
    pub fn lift(&self, px: Pixel, z: f64) -> Point3<f64> {
        Point3::new(
            (px.u - self.cx) * z / self.fx,
            (px.v - self.cy) * z / self.fy,
            z,
        )
    }

    /// Pixel and depth of a camera-frame point; `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<(Pixel, f64)> {
        if p.z <= 1e-9 {
            return None;
        }
        Some((
            Pixel {
                u: self.fx * p.x / p.z + self.cx,
                v: self.fy * p.y / p.z + self.cy,
            },
            p.z,
        ))
    }

    /// Whether a pixel lies inside the image.
    pub fn contains(&self, px: Pixel) -> bool {
        px.u >= 0.0 && px.v >= 0.0 && px.u < self.width as f64 && px.v < self.height as f64
    }
}

/// What can go wrong reading a calibration or lifting.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)]
pub enum CameraError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A calibration or depth file that is not what it should be.
    #[error("{path}: {what}")]
    Format {
        path: PathBuf,
        /// What is wrong, naming the field.
        what: String,
    },
    /// No valid depth around a pixel.
    #[error(
        "no valid depth within {radius} px of pixel ({u:.1}, {v:.1}) (valid: {MIN_DEPTH_M}..{MAX_DEPTH_M} m)"
    )]
    NoDepth {
        /// Column.
        u: f64,
        /// Row.
        v: f64,
        /// Window half-size searched.
        radius: u32,
    },
    /// A waypoint's ray never meets the horizontal plane through the
    /// contact (it runs parallel to it or leaves the camera away from it).
    #[error("the ray through pixel ({u:.1}, {v:.1}) misses the horizontal plane at z = {z_m:.3} m")]
    MissesPlane {
        /// Column.
        u: f64,
        /// Row.
        v: f64,
        /// The plane's height, base frame, metres.
        z_m: f64,
    },
    /// A pixel outside the image.
    #[error("pixel ({u:.1}, {v:.1}) is outside the {width}x{height} image")]
    Outside {
        /// Column.
        u: f64,
        /// Row.
        v: f64,
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
    },
}

/// A rigid transform as it is written in the calibration file.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseFile {
    /// Translation, metres.
    pub translation_m: [f64; 3],
    /// Rotation as a unit quaternion, scalar first (w, x, y, z).
    pub quaternion_wxyz: [f64; 4],
}

/// The calibration file (JSON):
///
/// ```json
/// { "version": 1,
///   "intrinsics": { "width": 640, "height": 480, "fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0 },
///   "base_from_camera": { "translation_m": [0.5, 0.0, 0.8], "quaternion_wxyz": [1, 0, 0, 0] },
///   "depth_unit_m": 0.001 }
/// ```
///
/// `base_from_camera` maps camera-frame points (OpenCV axes) into the robot
/// base frame; `depth_unit_m` is the metres per count of a 16-bit depth PNG.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    /// [`CALIBRATION_VERSION`].
    pub version: u32,
    /// Intrinsics, pixels.
    pub intrinsics: Intrinsics,
    /// Camera pose in the robot base frame.
    pub base_from_camera: PoseFile,
    /// Metres per depth-image count.
    pub depth_unit_m: f64,
}

/// A checked calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
#[allow(missing_docs)]
pub struct Calibration {
    pub intrinsics: Intrinsics,
    pub base_from_camera: Isometry3<f64>,
    /// Metres per depth-image count.
    pub depth_unit_m: f64,
}

impl Calibration {
    /// Validates a parsed file; `label` names it in errors.
    pub fn from_file(f: &CalibrationFile, label: &Path) -> Result<Self, CameraError> {
        let bad = |what: String| CameraError::Format {
            path: label.into(),
            what,
        };
        if f.version != CALIBRATION_VERSION {
            return Err(bad(format!(
                "version {}, this build reads {CALIBRATION_VERSION}",
                f.version
            )));
        }
        let k = &f.intrinsics;
        if k.width == 0 || k.height == 0 {
            return Err(bad(format!("intrinsics: {}x{} image", k.width, k.height)));
        }
        for (name, v) in [("fx", k.fx), ("fy", k.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(format!(
                    "intrinsics.{name} = {v}: must be a positive number of pixels"
                )));
            }
        }
        for (name, v) in [("cx", k.cx), ("cy", k.cy)] {
            if !v.is_finite() {
                return Err(bad(format!("intrinsics.{name} = {v}: not a number")));
            }
        }
        let t = f.base_from_camera.translation_m;
        if t.iter().any(|v| !v.is_finite()) {
            return Err(bad(format!(
                "base_from_camera.translation_m = {t:?}: not finite"
            )));
        }
        let q = f.base_from_camera.quaternion_wxyz;
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
            return Err(bad(format!(
                "base_from_camera.quaternion_wxyz = {q:?}: norm {n:.6}, must be a unit quaternion"
            )));
        }
        if !(f.depth_unit_m.is_finite() && f.depth_unit_m > 0.0) {
            return Err(bad(format!(
                "depth_unit_m = {}: must be a positive number of metres",
                f.depth_unit_m
            )));
        }
        Ok(Self {
            intrinsics: *k,
            base_from_camera: Isometry3::from_parts(
                Translation3::new(t[0], t[1], t[2]),
                UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
            ),
            depth_unit_m: f.depth_unit_m,
        })
    }

    /// Reads and checks a calibration JSON file.
    pub fn load(path: &Path) -> Result<Self, CameraError> {
        let text = std::fs::read_to_string(path).map_err(|source| CameraError::Io {
            path: path.into(),
            source,
        })?;
        let f: CalibrationFile = serde_json::from_str(&text).map_err(|e| CameraError::Format {
            path: path.into(),
            what: e.to_string(),
        })?;
        Self::from_file(&f, path)
    }

    /// The file form of this calibration.
    pub fn to_file(&self) -> CalibrationFile {
        let t = self.base_from_camera.translation.vector;
        let q = self.base_from_camera.rotation.into_inner();
        CalibrationFile {
            version: CALIBRATION_VERSION,
            intrinsics: self.intrinsics,
            base_from_camera: PoseFile {
                translation_m: [t.x, t.y, t.z],
                quaternion_wxyz: [q.w, q.i, q.j, q.k],
            },
            depth_unit_m: self.depth_unit_m,
        }
    }
}

/// A depth image in metres (0 or non-finite = no measurement).
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Row-major depths, metres.
    pub metres: Vec<f32>,
}

impl DepthImage {
    /// Reads a 16-bit single-channel PNG of `unit_m` metres per count.
    pub fn load_png(path: &Path, unit_m: f64) -> Result<Self, CameraError> {
        let img = image::open(path).map_err(|e| CameraError::Format {
            path: path.into(),
            what: format!("cannot decode depth image: {e}"),
        })?;
        let image::DynamicImage::ImageLuma16(g) = img else {
            return Err(CameraError::Format {
                path: path.into(),
                what: format!(
                    "a {:?} image; depth must be 16-bit single channel",
                    img.color()
                ),
            });
        };
        Ok(Self {
            width: g.width(),
            height: g.height(),
            metres: g
                .as_raw()
                .iter()
                .map(|&c| (c as f64 * unit_m) as f32)
                .collect(),
        })
    }

    /// The depth of pixel (x, y) when it is valid (finite, within
    /// [`MIN_DEPTH_M`, `MAX_DEPTH_M`]).
    pub fn at(&self, x: u32, y: u32) -> Option<f64> {
        let d = *self.metres.get((y * self.width + x) as usize)? as f64;
        (d.is_finite() && (MIN_DEPTH_M..=MAX_DEPTH_M).contains(&d)).then_some(d)
    }

    /// The valid depths within `radius` pixels of `px` (a square window), sorted.
    fn window(&self, px: Pixel, radius: u32) -> Result<Vec<f64>, CameraError> {
        if !(px.u >= 0.0 && px.v >= 0.0 && px.u < self.width as f64 && px.v < self.height as f64) {
            return Err(CameraError::Outside {
                u: px.u,
                v: px.v,
                width: self.width,
                height: self.height,
            });
        }
        let (x, y) = (px.u as u32, px.v as u32);
        let mut vals = Vec::with_capacity(((2 * radius + 1) * (2 * radius + 1)) as usize);
        for yy in y.saturating_sub(radius)..=(y + radius).min(self.height - 1) {
            for xx in x.saturating_sub(radius)..=(x + radius).min(self.width - 1) {
                vals.extend(self.at(xx, yy));
            }
        }
        if vals.is_empty() {
            return Err(CameraError::NoDepth {
                u: px.u,
                v: px.v,
                radius,
            });
        }
        vals.sort_by(f64::total_cmp);
        Ok(vals)
    }

    /// The median valid depth within `radius` pixels of `px` (a square window).
    pub fn robust_depth(&self, px: Pixel, radius: u32) -> Result<f64, CameraError> {
        let vals = self.window(px, radius)?;
        Ok(vals[vals.len() / 2])
    }

    /// The depth at `px` by `rule` (errors as [`DepthImage::robust_depth`]).
    pub fn depth_by(&self, px: Pixel, rule: DepthRule) -> Result<f64, CameraError> {
        match rule {
            DepthRule::Median { radius } => self.robust_depth(px, radius),
            DepthRule::Nearest { radius, fraction } => {
                let vals = self.window(px, radius)?;
                let k = ((vals.len() - 1) as f64 * fraction.clamp(0.0, 1.0)).round() as usize;
                Ok(vals[k])
            }
        }
    }
}

/// How a contact pixel's depth is read from the depth image.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum DepthRule {
    /// The median of valid depth in a `(2r+1)²` window: robust to holes and
    /// to the odd wrong pixel; on a thin handle in front of a door it picks
    /// whichever covers most of the window.
    Median {
        /// Window half-size, pixels.
        radius: u32,
    },
    /// The `fraction` quantile (0 = nearest) of valid depth in the window:
    /// the nearest surface near the contact that covers at least that
    /// fraction of the window, i.e. the handle bar rather than the door
    /// behind it, still robust to holes and single noisy pixels.
    Nearest {
        /// Window half-size, pixels.
        radius: u32,
        /// Quantile of the sorted valid depths, 0..=1.
        fraction: f64,
    },
}

impl Default for DepthRule {
    fn default() -> Self {
        Self::Median {
            radius: DEPTH_WINDOW,
        }
    }
}

/// Where a trajectory's waypoints are lifted to (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrajectoryPlane {
    /// The plane through the contact parallel to the image plane.
    #[default]
    Image,
    /// The horizontal plane (base frame) through the contact.
    Horizontal,
}

impl TrajectoryPlane {
    /// Both rules, the issue's first.
    pub const ALL: [TrajectoryPlane; 2] = [TrajectoryPlane::Image, TrajectoryPlane::Horizontal];
}

/// An affordance in the robot base frame, metres.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LiftedAffordance {
    /// The contact point.
    pub contact: Point3<f64>,
    /// The waypoints (the first at the contact when its offset is 0).
    pub waypoints: Vec<Point3<f64>>,
    /// The depth used, metres.
    pub depth_m: f64,
}

impl LiftedAffordance {
    /// A straight motion of `travel` from `contact` in 5 evenly spaced
    /// waypoints (the first at the contact): targets for tests and benchmarks.
    pub fn straight(contact: Point3<f64>, travel: nalgebra::Vector3<f64>) -> Self {
        Self {
            contact,
            waypoints: (0..5)
                .map(|k| contact + travel * (k as f64 / 4.0))
                .collect(),
            depth_m: 1.0,
        }
    }
}

/// Default depth window half-size, pixels.
pub const DEPTH_WINDOW: u32 = 3;

/// Lifts a contact pixel and waypoint pixels (absolute image positions)
/// into the base frame by the rule in the module docs.
pub fn lift_affordance(
    cal: &Calibration,
    depth: &DepthImage,
    contact: Pixel,
    waypoints: &[Pixel],
) -> Result<LiftedAffordance, CameraError> {
    lift_affordance_by(
        cal,
        depth,
        contact,
        waypoints,
        DepthRule::default(),
        TrajectoryPlane::Image,
    )
}

/// [`lift_affordance`] with the contact's depth read by `rule` and the
/// waypoints lifted onto `plane`.
pub fn lift_affordance_by(
    cal: &Calibration,
    depth: &DepthImage,
    contact: Pixel,
    waypoints: &[Pixel],
    rule: DepthRule,
    plane: TrajectoryPlane,
) -> Result<LiftedAffordance, CameraError> {
    let z = depth.depth_by(contact, rule)?;
    let k = &cal.intrinsics;
    let to_base = |p: Pixel| cal.base_from_camera * k.lift(p, z);
    let contact_m = to_base(contact);
    let waypoints = match plane {
        TrajectoryPlane::Image => waypoints.iter().map(|&w| to_base(w)).collect(),
        TrajectoryPlane::Horizontal => {
            let centre = cal.base_from_camera.translation.vector;
            waypoints
                .iter()
                .map(|&w| {
                    // The ray through the pixel at unit camera depth, in the base frame.
                    let ray = cal.base_from_camera.rotation * k.lift(w, 1.0).coords;
                    let t = (contact_m.z - centre.z) / ray.z;
                    if ray.z.abs() < 1e-9 || !t.is_finite() || t <= 0.0 {
                        return Err(CameraError::MissesPlane {
                            u: w.u,
                            v: w.v,
                            z_m: contact_m.z,
                        });
                    }
                    Ok(Point3::from(centre + ray * t))
                })
                .collect::<Result<Vec<_>, _>>()?
        }
    };
    Ok(LiftedAffordance {
        contact: contact_m,
        waypoints,
        depth_m: z,
    })
}

/// A calibration for tests: a `width` x `height` pinhole of focal length
/// `f` pixels, principal point at the centre, posed in the base frame.
#[cfg(test)]
pub(crate) fn test_calibration(
    width: u32,
    height: u32,
    f: f64,
    translation_m: [f64; 3],
    quaternion_wxyz: [f64; 4],
) -> Calibration {
    let file = CalibrationFile {
        version: 1,
        intrinsics: Intrinsics {
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
        },
        base_from_camera: PoseFile {
            translation_m,
            quaternion_wxyz,
        },
        depth_unit_m: 0.001,
    };
    Calibration::from_file(&file, Path::new("test.json")).unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn cal() -> Calibration {
        // A camera 1 m above the base origin looking straight down (camera z = base -z),
        // image right = base +x, image down = base -y.
        test_calibration(64, 48, 50.0, [0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 0.0])
    }

    /// A table 0.8 m below the camera with a 10 cm box (top at 0.6 m) and a hole.
    fn depth() -> DepthImage {
        let (w, h) = (64, 48);
        let mut metres = vec![0.8f32; w * h];
        for y in 10..20 {
            for x in 40..50 {
                metres[y * w + x] = 0.6;
            }
        }
        for y in 30..34 {
            for x in 10..14 {
                metres[y * w + x] = 0.0;
            }
        }
        DepthImage {
            width: w as u32,
            height: h as u32,
            metres,
        }
    }

    #[test]
    fn the_nearest_rule_grasps_a_thin_bar_the_median_misses() {
        // A plane 1 m away with a 3 px wide bar 0.9 m away down the middle column.
        let mut d = DepthImage {
            width: 64,
            height: 48,
            metres: vec![1.0; 64 * 48],
        };
        for y in 0..48 {
            for x in 31..34 {
                d.metres[y * 64 + x] = 0.9;
            }
        }
        d.metres[24 * 64 + 30] = f32::NAN; // a hole beside it changes nothing
        let px = Pixel { u: 30.0, v: 24.0 };
        let nearest = DepthRule::Nearest {
            radius: 4,
            fraction: 0.2,
        };
        let median = d.depth_by(px, DepthRule::Median { radius: 4 }).unwrap();
        let near = d.depth_by(px, nearest).unwrap();
        assert!((median - 1.0).abs() < 1e-6, "{median}");
        assert!((near - 0.9).abs() < 1e-6, "{near}");
        // One stray near pixel is not a surface.
        let mut d2 = d.clone();
        d2.metres.iter_mut().for_each(|v| *v = 1.0);
        d2.metres[24 * 64 + 30] = 0.5;
        let near = d2.depth_by(px, nearest).unwrap();
        assert!((near - 1.0).abs() < 1e-6);
    }

    #[test]
    fn lifting_lands_on_the_known_geometry() {
        let (c, d) = (cal(), depth());
        // The principal point sees the table straight below: base (0, 0, 0.2).
        let l = lift_affordance(&c, &d, Pixel { u: 32.0, v: 24.0 }, &[]).unwrap();
        assert!((l.contact - Point3::new(0.0, 0.0, 0.2)).norm() < 1e-6);
        // The box top: 0.4 m above the base plane; x = (45 - 32) * 0.6 / 50.
        let l = lift_affordance(
            &c,
            &d,
            Pixel { u: 45.0, v: 15.0 },
            &[Pixel { u: 45.0, v: 15.0 }, Pixel { u: 55.0, v: 15.0 }],
        )
        .unwrap();
        assert!((l.depth_m - 0.6).abs() < 1e-6);
        assert!((l.contact.z - 0.4).abs() < 1e-6);
        assert!((l.contact.x - 13.0 * 0.6 / 50.0).abs() < 1e-6);
        // Image down is base -y: row 15 < cy gives y > 0.
        assert!((l.contact.y - 9.0 * 0.6 / 50.0).abs() < 1e-6);
        // A waypoint 10 px right moves 10 * z / fx metres along base +x at the same height.
        let step = l.waypoints[1] - l.waypoints[0];
        assert!((step - Vector3::new(10.0 * 0.6 / 50.0, 0.0, 0.0)).norm() < 1e-6);
        // Inside the hole, the window reaches valid depth at its edge: the median of
        // the valid ones (table).
        let l = lift_affordance(&c, &d, Pixel { u: 11.0, v: 31.0 }, &[]).unwrap();
        assert!((l.depth_m - 0.8).abs() < 1e-6);
        // A hole wider than the window is an error naming the pixel.
        let mut d2 = d.clone();
        d2.metres.iter_mut().for_each(|v| *v = f32::NAN);
        let e = lift_affordance(&c, &d2, Pixel { u: 5.0, v: 5.0 }, &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("(5.0, 5.0)"), "{e}");
        let e = lift_affordance(&c, &d, Pixel { u: 64.0, v: 5.0 }, &[]).unwrap_err();
        assert!(matches!(e, CameraError::Outside { .. }));
    }

    #[test]
    fn the_horizontal_rule_turns_downward_pixels_into_a_pull_toward_the_camera() {
        // A camera 2 m up looking along base +x, 45 deg down: image right = base -y,
        // image down = (-1, 0, -1)/sqrt(2).
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let axes = Matrix3::new(0.0, -h, h, -1.0, 0.0, 0.0, 0.0, -h, -h);
        let rot =
            UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(axes));
        let c = Calibration {
            base_from_camera: Isometry3::from_parts(Translation3::new(0.0, 0.0, 2.0), rot),
            ..cal()
        };
        let d = DepthImage {
            width: 64,
            height: 48,
            metres: vec![2f32.sqrt(); 64 * 48],
        };
        let centre = Pixel { u: 32.0, v: 24.0 };
        let below = Pixel { u: 32.0, v: 34.0 };
        let lift = |plane, wps: &[Pixel]| {
            lift_affordance_by(&c, &d, centre, wps, DepthRule::default(), plane)
        };
        let l = lift(TrajectoryPlane::Horizontal, &[centre, below]).unwrap();
        assert!(
            (l.contact - Point3::new(1.0, 0.0, 1.0)).norm() < 1e-6,
            "{l:?}"
        );
        assert!((l.waypoints[0] - l.contact).norm() < 1e-6);
        // 10 px down: the ray (0, 0.2, 1) meets z = 1 at x = 2/3, a pull of 1/3 m.
        assert!((l.waypoints[1] - Point3::new(2.0 / 3.0, 0.0, 1.0)).norm() < 1e-6);
        // The image plane sends the same pixel down and toward the camera, off the plane.
        let flat = lift(TrajectoryPlane::Image, &[below]).unwrap();
        assert!(flat.waypoints[0].z < 0.9);
        // A ray above the horizon never meets the plane: an error naming the pixel.
        let e = lift(TrajectoryPlane::Horizontal, &[Pixel { u: 32.0, v: -36.0 }])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("(32.0, -36.0)") && e.contains("z = 1.000"),
            "{e}"
        );
        // Looking straight down, the two rules agree.
        let (c, d) = (cal(), depth());
        let wps = [Pixel { u: 45.0, v: 15.0 }, Pixel { u: 55.0, v: 12.0 }];
        let a = lift_affordance_by(
            &c,
            &d,
            wps[0],
            &wps,
            DepthRule::default(),
            TrajectoryPlane::Image,
        )
        .unwrap();
        let b = lift_affordance_by(
            &c,
            &d,
            wps[0],
            &wps,
            DepthRule::default(),
            TrajectoryPlane::Horizontal,
        )
        .unwrap();
        for (p, q) in a.waypoints.iter().zip(&b.waypoints) {
            assert!((p - q).norm() < 1e-9);
        }
    }

    #[test]
    fn calibration_files_are_checked_by_field() {
        let good = cal().to_file();
        let back = Calibration::from_file(&good, Path::new("x.json")).unwrap();
        assert!((back.base_from_camera.translation.vector.z - 1.0).abs() < 1e-12);
        let mut f = good;
        f.intrinsics.fx = -1.0;
        let e = Calibration::from_file(&f, Path::new("cal.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cal.json") && e.contains("intrinsics.fx"), "{e}");
        let mut f = good;
        f.base_from_camera.quaternion_wxyz = [1.0, 1.0, 0.0, 0.0];
        let e = Calibration::from_file(&f, Path::new("cal.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("quaternion_wxyz"), "{e}");
        let mut f = good;
        f.version = 2;
        assert!(
            Calibration::from_file(&f, Path::new("c"))
                .unwrap_err()
                .to_string()
                .contains("version 2")
        );
        let text = serde_json::to_string(&good).unwrap().replace("fx", "focal");
        assert!(serde_json::from_str::<CalibrationFile>(&text).is_err());
    }
}
