//! What the depth image says about the part a contact lands on: whether it
//! is a bar standing proud of what lies behind it (a handle), and along
//! which axis it runs.
//!
//! Why: the paper's gripper rotations are offsets from a posture that
//! points the fingers down and forward; they rarely close around the
//! middle of a *vertical* bar, and on a thick horizontal one a grasp a few
//! millimetres off the axis lands a finger on it (the measurements are in
//! docs/robot.md, *Primitive*). When
//! the depth shows a bar at the contact, [`crate::act::choose_plan`] grasps
//! it with the fingers closing across it, centred on its estimated axis
//! ([`Bar::nearest_on_axis`]).
//!
//! The test, in a square window around the contact: the part is the pixels
//! joined to the seed (the pixel near the contact whose depth is the
//! contact's) by small depth steps. It must be a thin, long strip in the
//! base frame (principal axes of its 3D points), cover less than a share
//! of the window, and its outline must step away from the camera (the part
//! is in front of what lies behind it) on both of its long sides. A flat
//! surface fills the window; a surface's edge steps away on one side only;
//! a bar fills a strip with something behind it on either side.
//!
//! The axis: a bar is taken to be a cylinder. The camera sees the half
//! facing it; weighted by the area each pixel covers, those points spread
//! across the bar with a standard deviation of r / sqrt 3 and their
//! centroid sits pi r / 4 in front of the axis. (The kettle's handle, r =
//! 3.2 cm, seen at 0.75 m: the grasps across it land 4 mm from its axis;
//! the seen surface plus the primitive's 2 cm grasp depth, 2-3 cm.)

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
    /// Least share of the outline stepping away that must lie on each long
    /// side of the part (an edge has all of it on one side).
    pub min_side: f64,
    /// Fewest pixels in the part.
    pub min_points: usize,
}

