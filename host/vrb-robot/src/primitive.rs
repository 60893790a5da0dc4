//! The execution primitive of the paper: choose a gripper rotation, approach
//! the contact point from a pre-grasp offset, close the gripper, move through
//! the lifted waypoints, open, retreat. The result is a list of Cartesian
//! targets for the controller, each with the joint configuration that
//! damped-least-squares IK found for it (to check limits and speeds before
//! anything moves) and a duration.
//!
//! Rotations (paper, appendix): the Franka's joints 5 and 6 take offsets in
//! {0, 30, 45} degrees from the home configuration and the gripper keeps the
//! orientation that gives; the Stretch varies its wrist roll in {0, 45, 90}
//! degrees. Moves are position-led: IK weights orientation less than
//! position, as the paper does not hold the orientation exactly.

use std::path::Path;

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use serde::Serialize;
use vrb_core::kin::Chain;

use crate::camera::LiftedAffordance;
use crate::handle::Bar;
pub use crate::ik::ik;
use crate::ik::{best_ik, jv, limit_margin};

/// The robots the primitive knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum RobotKind {
    /// Franka Emika Panda, 7 revolute joints.
    Panda,
    /// Hello Robot Stretch: lift, telescoping arm, wrist yaw/pitch/roll.
    Stretch,
}

/// How the pre-grasp point is placed behind the contact.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum Approach {
    /// Horizontally outward from the base's vertical axis to the contact:
    /// the pre-grasp is nearer the robot, so it is reachable whenever the
    /// contact is (an arm on a fixed base).
    FromBase,
    /// Along a fixed base-frame direction (the Stretch's telescope).
    Fixed([f64; 3]),
}

/// An axis-aligned box in the base frame, metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Workspace {
    /// Lowest corner.
    pub min: [f64; 3],
    /// Highest corner.
    pub max: [f64; 3],
}

impl Workspace {
    fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
}

/// A robot as the primitive uses it.
#[derive(Clone, Debug)]
pub struct Robot {
    /// Which robot.
    pub kind: RobotKind,
    /// Kinematic chain, base to the grasp point.
    pub chain: Chain,
    /// Home configuration: a well-conditioned posture; the rotations are
    /// offsets from it, after turning the azimuth joint toward the contact.
    pub home: Vec<f64>,
    /// The joint that turns the arm about the vertical (the Panda's first), if any.
    pub azimuth_joint: Option<usize>,
    /// More IK starting points, tried when the first does not converge.
    pub seeds: Vec<Vec<f64>>,
    /// Where targets may lie.
    pub workspace: Workspace,
    /// The direction the gripper comes in from (and backs off along).
    pub approach: Approach,
}

/// The Stretch's chain description (URDF, kinematics only).
pub const STRETCH_URDF: &str = include_str!("../../../fixtures/robots/stretch.urdf");

/// A bar within this many degrees of horizontal may also be grasped from
/// above (a steeper one would run nearly along fingers pointing down).
pub const FROM_ABOVE_DEG: f64 = 30.0;

