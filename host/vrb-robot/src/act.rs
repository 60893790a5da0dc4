//! From an affordance in image pixels to a checked plan: pick a contact
//! point (the model gives several, the GMM means), one of the paper's
//! gripper rotations and a plane to lift the trajectory onto, lift both
//! contact and trajectory with depth, and plan the primitive; the first try
//! that gives a valid plan wins. The order of
//! the tries comes from a seed, so a run is reproducible and repeated runs
//! explore (the paper samples rotations per trajectory).
//!
//! Beyond the paper: with [`Choice::bars`] set, a contact on a bar (a
//! handle, found in the depth image, [`crate::handle`]) is grasped with the
//! fingers across it, centred on its axis, instead of with the paper's
//! rotations, which rarely close around a vertical bar's middle and miss a
//! thick horizontal one.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::camera::{
    Calibration, DepthImage, DepthRule, LiftedAffordance, Pixel, TrajectoryPlane,
    lift_affordance_by,
};
use crate::handle::{BarRule, find_bar};
use crate::primitive::{Aim, Plan, PrimitiveConfig, Robot, Rotation, StepKind, plan};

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
#[allow(missing_docs)]
pub struct Rejected {
    /// Contact index.
    pub contact: usize,
    /// Rotation label.
    pub rotation: String,
    /// The plane the trajectory was lifted onto.
    pub plane: TrajectoryPlane,
    /// Fraction of the predicted trajectory tried.
    pub travel_scale: f64,
    /// The lifted contact point (base frame, metres), when lifting worked.
    pub contact_m: Option<[f64; 3]>,
    pub why: String,
}

/// A plan and how it was chosen.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[allow(missing_docs)]
pub struct Chosen {
    /// Contact index used.
    pub contact: usize,
    /// The plane the trajectory was lifted onto.
    pub plane: TrajectoryPlane,
    /// Fraction of the predicted trajectory planned.
    pub travel_scale: f64,
    /// The lifted affordance (base frame).
    pub lifted: LiftedAffordance,
    pub plan: Plan,
    /// The tries refused before it.
    pub rejected: Vec<Rejected>,
}

/// No try gave a plan.
#[derive(Debug, thiserror::Error)]
#[error("no contact/rotation/plane gave a valid plan ({} tried); first refusal: {}", .rejected.len(), .rejected.first().map(|r| r.why.as_str()).unwrap_or("none"))]
pub struct NoPlan {
    /// Every refusal.
    pub rejected: Vec<Rejected>,
}

/// How [`choose_plan`] turns pixels into tries.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Choice {
    /// How the contact's depth is read.
    pub depth: DepthRule,
    /// Fractions of the predicted trajectory to try, in order, for each
    /// contact and rotation: when the whole motion leaves the arm's reach,
    /// the arm follows as much of its start as it can (1.0 only: all or nothing).
    pub travel_scales: Vec<f64>,
    /// The planes the trajectory may be lifted onto (each a try of its own).
    pub planes: Vec<TrajectoryPlane>,
    /// Only this try (replaying a recorded one).
    pub only: Option<Replay>,
    /// Look for a bar at each contact and grasp it across (none: the
    /// paper's rotations everywhere).
    pub bars: Option<BarRule>,
    /// Add the facing grasps to the robot's set (false: the paper's rotations only).
    pub facing: bool,
    /// Give up after this many contact/rotation/plane tries (in the seeded
    /// order), as a robot bounds its planning time; none: try them all.
    pub max_tries: Option<usize>,
}

/// Tries [`Choice::handles`] makes before giving up: a few seconds of
/// planning on one core (every try runs IK from several postures).
pub const MAX_TRIES: usize = 48;

/// Which grasps a plan may use, the same for every prior.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Grasps {
    /// The paper's primitive: its rotations only (the Panda's nine of joints 5 and 6).
    Paper,
    /// The paper's rotations and the facing grasps.
    Facing,
    /// Those and the bar rule (a bar found in depth is grasped across its axis).
    #[default]
    All,
}

impl Grasps {
    /// Every set, for help texts.
    pub const ALL: [Grasps; 3] = [Grasps::Paper, Grasps::Facing, Grasps::All];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Grasps::Paper => "paper",
            Grasps::Facing => "facing",
            Grasps::All => "all",
        }
    }
}

vrb_choice::named!(Grasps, "grasp rule set", &Grasps::ALL);

