//! What a real RGB-D camera adds to a perfect render: an Intel RealSense
//! D415-like depth model and colour-camera noise, both seeded.
//!
//! Depth (active stereo, the emitter and the right imager to the left
//! imager's right, baseline `baseline_m`):
//! - noise with standard deviation `z^2 * subpixel / (f * baseline)`, the
//!   stereo error of a disparity read to `subpixel` pixels;
//! - occlusion holes: a pixel is lost when a nearer surface within the
//!   disparity difference to its right hides it from the second imager;
//! - dropouts at depth edges (a neighbour more than `edge_step_m` away) and
//!   on dark surfaces (the projected pattern is not seen), at random;
//! - no reading outside `[min_m, max_m]`; values quantised to `unit_m`.
//!
//! Colour: an exposure gain and a white-balance error per image, then
//! Gaussian read noise plus shot noise per pixel and channel.
//!
//! Not modelled: shiny surfaces (the renderer gives no per-pixel material),
//! the D415's spatially correlated speckle, rolling shutter.

use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Depth-sensor settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthNoise {
    /// Stereo baseline, metres (D415: 55 mm).
    pub baseline_m: f64,
    /// Disparity error, pixels (RealSense's subpixel RMS, about 0.08).
    pub subpixel: f64,
    /// Nearest reading, metres (D415: about 0.3 m at low resolution).
    pub min_m: f64,
    /// Farthest reading, metres.
    pub max_m: f64,
    /// Depth step to a neighbour that makes a pixel an edge, metres.
    pub edge_step_m: f64,
    /// Chance an edge pixel reads nothing.
    pub edge_dropout: f64,
    /// Luma (0..255) under which a surface starts to read nothing.
    pub dark_luma: f64,
    /// Chance a black pixel reads nothing (falls linearly to 0 at `dark_luma`).
    pub dark_dropout: f64,
    /// Quantisation step, metres (the D415's default depth unit: 1 mm).
    pub unit_m: f64,
}

impl DepthNoise {
    /// An Intel RealSense D415 (datasheet baseline and range, RealSense's
    /// subpixel figure).
    pub const D415: DepthNoise = DepthNoise {
        baseline_m: 0.055,
        subpixel: 0.08,
        min_m: 0.3,
        max_m: 10.0,
        edge_step_m: 0.03,
        edge_dropout: 0.3,
        dark_luma: 30.0,
        dark_dropout: 0.6,
        unit_m: 0.001,
    };

    /// Standard deviation of a reading at depth `z`, metres, for focal length `f_px`.
    pub fn sigma_m(&self, z: f64, f_px: f64) -> f64 {
        z * z * self.subpixel / (f_px * self.baseline_m)
    }
}

/// Colour-camera settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RgbNoise {
    /// Exposure gain drawn per image from `1 +- exposure`.
    pub exposure: f64,
    /// Per-channel white-balance gain drawn per image from `1 +- white_balance`.
    pub white_balance: f64,
    /// Read noise, standard deviation in 8-bit counts.
    pub read_sigma: f64,
    /// Shot noise: standard deviation `shot * sqrt(value)` in 8-bit counts.
    pub shot: f64,
}

impl RgbNoise {
    /// A consumer RGB sensor under auto-exposure (order-of-magnitude figures).
    pub const D415: RgbNoise = RgbNoise {
        exposure: 0.05,
        white_balance: 0.03,
        read_sigma: 2.0,
        shot: 0.25,
    };
}

/// Both halves of an RGB-D sensor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct SensorNoise {
    pub depth: DepthNoise,
    /// Colour.
    pub rgb: RgbNoise,
}

impl SensorNoise {
    /// The D415-like sensor the evaluation cameras are.
    pub const D415: SensorNoise = SensorNoise {
        depth: DepthNoise::D415,
        rgb: RgbNoise::D415,
    };
}