impl Robot {
    /// The Panda on `chain` (the core's table, a URDF's, or the simulator's).
    pub fn panda(chain: Chain) -> Self {
        Self {
            kind: RobotKind::Panda,
            chain,
            home: vrb_core::kin::panda_ready().as_slice()[..7]
                .iter()
                .map(|&v| v as f64)
                .collect(),
            azimuth_joint: Some(0),
            // Upright and leaning out: postures from which DLS reaches the near and far field.
            seeds: vec![
                vec![0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
                vec![0.0, 0.5, 0.0, -1.5, 0.0, 1.9, 0.785],
                vec![0.0, 1.0, 0.0, -0.9, 0.0, 1.9, 0.785],
            ],
            // A box around the reach (0.855 m from the shoulder at 0.333 m), down to
            // 0.45 m below the base (the kitchen's Panda stands on a pedestal above the
            // counter); a set-up on a table narrows it to the table's top.
            workspace: Workspace {
                min: [-0.3, -0.85, -0.45],
                max: [0.9, 0.85, 1.2],
            },
            approach: Approach::FromBase,
        }
    }

    /// The Stretch from `fixtures/robots/stretch.urdf`.
    pub fn stretch() -> Result<Self, crate::UrdfError> {
        let rc = crate::urdf::from_str(STRETCH_URDF, None, "fixtures/robots/stretch.urdf")?;
        Ok(Self {
            kind: RobotKind::Stretch,
            chain: rc.chain,
            home: vec![0.6, 0.1, 0.0, 0.0, 0.0],
            azimuth_joint: None,
            seeds: vec![
                vec![0.3, 0.05, 0.0, 0.0, 0.0],
                vec![0.9, 0.4, 0.0, 0.0, 0.0],
            ],
            workspace: Workspace {
                min: [-0.4, -1.1, 0.0],
                max: [0.4, 0.0, 1.4],
            },
            approach: Approach::Fixed([0.0, -1.0, 0.0]),
        })
    }

    /// The Panda from a URDF file.
    pub fn panda_urdf(path: &Path) -> Result<Self, crate::UrdfError> {
        Ok(Self::panda(crate::urdf::load(path, None)?.chain))
    }

    /// The rotations the paper samples, as joint offsets from home (radians)
    /// with a label.
    pub fn rotations(&self) -> Vec<Rotation> {
        let d = |v: f64| v.to_radians();
        match self.kind {
            RobotKind::Panda => {
                let mut v = Vec::new();
                for a in [0.0, 30.0, 45.0] {
                    for b in [0.0, 30.0, 45.0] {
                        let mut off = vec![0.0; self.chain.dof()];
                        off[4] = d(a);
                        off[5] = d(b);
                        v.push(Rotation {
                            label: format!("joint5 {a:.0} deg, joint6 {b:.0} deg"),
                            offsets: off,
                            aim: Aim::Posture,
                        });
                    }
                }
                // Beyond the paper's set (offsets from a home posture it does
                // not publish): grasps facing the contact, tilted down, for
                // handles at the edge of the reach (the kitchen's microwave).
                for tilt in [45.0, 60.0] {
                    for roll in [0.0, 90.0] {
                        v.push(Rotation {
                            label: format!("facing, tilt {tilt:.0} deg, roll {roll:.0} deg"),
                            offsets: vec![0.0; self.chain.dof()],
                            aim: Aim::Facing {
                                tilt: d(tilt),
                                roll: d(roll),
                            },
                        });
                    }
                }
                v
            }
            RobotKind::Stretch => [0.0, 45.0, 90.0]
                .iter()
                .map(|&r| {
                    let mut off = vec![0.0; self.chain.dof()];
                    let last = off.len() - 1;
                    off[last] = d(r);
                    Rotation {
                        label: format!("roll {r:.0} deg"),
                        offsets: off,
                        aim: Aim::Posture,
                    }
                })
                .collect(),
        }
    }

    /// The grasps for a contact on `bar`: facing the contact, tilted down
    /// 45 or 60 degrees (and, for a bar within [`FROM_ABOVE_DEG`] of
    /// horizontal, 90: from above), the fingers closing across the bar
    /// about its axis. Empty for a robot whose wrist the paper's set
    /// already rolls (the Stretch).
    pub fn across_rotations(&self, bar: &Bar) -> Vec<Rotation> {
        let tilts: &[f64] = if bar.is_horizontal(FROM_ABOVE_DEG) {
            &[45.0, 60.0, 90.0]
        } else {
            &[45.0, 60.0]
        };
        match self.kind {
            RobotKind::Panda => tilts
                .iter()
                .map(|&tilt| Rotation {
                    label: format!("across the bar, tilt {tilt:.0} deg"),
                    offsets: vec![0.0; self.chain.dof()],
                    aim: Aim::Across {
                        tilt: tilt.to_radians(),
                        bar: *bar,
                    },
                })
                .collect(),
            RobotKind::Stretch => Vec::new(),
        }
    }

    fn fk(&self, q: &[f64]) -> Isometry3<f64> {
        self.chain.fk(&jv(q)).tool.cast::<f64>()
    }
}

/// One of the paper's gripper rotations.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Rotation {
    /// For reports.
    pub label: String,
    /// Joint offsets from home, radians (or metres).
    pub offsets: Vec<f64>,
    /// Where the gripper's orientation comes from.
    pub aim: Aim,
}

/// How a [`Rotation`] sets the gripper's orientation at the contact.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum Aim {
    /// The home posture's, offset by the joint offsets (the paper's set).
    Posture,
    /// Facing the contact: the approach axis (tool z) points horizontally
    /// from the base toward the contact, tilted down by `tilt` rad, then
    /// rolled about itself by `roll` rad (0: fingers close horizontally,
    /// around a vertical bar).
    Facing {
        /// Downward tilt of the approach axis, radians.
        tilt: f64,
        /// Roll about the approach axis, radians.
        roll: f64,
    },
    /// Facing the contact as [`Aim::Facing`], rolled so that the fingers
    /// close across a bar (see [`crate::handle`]); the grasp is centred on
    /// the bar's axis and approached along the fingers, square to the bar.
    Across {
        /// Downward tilt of the approach axis, radians.
        tilt: f64,
        /// The bar, base frame.
        bar: Bar,
    },
}

