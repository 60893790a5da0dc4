//! Camera motion between frames: FAST-9 corners and 256-bit BRIEF
//! descriptors (imageproc), 2-nearest-neighbour Hamming matching with
//! Lowe's ratio test (ours: imageproc's matcher has no ratio test), RANSAC
//! over 4-point normalised DLT with a 4 px threshold, then a normalised DLT
//! on all inliers (ours: imageproc fits exactly 4 points, no RANSAC).

use image::GrayImage;
use imageproc::binary_descriptors::brief::{TestPair, brief};
use imageproc::corners::corners_fast9;
use imageproc::point::Point;
use nalgebra::{Matrix3, SMatrix, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A homography as a 3x3 matrix mapping pixels of one frame to another's.
pub type H = Matrix3<f64>;

/// Matching and fitting settings.
#[derive(Clone, Copy, Debug)]
pub struct Params {
    /// FAST-9 intensity threshold.
    pub fast_threshold: u8,
    /// Most keypoints per frame (the best per 8 x 8 cell, then by score).
    pub max_keypoints: usize,
    /// Lowe's ratio: best distance below this fraction of the second best.
    pub ratio: f64,
    /// RANSAC inlier threshold, pixels.
    pub ransac_px: f64,
    /// Fewest matches to try a fit, and fewest inliers to accept it.
    pub min_inliers: usize,
    /// RANSAC iteration cap.
    pub max_iters: usize,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            fast_threshold: 15,
            max_keypoints: 700,
            ratio: 0.7,
            ransac_px: 4.0,
            min_inliers: 12,
            max_iters: 1000,
        }
    }
}

/// BRIEF patches are 31 x 31 and need 17 px of margin.
const MARGIN: u32 = 18;
const BITS: usize = 256;

/// Keypoints and descriptors of one frame.
#[derive(Clone, Debug, Default)]
pub struct Features {
    /// Keypoint positions (pixel centres).
    pub points: Vec<[f64; 2]>,
    /// 256-bit descriptors, two words each.
    pub desc: Vec<[u128; 2]>,
}

/// The fixed BRIEF test pairs (an isotropic Gaussian, sigma 6.6, in the
/// 31 x 31 patch), the same for every frame and every run.
pub fn test_pairs() -> Vec<TestPair> {
    let mut r = ChaCha8Rng::seed_from_u64(0x5652_4220_4252_4945);
    let mut g = || {
        let u1: f64 = r.random_range(1e-12..1.0);
        let u2: f64 = r.random();
        let v = 15.0 + 6.6 * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        v.round().clamp(0.0, 28.0) as u32
    };
    (0..BITS)
        .map(|_| TestPair {
            p0: Point::new(g(), g()),
            p1: Point::new(g(), g()),
        })
        .collect()
}

/// Features outside the `masked` boxes (pixel edges left, top, right, bottom).
pub fn features(img: &GrayImage, masked: &[[f64; 4]], pairs: &[TestPair], p: &Params) -> Features {
    let (w, h) = img.dimensions();
    if w <= 2 * MARGIN || h <= 2 * MARGIN {
        return Features::default();
    }
    let inside = |x: u32, y: u32, b: &[f64; 4]| {
        let (x, y) = (x as f64 + 0.5, y as f64 + 0.5);
        x >= b[0] - 4.0 && x <= b[2] + 4.0 && y >= b[1] - 4.0 && y <= b[3] + 4.0
    };
    // The best corner per 8 x 8 cell spreads the points over the image.
    let cells_x = w.div_ceil(8) as usize;
    let mut best: Vec<Option<(f32, u32, u32)>> = vec![None; cells_x * h.div_ceil(8) as usize];
    for c in corners_fast9(img, p.fast_threshold) {
        if c.x < MARGIN || c.y < MARGIN || c.x >= w - MARGIN || c.y >= h - MARGIN {
            continue;
        }
        if masked.iter().any(|b| inside(c.x, c.y, b)) {
            continue;
        }
        let cell = (c.y / 8) as usize * cells_x + (c.x / 8) as usize;
        if best[cell].is_none_or(|(s, _, _)| c.score > s) {
            best[cell] = Some((c.score, c.x, c.y));
        }
    }
    let mut kp: Vec<(f32, u32, u32)> = best.into_iter().flatten().collect();
    kp.sort_by(|a, b| b.0.total_cmp(&a.0).then((a.1, a.2).cmp(&(b.1, b.2))));
    kp.truncate(p.max_keypoints);
    let pts: Vec<Point<u32>> = kp.iter().map(|k| Point::new(k.1, k.2)).collect();
    let pairs = pairs.to_vec();
    let Ok((desc, _)) = brief(img, &pts, BITS, Some(&pairs)) else {
        return Features::default();
    };
    Features {
        points: desc
            .iter()
            .map(|d| [d.corner.x as f64 + 0.5, d.corner.y as f64 + 0.5])
            .collect(),
        desc: desc.iter().map(|d| [d.bits[0], d.bits[1]]).collect(),
    }
}

