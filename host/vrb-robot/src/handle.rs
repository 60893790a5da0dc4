//! What the depth image says about the part a contact lands on: whether it
//! is a bar standing proud of what lies behind it (a handle), and along
//! which axis it runs.
//!
//! Why: the paper's gripper rotations are offsets from a posture that
//! points the fingers down and forward; they rarely close around the
//! middle of a *vertical* bar (the microwave's handle, a cabinet's: 1
//! success in 27 tries on the bar), and the two facing grasps that do (4 of
//! 4 moved the door) were 2 of 13 random draws. When the depth
//! shows such a bar at the contact, [`crate::act::choose_plan`] grasps it
//! facing the contact with the fingers closing across it.
//!
//! The test, on the valid depths in a square window around the contact:
//! the pixels within `band_m` of the contact's depth (the part itself) must
//! be a thin, long strip in the base frame (principal axes of their 3D
//! points), with almost nothing nearer the camera (the part is in front)
//! and a good share farther (something behind it on the sides). A flat
//! surface fills the window; a surface's edge fills half of it, which is
//! not elongated enough; a bar fills a narrow strip.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use serde::Serialize;

use crate::camera::{Calibration, DepthImage, Pixel};

/// The thresholds of the bar test.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BarRule {
    /// Window half-size, pixels: the part is looked for within it.
    pub radius: u32,
    /// Window half-size for the seed pixel, the one nearest in depth to the
    /// contact's depth (the depth rule reads that depth in such a window).
    pub seed_radius: u32,
    /// Largest depth step between neighbouring pixels of one part, metres.
    pub max_step_m: f64,
    /// Least ratio of the largest to the second principal variance.
    pub min_elongation: f64,
    /// Largest standard deviation across the bar, metres (a 4 cm bar: about 1.2 cm).
    pub max_width_m: f64,
    /// Largest share of the window the part may cover.
    pub max_share: f64,
    /// Least share of the part's outline that steps away from the camera.
    pub min_behind: f64,
    /// Fewest pixels in the part.
    pub min_points: usize,
}

impl Default for BarRule {
    fn default() -> Self {
        Self {
            radius: 16,
            seed_radius: 4,
            max_step_m: 0.015,
            min_elongation: 6.0,
            max_width_m: 0.02,
            max_share: 0.45,
            min_behind: 0.8,
            min_points: 20,
        }
    }
}

/// A bar found at a contact.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Bar {
    /// Unit direction of its long axis in the base frame (z component >= 0).
    pub axis: Vector3<f64>,
    /// Centroid of its points in the window, base frame.
    pub centre: Point3<f64>,
    /// Largest over second principal variance.
    pub elongation: f64,
}

impl Bar {
    /// Whether the axis is within `deg` degrees of the base's vertical.
    pub fn is_vertical(&self, deg: f64) -> bool {
        self.axis.z >= deg.to_radians().cos()
    }
}