impl Aim {
    /// The orientation for a contact at `c` (base frame), or None for `Posture`.
    pub fn facing(&self, c: &Point3<f64>) -> Option<UnitQuaternion<f64>> {
        match *self {
            Self::Posture => None,
            Self::Facing { tilt, roll } => Some(facing_rolled(c, tilt, roll)),
            Self::Across { tilt, bar } => {
                let axis = bar.axis;
                // The fingers close along tool y: roll tool x onto the bar's
                // axis (seen along the approach); either way round will do.
                let r0 = facing_rolled(c, tilt, 0.0);
                let (x, y) = (r0 * Vector3::x(), r0 * Vector3::y());
                let mut roll = axis.dot(&y).atan2(axis.dot(&x));
                if roll > std::f64::consts::FRAC_PI_2 {
                    roll -= std::f64::consts::PI;
                } else if roll <= -std::f64::consts::FRAC_PI_2 {
                    roll += std::f64::consts::PI;
                }
                Some(facing_rolled(c, tilt, roll))
            }
        }
    }
}

/// Tool z horizontal from the base toward `c`, tilted down by `tilt`, then
/// rolled about itself by `roll` (0: tool y horizontal).
fn facing_rolled(c: &Point3<f64>, tilt: f64, roll: f64) -> UnitQuaternion<f64> {
    let yaw = c.y.atan2(c.x);
    let z = Vector3::new(yaw.cos() * tilt.cos(), yaw.sin() * tilt.cos(), -tilt.sin());
    let y = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
    let x = y.cross(&z);
    let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    UnitQuaternion::from_rotation_matrix(&r)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll)
}

/// Settings of the primitive.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PrimitiveConfig {
    /// Distance of the pre-grasp point behind the contact along the approach, metres.
    pub pregrasp_m: f64,
    /// How far past the seen surface the fingers close, along the
    /// approach, metres: depth sees a handle's front, and a grasp centred
    /// there closes in front of the bar rather than around it. (Grasps
    /// across a found bar close on its estimated axis instead.)
    pub grasp_depth_m: f64,
    /// Retreat distance after opening, metres.
    pub retreat_m: f64,
    /// Longest post-contact travel, metres: a longer lifted trajectory is
    /// scaled down about the contact (human hands travel further in a second
    /// than a grasped handle can).
    pub max_travel_m: f64,
    /// Cartesian speed for the segments, m/s.
    pub speed_m_s: f64,
    /// Fraction of each joint's speed limit a segment may use at its peak.
    pub joint_speed_fraction: f64,
    /// Shortest segment, seconds.
    pub min_segment_s: f64,
    /// Position tolerance of IK, metres.
    pub ik_tolerance_m: f64,
    /// Longest segment, seconds: a segment that would need longer to keep
    /// its joints within their speed limits is refused.
    pub max_segment_s: f64,
    /// Cartesian stiffness while the plan runs (the follow and retreat
    /// segments are Cartesian).
    pub stiffness: Stiffness,
}

/// Cartesian impedance of a plan's Cartesian segments.
///
/// Why not franka_ros's example gains (200 N/m, 10 Nm/rad): a grasped part
/// with friction pushes back, and at 200 N/m the arm lags a whole short
/// trajectory. The kitchen's light switch has 1 Nm of friction on a 7.5 cm
/// lever, about 13 N at the fingers: 6.5 cm of lag at 200 N/m, 2.2 cm at
/// 600. Replaying 100 collected VRB light episodes: 8 successes at 200
/// and 400 N/m, 11 at 600, 10 at 800 and 1000 (with 16 and 25 safe stops
/// against 6).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stiffness {
    /// Translational stiffness, N/m.
    pub translational: f64,
    /// Rotational stiffness, Nm/rad.
    pub rotational: f64,
}

impl Stiffness {
    /// 600 N/m, 30 Nm/rad: three times franka_ros's example gains.
    pub const CONTACT: Self = Self {
        translational: 600.0,
        rotational: 30.0,
    };

    /// The controller's gains (the nullspace stiffness stays franka_ros's).
    pub fn gains(&self) -> vrb_core::control::CartesianGains {
        vrb_core::control::CartesianGains {
            translational: self.translational as f32,
            rotational: self.rotational as f32,
            nullspace: vrb_core::control::CartesianGains::FRANKA.nullspace,
        }
    }
}

impl Default for PrimitiveConfig {
    fn default() -> Self {
        Self {
            pregrasp_m: 0.08,
            grasp_depth_m: 0.02,
            retreat_m: 0.08,
            max_travel_m: 0.25,
            speed_m_s: 0.15,
            joint_speed_fraction: 0.5,
            min_segment_s: 0.4,
            ik_tolerance_m: 0.005,
            max_segment_s: 20.0,
            stiffness: Stiffness::CONTACT,
        }
    }
}

/// What a step does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum StepKind {
    /// Move to the pre-grasp point with the chosen orientation.
    PreGrasp,
    /// Move onto the contact point.
    Contact,
    /// Close the gripper (no motion).
    Close,
    /// Follow the post-contact trajectory (waypoint index).
    Follow(usize),
    /// Open the gripper (no motion).
    Open,
    /// Back off along the approach.
    Retreat,
}

