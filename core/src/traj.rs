//! Waypoint queue and min-jerk interpolation, in joint or Cartesian space.
//!
//! Every segment is a point-to-point min-jerk move `s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`
//! that starts and ends at rest. Its duration is the shortest for which the
//! peak speed (15/8 Δ/T) and peak acceleration (10/√3 Δ/T²) of every joint
//! (or of the tool's translation and rotation) stay within the bounds, or the
//! waypoint's own minimum duration if longer. Cartesian orientation moves
//! along the shortest arc (slerp). A segment starts where the previous one
//! ended when both are in the same space, else at the measured state.

use crate::kin::{JointVec, MAX_JOINTS, Pose};
use heapless::Deque;
use nalgebra::{Quaternion, Translation3, UnitQuaternion, Vector3};

/// Waypoints the queue holds beyond the one being executed.
pub const QUEUE_CAPACITY: usize = 32;
/// Longest segment accepted, seconds (keeps tick counts far from overflow).
pub const MAX_SEGMENT_S: f32 = 600.0;

/// Peak |ds/dτ| of the min-jerk profile.
const PEAK_VEL: f32 = 1.875;
/// Peak |d²s/dτ²| of the min-jerk profile (10/√3).
const PEAK_ACC: f32 = 5.773_503;

/// Speed and acceleration bounds per joint (rad/s, rad/s² or m/s, m/s²) and
/// the position range waypoints must lie in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointBounds {
    /// Lowest position of each joint.
    pub lower: JointVec,
    /// Highest position of each joint.
    pub upper: JointVec,
    /// Largest speed of each joint (> 0).
    pub velocity: JointVec,
    /// Largest acceleration of each joint (> 0).
    pub acceleration: JointVec,
    /// Number of joints in use.
    pub dof: usize,
}

/// An axis-aligned box in the base frame, metres: where Cartesian
/// waypoints may put the tool.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Workspace {
    /// Lowest x, y, z.
    pub min: [f32; 3],
    /// Highest x, y, z.
    pub max: [f32; 3],
}

impl Workspace {
    /// The Panda's reach (0.855 m from joint 2) as a box around its base,
    /// from 0.3 m below the base plate to 1.3 m above it.
    pub const PANDA: Self = Self {
        min: [-0.9, -0.9, -0.3],
        max: [0.9, 0.9, 1.3],
    };

    /// Whether `p` lies inside (a NaN coordinate is outside).
    pub fn contains(&self, p: &Vector3<f32>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
}

/// Speed and acceleration bounds of the tool (m/s, m/s², rad/s, rad/s²)
/// and the box its waypoints must lie in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CartesianBounds {
    /// Largest translational speed.
    pub linear_velocity: f32,
    /// Largest translational acceleration.
    pub linear_acceleration: f32,
    /// Largest angular speed.
    pub angular_velocity: f32,
    /// Largest angular acceleration.
    pub angular_acceleration: f32,
    /// Where Cartesian waypoints may go.
    pub workspace: Workspace,
}

impl CartesianBounds {
    /// A cautious default for table-top work: 0.5 m/s, 2 m/s², 1 rad/s, 4 rad/s²
    /// (the Panda allows 1.7 m/s, 13 m/s², 2.5 rad/s, 25 rad/s²), inside
    /// [`Workspace::PANDA`].
    pub const CAUTIOUS: Self = Self {
        linear_velocity: 0.5,
        linear_acceleration: 2.0,
        angular_velocity: 1.0,
        angular_acceleration: 4.0,
        workspace: Workspace::PANDA,
    };
}