/// The bar at `contact` whose seen depth is `z_m`, if the window shows one.
///
/// The part is the pixels connected to the seed by depth steps of at most
/// `max_step_m` (a surface, however slanted to the camera; a bar and the
/// door behind it are apart by its stand-off), within the window.
pub fn find_bar(
    cal: &Calibration,
    depth: &DepthImage,
    contact: Pixel,
    z_m: f64,
    rule: &BarRule,
) -> Option<Bar> {
    let inside = contact.u >= 0.0
        && contact.v >= 0.0
        && contact.u < depth.width as f64
        && contact.v < depth.height as f64;
    if !inside || !z_m.is_finite() || depth.width == 0 || depth.height == 0 {
        return None;
    }
    let (cx, cy) = (contact.u as u32, contact.v as u32);
    let span = |c: u32, r: u32, n: u32| (c.saturating_sub(r), c.saturating_add(r).min(n - 1));
    let (x0, x1) = span(cx, rule.radius, depth.width);
    let (y0, y1) = span(cy, rule.radius, depth.height);
    let (w, h) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    let at = |x: usize, y: usize| depth.at(x0 + x as u32, y0 + y as u32);
    // The seed: the pixel near the contact whose depth is nearest the contact's.
    let (sx0, sx1) = span(cx, rule.seed_radius, depth.width);
    let (sy0, sy1) = span(cy, rule.seed_radius, depth.height);
    let seed = (sy0..=sy1)
        .flat_map(|y| (sx0..=sx1).map(move |x| (x, y)))
        // Inside the window even if the seed window is set larger.
        .filter(|&(x, y)| (x0..=x1).contains(&x) && (y0..=y1).contains(&y))
        .filter_map(|(x, y)| depth.at(x, y).map(|d| ((x - x0, y - y0), (d - z_m).abs())))
        .min_by(|a, b| a.1.total_cmp(&b.1))?
        .0;
    let mut part = vec![false; w * h];
    let mut stack = vec![(seed.0 as usize, seed.1 as usize)];
    part[seed.1 as usize * w + seed.0 as usize] = true;
    let (mut behind, mut outline) = (0usize, 0usize);
    let mut pts = Vec::new();
    while let Some((x, y)) = stack.pop() {
        let Some(d) = at(x, y) else { continue };
        let px = Pixel {
            u: (x0 as usize + x) as f64 + 0.5,
            v: (y0 as usize + y) as f64 + 0.5,
        };
        pts.push(cal.base_from_camera * cal.intrinsics.lift(px, d));
        let n = [
            (x.wrapping_sub(1), y),
            (x + 1, y),
            (x, y.wrapping_sub(1)),
            (x, y + 1),
        ];
        for (nx, ny) in n {
            if nx >= w || ny >= h || part[ny * w + nx] {
                continue;
            }
            match at(nx, ny) {
                Some(nd) if (nd - d).abs() <= rule.max_step_m => {
                    part[ny * w + nx] = true;
                    stack.push((nx, ny));
                }
                Some(nd) => {
                    outline += 1;
                    behind += (nd > d) as usize;
                }
                None => {}
            }
        }
    }
    if pts.len() < rule.min_points
        || pts.len() as f64 > rule.max_share * (w * h) as f64
        || (behind as f64) < rule.min_behind * outline as f64
    {
        return None;
    }
    let n = pts.len() as f64;
    let centre = Point3::from(pts.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n);
    let cov = pts.iter().fold(Matrix3::zeros(), |acc, p| {
        let d = p - centre;
        acc + d * d.transpose()
    }) / n;
    let eig = SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let (l1, l2) = (eig.eigenvalues[order[0]], eig.eigenvalues[order[1]]);
    if !(l2 > 0.0 && l1 / l2 >= rule.min_elongation && l2.sqrt() <= rule.max_width_m) {
        return None;
    }
    let mut axis: Vector3<f64> = eig.eigenvectors.column(order[0]).into_owned();
    if axis.z < 0.0 {
        axis = -axis;
    }
    Some(Bar {
        axis,
        centre,
        elongation: l1 / l2,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::test_calibration;

    /// A camera at the base origin looking along base +x, image down = base -z.
    fn cal() -> Calibration {
        // Camera axes (x right, y down, z forward) = base (-y, -z, +x).
        test_calibration(96, 96, 300.0, [0.0, 0.0, 0.0], [0.5, -0.5, 0.5, -0.5])
    }

    /// A wall 1 m away with a strip `w` pixels wide 6 cm in front of it,
    /// vertical in the image (or horizontal).
    fn wall_with_strip(w: u32, vertical: bool) -> DepthImage {
        let mut metres = vec![1.0f32; 96 * 96];
        for y in 0..96u32 {
            for x in 0..96u32 {
                let across = if vertical { x } else { y };
                if (48 - w / 2..48 - w / 2 + w).contains(&across) {
                    metres[(y * 96 + x) as usize] = 0.94;
                }
            }
        }
        DepthImage {
            width: 96,
            height: 96,
            metres,
        }
    }

    const AT: Pixel = Pixel { u: 48.5, v: 48.5 };

    #[test]
    fn a_thin_strip_in_front_of_a_wall_is_a_bar_along_it() {
        let c = cal();
        // The camera looks along base +x with image down = base -z.
        let lifted = c.base_from_camera * c.intrinsics.lift(Pixel { u: 48.0, v: 10.0 }, 1.0);
        assert!(
            lifted.z > 0.1 && (lifted.x - 1.0).abs() < 1e-9,
            "{lifted:?}"
        );
        let bar = find_bar(&c, &wall_with_strip(8, true), AT, 0.94, &BarRule::default()).unwrap();
        assert!(bar.is_vertical(5.0), "{bar:?}");
        let flat = find_bar(
            &c,
            &wall_with_strip(8, false),
            AT,
            0.94,
            &BarRule::default(),
        )
        .unwrap();
        assert!(
            flat.axis.y.abs() > 0.99 && !flat.is_vertical(45.0),
            "{flat:?}"
        );
    }

    #[test]
    fn a_flat_wall_an_edge_or_a_wide_panel_is_not_a_bar() {
        let c = cal();
        let rule = BarRule::default();
        // The wall alone: nothing behind the part.
        assert_eq!(
            find_bar(&c, &wall_with_strip(0, true), AT, 1.0, &rule),
            None
        );
        // A panel filling the left half (an edge at the contact).
        let mut edge = wall_with_strip(0, true);
        for y in 0..96 {
            for x in 0..49 {
                edge.metres[y * 96 + x] = 0.94;
            }
        }
        assert_eq!(find_bar(&c, &edge, AT, 0.94, &rule), None);
        // A panel wider than the width allowed (24 px = 8 cm at 1 m).
        assert_eq!(
            find_bar(&c, &wall_with_strip(24, true), AT, 0.94, &rule),
            None
        );
        // Read at the wall's depth, the strip is something nearer than the part.
        assert_eq!(
            find_bar(&c, &wall_with_strip(8, true), AT, 1.0, &rule),
            None
        );
        // Outside the image or no depth.
        let out = Pixel { u: -1.0, v: 3.0 };
        assert_eq!(
            find_bar(&c, &wall_with_strip(8, true), out, 0.94, &rule),
            None
        );
        let holes = DepthImage {
            width: 96,
            height: 96,
            metres: vec![f32::NAN; 96 * 96],
        };
        assert_eq!(find_bar(&c, &holes, AT, 0.94, &rule), None);
    }
}