fn hamming(a: &[u128; 2], b: &[u128; 2]) -> u32 {
    (a[0] ^ b[0]).count_ones() + (a[1] ^ b[1]).count_ones()
}

/// Matches from `a` to `b`: each point of `a` to its nearest in `b` when the
/// nearest is closer than `ratio` times the second nearest; one-to-one
/// (a point of `b` taken twice keeps neither).
pub fn match_features(a: &Features, b: &Features, ratio: f64) -> Vec<([f64; 2], [f64; 2])> {
    let mut best_for_b: Vec<Option<(u32, usize)>> = vec![None; b.desc.len()];
    let mut taken = vec![0u8; b.desc.len()];
    let mut cand = Vec::new();
    for (i, da) in a.desc.iter().enumerate() {
        let (mut d1, mut d2, mut j1) = (u32::MAX, u32::MAX, usize::MAX);
        for (j, db) in b.desc.iter().enumerate() {
            let d = hamming(da, db);
            if d < d1 {
                d2 = d1;
                d1 = d;
                j1 = j;
            } else if d < d2 {
                d2 = d;
            }
        }
        if j1 != usize::MAX && (d1 as f64) < ratio * d2 as f64 {
            cand.push((i, j1));
            taken[j1] = taken[j1].saturating_add(1);
            if best_for_b[j1].is_none_or(|(d, _)| d1 < d) {
                best_for_b[j1] = Some((d1, i));
            }
        }
    }
    cand.into_iter()
        .filter(|(_, j)| taken[*j] == 1)
        .map(|(i, j)| (a.points[i], b.points[j]))
        .collect()
}

/// Maps a point through a homography.
pub fn apply(h: &H, p: [f64; 2]) -> [f64; 2] {
    let v = h * Vector3::new(p[0], p[1], 1.0);
    [v.x / v.z, v.y / v.z]
}

/// [`apply`] for a homography stored as nine row-major values (as the
/// label and truth files hold it).
pub fn apply_rows(h: &[f64; 9], p: [f64; 2]) -> [f64; 2] {
    apply(&H::from_row_slice(h), p)
}