/// One step of a plan. The free-space moves (to the pre-grasp, onto the
/// contact) run in joint space to the IK solution, so the path between two
/// in-limit configurations stays within the limits; the moves in contact
/// (the trajectory, the retreat) are Cartesian, for the impedance law's
/// compliance while the gripper holds the handle.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Step {
    /// What it does.
    pub kind: StepKind,
    /// Target tool pose in the base frame.
    pub pose: Isometry3<f64>,
    /// The IK solution for it.
    pub q: Vec<f64>,
    /// Segment duration, seconds.
    pub duration_s: f64,
}

/// A checked plan.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Plan {
    /// The rotation chosen.
    pub rotation: Rotation,
    /// The steps in order.
    pub steps: Vec<Step>,
    /// Cartesian stiffness to run it with.
    pub stiffness: Stiffness,
}

impl Plan {
    /// Total duration, seconds.
    pub fn duration_s(&self) -> f64 {
        self.steps.iter().map(|s| s.duration_s).sum()
    }
}

/// Why a plan was refused; each names the step.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[allow(missing_docs)]
pub enum PlanError {
    /// A target outside the workspace box.
    #[error(
        "step {step} ({kind:?}): target ({:.3}, {:.3}, {:.3}) m leaves the workspace {min:?}..{max:?}",
        point[0], point[1], point[2]
    )]
    Workspace {
        /// Step index.
        step: usize,
        kind: StepKind,
        /// The target.
        point: [f64; 3],
        /// Box corner.
        min: [f64; 3],
        /// Box corner.
        max: [f64; 3],
    },
    /// IK did not reach the target.
    #[error("step {step} ({kind:?}): unreachable, IK stopped {residual_m:.3} m away")]
    Unreachable {
        /// Step index.
        step: usize,
        kind: StepKind,
        /// Remaining position error, metres.
        residual_m: f64,
    },
    /// A joint limit would be crossed.
    #[error("step {step} ({kind:?}): joint {joint} at {value:.3} outside {lower:.3}..{upper:.3}")]
    JointLimit {
        /// Step index.
        step: usize,
        kind: StepKind,
        /// Joint index (0-based).
        joint: usize,
        value: f64,
        /// Lower limit.
        lower: f64,
        /// Upper limit.
        upper: f64,
    },
    /// A segment would need a joint faster than allowed.
    #[error(
        "step {step} ({kind:?}): joint {joint} needs {speed:.2} at peak over the longest segment, above {limit:.2}"
    )]
    Speed {
        /// Step index.
        step: usize,
        kind: StepKind,
        /// Joint index.
        joint: usize,
        /// Needed peak speed.
        speed: f64,
        /// Allowed peak speed.
        limit: f64,
    },
    /// The affordance has no waypoints, or the rotation does not fit the robot.
    #[error("bad input: {0}")]
    Input(String),
}

impl PlanError {
    /// The step refused, when a step was.
    pub fn step_kind(&self) -> Option<StepKind> {
        match self {
            Self::Workspace { kind, .. }
            | Self::Unreachable { kind, .. }
            | Self::JointLimit { kind, .. }
            | Self::Speed { kind, .. } => Some(*kind),
            Self::Input(_) => None,
        }
    }
}

/// Peak speed of a min-jerk segment relative to its mean speed.
const MIN_JERK_PEAK: f64 = 1.875;
/// Plans the primitive for `aff` from the configuration `q_now` with `rotation`.
pub fn plan(
    robot: &Robot,
    q_now: &[f64],
    aff: &LiftedAffordance,
    rotation: &Rotation,
    cfg: &PrimitiveConfig,
) -> Result<Plan, PlanError> {
    let n = robot.chain.dof();
    if q_now.len() != n || rotation.offsets.len() != n || robot.home.len() != n {
        return Err(PlanError::Input(format!(
            "{n} joints, but {} current positions, {} rotation offsets",
            q_now.len(),
            rotation.offsets.len()
        )));
    }
    if aff.waypoints.is_empty() {
        return Err(PlanError::Input("the affordance has no waypoints".into()));
    }
    let (q_rot, seeds) = start_postures(robot, aff, rotation);
    let orient: UnitQuaternion<f64> = rotation
        .aim
        .facing(&aff.contact)
        .unwrap_or_else(|| robot.fk(&q_rot).rotation);
    let targets = targets(robot, aff, rotation, orient, cfg);
    let solved = solve_targets(robot, &targets, &q_rot, &seeds, cfg);
    let mut steps: Vec<Step> = Vec::with_capacity(targets.len());
    let mut q_prev = q_now.to_vec();
    let mut p_prev = robot.fk(q_now).translation.vector;
    for (i, ((kind, pose), sol)) in targets.into_iter().zip(solved).enumerate() {
        let p = Point3::from(pose.translation.vector);
        if !robot.workspace.contains(&p) {
            return Err(PlanError::Workspace {
                step: i,
                kind,
                point: [p.x, p.y, p.z],
                min: robot.workspace.min,
                max: robot.workspace.max,
            });
        }
        let (q, residual) = sol.unwrap_or((q_prev.clone(), f64::INFINITY));
        if residual > cfg.ik_tolerance_m {
            return Err(PlanError::Unreachable {
                step: i,
                kind,
                residual_m: residual,
            });
        }
        check_limits(robot, i, kind, &q)?;
        let pose = Isometry3::from_parts(pose.translation, robot.fk(&q).rotation);
        let dist = (pose.translation.vector - p_prev).norm();
        let duration_s = segment_duration(robot, cfg, (i, kind), dist, (&q_prev, &q))?;
        p_prev = pose.translation.vector;
        q_prev = q.clone();
        steps.push(Step {
            kind,
            pose,
            q,
            duration_s,
        });
    }
    Ok(Plan {
        rotation: rotation.clone(),
        steps,
        stiffness: cfg.stiffness,
    })
}