/// A recorded try to replay: contact index, rotation label and plane.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Replay {
    /// Contact index.
    pub contact: usize,
    /// Rotation label.
    pub rotation: String,
    /// Trajectory plane.
    pub plane: TrajectoryPlane,
}

impl Default for Choice {
    /// The rule: median depth, the whole trajectory on the image plane.
    fn default() -> Self {
        Self {
            depth: DepthRule::default(),
            travel_scales: vec![1.0],
            planes: vec![TrajectoryPlane::Image],
            only: None,
            bars: None,
            facing: true,
            max_tries: None,
        }
    }
}

impl Choice {
    /// For handles (what the simulator's tasks are): grasp the nearest
    /// surface near the contact (the 20 % depth quantile in a 9x9 window),
    /// shorten a trajectory that leaves the reach to 60 % or 35 %, and lift
    /// it onto the image plane or the horizontal one, at random; grasp
    /// bars across.
    pub fn handles() -> Self {
        Self {
            depth: DepthRule::Nearest {
                radius: 4,
                fraction: 0.2,
            },
            travel_scales: vec![1.0, 0.6, 0.35],
            planes: TrajectoryPlane::ALL.to_vec(),
            only: None,
            bars: Some(BarRule::default()),
            facing: true,
            max_tries: Some(MAX_TRIES),
        }
    }

    /// [`Choice::handles`] with only the grasps of `g`.
    pub fn handles_with(g: Grasps) -> Self {
        Self {
            bars: (g == Grasps::All).then(BarRule::default),
            facing: g != Grasps::Paper,
            ..Self::handles()
        }
    }
}

/// A chosen plan as reported (`run`'s `plan` object and its text).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[allow(missing_docs)]
pub struct PlanSummary {
    /// Contact index used.
    pub contact_index: usize,
    /// Rotation label.
    pub rotation: String,
    /// The plane the trajectory was lifted onto.
    pub plane: TrajectoryPlane,
    /// The lifted contact (base frame, metres).
    pub contact_base_m: [f64; 3],
    /// The contact's depth, metres.
    pub depth_m: f64,
    /// How many tries were refused before it.
    pub rejected: usize,
    /// Fraction of the predicted trajectory planned.
    pub travel_scale: f64,
    /// Total duration, seconds.
    pub duration_s: f64,
    pub steps: Vec<StepSummary>,
}

/// One step of a [`PlanSummary`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepSummary {
    /// The step's kind (`PreGrasp`, `Contact`, `Follow(2)`, ...).
    pub kind: String,
    /// Target position (base frame, metres).
    pub position_m: [f64; 3],
    /// Segment duration, seconds.
    pub duration_s: f64,
}

impl From<&Chosen> for PlanSummary {
    fn from(c: &Chosen) -> Self {
        let p = c.lifted.contact;
        let steps = c.plan.steps.iter().map(|s| {
            let t = s.pose.translation.vector;
            let (kind, position_m, duration_s) =
                (format!("{:?}", s.kind), [t.x, t.y, t.z], s.duration_s);
            StepSummary {
                kind,
                position_m,
                duration_s,
            }
        });
        PlanSummary {
            contact_index: c.contact,
            rotation: c.plan.rotation.label.clone(),
            plane: c.plane,
            contact_base_m: [p.x, p.y, p.z],
            depth_m: c.lifted.depth_m,
            rejected: c.rejected.len(),
            travel_scale: c.travel_scale,
            duration_s: c.plan.duration_s(),
            steps: steps.collect(),
        }
    }
}

impl std::fmt::Display for PlanSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [x, y, z] = self.contact_base_m;
        writeln!(
            f,
            "  plan: contact {} at ({x:.3}, {y:.3}, {z:.3}) m (depth {:.3} m), {}, {:.0} % of the trajectory on the {:?} plane, {:.1} s; {} tries refused",
            self.contact_index,
            self.depth_m,
            self.rotation,
            self.travel_scale * 100.0,
            self.plane,
            self.duration_s,
            self.rejected
        )?;
        for s in &self.steps {
            let [x, y, z] = s.position_m;
            writeln!(
                f,
                "    {:<10} ({x:+.3}, {y:+.3}, {z:+.3}) m  {:.2} s",
                s.kind, s.duration_s
            )?;
        }
        Ok(())
    }
}

