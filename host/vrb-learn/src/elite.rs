//! The elite fit of paradigms B and C: a Gaussian kernel density over the
//! top K episodes' (c, tau) (contact pixel and waypoint offsets from it):
//! a sample picks one elite member at random and perturbs its action with
//! [`BANDWIDTH`] times the elites' spread per dimension. The paper runs the
//! elites' mean; a mean of a few successes and their failed neighbours lands
//! between them, off a thin handle, where the kernel density keeps each
//! elite's own mode. The sample also takes that member's crop, gripper
//! rotation and trajectory plane, so the fit keeps the grasps that worked.

use rand::Rng;
use rand::seq::IndexedRandom;
use serde::Serialize;
use vrb_robot::act::{ImageAffordance, Replay};
use vrb_robot::camera::{Pixel, TrajectoryPlane};

use crate::collect::Record;
use crate::prior::gaussian;

/// Smallest standard deviation of the fit, pixels: K near-identical elites
/// still leave the samples some room.
pub const MIN_STD_PX: f64 = 2.0;
/// Kernel width as a fraction of the elites' spread.
pub const BANDWIDTH: f64 = 0.25;

/// One elite member's discrete choices.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Member {
    /// Its crop `[x, y, w, h]`.
    pub crop: [u32; 4],
    /// Its gripper rotation, when it had a plan.
    pub rotation: Option<String>,
    /// Its trajectory plane.
    pub plane: TrajectoryPlane,
    /// Its action `[cu, cv, du1, dv1, ...]`, pixels.
    pub action: Vec<f64>,
}

/// The fit.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[allow(missing_docs)]
pub struct EliteFit {
    /// Mean of `[cu, cv, du1, dv1, ..., du4, dv4]`, pixels.
    pub mean: Vec<f64>,
    /// The elites' standard deviation per dimension, pixels.
    pub std: Vec<f64>,
    pub members: Vec<Member>,
}

/// The contact the episode used and its waypoint offsets, as one vector.
pub fn action_vector(r: &Record) -> Option<Vec<f64>> {
    let c = r
        .contacts
        .get(r.contact_index.unwrap_or(0))
        .or(r.contacts.first())?;
    let w0 = r.waypoints.first()?;
    let mut v = vec![c[0], c[1]];
    for w in &r.waypoints[1..] {
        v.push(w[0] - w0[0]);
        v.push(w[1] - w0[1]);
    }
    Some(v)
}

/// Fits the top `k` of `ranked` (best first); `None` when none has an action.
pub fn fit(ranked: &[&Record], k: usize) -> Option<EliteFit> {
    let top: Vec<(&Record, Vec<f64>)> = ranked
        .iter()
        .filter_map(|r| action_vector(r).map(|v| (*r, v)))
        .take(k)
        .collect();
    let dim = top.first()?.1.len();
    let top: Vec<_> = top.into_iter().filter(|(_, v)| v.len() == dim).collect();
    let n = top.len() as f64;
    let mean: Vec<f64> = (0..dim)
        .map(|j| top.iter().map(|(_, v)| v[j]).sum::<f64>() / n)
        .collect();
    let std = (0..dim)
        .map(|j| {
            let var = top
                .iter()
                .map(|(_, v)| (v[j] - mean[j]).powi(2))
                .sum::<f64>()
                / n;
            var.sqrt().max(MIN_STD_PX)
        })
        .collect();
    Some(EliteFit {
        mean,
        std,
        members: top
            .iter()
            .map(|(r, v)| Member {
                crop: r.crop,
                rotation: r.rotation.clone(),
                plane: r.plane,
                action: v.clone(),
            })
            .collect(),
    })
}