/// The rotation's posture (home plus its offsets) turned about the vertical
/// to face the contact, and the IK seeds turned the same way.
fn start_postures(
    robot: &Robot,
    aff: &LiftedAffordance,
    rotation: &Rotation,
) -> (Vec<f64>, Vec<Vec<f64>>) {
    let mut q_rot: Vec<f64> = robot
        .home
        .iter()
        .zip(&rotation.offsets)
        .map(|(h, o)| h + o)
        .collect();
    let mut seeds = robot.seeds.clone();
    if let Some(j) = robot.azimuth_joint {
        let lim = robot.chain.limits()[j];
        let (lo, hi) = (lim.lower as f64, lim.upper as f64);
        let home_tool = robot.fk(&robot.home).translation.vector;
        let azimuth = aff.contact.y.atan2(aff.contact.x);
        let turn = azimuth - home_tool.y.atan2(home_tool.x);
        q_rot[j] = (q_rot[j] + turn).clamp(lo, hi);
        for s in &mut seeds {
            s[j] = azimuth.clamp(lo, hi);
        }
    }
    (q_rot, seeds)
}

/// The poses of the primitive's steps: pre-grasp, contact, close, the
/// trajectory's waypoints (scaled to `max_travel_m`), open, retreat.
fn targets(
    robot: &Robot,
    aff: &LiftedAffordance,
    rotation: &Rotation,
    orient: UnitQuaternion<f64>,
    cfg: &PrimitiveConfig,
) -> Vec<(StepKind, Isometry3<f64>)> {
    let approach = match robot.approach {
        Approach::FromBase => Vector3::new(aff.contact.x, aff.contact.y, 0.0)
            .try_normalize(1e-9)
            .unwrap_or(Vector3::x()),
        Approach::Fixed(d) => Vector3::from(d).try_normalize(1e-9).unwrap_or(Vector3::x()),
    };
    let at = |p: Point3<f64>| Isometry3::from_parts(p.into(), orient);
    // The trajectory is relative to the contact: its first waypoint is where the
    // contact is (the network's offsets start at 0).
    let travel = aff
        .waypoints
        .iter()
        .map(|w| (w - aff.waypoints[0]).norm())
        .fold(0.0, f64::max);
    let scale = if travel > cfg.max_travel_m {
        cfg.max_travel_m / travel
    } else {
        1.0
    };
    // Across a bar: on its axis, coming in along the fingers square to the
    // bar (a finger sweeping sideways onto a bar nearly as thick as the
    // opening pushes it away; along a vertical bar, the approach stays
    // horizontal).
    let (grasp, approach) = match &rotation.aim {
        Aim::Across { bar, .. } => {
            let z = orient * Vector3::z();
            let square = (z - bar.axis * z.dot(&bar.axis))
                .try_normalize(1e-6)
                .unwrap_or(approach);
            (bar.nearest_on_axis(&aff.contact), square)
        }
        _ => (aff.contact + approach * cfg.grasp_depth_m, approach),
    };
    let mut targets = vec![
        (StepKind::PreGrasp, at(grasp - approach * cfg.pregrasp_m)),
        (StepKind::Contact, at(grasp)),
        (StepKind::Close, at(grasp)),
    ];
    for (i, w) in aff.waypoints.iter().enumerate().skip(1) {
        let off = (w - aff.waypoints[0]) * scale;
        targets.push((StepKind::Follow(i), at(grasp + off)));
    }
    let last = targets[targets.len() - 1].1;
    targets.push((StepKind::Open, last));
    let back = Point3::from(last.translation.vector) - approach * cfg.retreat_m;
    targets.push((StepKind::Retreat, at(back)));
    targets
}