/// Tries contacts x rotations x planes in a seeded order (and, for each,
/// the trajectory fractions of `choice`); the first valid plan.
#[allow(clippy::too_many_arguments)]
pub fn choose_plan(
    robot: &Robot,
    q_now: &[f64],
    calib: &Calibration,
    depth: &DepthImage,
    aff: &ImageAffordance,
    cfg: &PrimitiveConfig,
    choice: &Choice,
    seed: u64,
) -> Result<Chosen, NoPlan> {
    let rotations: Vec<Vec<Rotation>> = aff
        .contacts
        .iter()
        .map(|&px| rotations_at(robot, calib, depth, px, choice))
        .collect();
    let mut rejected = Vec::new();
    for (c, r, plane) in try_order(&rotations, choice, seed) {
        let rotation = &rotations[c][r];
        let contact = aff.contacts[c];
        for &scale in &choice.travel_scales {
            let refuse = |why: String, at: Option<&LiftedAffordance>| Rejected {
                contact: c,
                rotation: rotation.label.clone(),
                plane,
                travel_scale: scale,
                contact_m: at.map(|l| [l.contact.x, l.contact.y, l.contact.z]),
                why,
            };
            let wps = waypoints_from(aff, contact, scale);
            let lifted = match lift_affordance_by(calib, depth, contact, &wps, choice.depth, plane)
            {
                Ok(l) => l,
                Err(e) => {
                    rejected.push(refuse(e.to_string(), None));
                    break;
                }
            };
            match plan(robot, q_now, &lifted, rotation, cfg) {
                Ok(p) => {
                    let (contact, travel_scale, plan) = (c, scale, p);
                    return Ok(Chosen {
                        contact,
                        plane,
                        travel_scale,
                        lifted,
                        plan,
                        rejected,
                    });
                }
                Err(e) => {
                    rejected.push(refuse(e.to_string(), Some(&lifted)));
                    // The approach does not depend on how much of the
                    // trajectory is followed: a shorter one fails the same.
                    if matches!(e.step_kind(), Some(StepKind::PreGrasp | StepKind::Contact)) {
                        break;
                    }
                }
            }
        }
    }
    Err(NoPlan { rejected })
}

/// Every (contact, rotation, plane) in a seeded order, narrowed to
/// `choice.only` and cut to `choice.max_tries`.
fn try_order(
    rotations: &[Vec<Rotation>],
    choice: &Choice,
    seed: u64,
) -> Vec<(usize, usize, TrajectoryPlane)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut tries: Vec<(usize, usize, TrajectoryPlane)> = rotations
        .iter()
        .enumerate()
        .flat_map(|(c, rs)| {
            (0..rs.len()).flat_map(move |r| choice.planes.iter().map(move |&p| (c, r, p)))
        })
        .collect();
    tries.shuffle(&mut rng);
    if let Some(only) = &choice.only {
        tries.retain(|&(c, r, p)| {
            c == only.contact && rotations[c][r].label == only.rotation && p == only.plane
        });
    }
    if let Some(m) = choice.max_tries {
        tries.truncate(m);
    }
    tries
}

/// The trajectory shifted to start at `contact`, its offsets scaled by `scale`.
fn waypoints_from(aff: &ImageAffordance, contact: Pixel, scale: f64) -> Vec<Pixel> {
    let (du, dv) = match aff.waypoints.first() {
        Some(w0) => (contact.u - w0.u, contact.v - w0.v),
        None => (0.0, 0.0),
    };
    aff.waypoints
        .iter()
        .map(|w| Pixel {
            u: contact.u + scale * (w.u + du - contact.u),
            v: contact.v + scale * (w.v + dv - contact.v),
        })
        .collect()
}