/// One sample: the member whose crop and grasp it borrows, the affordance
/// (one contact) and the try to replay (when the member had a rotation).
pub fn sample(fit: &EliteFit, rng: &mut impl Rng) -> (Member, ImageAffordance, Option<Replay>) {
    let m = fit.members.choose(rng).cloned().unwrap_or(Member {
        crop: [0, 0, 1, 1],
        rotation: None,
        plane: TrajectoryPlane::Image,
        action: fit.mean.clone(),
    });
    let x: Vec<f64> = m
        .action
        .iter()
        .zip(&fit.std)
        .map(|(c, s)| c + BANDWIDTH * s * gaussian(rng))
        .collect();
    let contact = Pixel { u: x[0], v: x[1] };
    let mut waypoints = vec![contact];
    waypoints.extend(x[2..].chunks(2).map(|d| Pixel {
        u: contact.u + d[0],
        v: contact.v + d.get(1).copied().unwrap_or(0.0),
    }));
    let replay = m.rotation.clone().map(|rotation| Replay {
        contact: 0,
        rotation,
        plane: m.plane,
    });
    (
        m,
        ImageAffordance {
            contacts: vec![contact],
            waypoints,
        },
        replay,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn rec(u: f64, du: f64, rotation: &str) -> Record {
        let mut r: Record = serde_json::from_str(&format!(
            r#"{{"index": 0, "seed": 0, "crop": [10, 10, 150, 150],
            "contacts": [[0, 0], [{u}, 50]], "waypoints": [[0, 0], [{du}, 1], [{du}, 2], [{du}, 3], [{du}, 4]],
            "contact_index": 1, "rotation": "{rotation}", "success": false,
            "distance_before": 1, "distance_after": 1, "failure": null,
            "first": "f.png", "last": null, "seconds": 1}}"#
        ))
        .unwrap();
        r.plane = TrajectoryPlane::Horizontal;
        r
    }

    #[test]
    fn the_fit_keeps_the_elites_actions_and_grasps() {
        let good = [
            rec(100.0, 20.0, "a"),
            rec(104.0, 22.0, "a"),
            rec(96.0, 18.0, "b"),
        ];
        let bad = rec(10.0, -30.0, "c");
        let ranked: Vec<&Record> = good.iter().chain([&bad]).collect();
        let f = fit(&ranked, 3).unwrap();
        // The contact the episode used (index 1), not the first.
        assert!((f.mean[0] - 100.0).abs() < 1e-9 && (f.mean[1] - 50.0).abs() < 1e-9);
        assert!((f.mean[2] - 20.0).abs() < 1e-9);
        assert_eq!(f.mean.len(), 10);
        assert!(f.std[1] >= MIN_STD_PX);
        assert_eq!(f.members.len(), 3);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..50 {
            let (m, a, replay) = sample(&f, &mut rng);
            assert_eq!(m.crop, [10, 10, 150, 150]);
            let replay = replay.unwrap();
            assert!(replay.rotation == "a" || replay.rotation == "b");
            assert_eq!(replay.plane, TrajectoryPlane::Horizontal);
            // Near its own member's contact (spread 3.3 px, kernel a quarter of it).
            assert!(
                (a.contacts[0].u - m.action[0]).abs() < 4.0 * MIN_STD_PX,
                "{a:?} {m:?}"
            );
            assert_eq!(a.waypoints.len(), 5);
            assert_eq!(a.waypoints[0], a.contacts[0]);
        }
        assert!(fit(&[], 3).is_none());
        // Two modes: the samples stay on them, not on the mean between.
        let two = [rec(50.0, 20.0, "a"), rec(150.0, 20.0, "a")];
        let f = fit(&two.iter().collect::<Vec<_>>(), 2).unwrap();
        assert!((f.mean[0] - 100.0).abs() < 1e-9);
        let on_modes = (0..50)
            .filter(|_| {
                let u = sample(&f, &mut rng).1.contacts[0].u;
                (u - 50.0).abs() < 25.0 || (u - 150.0).abs() < 25.0
            })
            .count();
        assert!(on_modes >= 40, "{on_modes}/50");
    }
}
