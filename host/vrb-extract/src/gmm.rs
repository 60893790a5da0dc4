//! A 2D Gaussian mixture by EM: k-means++ seeding (deterministic from a
//! seed), full covariances with a floor, responsibilities computed in the
//! log domain (log-sum-exp), stopped when the mean log-likelihood changes
//! by less than 1e-6 or after 200 iterations.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Variance floor added to each covariance, pixels^2 (a point region is a pixel wide).
pub const COV_FLOOR: f64 = 0.25;
const MAX_ITERS: usize = 200;

/// A fitted mixture.
#[derive(Clone, Debug, PartialEq)]
pub struct Gmm {
    /// Component weights (sum 1).
    pub weights: Vec<f64>,
    /// Component means.
    pub means: Vec<[f64; 2]>,
    /// Component covariances (xx, xy, yy).
    pub covs: Vec<[f64; 3]>,
    /// Mean log-likelihood of the data at the end.
    pub log_likelihood: f64,
    /// EM iterations run.
    pub iterations: usize,
}

fn log_pdf(p: &[f64; 2], m: &[f64; 2], c: &[f64; 3]) -> f64 {
    let det = c[0] * c[2] - c[1] * c[1];
    let dx = p[0] - m[0];
    let dy = p[1] - m[1];
    let q = (c[2] * dx * dx - 2.0 * c[1] * dx * dy + c[0] * dy * dy) / det;
    -0.5 * q - 0.5 * det.ln() - std::f64::consts::TAU.ln()
}

fn log_sum_exp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

