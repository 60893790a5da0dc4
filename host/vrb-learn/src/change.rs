//! Environment change (paradigm B's exploration metric): how much of the
//! scene, the robot left out, differs between the first and the last frame
//! of an episode.
//!
//! Both frames are box-blurred (radius [`ChangeConfig::blur_radius`]) so
//! that a pixel of sensor noise or a shifted edge does not count; a pixel
//! counts as changed when its mean absolute channel difference exceeds
//! [`ChangeConfig::threshold`]; pixels where either frame shows the robot,
//! grown by the blur radius so its blurred edge does not leak, are left out.
//! The metric is the fraction of the remaining pixels that changed, 0..=1.

use image::RgbImage;
use serde::Serialize;

/// Metric settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ChangeConfig {
    /// Box-blur radius, pixels.
    pub blur_radius: u32,
    /// Per-pixel change threshold, mean absolute difference over the
    /// channels as a fraction of full scale.
    pub threshold: f32,
}

impl Default for ChangeConfig {
    fn default() -> Self {
        Self {
            blur_radius: 2,
            threshold: 0.06,
        }
    }
}

/// Inputs that do not go together.
#[derive(Debug, thiserror::Error)]
#[error("environment change: {0}")]
pub struct ChangeError(pub String);

fn blur(img: &RgbImage, r: u32) -> Vec<[f32; 3]> {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let r = r as i64;
    let mut out = vec![[0f32; 3]; (w * h) as usize];
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0f32; 3];
            let mut n = 0f32;
            for yy in (y - r).max(0)..=(y + r).min(h - 1) {
                for xx in (x - r).max(0)..=(x + r).min(w - 1) {
                    let p = img.get_pixel(xx as u32, yy as u32).0;
                    for c in 0..3 {
                        acc[c] += p[c] as f32;
                    }
                    n += 1.0;
                }
            }
            out[(y * w + x) as usize] = acc.map(|a| a / n / 255.0);
        }
    }
    out
}

fn grow(mask: &[bool], w: i64, h: i64, r: i64) -> Vec<bool> {
    let mut out = vec![false; mask.len()];
    for y in 0..h {
        for x in 0..w {
            if mask[(y * w + x) as usize] {
                for yy in (y - r).max(0)..=(y + r).min(h - 1) {
                    for xx in (x - r).max(0)..=(x + r).min(w - 1) {
                        out[(yy * w + xx) as usize] = true;
                    }
                }
            }
        }
    }
    out
}

/// The fraction of non-robot pixels that changed from `first` to `last`.
/// The masks are row-major, true on the robot; they and the images must
/// have one size. A frame that is all robot gives 0.
pub fn environment_change(
    first: &RgbImage,
    last: &RgbImage,
    first_robot: &[bool],
    last_robot: &[bool],
    cfg: &ChangeConfig,
) -> Result<f64, ChangeError> {
    let (w, h) = first.dimensions();
    let n = (w as usize) * (h as usize);
    if last.dimensions() != (w, h) || first_robot.len() != n || last_robot.len() != n {
        return Err(ChangeError(format!(
            "frames {}x{} and {}x{}, masks of {} and {} pixels: all must be one size",
            w,
            h,
            last.width(),
            last.height(),
            first_robot.len(),
            last_robot.len()
        )));
    }
    let robot: Vec<bool> = first_robot
        .iter()
        .zip(last_robot)
        .map(|(a, b)| *a || *b)
        .collect();
    let robot = grow(&robot, w as i64, h as i64, cfg.blur_radius as i64);
    let (a, b) = (blur(first, cfg.blur_radius), blur(last, cfg.blur_radius));
    let (mut changed, mut seen) = (0usize, 0usize);
    for i in 0..n {
        if robot[i] {
            continue;
        }
        seen += 1;
        let d = (0..3).map(|c| (a[i][c] - b[i][c]).abs()).sum::<f32>() / 3.0;
        if d > cfg.threshold {
            changed += 1;
        }
    }
    Ok(if seen == 0 {
        0.0
    } else {
        changed as f64 / seen as f64
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    fn scene(w: u32, h: u32) -> RgbImage {
        // A textured background: a gradient with a checker.
        RgbImage::from_fn(w, h, |x, y| {
            let c = if (x / 8 + y / 8) % 2 == 0 { 40 } else { 0 };
            Rgb([(x * 3) as u8 + c, (y * 3) as u8, 120])
        })
    }

    fn paint(img: &mut RgbImage, x0: u32, y0: u32, s: u32, colour: [u8; 3], mask: &mut [bool]) {
        let w = img.width();
        for y in y0..y0 + s {
            for x in x0..x0 + s {
                img.put_pixel(x, y, Rgb(colour));
                if !mask.is_empty() {
                    mask[(y * w + x) as usize] = true;
                }
            }
        }
    }

    #[test]
    fn the_metric_is_blind_to_the_robot_and_sees_objects_move() {
        let (w, h) = (64u32, 48u32);
        let n = (w * h) as usize;
        let cfg = ChangeConfig::default();
        // The robot (a grey block) moves across the scene; nothing else changes.
        let (mut a, mut b) = (scene(w, h), scene(w, h));
        let (mut ma, mut mb) = (vec![false; n], vec![false; n]);
        paint(&mut a, 5, 5, 12, [200, 200, 200], &mut ma);
        paint(&mut b, 30, 20, 12, [200, 200, 200], &mut mb);
        let robot_only = environment_change(&a, &b, &ma, &mb, &cfg).unwrap();
        assert_eq!(robot_only, 0.0);
        // Unmasked, the same motion is a change: the mask is what hides it.
        let none = vec![false; n];
        assert!(environment_change(&a, &b, &none, &none, &cfg).unwrap() > 0.05);
        // An object (a red block) moves as well: seen.
        let mut c = b.clone();
        paint(&mut c, 45, 5, 8, [255, 0, 0], &mut []);
        let moved = environment_change(&a, &c, &ma, &mb, &cfg).unwrap();
        assert!(moved > 0.01, "{moved}");
        // Sensor noise of a few counts is not a change.
        let mut noisy = a.clone();
        for (i, p) in noisy.pixels_mut().enumerate() {
            p.0[0] = p.0[0].saturating_add((i % 5) as u8);
        }
        assert_eq!(environment_change(&a, &noisy, &ma, &ma, &cfg).unwrap(), 0.0);
        // Sizes that do not match are named.
        let e = environment_change(&a, &scene(32, 48), &ma, &mb, &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("64x48") && e.contains("32x48"), "{e}");
    }
}