impl JointBounds {
    /// The Panda's limits scaled by `fraction` (0..=1) of its rated speed and
    /// acceleration (Franka's datasheet: 15 7.5 10 12.5 15 20 20 rad/s²).
    pub fn panda(fraction: f32) -> Self {
        let c = crate::kin::panda();
        let acc = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];
        let mut b = Self::from_chain(&c, &acc);
        b.velocity *= fraction;
        b.acceleration *= fraction;
        b
    }

    /// Bounds from a chain's limits plus an acceleration bound per joint.
    pub fn from_chain(chain: &crate::kin::Chain, acceleration: &[f32]) -> Self {
        let mut b = Self {
            lower: JointVec::zeros(),
            upper: JointVec::zeros(),
            velocity: JointVec::from_element(1.0),
            acceleration: JointVec::from_element(1.0),
            dof: chain.dof(),
        };
        for (i, l) in chain.limits().iter().enumerate() {
            b.lower[i] = l.lower;
            b.upper[i] = l.upper;
            b.velocity[i] = l.velocity;
            b.acceleration[i] = acceleration.get(i).copied().unwrap_or(1.0);
        }
        b
    }
}

/// One target the controller should reach.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Waypoint {
    /// Joint positions (`dof` entries used).
    Joint {
        /// Target joint positions.
        q: JointVec,
        /// The segment takes at least this long, seconds.
        min_duration: f32,
    },
    /// Tool pose in the base frame.
    Cartesian {
        /// Target tool pose.
        pose: Pose,
        /// The segment takes at least this long, seconds.
        min_duration: f32,
    },
}

/// Why a waypoint was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrajError {
    /// The queue already holds [`QUEUE_CAPACITY`] waypoints.
    QueueFull,
    /// A number in the waypoint is not finite, or the duration is negative.
    NonFinite,
    /// Joint `usize` of the waypoint lies outside its position limits.
    OutOfLimits(usize),
    /// The waypoint asks for a segment longer than [`MAX_SEGMENT_S`].
    TooLong,
    /// A Cartesian waypoint lies outside [`CartesianBounds::workspace`].
    OutOfWorkspace,
}

/// The reference at one control tick.
#[derive(Clone, Copy, Debug, PartialEq)]
#[allow(missing_docs)]
pub enum Reference {
    /// Joint position, velocity and acceleration.
    Joint {
        /// Position.
        q: JointVec,
        /// Velocity.
        dq: JointVec,
        /// Acceleration.
        ddq: JointVec,
    },
    /// Tool pose, twist and its derivative (linear first, base frame).
    Cartesian {
        pose: Pose,
        /// Linear velocity, m/s.
        linear: Vector3<f32>,
        /// Angular velocity, rad/s.
        angular: Vector3<f32>,
        /// Linear acceleration, m/s².
        linear_acc: Vector3<f32>,
        /// Angular acceleration, rad/s².
        angular_acc: Vector3<f32>,
    },
}

/// Min-jerk position, velocity and acceleration scale at normalised time `tau` in [0, 1].
pub fn min_jerk(tau: f32) -> (f32, f32, f32) {
    let t = tau.clamp(0.0, 1.0);
    let (t2, t3) = (t * t, t * t * t);
    let s = t3 * (10.0 - 15.0 * t + 6.0 * t2);
    let ds = 30.0 * t2 * (1.0 - 2.0 * t + t2);
    let dds = 60.0 * t * (1.0 - 3.0 * t + 2.0 * t2);
    (s, ds, dds)
}

