//! The elite fit of paradigms B and C: the top K episodes' (c, tau) as one
//! Gaussian per dimension (contact pixel and waypoint offsets from it), and
//! samples from it. Each sample borrows the crop, gripper rotation and
//! trajectory plane of one elite member drawn at random, so the fit also
//! keeps the grasps that worked.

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

/// One elite member's discrete choices.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Member {
    /// Its crop `[x, y, w, h]`.
    pub crop: [u32; 4],
    /// Its gripper rotation, when it had a plan.
    pub rotation: Option<String>,
    /// Its trajectory plane.
    pub plane: TrajectoryPlane,
}

/// The fit.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EliteFit {
    /// Mean of `[cu, cv, du1, dv1, ..., du4, dv4]`, pixels.
    pub mean: Vec<f64>,
    /// Standard deviation per dimension, pixels.
    pub std: Vec<f64>,
    /// The members.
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
            .map(|(r, _)| Member {
                crop: r.crop,
                rotation: r.rotation.clone(),
                plane: r.plane,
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
    });
    let x: Vec<f64> = fit
        .mean
        .iter()
        .zip(&fit.std)
        .map(|(m, s)| m + s * gaussian(rng))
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
            assert!((a.contacts[0].u - 100.0).abs() < 30.0);
            assert_eq!(a.waypoints.len(), 5);
            assert_eq!(a.waypoints[0], a.contacts[0]);
        }
        assert!(fit(&[], 3).is_none());
    }
}
