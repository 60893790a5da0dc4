//! The object detector's stand-in: the box a detector would draw around a
//! task's whole object (the microwave with its door, the kettle, the switch
//! panel, the cabinet), from the projected bounding boxes of the object's
//! geoms, grown and jittered as a detector's boxes are.
//!
//! The paper crops with an open-vocabulary detector's box (Detic); this is
//! a declared stand-in for it. It never looks at the handle: a box of the
//! whole object, not of the part to grasp.

use mujoco_rs::prelude::*;
use nalgebra::{Matrix3, Point3, Vector3};
use rand::Rng;

use crate::SimError;
use crate::camera::CameraInfo;
use crate::kitchen::{Kitchen, object_id};
use crate::tasks::Task;

/// How the stand-in's boxes differ from the tight projected box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectorNoise {
    /// Each side grows by this fraction of the box's size (detectors box
    /// with a margin).
    pub grow: f64,
    /// Standard deviation of each edge's error, as a fraction of the box's size.
    pub edge_sigma: f64,
}

impl DetectorNoise {
    /// A few percent of margin and of error per edge (the order of a COCO
    /// detector's localisation error on large objects).
    pub const DEFAULT: DetectorNoise = DetectorNoise {
        grow: 0.05,
        edge_sigma: 0.03,
    };
}

/// Corners of the bounding boxes of the visible geoms of `bodies`.
pub fn body_points(d: &MjData<Box<MjModel>>, bodies: &[usize]) -> Vec<Point3<f64>> {
    let m = d.model();
    let geoms: Vec<usize> = (0..m.geom_bodyid().len())
        .filter(|&g| bodies.contains(&(m.geom_bodyid()[g] as usize)) && m.geom_group()[g] <= 2)
        .collect();
    geom_corners(d, &geoms)
}

/// The eight corners of each of `geoms`' local bounding boxes, in the world.
pub fn geom_corners(d: &MjData<Box<MjModel>>, geoms: &[usize]) -> Vec<Point3<f64>> {
    let m = d.model();
    let mut pts = Vec::with_capacity(8 * geoms.len());
    for &g in geoms {
        let c = Vector3::from(d.geom_xpos()[g]);
        let r = Matrix3::from_row_slice(&d.geom_xmat()[g]);
        let a = m.geom_aabb()[g];
        for i in 0..8 {
            let sgn = |k: usize| if i & (1 << k) != 0 { 1.0 } else { -1.0 };
            let local = Vector3::new(
                a[0] + sgn(0) * a[3],
                a[1] + sgn(1) * a[4],
                a[2] + sgn(2) * a[5],
            );
            pts.push(Point3::from(c + r * local));
        }
    }
    pts
}

/// The pixel box `[x0, y0, x1, y1]` of projected points, clipped to the
/// frame; `None` when a point is behind the camera, none is in the image,
/// or the visible part is tiny.
pub fn pixel_box(cam: &CameraInfo, pts: &[Point3<f64>]) -> Option<[f64; 4]> {
    let (w, h) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    let mut any_inside = false;
    for p in pts {
        let (u, v, _) = cam.project(p)?;
        any_inside |= cam.in_image(u, v);
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    if !any_inside {
        return None;
    }
    let b = [
        b[0].clamp(0.0, w),
        b[1].clamp(0.0, h),
        b[2].clamp(0.0, w),
        b[3].clamp(0.0, h),
    ];
    ((b[2] - b[0]) * (b[3] - b[1]) >= 30.0).then_some(b)
}

/// The bodies of `root`'s subtree.
fn subtree(m: &MjModel, root: usize) -> Vec<usize> {
    let parents = m.body_parentid();
    (0..parents.len())
        .filter(|&b| {
            let mut x = b;
            loop {
                if x == root {
                    return true;
                }
                if x == 0 {
                    return false;
                }
                x = parents[x] as usize;
            }
        })
        .collect()
}

/// The tight box `[x0, y0, x1, y1]` of the task's whole object as `camera` sees it.
pub fn object_box(
    kitchen: &Kitchen,
    camera: &CameraInfo,
    task: Task,
) -> Result<Option<[f64; 4]>, SimError> {
    let m = kitchen.data().model();
    let root = object_id(m, MjtObjBase::mjOBJ_BODY, task.detector_root())?;
    let bodies = subtree(m, root);
    Ok(pixel_box(camera, &body_points(kitchen.data(), &bodies)))
}

fn gauss(r: &mut impl Rng) -> f64 {
    let u1: f64 = r.random_range(1e-12..1.0);
    let u2: f64 = r.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl DetectorNoise {
    /// A detection of the tight box `b` in a `width` x `height` image:
    /// grown, each edge moved at random, clipped; `[x, y, w, h]` pixels.
    pub fn detect(&self, b: [f64; 4], width: u32, height: u32, rng: &mut impl Rng) -> [u32; 4] {
        let (bw, bh) = (b[2] - b[0], b[3] - b[1]);
        let e = [
            b[0] - bw * (self.grow + self.edge_sigma * gauss(rng)),
            b[1] - bh * (self.grow + self.edge_sigma * gauss(rng)),
            b[2] + bw * (self.grow + self.edge_sigma * gauss(rng)),
            b[3] + bh * (self.grow + self.edge_sigma * gauss(rng)),
        ];
        let x0 = e[0].clamp(0.0, width as f64 - 2.0);
        let y0 = e[1].clamp(0.0, height as f64 - 2.0);
        let x1 = e[2].clamp(x0 + 1.0, width as f64);
        let y1 = e[3].clamp(y0 + 1.0, height as f64);
        [
            x0.round() as u32,
            y0.round() as u32,
            ((x1 - x0).round() as u32).max(1),
            ((y1 - y0).round() as u32).max(1),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn detections_grow_and_scatter_about_the_tight_box() {
        let d = DetectorNoise::DEFAULT;
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let tight = [100.0, 50.0, 300.0, 250.0];
        let boxes: Vec<[u32; 4]> = (0..400)
            .map(|_| d.detect(tight, 640, 360, &mut r))
            .collect();
        let mean_w = boxes.iter().map(|b| b[2] as f64).sum::<f64>() / 400.0;
        assert!((mean_w - 200.0 * 1.1).abs() < 3.0, "{mean_w}");
        assert!(boxes.iter().any(|b| b[0] != boxes[0][0]));
        // Clipped to the image.
        assert!(
            boxes
                .iter()
                .all(|b| b[1] + b[3] <= 360 && b[0] + b[2] <= 640)
        );
    }
}