/// IK for every target with its position residual. Order: the contact first
/// (the hardest pose, free to pick its branch among the seeds), then the
/// pre-grasp from the contact's solution, then the rest in order from the
/// step before, so the arm stays on one branch rather than swinging through
/// the scene between steps.
fn solve_targets(
    robot: &Robot,
    targets: &[(StepKind, Isometry3<f64>)],
    q_rot: &Vec<f64>,
    seeds: &[Vec<f64>],
    cfg: &PrimitiveConfig,
) -> Vec<Option<(Vec<f64>, f64)>> {
    let n_targets = targets.len();
    let order = [1, 0].into_iter().chain(2..n_targets);
    let mut solved: Vec<Option<(Vec<f64>, f64)>> = vec![None; n_targets];
    for i in order {
        let pose = &targets[i].1;
        let reference: Option<&Vec<f64>> = match i {
            1 => None,
            0 => solved[1].as_ref().map(|s| &s.0),
            _ => solved[i - 1].as_ref().map(|s| &s.0),
        };
        let first = reference.unwrap_or(q_rot);
        // The gripper keeps the orientation the contact was reached with
        // (it holds the handle through the motion); only the contact itself
        // aims for the sampled rotation.
        let pose = match reference {
            Some(r) => Isometry3::from_parts(pose.translation, robot.fk(r).rotation),
            None => *pose,
        };
        let starts: Vec<&Vec<f64>> = std::iter::once(first).chain(seeds).collect();
        let tol = cfg.ik_tolerance_m;
        solved[i] = Some(best_ik(&robot.chain, &pose, &starts, reference, tol));
    }
    solved
}

/// IK keeps a margin inside the limits (the impedance law overshoots a
/// little); a solution closer than half of it is refused.
fn check_limits(robot: &Robot, step: usize, kind: StepKind, q: &[f64]) -> Result<(), PlanError> {
    let lim = robot.chain.limits();
    for (j, v) in q.iter().enumerate() {
        let (lo, hi) = (lim[j].lower as f64, lim[j].upper as f64);
        let margin = 0.5 * limit_margin(robot.chain.kinds()[j]);
        if *v < lo + margin || *v > hi - margin {
            return Err(PlanError::JointLimit {
                step,
                kind,
                joint: j,
                value: *v,
                lower: lo,
                upper: hi,
            });
        }
    }
    Ok(())
}