fn d2(a: &[f64; 2], b: &[f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

/// k-means++ seeds: the first uniformly, each next with probability
/// proportional to its squared distance to the nearest seed.
fn seeds(points: &[[f64; 2]], k: usize, rng: &mut ChaCha8Rng) -> Vec<[f64; 2]> {
    let mut c = vec![points[rng.random_range(0..points.len())]];
    let mut dist: Vec<f64> = points.iter().map(|p| d2(p, &c[0])).collect();
    while c.len() < k {
        let total: f64 = dist.iter().sum();
        let next = if total <= 0.0 {
            points[rng.random_range(0..points.len())]
        } else {
            let mut t = rng.random_range(0.0..total);
            let mut pick = points.len() - 1;
            for (i, d) in dist.iter().enumerate() {
                if t < *d {
                    pick = i;
                    break;
                }
                t -= d;
            }
            points[pick]
        };
        for (d, p) in dist.iter_mut().zip(points) {
            *d = d.min(d2(p, &next));
        }
        c.push(next);
    }
    c
}

/// The E step, in logs: responsibilities (`resp[i * k + j]`) under
/// `(weights, means, covs)`; returns the total log-likelihood.
fn e_step(
    points: &[[f64; 2]],
    (weights, means, covs): (&[f64], &[[f64; 2]], &[[f64; 3]]),
    resp: &mut [f64],
) -> f64 {
    let k = weights.len();
    let mut row = vec![0.0; k];
    let mut total = 0.0;
    for (i, p) in points.iter().enumerate() {
        for j in 0..k {
            row[j] = weights[j].ln() + log_pdf(p, &means[j], &covs[j]);
        }
        let lse = log_sum_exp(&row);
        total += lse;
        for j in 0..k {
            resp[i * k + j] = (row[j] - lse).exp();
        }
    }
    total
}

/// The M step for component `j`: its mean, covariance (floored) and
/// responsibility mass; `None` when it has none left.
fn m_step(
    points: &[[f64; 2]],
    resp: &[f64],
    k: usize,
    j: usize,
) -> Option<([f64; 2], [f64; 3], f64)> {
    let n = points.len();
    let nj: f64 = (0..n).map(|i| resp[i * k + j]).sum();
    if nj < 1e-9 {
        return None;
    }
    let m = [
        (0..n).map(|i| resp[i * k + j] * points[i][0]).sum::<f64>() / nj,
        (0..n).map(|i| resp[i * k + j] * points[i][1]).sum::<f64>() / nj,
    ];
    let mut c = [COV_FLOOR, 0.0, COV_FLOOR];
    for (i, p) in points.iter().enumerate() {
        let r = resp[i * k + j] / nj;
        let (dx, dy) = (p[0] - m[0], p[1] - m[1]);
        c[0] += r * dx * dx;
        c[1] += r * dx * dy;
        c[2] += r * dy * dy;
    }
    Some((m, c, nj))
}

/// Fits `k` components; `None` when there are fewer points than components
/// or a point is not finite.
pub fn fit(points: &[[f64; 2]], k: usize, seed: u64) -> Option<Gmm> {
    if k == 0 || points.len() < k || points.iter().flatten().any(|x| !x.is_finite()) {
        return None;
    }
    let n = points.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut means = seeds(points, k, &mut rng);
    // Initial covariance: the data's, per component.
    let mx = points.iter().map(|p| p[0]).sum::<f64>() / n as f64;
    let my = points.iter().map(|p| p[1]).sum::<f64>() / n as f64;
    let vx = points.iter().map(|p| (p[0] - mx).powi(2)).sum::<f64>() / n as f64 + COV_FLOOR;
    let vy = points.iter().map(|p| (p[1] - my).powi(2)).sum::<f64>() / n as f64 + COV_FLOOR;
    let mut covs = vec![[vx, 0.0, vy]; k];
    let mut weights = vec![1.0 / k as f64; k];
    let mut resp = vec![0.0; n * k];
    let mut prev = f64::NEG_INFINITY;
    let mut ll = prev;
    let mut iterations = 0;
    for it in 0..MAX_ITERS {
        iterations = it + 1;
        ll = e_step(points, (&weights, &means, &covs), &mut resp) / n as f64;
        for j in 0..k {
            match m_step(points, &resp, k, j) {
                Some((m, c, nj)) => (means[j], covs[j], weights[j]) = (m, c, nj / n as f64),
                None => {
                    // An empty component restarts on the worst-explained point.
                    let worst = (0..n)
                        .min_by(|a, b| {
                            let fa = (0..k).map(|c| resp[a * k + c]).fold(0.0, f64::max);
                            let fb = (0..k).map(|c| resp[b * k + c]).fold(0.0, f64::max);
                            fa.total_cmp(&fb)
                        })
                        .unwrap_or(0);
                    (means[j], covs[j]) = (points[worst], [vx, 0.0, vy]);
                    weights[j] = 1.0 / n as f64;
                }
            }
        }
        let wsum: f64 = weights.iter().sum();
        for w in &mut weights {
            *w /= wsum;
        }
        if (ll - prev).abs() < 1e-6 {
            break;
        }
        prev = ll;
    }
    Some(Gmm {
        weights,
        means,
        covs,
        log_likelihood: ll,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn normal(r: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = r.random_range(1e-12..1.0);
        let u2: f64 = r.random();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    #[test]
    fn recovers_the_means_of_a_known_mixture() {
        let truth = [
            [20.0, 30.0],
            [80.0, 25.0],
            [50.0, 90.0],
            [120.0, 100.0],
            [150.0, 20.0],
        ];
        let mut r = ChaCha8Rng::seed_from_u64(1);
        let mut pts = Vec::new();
        for (i, m) in truth.iter().enumerate() {
            let s = 2.0 + i as f64;
            for _ in 0..200 {
                pts.push([m[0] + s * normal(&mut r), m[1] + 0.7 * s * normal(&mut r)]);
            }
        }
        let g = fit(&pts, 5, 7).unwrap();
        for m in truth {
            let best = g
                .means
                .iter()
                .map(|q| d2(q, &m).sqrt())
                .fold(f64::INFINITY, f64::min);
            assert!(
                best < 1.0,
                "mean {m:?} recovered within {best} px: {:?}",
                g.means
            );
        }
        assert!(
            g.weights.iter().all(|w| (w - 0.2).abs() < 0.03),
            "{:?}",
            g.weights
        );
    }

    #[test]
    fn degenerate_inputs_do_not_break_it() {
        assert!(fit(&[[1.0, 1.0]; 4], 5, 0).is_none());
        assert!(fit(&[[1.0, f64::NAN]; 9], 5, 0).is_none());
        // All points equal: five equal means, finite likelihood (the variance floor).
        let g = fit(&[[3.0, 4.0]; 12], 5, 0).unwrap();
        assert!(g.means.iter().all(|m| d2(m, &[3.0, 4.0]) < 1e-12));
        assert!(g.log_likelihood.is_finite());
        // Seeds make it reproducible.
        let pts: Vec<[f64; 2]> = (0..50)
            .map(|i| [(i * 7 % 13) as f64, (i * 3 % 11) as f64])
            .collect();
        assert_eq!(fit(&pts, 5, 3), fit(&pts, 5, 3));
    }
}