impl Default for BarRule {
    fn default() -> Self {
        Self {
            radius: 16,
            seed_radius: 4,
            max_step_m: 0.015,
            // The kettle's handle seen at 0.75 m: 3.8-5.9 (its mounts
            // dropped) in a 33x33 window, covering 45-56 % of it.
            min_elongation: 4.0,
            max_width_m: 0.02,
            max_share: 0.6,
            min_behind: 0.8,
            min_side: 0.2,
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
    /// Its radius as a cylinder, metres (sqrt 3 x the spread across it).
    pub radius_m: f64,
    /// A point on its axis: the centroid moved away from the camera,
    /// square to the axis, by pi / 4 of the radius (base frame).
    pub on_axis: Point3<f64>,
}

impl Bar {
    /// The point of the axis nearest to `p` (base frame).
    pub fn nearest_on_axis(&self, p: &Point3<f64>) -> Point3<f64> {
        self.on_axis + self.axis * (p - self.on_axis).dot(&self.axis)
    }

    /// Whether the axis is within `deg` degrees of the base's horizontal.
    pub fn is_horizontal(&self, deg: f64) -> bool {
        self.axis.z.abs() <= deg.to_radians().sin()
    }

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
    let window = Window {
        x0,
        y0,
        w: (x1 - x0 + 1) as usize,
        h: (y1 - y0 + 1) as usize,
    };
    let part = grow_part(
        cal,
        depth,
        &window,
        (seed.0 as usize, seed.1 as usize),
        rule,
    );
    if part.pts.len() < rule.min_points
        || part.pts.len() as f64 > rule.max_share * (window.w * window.h) as f64
        || (part.behind_at.len() as f64) < rule.min_behind * part.outline as f64
        || !steps_away_on_both_sides(&part.pix, &part.behind_at, rule.min_side)
    {
        return None;
    }
    fit_bar(cal, &part.pts, rule)
}

/// The depth window around the contact: its corner and size in pixels.
struct Window {
    x0: u32,
    y0: u32,
    w: usize,
    h: usize,
}

/// The part grown from the seed: its 3D points (base frame), their pixels,
/// the pixels whose neighbour steps away from the camera, and how many
/// outline steps there are in all.
struct Part {
    pts: Vec<Point3<f64>>,
    pix: Vec<(f64, f64)>,
    behind_at: Vec<(f64, f64)>,
    outline: usize,
}

/// Flood fill from `seed` (window coordinates) over depth steps of at most
/// `max_step_m`.
fn grow_part(
    cal: &Calibration,
    depth: &DepthImage,
    win: &Window,
    seed: (usize, usize),
    rule: &BarRule,
) -> Part {
    let (w, h) = (win.w, win.h);
    let at = |x: usize, y: usize| depth.at(win.x0 + x as u32, win.y0 + y as u32);
    let mut inside = vec![false; w * h];
    let mut stack = vec![seed];
    inside[seed.1 * w + seed.0] = true;
    let mut part = Part {
        pts: Vec::new(),
        pix: Vec::new(),
        behind_at: Vec::new(),
        outline: 0,
    };
    while let Some((x, y)) = stack.pop() {
        let Some(d) = at(x, y) else { continue };
        let px = Pixel {
            u: (win.x0 as usize + x) as f64 + 0.5,
            v: (win.y0 as usize + y) as f64 + 0.5,
        };
        part.pts
            .push(cal.base_from_camera * cal.intrinsics.lift(px, d));
        part.pix.push((px.u, px.v));
        let n = [
            (x.wrapping_sub(1), y),
            (x + 1, y),
            (x, y.wrapping_sub(1)),
            (x, y + 1),
        ];
        for (nx, ny) in n {
            if nx >= w || ny >= h || inside[ny * w + nx] {
                continue;
            }
            match at(nx, ny) {
                Some(nd) if (nd - d).abs() <= rule.max_step_m => {
                    inside[ny * w + nx] = true;
                    stack.push((nx, ny));
                }
                Some(nd) => {
                    part.outline += 1;
                    if nd > d {
                        part.behind_at.push((px.u, px.v));
                    }
                }
                None => {}
            }
        }
    }
    part
}

/// The bar through `pts`, if they are thin and long enough. Posts or a
/// door edge joined to the bar stick out across it: fit, drop the points
/// farther from the fitted line than twice the median, refit.
fn fit_bar(cal: &Calibration, pts: &[Point3<f64>], rule: &BarRule) -> Option<Bar> {
    let (centre, axis, l1, l2) = principal(pts)?;
    let off: Vec<f64> = pts.iter().map(|p| off_line(p, &centre, &axis)).collect();
    let mut sorted = off.clone();
    sorted.sort_by(f64::total_cmp);
    let keep = 2.0 * sorted[sorted.len() / 2];
    let near: Vec<Point3<f64>> = pts
        .iter()
        .zip(&off)
        .filter(|&(_, &d)| d <= keep)
        .map(|(p, _)| *p)
        .collect();
    let (centre, axis, l1, l2) = if near.len() >= rule.min_points {
        principal(&near)?
    } else {
        (centre, axis, l1, l2)
    };
    if !(l2 > 0.0 && l1 / l2 >= rule.min_elongation && l2.sqrt() <= rule.max_width_m) {
        return None;
    }
    let axis = if axis.z < 0.0 { -axis } else { axis };
    let radius_m = 3f64.sqrt() * l2.sqrt();
    // Away from the camera, square to the axis (none when looking along it).
    let view = centre - Point3::from(cal.base_from_camera.translation.vector);
    let away = (view - axis * view.dot(&axis))
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::zeros);
    Some(Bar {
        axis,
        centre,
        elongation: l1 / l2,
        radius_m,
        on_axis: centre + away * (std::f64::consts::FRAC_PI_4 * radius_m),
    })
}

/// Centroid, long axis and the two largest variances of `pts`.
fn principal(pts: &[Point3<f64>]) -> Option<(Point3<f64>, Vector3<f64>, f64, f64)> {
    if pts.is_empty() {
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
    let axis = eig.eigenvectors.column(order[0]).into_owned();
    Some((
        centre,
        axis,
        eig.eigenvalues[order[0]],
        eig.eigenvalues[order[1]],
    ))
}

/// Distance of `p` from the line through `c` along the unit `axis`.
fn off_line(p: &Point3<f64>, c: &Point3<f64>, axis: &Vector3<f64>) -> f64 {
    let d = p - c;
    (d - axis * d.dot(axis)).norm()
}

/// Whether at least `min_side` of the `behind` pixels lie on each side of
/// the part's long axis in the image (principal axis of `part`'s pixels).
fn steps_away_on_both_sides(part: &[(f64, f64)], behind: &[(f64, f64)], min_side: f64) -> bool {
    if part.is_empty() || behind.is_empty() {
        return false;
    }
    let n = part.len() as f64;
    let (mu, mv) = part
        .iter()
        .fold((0.0, 0.0), |(a, b), &(u, v)| (a + u / n, b + v / n));
    let (suu, suv, svv) = part.iter().fold((0.0, 0.0, 0.0), |(a, b, c), &(u, v)| {
        let (du, dv) = (u - mu, v - mv);
        (a + du * du, b + du * dv, c + dv * dv)
    });
    // The long axis's angle, then the normal to it.
    let theta = 0.5 * (2.0 * suv).atan2(suu - svv);
    let (nu, nv) = (-theta.sin(), theta.cos());
    let left = behind
        .iter()
        .filter(|&&(u, v)| (u - mu) * nu + (v - mv) * nv < 0.0)
        .count() as f64;
    let total = behind.len() as f64;
    left >= min_side * total && total - left >= min_side * total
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

    /// A wall 1 m away with a horizontal cylinder of radius `r` in front
    /// of it, its axis at x = 0.9 m on the camera's height, along base y;
    /// with `post`, a 6 px strip joining it from below (a handle's mount).
    fn wall_with_cylinder(r: f64, post: bool) -> DepthImage {
        let c = cal();
        let mut metres = vec![1.0f32; 96 * 96];
        for y in 0..96u32 {
            for x in 0..96u32 {
                let px = Pixel {
                    u: x as f64 + 0.5,
                    v: y as f64 + 0.5,
                };
                // The ray's point at camera depth 1 (base frame, from the origin).
                let d = c.base_from_camera * c.intrinsics.lift(px, 1.0);
                // (t dx - 0.9)^2 + (t dz)^2 = r^2, nearest root.
                let (a, b, k) = (d.x * d.x + d.z * d.z, -2.0 * 0.9 * d.x, 0.81 - r * r);
                let disc = b * b - 4.0 * a * k;
                let i = (y * 96 + x) as usize;
                if disc >= 0.0 {
                    metres[i] = ((-b - disc.sqrt()) / (2.0 * a)) as f32;
                } else if post && (45..51).contains(&x) && y > 48 {
                    metres[i] = (0.9 - r) as f32;
                }
            }
        }
        DepthImage {
            width: 96,
            height: 96,
            metres,
        }
    }

    #[test]
    fn a_cylinders_axis_is_found_behind_its_seen_face() {
        for r in [0.015, 0.02, 0.025] {
            let depth = wall_with_cylinder(r, false);
            let bar = find_bar(&cal(), &depth, AT, 0.9 - r, &BarRule::default())
                .unwrap_or_else(|| panic!("r = {r}"));
            assert!(bar.is_horizontal(5.0), "{bar:?}");
            assert!((bar.radius_m - r).abs() < 0.004, "r = {r}: {bar:?}");
            // The centroid of the seen face is in front; the axis estimate is on it.
            let off = |p: &Point3<f64>| ((p.x - 0.9).powi(2) + p.z.powi(2)).sqrt();
            assert!(off(&bar.centre) > 0.5 * r, "r = {r}: {bar:?}");
            assert!(off(&bar.on_axis) < 0.004, "r = {r}: {bar:?}");
        }
        // A mount joined to it from below does not turn it.
        let depth = wall_with_cylinder(0.02, true);
        let bar = find_bar(&cal(), &depth, AT, 0.88, &BarRule::default()).unwrap();
        assert!(bar.is_horizontal(5.0), "{bar:?}");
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
        // A panel filling the left half (an edge at the contact), or a
        // third of the window: it steps away on one side only.
        for right in [49, 42] {
            let mut edge = wall_with_strip(0, true);
            for y in 0..96 {
                for x in 0..right {
                    edge.metres[y * 96 + x] = 0.94;
                }
            }
            assert_eq!(find_bar(&c, &edge, AT, 0.94, &rule), None, "{right}");
        }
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