/// A segment's duration: `dist` at the Cartesian speed (at least the
/// minimum; 0.5 s for the gripper), stretched until every joint's min-jerk
/// peak between `(from, to)` is within its share of the speed limit;
/// refused when that takes longer than `max_segment_s`.
fn segment_duration(
    robot: &Robot,
    cfg: &PrimitiveConfig,
    (step, kind): (usize, StepKind),
    dist: f64,
    (from, to): (&[f64], &[f64]),
) -> Result<f64, PlanError> {
    let lim = robot.chain.limits();
    let mut duration = (dist / cfg.speed_m_s).max(cfg.min_segment_s);
    if matches!(kind, StepKind::Close | StepKind::Open) {
        duration = duration.max(0.5);
    }
    for (j, (a, b)) in from.iter().zip(to).enumerate() {
        let vmax = lim[j].velocity as f64 * cfg.joint_speed_fraction;
        duration = duration.max(MIN_JERK_PEAK * (b - a).abs() / vmax);
    }
    if duration > cfg.max_segment_s {
        let (j, d) = from
            .iter()
            .zip(to)
            .map(|(a, b)| (b - a).abs())
            .enumerate()
            .max_by(|x, y| x.1.total_cmp(&y.1))
            .unwrap_or((0, 0.0));
        return Err(PlanError::Speed {
            step,
            kind,
            joint: j,
            speed: MIN_JERK_PEAK * d / cfg.max_segment_s,
            limit: lim[j].velocity as f64 * cfg.joint_speed_fraction,
        });
    }
    Ok(duration)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lifted(contact: [f64; 3], dir: [f64; 3]) -> LiftedAffordance {
        LiftedAffordance::straight(Point3::from(contact), Vector3::from(dir))
    }

    /// A 2 cm bar along `axis` through `on_axis` (base frame).
    fn bar(axis: Vector3<f64>, on_axis: Point3<f64>) -> Bar {
        Bar {
            axis: axis.normalize(),
            centre: on_axis,
            elongation: 10.0,
            radius_m: 0.02,
            on_axis,
        }
    }

    #[test]
    fn across_grasps_close_the_fingers_across_the_bar() {
        let c = Point3::new(0.4, 0.5, 0.1);
        let tilt = 45f64.to_radians();
        let across = |axis: Vector3<f64>| {
            Aim::Across {
                tilt,
                bar: bar(axis, c),
            }
            .facing(&c)
            .unwrap()
        };
        // A vertical bar: the facing grasp with the fingers horizontal.
        let v = across(Vector3::z());
        let f = Aim::Facing { tilt, roll: 0.0 }.facing(&c).unwrap();
        assert!(v.angle_to(&f) < 1e-9);
        // Any bar not along the approach: the closing axis is square to it.
        for axis in [
            Vector3::new(1.0, 0.0, 0.3),
            Vector3::new(-0.2, 1.0, 0.5),
            Vector3::new(0.0, 0.0, -1.0),
        ] {
            let q = across(axis);
            assert!((q * Vector3::y()).dot(&axis.normalize()).abs() < 1e-9);
            // The approach is the facing one whatever the roll.
            assert!(((q * Vector3::z()) - f * Vector3::z()).norm() < 1e-9);
        }
    }

    #[test]
    fn a_grasp_across_a_bar_closes_on_its_axis_coming_in_square_to_it() {
        let robot = Robot::panda(vrb_core::kin::panda());
        let cfg = PrimitiveConfig::default();
        let home = robot.home.clone();
        // A horizontal bar along base y, 3 cm below the seen contact and
        // 1 cm toward the robot of it; from above, then facing it.
        let seen = Point3::new(0.5, 0.05, 0.3);
        let axis_at = Point3::new(0.49, 0.0, 0.27);
        let b = bar(Vector3::y(), axis_at);
        let rotations = robot.across_rotations(&b);
        let labels: Vec<&str> = rotations.iter().map(|r| r.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "across the bar, tilt 45 deg",
                "across the bar, tilt 60 deg",
                "across the bar, tilt 90 deg"
            ]
        );
        let aff = lifted([seen.x, seen.y, seen.z], [0.1, 0.0, 0.0]);
        for r in &rotations {
            let p =
                plan(&robot, &home, &aff, r, &cfg).unwrap_or_else(|e| panic!("{}: {e}", r.label));
            let at = |k: StepKind| p.steps.iter().find(|s| s.kind == k).unwrap().pose;
            let grasp = at(StepKind::Contact).translation.vector;
            // On the axis, where the contact is along it.
            assert!(
                (grasp - Vector3::new(0.49, 0.05, 0.27)).norm() < 1e-9,
                "{grasp:?}"
            );
            // The approach is square to the bar.
            let into = (grasp - at(StepKind::PreGrasp).translation.vector).normalize();
            assert!(
                into.dot(&Vector3::y()).abs() < 1e-9,
                "{}: {into:?}",
                r.label
            );
            // The fingers close across it.
            let closing = at(StepKind::Close).rotation * Vector3::y();
            assert!(
                closing.dot(&Vector3::y()).abs() < 1e-3,
                "{}: {closing:?}",
                r.label
            );
        }
        // From above: straight down onto it.
        let p = plan(&robot, &home, &aff, &rotations[2], &cfg).unwrap();
        let pre = p.steps[0].pose.translation.vector;
        assert!(
            (pre - Vector3::new(0.49, 0.05, 0.27 + cfg.pregrasp_m)).norm() < 1e-9,
            "{pre:?}"
        );
        // A vertical bar: only the facing tilts, coming in level.
        let v = bar(Vector3::z(), Point3::new(0.5, 0.2, 0.3));
        let rotations = robot.across_rotations(&v);
        assert_eq!(rotations.len(), 2);
        let p = plan(
            &robot,
            &home,
            &lifted([0.48, 0.2, 0.3], [0.0, -0.1, 0.0]),
            &rotations[0],
            &cfg,
        )
        .unwrap();
        let into = p.steps[1].pose.translation.vector - p.steps[0].pose.translation.vector;
        assert!(into.z.abs() < 1e-9 && into.norm() > 0.05, "{into:?}");
    }

    #[test]
    fn facing_grasps_point_at_the_contact_tilted_down() {
        let c = Point3::new(0.3, 0.3, 0.2);
        let q = Aim::Facing {
            tilt: 60f64.to_radians(),
            roll: 0.0,
        }
        .facing(&c)
        .unwrap();
        let z = q * Vector3::z();
        let y = q * Vector3::y();
        // Approach axis: toward the contact's azimuth (45 deg), 60 deg below horizontal.
        assert!((z.z + 60f64.to_radians().sin()).abs() < 1e-9);
        assert!((z.y.atan2(z.x) - std::f64::consts::FRAC_PI_4).abs() < 1e-9);
        // Closing axis horizontal, across the approach.
        assert!(y.z.abs() < 1e-9 && y.dot(&z).abs() < 1e-9);
        let rolled = Aim::Facing {
            tilt: 60f64.to_radians(),
            roll: std::f64::consts::FRAC_PI_2,
        }
        .facing(&c)
        .unwrap();
        assert!(((rolled * Vector3::z()) - z).norm() < 1e-9);
        assert!((rolled * Vector3::y()).z.abs() > 0.4);
        assert!(Aim::Posture.facing(&c).is_none());
        // The Panda's set: the paper's 9 plus 4 facing grasps.
        let r = Robot::panda(vrb_core::kin::panda());
        assert_eq!(r.rotations().len(), 13);
        assert_eq!(
            r.rotations()
                .iter()
                .filter(|r| r.aim == Aim::Posture)
                .count(),
            9
        );
    }

    #[test]
    fn a_reachable_panda_target_gives_a_checked_plan() {
        let r = Robot::panda(vrb_core::kin::panda());
        let rot = &r.rotations()[4];
        let aff = lifted([0.5, 0.1, 0.4], [0.0, 0.15, 0.0]);
        let p = plan(&r, &r.home, &aff, rot, &PrimitiveConfig::default()).unwrap();
        let kinds: Vec<StepKind> = p.steps.iter().map(|s| s.kind).collect();
        assert_eq!(kinds[0], StepKind::PreGrasp);
        assert_eq!(kinds[1], StepKind::Contact);
        assert_eq!(kinds[2], StepKind::Close);
        assert_eq!(kinds[kinds.len() - 1], StepKind::Retreat);
        assert_eq!(kinds.len(), 3 + 4 + 2);
        // Every IK solution puts the tool on its target.
        for s in &p.steps {
            let t = r.fk(&s.q).translation.vector;
            assert!((t - s.pose.translation.vector).norm() < 0.005, "{s:?}");
        }
        // The pre-grasp lies 8 cm behind the contact along the approach.
        let d = (p.steps[1].pose.translation.vector - p.steps[0].pose.translation.vector).norm();
        assert!((d - 0.08).abs() < 1e-6);
        // The fingers close 2 cm past the seen surface, along the approach.
        let approach = Vector3::new(0.5, 0.1, 0.0).normalize();
        let grasp = Vector3::new(0.5, 0.1, 0.4) + approach * 0.02;
        assert!((p.steps[1].pose.translation.vector - grasp).norm() < 1e-6);
        // The last follow step is 15 cm along +y from the grasp.
        let f = p.steps[6].pose.translation.vector;
        assert!((f - grasp - Vector3::new(0.0, 0.15, 0.0)).norm() < 1e-6);
        assert!(p.duration_s() > 2.0 && p.duration_s() < 30.0);
    }

    #[test]
    fn unreachable_and_outside_targets_are_refused_by_step() {
        let r = Robot::panda(vrb_core::kin::panda());
        let rot = &r.rotations()[0];
        let cfg = PrimitiveConfig::default();
        // Outside the box: names step 0 and the point (8 cm before the grasp, 2 cm
        // past the contact).
        let e = plan(
            &r,
            &r.home,
            &lifted([1.5, 0.0, 0.4], [0.0, 0.1, 0.0]),
            rot,
            &cfg,
        )
        .unwrap_err();
        assert!(matches!(e, PlanError::Workspace { step: 0, .. }), "{e}");
        assert!(e.to_string().contains("(1.440, 0.000, 0.400)"), "{e}");
        // Inside the box but beyond the reach (0.9 m out at table height).
        let e = plan(
            &r,
            &r.home,
            &lifted([0.88, 0.6, 0.1], [0.0, 0.1, 0.0]),
            rot,
            &cfg,
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                PlanError::Unreachable { .. } | PlanError::JointLimit { .. }
            ),
            "{e}"
        );
        // A trajectory that runs out of the workspace (even scaled to 25 cm):
        // refused at that waypoint.
        let e = plan(
            &r,
            &r.home,
            &lifted([0.3, 0.7, 0.4], [0.0, 1.0, 0.0]),
            rot,
            &cfg,
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                PlanError::Workspace {
                    kind: StepKind::Follow(_),
                    ..
                } | PlanError::Unreachable {
                    kind: StepKind::Follow(_),
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn the_stretch_reaches_to_its_side_with_its_prismatic_joints() {
        let r = Robot::stretch().unwrap();
        assert_eq!(r.chain.dof(), 5);
        assert_eq!(r.rotations().len(), 3);
        let home = r.fk(&r.home).translation.vector;
        // A target 20 cm further out and 20 cm up from home.
        let c = home + Vector3::new(0.0, -0.2, 0.2);
        let aff = lifted([c.x, c.y + 0.08, c.z], [0.0, 0.0, 0.1]);
        let p = plan(
            &r,
            &r.home,
            &aff,
            &r.rotations()[2],
            &PrimitiveConfig::default(),
        )
        .unwrap();
        let contact = &p.steps[1];
        // Lift and arm did the work.
        assert!(contact.q[0] > r.home[0] + 0.1, "{:?}", contact.q);
        assert!(contact.q[1] > r.home[1] + 0.05, "{:?}", contact.q);
        // Beyond the telescope's 0.52 m: refused.
        let far = home + Vector3::new(0.0, -0.7, 0.0);
        let e = plan(
            &r,
            &r.home,
            &lifted([far.x, far.y, far.z], [0.0, 0.0, 0.1]),
            &r.rotations()[0],
            &PrimitiveConfig::default(),
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                PlanError::Unreachable { .. }
                    | PlanError::JointLimit { .. }
                    | PlanError::Workspace { .. }
            ),
            "{e}"
        );
    }
}