/// Shortest min-jerk duration that moves `delta` within speed `v` and acceleration `a`.
fn duration_for(delta: f32, v: f32, a: f32) -> f32 {
    let d = delta.abs();
    let by_v = PEAK_VEL * d / v;
    let by_a = libm::sqrtf(PEAK_ACC * d / a);
    by_v.max(by_a)
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Segment {
    Joint {
        from: JointVec,
        to: JointVec,
    },
    Cartesian {
        from: Pose,
        to: Pose,
        axis: Vector3<f32>,
        angle: f32,
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Active {
    seg: Segment,
    ticks: u32,
    elapsed: u32,
}

/// A bounded queue of waypoints and the segment being executed.
#[derive(Clone, Debug)]
pub struct Planner {
    queue: Deque<Waypoint, QUEUE_CAPACITY>,
    active: Option<Active>,
    hold: Option<Reference>,
    dt: f32,
    joint: JointBounds,
    cart: CartesianBounds,
    /// A segment needed more than [`MAX_SEGMENT_S`] at the bounds and was
    /// not started (see [`Planner::take_refused`]).
    refused: bool,
}

impl Planner {
    /// A planner ticking every `dt` seconds (> 0).
    pub fn new(dt: f32, joint: JointBounds, cart: CartesianBounds) -> Self {
        Self {
            queue: Deque::new(),
            active: None,
            hold: None,
            dt: dt.max(1e-6),
            joint,
            cart,
            refused: false,
        }
    }

    /// Appends a waypoint; a full queue or a bad waypoint is an error, never a drop.
    pub fn push(&mut self, w: Waypoint) -> Result<(), TrajError> {
        let (finite, dur) = match &w {
            Waypoint::Joint { q, min_duration } => (
                q.iter().take(self.joint.dof).all(|x| x.is_finite()),
                *min_duration,
            ),
            Waypoint::Cartesian { pose, min_duration } => (
                pose.translation.vector.iter().all(|x| x.is_finite())
                    && pose.rotation.coords.iter().all(|x| x.is_finite()),
                *min_duration,
            ),
        };
        if !finite || dur.is_nan() || dur < 0.0 {
            return Err(TrajError::NonFinite);
        }
        if dur > MAX_SEGMENT_S {
            return Err(TrajError::TooLong);
        }
        match &w {
            Waypoint::Joint { q, .. } => {
                for i in 0..self.joint.dof {
                    if !(q[i] >= self.joint.lower[i] && q[i] <= self.joint.upper[i]) {
                        return Err(TrajError::OutOfLimits(i));
                    }
                }
            }
            Waypoint::Cartesian { pose, .. } => {
                if !self.cart.workspace.contains(&pose.translation.vector) {
                    return Err(TrajError::OutOfWorkspace);
                }
            }
        }
        self.queue.push_back(w).map_err(|_| TrajError::QueueFull)
    }

    /// Drops every queued waypoint and the active segment; the reference then
    /// holds where it was (or nothing, if it never had one).
    pub fn clear(&mut self) {
        self.queue.clear();
        if let Some(a) = self.active.take() {
            self.hold = Some(self.eval(&a));
            self.freeze_hold();
        }
    }

    /// Forgets everything including the hold point (after a safe stop).
    pub fn reset(&mut self) {
        self.queue.clear();
        self.active = None;
        self.hold = None;
    }

    /// Waypoints waiting plus the one being executed.
    pub fn depth(&self) -> usize {
        self.queue.len() + usize::from(self.active.is_some())
    }

    /// Free places in the queue.
    pub fn free(&self) -> usize {
        QUEUE_CAPACITY - self.queue.len()
    }

    /// Whether a segment was refused since the last call because the
    /// bounds would have made it longer than [`MAX_SEGMENT_S`] (capping it
    /// would break the bounds); the queue was dropped then.
    pub fn take_refused(&mut self) -> bool {
        core::mem::take(&mut self.refused)
    }

    /// Whether no segment is running and none is queued.
    pub fn is_idle(&self) -> bool {
        self.active.is_none() && self.queue.is_empty()
    }

    /// The reference for this tick, then advances one tick. `q_now` and
    /// `pose_now` (the measured state) start a segment whose space differs
    /// from the last one's. `None` when nothing was ever commanded.
    pub fn step(&mut self, q_now: &JointVec, pose_now: &Pose) -> Option<Reference> {
        if self.active.is_none() {
            self.start_next(q_now, pose_now);
        }
        match self.active {
            Some(mut a) => {
                let r = self.eval(&a);
                a.elapsed = a.elapsed.saturating_add(1);
                if a.elapsed > a.ticks {
                    self.hold = Some(r);
                    self.freeze_hold();
                    self.active = None;
                } else {
                    self.active = Some(a);
                }
                Some(r)
            }
            None => self.hold,
        }
    }

    fn freeze_hold(&mut self) {
        if let Some(h) = &mut self.hold {
            match h {
                Reference::Joint { dq, ddq, .. } => {
                    *dq = JointVec::zeros();
                    *ddq = JointVec::zeros();
                }
                Reference::Cartesian {
                    linear,
                    angular,
                    linear_acc,
                    angular_acc,
                    ..
                } => {
                    *linear = Vector3::zeros();
                    *angular = Vector3::zeros();
                    *linear_acc = Vector3::zeros();
                    *angular_acc = Vector3::zeros();
                }
            }
        }
    }

    fn start_next(&mut self, q_now: &JointVec, pose_now: &Pose) {
        let Some(w) = self.queue.pop_front() else {
            return;
        };
        let (seg, min_t, t_limits) = match w {
            Waypoint::Joint { q, min_duration } => {
                let from = match self.hold {
                    Some(Reference::Joint { q, .. }) => q,
                    _ => *q_now,
                };
                let mut t = 0.0f32;
                for i in 0..self.joint.dof.min(MAX_JOINTS) {
                    let b = &self.joint;
                    t = t.max(duration_for(
                        q[i] - from[i],
                        b.velocity[i],
                        b.acceleration[i],
                    ));
                }
                (Segment::Joint { from, to: q }, min_duration, t)
            }
            Waypoint::Cartesian { pose, min_duration } => {
                let from = match self.hold {
                    Some(Reference::Cartesian { pose, .. }) => pose,
                    _ => *pose_now,
                };
                let mut rel = from.rotation.inverse() * pose.rotation;
                if rel.coords.w < 0.0 {
                    rel = UnitQuaternion::new_unchecked(-rel.into_inner());
                }
                let v = rel.imag();
                let sin_half = v.norm();
                let angle = 2.0 * libm::atan2f(sin_half, rel.coords.w);
                let axis = if sin_half > 1e-9 {
                    v / sin_half
                } else {
                    Vector3::z()
                };
                let c = &self.cart;
                let dp = (pose.translation.vector - from.translation.vector).norm();
                let t = duration_for(dp, c.linear_velocity, c.linear_acceleration).max(
                    duration_for(angle, c.angular_velocity, c.angular_acceleration),
                );
                (
                    Segment::Cartesian {
                        from,
                        to: pose,
                        axis,
                        angle,
                    },
                    min_duration,
                    t,
                )
            }
        };
        // Its start is known only now (the previous segment's end or the
        // measured state), so this is where the bounds can ask too much.
        if t_limits > MAX_SEGMENT_S || t_limits.is_nan() {
            self.refused = true;
            self.queue.clear();
            return;
        }
        let t = min_t.max(t_limits);
        // Round up so the bounds hold at tick resolution.
        let ticks = libm::ceilf(t / self.dt).max(1.0) as u32;
        self.active = Some(Active {
            seg,
            ticks,
            elapsed: 0,
        });
    }

    fn eval(&self, a: &Active) -> Reference {
        let total = a.ticks as f32 * self.dt;
        let (s, ds, dds) = min_jerk(a.elapsed as f32 / a.ticks as f32);
        let (v, acc) = (ds / total, dds / (total * total));
        match a.seg {
            Segment::Joint { from, to } => {
                let d = to - from;
                Reference::Joint {
                    q: from + d * s,
                    dq: d * v,
                    ddq: d * acc,
                }
            }
            Segment::Cartesian {
                from,
                to,
                axis,
                angle,
            } => {
                let dp = to.translation.vector - from.translation.vector;
                let (sh, ch) = crate::fmath::sin_cos(0.5 * angle * s);
                let part = Quaternion::from_parts(ch, axis * sh);
                let rot = from.rotation * UnitQuaternion::new_unchecked(part);
                // The relative axis is in the start frame; rates are wanted in the base frame.
                let w = from.rotation * (axis * angle);
                Reference::Cartesian {
                    pose: Pose::from_parts(
                        Translation3::from(from.translation.vector + dp * s),
                        rot,
                    ),
                    linear: dp * v,
                    angular: w * v,
                    linear_acc: dp * acc,
                    angular_acc: w * acc,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kin::joint_vec;
    use proptest::prelude::*;

    fn planner() -> Planner {
        Planner::new(1e-3, JointBounds::panda(0.5), CartesianBounds::CAUTIOUS)
    }

    #[test]
    fn min_jerk_profile_is_rest_to_rest() {
        assert_eq!(min_jerk(0.0), (0.0, 0.0, 0.0));
        let (s, ds, dds) = min_jerk(1.0);
        assert!((s - 1.0).abs() < 1e-6 && ds.abs() < 1e-6 && dds.abs() < 1e-5);
        let (_, peak, _) = min_jerk(0.5);
        assert!((peak - PEAK_VEL).abs() < 1e-6);
        let (_, _, a) = min_jerk(0.5 - 3f32.sqrt() / 6.0);
        assert!((a - PEAK_ACC).abs() < 1e-4);
    }

    #[test]
    fn full_queue_is_an_error() {
        let mut p = planner();
        let w = Waypoint::Joint {
            q: joint_vec(&[0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0]),
            min_duration: 0.1,
        };
        for _ in 0..QUEUE_CAPACITY {
            p.push(w).unwrap();
        }
        assert_eq!(p.push(w), Err(TrajError::QueueFull));
        assert_eq!(p.depth(), QUEUE_CAPACITY);
        let bad = Waypoint::Joint {
            q: joint_vec(&[9.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0]),
            min_duration: 0.1,
        };
        let mut p = planner();
        assert_eq!(p.push(bad), Err(TrajError::OutOfLimits(0)));
        let nan = Waypoint::Joint {
            q: joint_vec(&[0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0]),
            min_duration: f32::NAN,
        };
        assert_eq!(p.push(nan), Err(TrajError::NonFinite));
    }

    #[test]
    fn a_cartesian_waypoint_outside_the_workspace_is_refused() {
        let mut p = planner();
        let at = |x: f32, z: f32| Waypoint::Cartesian {
            pose: Pose::from_parts(Translation3::new(x, 0.0, z), UnitQuaternion::identity()),
            min_duration: 0.0,
        };
        assert_eq!(p.push(at(0.5, 0.4)), Ok(()));
        assert_eq!(p.push(at(2.0, 0.4)), Err(TrajError::OutOfWorkspace));
        assert_eq!(p.push(at(0.5, -1.0)), Err(TrajError::OutOfWorkspace));
        assert_eq!(p.push(at(f32::NAN, 0.4)), Err(TrajError::NonFinite));
        assert_eq!(p.depth(), 1);
    }

    #[test]
    fn a_segment_the_bounds_make_longer_than_the_cap_is_refused_not_capped() {
        // 1 mrad/s: a 1 rad move needs about 1,900 s, over the 600 s cap.
        let mut slow = JointBounds::panda(0.5);
        slow.velocity = JointVec::from_element(1e-3);
        let mut p = Planner::new(1e-3, slow, CartesianBounds::CAUTIOUS);
        let q0 = joint_vec(&[0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0]);
        let mut q1 = q0;
        q1[0] = 1.0;
        let pose = Pose::identity();
        p.push(Waypoint::Joint {
            q: q1,
            min_duration: 0.0,
        })
        .unwrap();
        p.push(Waypoint::Joint {
            q: q0,
            min_duration: 0.0,
        })
        .unwrap();
        assert_eq!(p.step(&q0, &pose), None);
        assert!(p.take_refused());
        assert!(!p.take_refused(), "reported once");
        assert!(p.is_idle(), "the rest of the queue is dropped");
        // A short move under the same bounds still runs.
        let mut q2 = q0;
        q2[0] = 0.01;
        p.push(Waypoint::Joint {
            q: q2,
            min_duration: 0.0,
        })
        .unwrap();
        assert!(p.step(&q0, &pose).is_some());
        assert!(!p.take_refused());
    }

    #[test]
    fn cartesian_segment_slerps_the_short_way() {
        let mut p = planner();
        let from = Pose::from_parts(Translation3::new(0.3, 0.0, 0.5), UnitQuaternion::identity());
        // The same rotation written in the far hemisphere must still turn by 0.5 rad, not 2π - 0.5.
        let r = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5);
        let far = UnitQuaternion::new_unchecked(-r.into_inner());
        let to = Pose::from_parts(Translation3::new(0.4, 0.1, 0.4), far);
        p.push(Waypoint::Cartesian {
            pose: to,
            min_duration: 0.0,
        })
        .unwrap();
        let q0 = JointVec::zeros();
        let mut last = None;
        let mut peak_w = 0.0f32;
        while !p.is_idle() {
            if let Some(Reference::Cartesian { pose, angular, .. }) = p.step(&q0, &from) {
                peak_w = peak_w.max(angular.norm());
                last = Some(pose);
            }
        }
        let end = last.unwrap();
        assert!((end.translation.vector - to.translation.vector).norm() < 1e-5);
        assert!(end.rotation.angle_to(&r) < 1e-4);
        assert!(peak_w <= CartesianBounds::CAUTIOUS.angular_velocity * 1.001);
    }

    proptest! {
        #[test]
        fn joint_segments_rest_to_rest_within_bounds(
            a in proptest::collection::vec(-1.0f32..1.0, 7),
            b in proptest::collection::vec(-1.0f32..1.0, 7),
            min_d in 0.0f32..0.5,
        ) {
            let bounds = JointBounds::panda(0.5);
            let mut p = planner();
            let mid = |x: &[f32]| {
                let mut v = JointVec::zeros();
                for i in 0..7 {
                    let c = 0.5 * (bounds.lower[i] + bounds.upper[i]);
                    let h = 0.5 * (bounds.upper[i] - bounds.lower[i]);
                    v[i] = c + h * x[i];
                }
                v
            };
            let (qa, qb) = (mid(&a), mid(&b));
            p.push(Waypoint::Joint { q: qa, min_duration: 0.0 }).unwrap();
            p.push(Waypoint::Joint { q: qb, min_duration: min_d }).unwrap();
            let start = JointVec::zeros();
            let pose = Pose::identity();
            let mut first = None;
            let mut prev: Option<Reference> = None;
            let mut ticks = 0;
            let mut reached_a = false;
            while !p.is_idle() {
                let r = p.step(&start, &pose).unwrap();
                ticks += 1;
                prop_assert!(ticks < 10_000_000);
                if let Reference::Joint { q, dq, ddq } = r {
                    if first.is_none() { first = Some((q, dq)); }
                    for i in 0..7 {
                        prop_assert!(dq[i].abs() <= bounds.velocity[i] * 1.001 + 1e-6);
                        prop_assert!(ddq[i].abs() <= bounds.acceleration[i] * 1.001 + 1e-5);
                    }
                    if (q - qa).norm() < 1e-5 && dq.norm() < 1e-5 { reached_a = true; }
                }
                prev = Some(r);
            }
            let (q0, dq0) = first.unwrap();
            prop_assert!((q0 - start).norm() < 1e-6 && dq0.norm() < 1e-6);
            prop_assert!(reached_a);
            match prev.unwrap() {
                Reference::Joint { q, dq, .. } => {
                    prop_assert!((q - qb).norm() < 1e-5, "end {q} vs {qb}");
                    prop_assert!(dq.norm() < 1e-5);
                }
                _ => prop_assert!(false),
            }
            // Held afterwards.
            prop_assert_eq!(p.step(&start, &pose), p.step(&start, &pose));
        }
    }
}