/// Hartley normalisation: centroid to the origin, mean distance sqrt(2).
fn normaliser(pts: &[[f64; 2]]) -> Matrix3<f64> {
    let n = pts.len() as f64;
    let cx = pts.iter().map(|p| p[0]).sum::<f64>() / n;
    let cy = pts.iter().map(|p| p[1]).sum::<f64>() / n;
    let d = pts
        .iter()
        .map(|p| ((p[0] - cx).powi(2) + (p[1] - cy).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    let s = if d > 1e-12 {
        std::f64::consts::SQRT_2 / d
    } else {
        1.0
    };
    Matrix3::new(s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0)
}

/// The normalised DLT: the H minimising the algebraic error over >= 4 pairs.
pub fn dlt(pairs: &[([f64; 2], [f64; 2])]) -> Option<H> {
    if pairs.len() < 4 {
        return None;
    }
    let src: Vec<[f64; 2]> = pairs.iter().map(|p| p.0).collect();
    let dst: Vec<[f64; 2]> = pairs.iter().map(|p| p.1).collect();
    let (ts, td) = (normaliser(&src), normaliser(&dst));
    // Accumulate A^T A (9 x 9) instead of A (2n x 9).
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (s, d) in src.iter().zip(&dst) {
        let a = ts * Vector3::new(s[0], s[1], 1.0);
        let b = td * Vector3::new(d[0], d[1], 1.0);
        let (x, y, u, v) = (a.x / a.z, a.y / a.z, b.x / b.z, b.y / b.z);
        let r1 =
            SMatrix::<f64, 1, 9>::from_row_slice(&[-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u]);
        let r2 =
            SMatrix::<f64, 1, 9>::from_row_slice(&[0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]);
        ata += r1.transpose() * r1 + r2.transpose() * r2;
    }
    let eig = SymmetricEigen::new(ata);
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let h = eig.eigenvectors.column(k);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let h = td.try_inverse()? * hn * ts;
    let s = h[(2, 2)];
    if !s.is_finite() || s.abs() < 1e-12 {
        return None;
    }
    let h = h / s;
    h.iter().all(|x| x.is_finite()).then_some(h)
}

/// A fitted homography and how well it is supported.
#[derive(Clone, Copy, Debug)]
pub struct Fit {
    /// From the first frame's pixels to the second's.
    pub h: H,
    /// Matches within the threshold.
    pub inliers: usize,
    /// Matches tried.
    pub matches: usize,
    /// RMS transfer error of the inliers, pixels.
    pub rms_px: f64,
}

fn err(h: &H, p: &([f64; 2], [f64; 2])) -> f64 {
    let q = apply(h, p.0);
    ((q[0] - p.1[0]).powi(2) + (q[1] - p.1[1]).powi(2)).sqrt()
}

/// RANSAC then refinement on the inliers; `None` if too few inliers.
pub fn ransac(pairs: &[([f64; 2], [f64; 2])], p: &Params, seed: u64) -> Option<Fit> {
    let n = pairs.len();
    if n < p.min_inliers.max(4) {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut best: Option<(usize, H)> = None;
    let mut iters = p.max_iters;
    let mut it = 0;
    while it < iters {
        it += 1;
        let mut idx = [0usize; 4];
        for k in 0..4 {
            loop {
                let c = rng.random_range(0..n);
                if !idx[..k].contains(&c) {
                    idx[k] = c;
                    break;
                }
            }
        }
        let sample: Vec<_> = idx.iter().map(|i| pairs[*i]).collect();
        let Some(h) = dlt(&sample) else { continue };
        let count = pairs.iter().filter(|q| err(&h, q) < p.ransac_px).count();
        if best.is_none_or(|(c, _)| count > c) {
            best = Some((count, h));
            // Adaptive stop for 99.5 % confidence.
            let w = count as f64 / n as f64;
            let denom = (1.0 - w.powi(4)).max(1e-12).ln();
            if denom < 0.0 {
                iters = iters.min(((1.0f64 - 0.995).ln() / denom).ceil().max(1.0) as usize);
            }
        }
    }
    let (_, h) = best?;
    let h = refit(pairs, h, p)?;
    let inl: Vec<f64> = pairs
        .iter()
        .map(|q| err(&h, q))
        .filter(|e| *e < p.ransac_px)
        .collect();
    if inl.len() < p.min_inliers {
        return None;
    }
    let rms = (inl.iter().map(|e| e * e).sum::<f64>() / inl.len() as f64).sqrt();
    Some(Fit {
        h,
        inliers: inl.len(),
        matches: n,
        rms_px: rms,
    })
}

/// Two rounds of: the inliers of `h` within the threshold, then the DLT on them.
fn refit(pairs: &[([f64; 2], [f64; 2])], mut h: H, p: &Params) -> Option<H> {
    for _ in 0..2 {
        let inl: Vec<_> = pairs
            .iter()
            .copied()
            .filter(|q| err(&h, q) < p.ransac_px)
            .collect();
        if inl.len() < p.min_inliers {
            return None;
        }
        h = dlt(&inl)?;
    }
    Some(h)
}

/// Refines a prior homography from frame `a` to a distant frame `b`
/// (chained through the frames between): the ratio-test matches that
/// agree with the prior within twice the RANSAC threshold, then two rounds
/// of DLT on the inliers. This removes the chain's drift; `None` when too
/// few matches agree.
pub fn refine(a: &Features, b: &Features, prior: &H, p: &Params) -> Option<H> {
    let pairs: Vec<_> = match_features(a, b, p.ratio)
        .into_iter()
        .filter(|q| err(prior, q) < 2.0 * p.ransac_px)
        .collect();
    let h = refit(&pairs, *prior, p)?;
    Some(h)
}

/// Estimates the homography from frame `a` to frame `b`.
pub fn estimate(a: &Features, b: &Features, p: &Params, seed: u64) -> Option<Fit> {
    ransac(&match_features(a, b, p.ratio), p, seed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    /// A textured test image: smooth blobs and sharp squares.
    fn texture(w: u32, h: u32) -> GrayImage {
        let mut r = ChaCha8Rng::seed_from_u64(3);
        let mut img = GrayImage::from_fn(w, h, |x, y| {
            let v = 128.0 + 40.0 * ((x as f64 * 0.11).sin() * (y as f64 * 0.07).cos());
            Luma([v as u8])
        });
        for _ in 0..260 {
            let (x, y, s) = (
                r.random_range(0..w),
                r.random_range(0..h),
                r.random_range(3..9),
            );
            let c = r.random_range(0..=255u8);
            for yy in y..(y + s).min(h) {
                for xx in x..(x + s).min(w) {
                    img.put_pixel(xx, yy, Luma([c]));
                }
            }
        }
        img
    }

    fn warp(src: &GrayImage, h_dst_from_src: &H) -> GrayImage {
        let inv = h_dst_from_src.try_inverse().unwrap();
        let (w, h) = src.dimensions();
        GrayImage::from_fn(w, h, |x, y| {
            let p = apply(&inv, [x as f64 + 0.5, y as f64 + 0.5]);
            let (sx, sy) = (p[0] - 0.5, p[1] - 0.5);
            if sx < 0.0 || sy < 0.0 || sx >= (w - 1) as f64 || sy >= (h - 1) as f64 {
                return Luma([0]);
            }
            // Bilinear.
            let (x0, y0) = (sx.floor() as u32, sy.floor() as u32);
            let (fx, fy) = (sx - x0 as f64, sy - y0 as f64);
            let g = |xx, yy| src.get_pixel(xx, yy).0[0] as f64;
            let v = g(x0, y0) * (1.0 - fx) * (1.0 - fy)
                + g(x0 + 1, y0) * fx * (1.0 - fy)
                + g(x0, y0 + 1) * (1.0 - fx) * fy
                + g(x0 + 1, y0 + 1) * fx * fy;
            Luma([v.round() as u8])
        })
    }

    #[test]
    fn dlt_recovers_an_exact_homography() {
        let h = Matrix3::new(1.02, 0.03, 5.0, -0.02, 0.98, -3.0, 1e-5, -2e-5, 1.0);
        let pairs: Vec<_> = [
            [10.0, 10.0],
            [400.0, 20.0],
            [30.0, 240.0],
            [440.0, 250.0],
            [200.0, 120.0],
        ]
        .iter()
        .map(|p| (*p, apply(&h, *p)))
        .collect();
        let e = dlt(&pairs).unwrap();
        assert!((e - h).abs().max() < 1e-8, "{e}");
    }

    #[test]
    fn recovers_a_known_warp_of_an_image() {
        let a = texture(456, 256);
        // A small rotation, zoom, shift and perspective: head motion between frames.
        let th: f64 = 0.02;
        let h = Matrix3::new(
            1.01 * th.cos(),
            -th.sin(),
            6.0,
            th.sin(),
            1.01 * th.cos(),
            -4.0,
            2e-5,
            1e-5,
            1.0,
        );
        let b = warp(&a, &h);
        let p = Params::default();
        let pairs = test_pairs();
        let fa = features(&a, &[], &pairs, &p);
        let fb = features(&b, &[], &pairs, &p);
        assert!(fa.points.len() > 200, "{} keypoints", fa.points.len());
        let fit = estimate(&fa, &fb, &p, 1).expect("a fit");
        // Reprojection error of a grid through the estimate vs the truth.
        let mut worst: f64 = 0.0;
        for y in (30..230).step_by(20) {
            for x in (30..430).step_by(20) {
                let (u, v) = (
                    apply(&fit.h, [x as f64, y as f64]),
                    apply(&h, [x as f64, y as f64]),
                );
                worst = worst.max(((u[0] - v[0]).powi(2) + (u[1] - v[1]).powi(2)).sqrt());
            }
        }
        assert!(
            worst < 1.0,
            "worst grid error {worst} px, {} inliers of {}",
            fit.inliers,
            fit.matches
        );
    }

    #[test]
    fn masked_boxes_hold_no_keypoints_and_random_matches_give_no_fit() {
        let a = texture(456, 256);
        let p = Params::default();
        let pairs = test_pairs();
        let mask = [100.0, 50.0, 300.0, 200.0];
        let f = features(&a, &[mask], &pairs, &p);
        assert!(
            f.points
                .iter()
                .all(|q| !(q[0] > 96.0 && q[0] < 304.0 && q[1] > 46.0 && q[1] < 204.0))
        );
        let mut r = ChaCha8Rng::seed_from_u64(9);
        let junk: Vec<_> = (0..100)
            .map(|_| {
                (
                    [r.random_range(0.0..456.0), r.random_range(0.0..256.0)],
                    [r.random_range(0.0..456.0), r.random_range(0.0..256.0)],
                )
            })
            .collect();
        assert!(
            ransac(
                &junk,
                &Params {
                    min_inliers: 20,
                    ..p
                },
                0
            )
            .is_none()
        );
    }
}
