//! Ground truth in a segment's reference frame: plane homographies between
//! head poses, the hand silhouette's boundary inside the object box, poses.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use vrb_epic::{FRAME_HEIGHT, FRAME_WIDTH};

/// The most contact-region points kept per segment in the ground truth.
pub const MAX_REGION_POINTS: usize = 256;

/// Margin a detector's object box has around the object, pixels.
pub const OBJECT_MARGIN_PX: f64 = 4.0;

/// The homography (row-major) that maps pixels of camera `from` to camera
/// `to` for points on the world plane through `p_w` with normal `n_w`.
pub fn homography(
    k: &Matrix3<f64>,
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    n_w: &Vector3<f64>,
    p_w: &Point3<f64>,
) -> [f64; 9] {
    let rel = to.inverse() * from;
    let n_c = from.rotation.inverse() * n_w;
    let d_c = n_w.dot(&(p_w.coords - from.translation.vector));
    let h = k
        * (rel.rotation.to_rotation_matrix().matrix()
            + rel.translation.vector * n_c.transpose() / d_c)
        * k.try_inverse().unwrap_or(Matrix3::identity());
    let h = h / h[(2, 2)];
    [
        h[(0, 0)],
        h[(0, 1)],
        h[(0, 2)],
        h[(1, 0)],
        h[(1, 1)],
        h[(1, 2)],
        h[(2, 0)],
        h[(2, 1)],
        h[(2, 2)],
    ]
}

/// A box grown by `m` pixels, clipped to the frame.
pub fn grow(b: [f64; 4], m: f64) -> [f64; 4] {
    let g = vrb_extract::pipeline::grow(b, m);
    let (w, h) = (FRAME_WIDTH as f64, FRAME_HEIGHT as f64);
    [g[0].max(0.0), g[1].max(0.0), g[2].min(w), g[3].min(h)]
}

/// The hand silhouette's boundary pixels (centres) inside a box: where the
/// hand meets the object. At most [`MAX_REGION_POINTS`], evenly subsampled.
pub fn boundary_in_box(mask: &[bool], w: u32, h: u32, b: [f64; 4]) -> Vec<[f64; 2]> {
    let (w, h) = (w as usize, h as usize);
    let at = |x: usize, y: usize| mask[y * w + x];
    let mut pts = Vec::new();
    let (x0, y0) = (
        b[0].floor().max(0.0) as usize,
        b[1].floor().max(0.0) as usize,
    );
    let (x1, y1) = ((b[2].ceil() as usize).min(w), (b[3].ceil() as usize).min(h));
    for y in y0..y1 {
        for x in x0..x1 {
            if !at(x, y) {
                continue;
            }
            let edge = x == 0
                || y == 0
                || x + 1 == w
                || y + 1 == h
                || !at(x - 1, y)
                || !at(x + 1, y)
                || !at(x, y - 1)
                || !at(x, y + 1);
            if edge {
                pts.push([x as f64 + 0.5, y as f64 + 0.5]);
            }
        }
    }
    if pts.len() > MAX_REGION_POINTS {
        let step = pts.len() as f64 / MAX_REGION_POINTS as f64;
        pts = (0..MAX_REGION_POINTS)
            .map(|i| pts[(i as f64 * step) as usize])
            .collect();
    }
    pts
}

/// A pose as `[x, y, z, qw, qx, qy, qz]`.
pub fn pose7(p: &Isometry3<f64>) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.into_inner();
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use vrb_extract::homography::apply_rows;

    #[test]
    fn the_homography_of_a_camera_to_itself_is_the_identity() {
        let k = Matrix3::new(300.0, 0.0, 228.0, 0.0, 300.0, 128.0, 0.0, 0.0, 1.0);
        let c = Isometry3::from_parts(
            Translation3::new(0.1, -0.5, 1.6),
            UnitQuaternion::from_euler_angles(0.3, 0.1, -0.2),
        );
        let h = homography(&k, &c, &c, &Vector3::y(), &Point3::new(0.0, 0.5, 1.0));
        let p = apply_rows(&h, [100.0, 50.0]);
        assert!((p[0] - 100.0).abs() < 1e-9 && (p[1] - 50.0).abs() < 1e-9);
    }

    #[test]
    fn the_boundary_of_a_filled_square_is_its_rim() {
        let (w, h) = (10u32, 10u32);
        let mut mask = vec![false; 100];
        for y in 2..6 {
            for x in 2..6 {
                mask[y * 10 + x] = true;
            }
        }
        let pts = boundary_in_box(&mask, w, h, [0.0, 0.0, 10.0, 10.0]);
        // A 4 x 4 square has 12 rim pixels.
        assert_eq!(pts.len(), 12);
    }
}
