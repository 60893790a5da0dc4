//! From an affordance in image pixels to a checked plan: pick a contact
//! point (the model gives several, the GMM means) and one of the paper's
//! gripper rotations, lift both contact and trajectory with depth, and plan
//! the primitive; the first pair that gives a valid plan wins. The order of
//! the tries comes from a seed, so a run is reproducible and repeated runs
//! explore (the paper samples rotations per trajectory).

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::camera::{Calibration, DepthImage, LiftedAffordance, Pixel, lift_affordance};
use crate::primitive::{Plan, PrimitiveConfig, Robot, plan};

/// An affordance in image pixels.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImageAffordance {
    /// Contact points.
    pub contacts: Vec<Pixel>,
    /// Waypoints (absolute positions, the first at the contact region).
    pub waypoints: Vec<Pixel>,
}

/// One rejected try.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Rejected {
    /// Contact index.
    pub contact: usize,
    /// Rotation label.
    pub rotation: String,
    /// Why.
    pub why: String,
}

/// A plan and how it was chosen.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Chosen {
    /// Contact index used.
    pub contact: usize,
    /// The lifted affordance (base frame).
    pub lifted: LiftedAffordance,
    /// The plan.
    pub plan: Plan,
    /// The tries refused before it.
    pub rejected: Vec<Rejected>,
}

/// No try gave a plan.
#[derive(Debug, thiserror::Error)]
#[error("no contact/rotation gave a valid plan ({} tried); first refusal: {}", .rejected.len(), .rejected.first().map(|r| r.why.as_str()).unwrap_or("none"))]
pub struct NoPlan {
    /// Every refusal.
    pub rejected: Vec<Rejected>,
}

/// Tries contacts x rotations in a seeded order; the first valid plan.
pub fn choose_plan(
    robot: &Robot,
    q_now: &[f64],
    calib: &Calibration,
    depth: &DepthImage,
    aff: &ImageAffordance,
    cfg: &PrimitiveConfig,
    seed: u64,
) -> Result<Chosen, NoPlan> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let rotations = robot.rotations();
    let mut tries: Vec<(usize, usize)> = (0..aff.contacts.len())
        .flat_map(|c| (0..rotations.len()).map(move |r| (c, r)))
        .collect();
    tries.shuffle(&mut rng);
    let mut rejected = Vec::new();
    for (c, r) in tries {
        let contact = aff.contacts[c];
        // The trajectory starts at the chosen contact: shift it there.
        let (du, dv) = match aff.waypoints.first() {
            Some(w0) => (contact.u - w0.u, contact.v - w0.v),
            None => (0.0, 0.0),
        };
        let wps: Vec<Pixel> = aff
            .waypoints
            .iter()
            .map(|w| Pixel {
                u: w.u + du,
                v: w.v + dv,
            })
            .collect();
        let refuse = |why: String| Rejected {
            contact: c,
            rotation: rotations[r].label.clone(),
            why,
        };
        let lifted = match lift_affordance(calib, depth, contact, &wps) {
            Ok(l) => l,
            Err(e) => {
                rejected.push(refuse(e.to_string()));
                continue;
            }
        };
        match plan(robot, q_now, &lifted, &rotations[r], cfg) {
            Ok(p) => {
                return Ok(Chosen {
                    contact: c,
                    lifted,
                    plan: p,
                    rejected,
                });
            }
            Err(e) => rejected.push(refuse(e.to_string())),
        }
    }
    Err(NoPlan { rejected })
}