/// The rotations to try at a contact: across the bar when `choice` looks
/// for bars and one is there, else the robot's set.
fn rotations_at(
    robot: &Robot,
    calib: &Calibration,
    depth: &DepthImage,
    px: Pixel,
    choice: &Choice,
) -> Vec<Rotation> {
    let bar = choice.bars.as_ref().and_then(|rule| {
        let z = depth.depth_by(px, choice.depth).ok()?;
        find_bar(calib, depth, px, z, rule)
    });
    match bar.map(|b| robot.across_rotations(&b)) {
        Some(rs) if !rs.is_empty() => rs,
        _ => robot
            .rotations()
            .into_iter()
            .filter(|r| choice.facing || r.aim == Aim::Posture)
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::test_calibration;

    #[test]
    fn a_trajectory_beyond_reach_is_shortened_when_allowed() {
        // A camera 1 m above a table 0.4 m high, looking straight down at x = 0.6.
        let cal = test_calibration(640, 480, 500.0, [0.6, 0.0, 1.4], [0.0, 1.0, 0.0, 0.0]);
        let depth = DepthImage {
            width: 640,
            height: 480,
            metres: vec![1.0; 640 * 480],
        };
        // Contact at x = 0.72 m, a 25 cm push straight away from the robot.
        let aff = ImageAffordance {
            contacts: vec![Pixel { u: 380.0, v: 240.0 }],
            waypoints: (0..5)
                .map(|k| Pixel {
                    u: 380.0 + 125.0 * k as f64 / 4.0,
                    v: 240.0,
                })
                .collect(),
        };
        let robot = Robot::panda(vrb_core::kin::panda());
        let cfg = PrimitiveConfig::default();
        let home = robot.home.clone();
        let strict = choose_plan(
            &robot,
            &home,
            &cal,
            &depth,
            &aff,
            &cfg,
            &Choice::default(),
            0,
        );
        let e = strict.unwrap_err();
        assert!(e.rejected.iter().all(|r| r.travel_scale == 1.0));
        let lenient = Choice {
            travel_scales: vec![1.0, 0.6, 0.35],
            ..Choice::default()
        };
        let c = choose_plan(&robot, &home, &cal, &depth, &aff, &cfg, &lenient, 0).unwrap();
        assert!(c.travel_scale < 1.0);
        // Replaying that choice tries only its contact and rotation.
        let label = c.plan.rotation.label.clone();
        let replay = Choice {
            only: Some(Replay {
                contact: c.contact,
                rotation: label.clone(),
                plane: c.plane,
            }),
            ..lenient.clone()
        };
        let again = choose_plan(&robot, &home, &cal, &depth, &aff, &cfg, &replay, 99).unwrap();
        assert_eq!(again.plan.rotation.label, label);
        assert!(again.rejected.iter().all(|r| r.rotation == label));
        assert!((again.travel_scale - c.travel_scale).abs() < 1e-12);
        let last = c.lifted.waypoints.last().unwrap();
        assert!(
            (last.x - (0.72 + 0.25 * c.travel_scale)).abs() < 1e-6,
            "{last:?}"
        );
        assert!((c.lifted.contact.x - 0.72).abs() < 1e-6);
    }

    #[test]
    fn a_contact_on_a_vertical_bar_is_grasped_across_it() {
        // A camera 0.3 m above the base looking along base +x (image down =
        // base -z) at a wall 0.65 m away, with a vertical bar 6 cm in front.
        let cal = test_calibration(160, 120, 200.0, [0.0, 0.0, 0.3], [0.5, -0.5, 0.5, -0.5]);
        let mut metres = vec![0.65f32; 160 * 120];
        for y in 0..120 {
            for x in 76..84 {
                metres[y * 160 + x] = 0.59;
            }
        }
        let depth = DepthImage {
            width: 160,
            height: 120,
            metres,
        };
        let aff = |u: f64| ImageAffordance {
            contacts: vec![Pixel { u, v: 60.0 }],
            waypoints: (0..5)
                .map(|k| Pixel {
                    u: u - 8.0 * k as f64,
                    v: 60.0,
                })
                .collect(),
        };
        let robot = Robot::panda(vrb_core::kin::panda());
        let cfg = PrimitiveConfig::default();
        let home = robot.home.clone();
        let pick = |u: f64, choice: &Choice, seed: u64| {
            choose_plan(&robot, &home, &cal, &depth, &aff(u), &cfg, choice, seed)
                .unwrap()
                .plan
                .rotation
        };
        for seed in 0..4 {
            let on_bar = pick(80.0, &Choice::handles(), seed);
            assert!(on_bar.label.starts_with("across the bar"), "{on_bar:?}");
            // Beside the bar (the wall), and without the bar rule: the paper's set.
            let beside = pick(120.0, &Choice::handles(), seed);
            assert!(!beside.label.starts_with("across"), "{beside:?}");
            let paper = Choice {
                bars: None,
                ..Choice::handles()
            };
            assert!(!pick(80.0, &paper, seed).label.starts_with("across"));
            // The paper's grasps: neither across nor facing, on the bar or not.
            for u in [80.0, 120.0] {
                let r = pick(u, &Choice::handles_with(Grasps::Paper), seed);
                assert_eq!(r.aim, Aim::Posture, "{r:?}");
            }
            let f = pick(80.0, &Choice::handles_with(Grasps::Facing), seed);
            assert!(!f.label.starts_with("across"), "{f:?}");
        }
    }
}