fn gauss(r: &mut ChaCha8Rng) -> f64 {
    // Box-Muller.
    let u1: f64 = r.random_range(1e-12..1.0);
    let u2: f64 = r.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn luma(p: [u8; 3]) -> f64 {
    0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
}

/// Whether the second imager, `baseline` to the right, sees pixel `x` of a
/// row: no nearer pixel to its right shifts over it (disparity
/// `f * B / z`, in pixels).
fn occluded(row: &[f32], x: usize, fb: f64) -> bool {
    let z = row[x] as f64;
    if z.is_nan() || z <= 0.0 {
        return false;
    }
    let d = fb / z;
    // A nearer surface k pixels right hides x when its disparity exceeds x's by k.
    let reach = ((fb / 0.2 - d).max(0.0) as usize)
        .min(row.len() - x - 1)
        .min(64);
    (1..=reach).any(|k| {
        let zn = row[x + k] as f64;
        zn > 0.0 && fb / zn - d > k as f64
    })
}

fn is_edge(depth: &[f32], w: usize, h: usize, x: usize, y: usize, step: f64) -> bool {
    let z = depth[y * w + x] as f64;
    let near = |xx: usize, yy: usize| {
        let n = depth[yy * w + xx] as f64;
        (n - z).abs() > step
    };
    (x > 0 && near(x - 1, y))
        || (x + 1 < w && near(x + 1, y))
        || (y > 0 && near(x, y - 1))
        || (y + 1 < h && near(x, y + 1))
}

impl DepthNoise {
    /// Turns a perfect depth map (row-major metres, 0 = none) of `width`
    /// into a sensor's reading, using the colour image for dark surfaces.
    pub fn apply(&self, depth: &mut [f32], rgb: &RgbImage, f_px: f64, seed: u64) {
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        if depth.len() != w * h || w == 0 {
            return;
        }
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        let fb = f_px * self.baseline_m;
        let clean = depth.to_vec();
        for y in 0..h {
            let row = &clean[y * w..(y + 1) * w];
            for x in 0..w {
                let z = row[x] as f64;
                let out = &mut depth[y * w + x];
                if !(z.is_finite() && z >= self.min_m && z <= self.max_m) || occluded(row, x, fb) {
                    *out = 0.0;
                    continue;
                }
                let edge = is_edge(&clean, w, h, x, y, self.edge_step_m);
                let l = luma(rgb.get_pixel(x as u32, y as u32).0);
                let dark =
                    self.dark_dropout * ((self.dark_luma - l) / self.dark_luma).clamp(0.0, 1.0);
                let drop_p = if edge { self.edge_dropout } else { 0.0 }.max(dark);
                if drop_p > 0.0 && r.random_bool(drop_p.min(1.0)) {
                    *out = 0.0;
                    continue;
                }
                let noisy = z + self.sigma_m(z, f_px) * gauss(&mut r);
                let q = (noisy / self.unit_m).round() * self.unit_m;
                *out = if q > 0.0 { q as f32 } else { 0.0 };
            }
        }
    }
}

impl RgbNoise {
    /// Adds exposure, white-balance, read and shot noise to `rgb`.
    pub fn apply(&self, rgb: &mut RgbImage, seed: u64) {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        let g = 1.0 + r.random_range(-self.exposure..=self.exposure);
        let wb: [f64; 3] = std::array::from_fn(|_| {
            g * (1.0 + r.random_range(-self.white_balance..=self.white_balance))
        });
        for p in rgb.pixels_mut() {
            for (ch, g) in p.0.iter_mut().zip(wb) {
                let v = *ch as f64 * g;
                let s = (self.read_sigma.powi(2) + self.shot.powi(2) * v.max(0.0)).sqrt();
                *ch = (v + s * gauss(&mut r)).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

impl SensorNoise {
    /// Both images of one capture; the seed gives the same reading again.
    pub fn apply(&self, rgb: &mut RgbImage, depth: &mut [f32], f_px: f64, seed: u64) {
        // Depth reads dark surfaces from the scene's true brightness.
        self.depth.apply(depth, rgb, f_px, seed ^ 0xd5e7_0000);
        self.rgb.apply(rgb, seed ^ 0xc010_0000);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grey(w: u32, h: u32, v: u8) -> RgbImage {
        RgbImage::from_pixel(w, h, image::Rgb([v, v, v]))
    }

    fn spread(d: &[f32], z: f64) -> f64 {
        let v: Vec<f64> = d
            .iter()
            .filter(|&&x| x > 0.0)
            .map(|&x| x as f64 - z)
            .collect();
        (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
    }

    #[test]
    fn depth_noise_grows_with_the_square_of_depth_and_is_quantised() {
        let n = DepthNoise::D415;
        let img = grey(200, 100, 128);
        let mut s = Vec::new();
        for z in [1.0f32, 2.0, 4.0] {
            let mut d = vec![z; 200 * 100];
            n.apply(&mut d, &img, 450.0, 3);
            let want = n.sigma_m(z as f64, 450.0);
            let got = spread(&d, z as f64);
            assert!((got / want - 1.0).abs() < 0.1, "z {z}: {got} vs {want}");
            assert!(
                d.iter()
                    .all(|&x| ((x as f64 / 0.001) - (x as f64 / 0.001).round()).abs() < 1e-3)
            );
            s.push(got);
        }
        assert!(
            (s[1] / s[0] - 4.0).abs() < 0.6 && (s[2] / s[1] - 4.0).abs() < 0.6,
            "{s:?}"
        );
        // Same seed, same reading; another seed, another.
        let (mut a, mut b, mut c) = (
            vec![1.5f32; 20000],
            vec![1.5f32; 20000],
            vec![1.5f32; 20000],
        );
        n.apply(&mut a, &img, 450.0, 1);
        n.apply(&mut b, &img, 450.0, 1);
        n.apply(&mut c, &img, 450.0, 2);
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn a_bar_in_front_of_a_wall_casts_an_occlusion_shadow_and_its_edges_drop() {
        let n = DepthNoise {
            edge_dropout: 1.0,
            ..DepthNoise::D415
        };
        let (w, h) = (120usize, 10usize);
        // Wall at 1.0 m, a bar at 0.8 m over columns 60..70.
        let mut d: Vec<f32> = (0..w * h)
            .map(|i| {
                if (60..70).contains(&(i % w)) {
                    0.8
                } else {
                    1.0
                }
            })
            .collect();
        n.apply(&mut d, &grey(w as u32, h as u32, 128), 450.0, 0);
        // Disparity difference: 450 * 0.055 * (1/0.8 - 1/1.0) = 6.2 px: columns 54-59 are hidden.
        let row = &d[5 * w..6 * w];
        assert!(row[54..60].iter().all(|&z| z == 0.0), "{:?}", &row[50..72]);
        assert!(row[40..52].iter().all(|&z| z > 0.9), "{:?}", &row[40..52]);
        // The bar's own edge columns read nothing; its middle does.
        assert!(row[60] == 0.0 && row[69] == 0.0 && row[65] > 0.75);
        // Right of the bar (the side the second imager sees) there is no shadow.
        assert!(row[71..80].iter().all(|&z| z > 0.9));
    }

    #[test]
    fn dark_surfaces_and_out_of_range_depths_read_nothing() {
        let n = DepthNoise::D415;
        let mut d = vec![1.0f32; 100 * 100];
        n.apply(&mut d, &grey(100, 100, 0), 450.0, 0);
        let lost = d.iter().filter(|&&z| z == 0.0).count() as f64 / d.len() as f64;
        assert!((lost - 0.6).abs() < 0.05, "{lost}");
        let mut d = vec![1.0f32; 100 * 100];
        n.apply(&mut d, &grey(100, 100, 200), 450.0, 0);
        assert!(d.iter().all(|&z| z > 0.0));
        for z in [0.1f32, 12.0, f32::NAN] {
            let mut d = vec![z; 100];
            n.apply(&mut d, &grey(10, 10, 200), 450.0, 0);
            assert!(d.iter().all(|&v| v == 0.0), "{z}");
        }
    }

    #[test]
    fn colour_noise_changes_exposure_per_image_and_pixels_per_seed() {
        let n = RgbNoise::D415;
        let base = grey(64, 64, 100);
        let mean = |i: &RgbImage| i.pixels().map(|p| p.0[1] as f64).sum::<f64>() / 4096.0;
        let (mut a, mut b) = (base.clone(), base.clone());
        n.apply(&mut a, 1);
        n.apply(&mut b, 2);
        assert_ne!(a, b);
        for img in [&a, &b] {
            let m = mean(img);
            assert!((m - 100.0).abs() <= 100.0 * 0.09, "{m}");
            let sd = (img
                .pixels()
                .map(|p| (p.0[1] as f64 - m).powi(2))
                .sum::<f64>()
                / 4096.0)
                .sqrt();
            assert!(sd > 2.0 && sd < 5.0, "{sd}");
        }
        let mut c = base.clone();
        n.apply(&mut c, 1);
        assert_eq!(a, c);
    }
}
