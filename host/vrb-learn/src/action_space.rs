//! The affordance action space (paradigm D): query a prior many times on
//! the scene, fit one mixture to the contacts and one to the trajectories,
//! and take the cross product of their centres as a discrete action set
//! (N_c x N_tau = 16 actions with 4 centres each, as the paper).
//!
//! The mixtures are Gaussian with diagonal covariances fitted by EM
//! (k-means++ seeds from a seed, a variance floor, at most 100 iterations):
//! trajectories are 8-dimensional (4 waypoint offsets), where full
//! covariances from a few hundred samples would be poorly conditioned.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use vrb_robot::act::ImageAffordance;
use vrb_robot::camera::Pixel;

/// Variance floor, pixels².
pub const VAR_FLOOR: f64 = 1.0;
const EM_ITERS: usize = 100;

/// A diagonal-covariance Gaussian mixture.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DiagGmm {
    /// Component weights (sum 1).
    pub weights: Vec<f64>,
    /// Component means.
    pub means: Vec<Vec<f64>>,
    /// Component variances per dimension.
    pub vars: Vec<Vec<f64>>,
}

fn d2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum()
}

fn log_pdf(x: &[f64], m: &[f64], v: &[f64]) -> f64 {
    x.iter()
        .zip(m)
        .zip(v)
        .map(|((x, m), v)| -0.5 * ((x - m).powi(2) / v + v.ln() + std::f64::consts::TAU.ln()))
        .sum()
}

/// Fits `k` components to `points` (all of one dimension); `None` when
/// there are fewer distinct points than `k`, or a value is not finite.
pub fn fit_diag(points: &[Vec<f64>], k: usize, seed: u64) -> Option<DiagGmm> {
    let dim = points.first()?.len();
    if k == 0
        || points.len() < k
        || points
            .iter()
            .any(|p| p.len() != dim || p.iter().any(|x| !x.is_finite()))
    {
        return None;
    }
    let means = kmeans_pp(points, k, seed)?;
    let n = points.len() as f64;
    let spread: Vec<f64> = (0..dim)
        .map(|j| {
            let m = points.iter().map(|p| p[j]).sum::<f64>() / n;
            points.iter().map(|p| (p[j] - m).powi(2)).sum::<f64>() / n + VAR_FLOOR
        })
        .collect();
    let mut g = DiagGmm {
        weights: vec![1.0 / k as f64; k],
        means,
        vars: vec![spread; k],
    };
    let mut resp = vec![vec![0.0; k]; points.len()];
    let mut prev = f64::NEG_INFINITY;
    for _ in 0..EM_ITERS {
        let ll = g.expectation(points, &mut resp) / n;
        g.maximisation(points, &resp);
        if (ll - prev).abs() < 1e-6 {
            break;
        }
        prev = ll;
    }
    Some(g)
}

/// k-means++ seeds: the first uniform, each next drawn in proportion to
/// its squared distance to the nearest seed so far.
fn kmeans_pp(points: &[Vec<f64>], k: usize, seed: u64) -> Option<Vec<Vec<f64>>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut means = vec![points[rng.random_range(0..points.len())].clone()];
    while means.len() < k {
        let dist: Vec<f64> = points
            .iter()
            .map(|p| means.iter().map(|m| d2(p, m)).fold(f64::INFINITY, f64::min))
            .collect();
        let total: f64 = dist.iter().sum();
        if total <= 0.0 {
            return None;
        }
        let mut t = rng.random_range(0.0..total);
        let pick = dist
            .iter()
            .position(|d| {
                t -= d;
                t < 0.0
            })
            .unwrap_or(points.len() - 1);
        means.push(points[pick].clone());
    }
    Some(means)
}

impl DiagGmm {
    /// The E step: each point's responsibilities into `resp`; returns the
    /// total log-likelihood.
    fn expectation(&self, points: &[Vec<f64>], resp: &mut [Vec<f64>]) -> f64 {
        let mut ll = 0.0;
        for (p, r) in points.iter().zip(resp.iter_mut()) {
            for (c, rc) in r.iter_mut().enumerate() {
                *rc = self.weights[c].ln() + log_pdf(p, &self.means[c], &self.vars[c]);
            }
            let m = r.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let s = m + r.iter().map(|x| (x - m).exp()).sum::<f64>().ln();
            r.iter_mut().for_each(|x| *x = (*x - s).exp());
            ll += s;
        }
        ll
    }

    /// The M step: weights, means and (floored) variances from `resp`.
    fn maximisation(&mut self, points: &[Vec<f64>], resp: &[Vec<f64>]) {
        let n = points.len() as f64;
        let dim = self.means.first().map_or(0, Vec::len);
        for c in 0..self.weights.len() {
            let nc: f64 = resp.iter().map(|r| r[c]).sum::<f64>().max(1e-12);
            self.weights[c] = nc / n;
            for j in 0..dim {
                let weighted = |f: &dyn Fn(f64) -> f64| {
                    points
                        .iter()
                        .zip(resp)
                        .map(|(p, r)| r[c] * f(p[j]))
                        .sum::<f64>()
                        / nc
                };
                let m = weighted(&|x| x);
                let v = weighted(&|x| (x - m).powi(2));
                self.means[c][j] = m;
                self.vars[c][j] = v + VAR_FLOOR;
            }
        }
    }
}

/// The discrete action set: contact centres x trajectory centres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionSpace {
    /// The crop `[x, y, w, h]` the actions are executed with (the task box
    /// the prior was queried around).
    pub crop: [u32; 4],
    /// Contact centres, image pixels.
    pub contacts: Vec<[f64; 2]>,
    /// Trajectory centres: waypoint offsets from the contact, pixels
    /// (`[du1, dv1, du2, dv2, ...]`).
    pub trajectories: Vec<Vec<f64>>,
}

/// What went wrong building an action space.
#[derive(Debug, thiserror::Error)]
#[error("action space: {0}")]
pub struct SpaceError(pub String);

impl ActionSpace {
    /// Fits `n_c` contact and `n_tau` trajectory centres to proposals (each
    /// one query of the prior: its contacts all count, its trajectory once).
    pub fn fit(
        proposals: &[ImageAffordance],
        n_c: usize,
        n_tau: usize,
        seed: u64,
    ) -> Result<Self, SpaceError> {
        let contacts: Vec<Vec<f64>> = proposals
            .iter()
            .flat_map(|a| a.contacts.iter().map(|c| vec![c.u, c.v]))
            .collect();
        let trajectories: Vec<Vec<f64>> = proposals
            .iter()
            .filter_map(|a| {
                let w0 = a.waypoints.first()?;
                Some(
                    a.waypoints[1..]
                        .iter()
                        .flat_map(|w| [w.u - w0.u, w.v - w0.v])
                        .collect(),
                )
            })
            .collect();
        let gc = fit_diag(&contacts, n_c, seed).ok_or_else(|| {
            SpaceError(format!(
                "cannot fit {n_c} contact centres to {} contacts",
                contacts.len()
            ))
        })?;
        let gt = fit_diag(&trajectories, n_tau, seed ^ 1).ok_or_else(|| {
            SpaceError(format!(
                "cannot fit {n_tau} trajectory centres to {} trajectories (all alike?)",
                trajectories.len()
            ))
        })?;
        Ok(Self {
            crop: [0; 4],
            contacts: gc.means.iter().map(|m| [m[0], m[1]]).collect(),
            trajectories: gt.means,
        })
    }

    /// Number of actions.
    pub fn len(&self) -> usize {
        self.contacts.len() * self.trajectories.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Action `a` (contact `a / N_tau`, trajectory `a % N_tau`) as an
    /// affordance with one contact; `None` out of range.
    pub fn action(&self, a: usize) -> Option<ImageAffordance> {
        let nt = self.trajectories.len();
        let c = self.contacts.get(a.checked_div(nt)?)?;
        let t = self.trajectories.get(a % nt)?;
        let contact = Pixel { u: c[0], v: c[1] };
        let mut waypoints = vec![contact];
        waypoints.extend(t.chunks(2).map(|d| Pixel {
            u: c[0] + d[0],
            v: c[1] + d.get(1).copied().unwrap_or(0.0),
        }));
        Some(ImageAffordance {
            contacts: vec![contact],
            waypoints,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_by_four_centres_give_sixteen_distinct_actions() {
        // Proposals around 4 contact spots and 4 motion directions.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let spots = [[40.0, 40.0], [110.0, 40.0], [40.0, 110.0], [110.0, 110.0]];
        let dirs = [[20.0, 0.0], [-20.0, 0.0], [0.0, 20.0], [0.0, -20.0]];
        let props: Vec<ImageAffordance> = (0..200)
            .map(|i| {
                let s = spots[i % 4];
                let d = dirs[(i / 4) % 4];
                let c = |s: [f64; 2], rng: &mut ChaCha8Rng| Pixel {
                    u: s[0] + rng.random_range(-3.0..3.0),
                    v: s[1] + rng.random_range(-3.0..3.0),
                };
                let contact = c(s, &mut rng);
                ImageAffordance {
                    contacts: vec![contact],
                    waypoints: (0..5)
                        .map(|k| Pixel {
                            u: contact.u + d[0] * k as f64 / 4.0,
                            v: contact.v + d[1] * k as f64 / 4.0,
                        })
                        .collect(),
                }
            })
            .collect();
        let space = ActionSpace::fit(&props, 4, 4, 0).unwrap();
        assert_eq!(space.len(), 16);
        // Each spot and each direction found.
        for s in spots {
            assert!(
                space.contacts.iter().any(|c| d2(c, &s) < 4.0),
                "{:?}",
                space.contacts
            );
        }
        for d in dirs {
            assert!(
                space
                    .trajectories
                    .iter()
                    .any(|t| (t[6] - d[0]).abs() < 1.0 && (t[7] - d[1]).abs() < 1.0),
                "{:?}",
                space.trajectories
            );
        }
        let acts: Vec<ImageAffordance> = (0..16).map(|a| space.action(a).unwrap()).collect();
        for i in 0..16 {
            for j in 0..i {
                assert_ne!(acts[i], acts[j], "actions {i} and {j}");
            }
            assert_eq!(acts[i].waypoints.len(), 5);
            assert_eq!(acts[i].waypoints[0], acts[i].contacts[0]);
        }
        assert!(space.action(16).is_none());
        // Too few or identical proposals: an error that says so.
        let same = vec![props[0].clone(); 10];
        let e = ActionSpace::fit(&same, 4, 4, 0).unwrap_err().to_string();
        assert!(e.contains("centres"), "{e}");
    }
}
