//! Serial-chain kinematics: a fixed-size joint table (URDF semantics), forward
//! kinematics of every link and the tool point, and the geometric Jacobian.
//!
//! Conventions (the same as URDF): joint `i`'s frame is its parent link's
//! frame moved by the fixed `origin` (xyz, then roll-pitch-yaw about the fixed
//! X, Y, Z axes), then by the joint motion along/about `axis` (in that joint
//! frame). The tool point is a fixed pose in the last link's frame. The
//! Jacobian has linear rows first, expressed in the base frame, for the tool
//! point. Trigonometry is [`crate::fmath::sin_cos`] (f32, within 2e-7;
//! micromath's approximations err by ~1e-3, a millimetre at arm's length).

use nalgebra::{Isometry3, SMatrix, SVector, Unit, Vector3};

/// Most joints a chain may have (the Panda has 7; a mobile manipulator 8).
pub const MAX_JOINTS: usize = 8;
/// A joint-space vector; entries at and beyond the chain's `dof` are unused (zero).
pub type JointVec = SVector<f32, MAX_JOINTS>;
/// The 6 x [`MAX_JOINTS`] geometric Jacobian: rows vx vy vz wx wy wz, base frame.
pub type Jacobian = SMatrix<f32, 6, MAX_JOINTS>;
/// A rigid pose (rotation as a unit quaternion) in metres.
pub type Pose = Isometry3<f32>;
/// nalgebra's types the poses are made of, re-exported for crates without nalgebra.
pub use nalgebra::{Quaternion, Translation3, UnitQuaternion};

/// How a joint moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum JointKind {
    /// Rotation about the axis; position in radians.
    Revolute,
    /// Translation along the axis; position in metres.
    Prismatic,
}

/// A joint's limits (URDF `<limit>`): position, speed, effort.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Limits {
    /// Lowest position (rad or m).
    pub lower: f32,
    /// Highest position (rad or m).
    pub upper: f32,
    /// Largest speed (rad/s or m/s).
    pub velocity: f32,
    /// Largest effort (Nm or N).
    pub effort: f32,
}

/// One row of the chain table.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[allow(missing_docs)]
pub struct JointSpec {
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Motion axis in the joint frame (normalised on load).
    pub axis: [f32; 3],
    /// Origin translation from the parent link's frame, metres.
    pub xyz: [f32; 3],
    /// Origin rotation, roll-pitch-yaw about fixed X, Y, Z, radians.
    pub rpy: [f32; 3],
    pub limits: Limits,
}

impl JointSpec {
    /// A revolute joint about z at the parent's origin, with placeholder
    /// limits: the start of a table filled in row by row.
    pub const REVOLUTE_Z: JointSpec = JointSpec {
        kind: JointKind::Revolute,
        axis: [0.0, 0.0, 1.0],
        xyz: [0.0; 3],
        rpy: [0.0; 3],
        limits: Limits {
            lower: 0.0,
            upper: 0.0,
            velocity: 1.0,
            effort: 1.0,
        },
    };
}

/// Why a chain table was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KinError {
    /// No joints, or more than [`MAX_JOINTS`].
    JointCount(usize),
    /// A joint's axis has zero length or a number in the table is not finite.
    BadJoint(usize),
    /// A joint's limits are not ordered, or speed/effort are not positive.
    BadLimits(usize),
    /// The tool pose is not finite.
    BadTool,
}

/// A validated serial chain with its fixed transforms precomputed.
#[derive(Clone, Debug, PartialEq)]
pub struct Chain {
    dof: usize,
    origin: [Pose; MAX_JOINTS],
    axis: [Unit<Vector3<f32>>; MAX_JOINTS],
    kind: [JointKind; MAX_JOINTS],
    limits: [Limits; MAX_JOINTS],
    tool: Pose,
}

/// Every link frame and the tool pose for one joint configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Kinematics {
    /// Frame of joint `i`'s child link in the base frame (entries >= dof unused).
    pub links: [Pose; MAX_JOINTS],
    /// The tool point's pose in the base frame.
    pub tool: Pose,
}

/// A pose from URDF-style xyz and rpy.
pub fn pose_from_xyz_rpy(xyz: [f32; 3], rpy: [f32; 3]) -> Pose {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

fn finite(v: &[f32]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl Chain {
    /// Validates the table and precomputes each joint's fixed origin.
    pub fn new(
        joints: &[JointSpec],
        tool_xyz: [f32; 3],
        tool_rpy: [f32; 3],
    ) -> Result<Self, KinError> {
        if joints.is_empty() || joints.len() > MAX_JOINTS {
            return Err(KinError::JointCount(joints.len()));
        }
        if !finite(&tool_xyz) || !finite(&tool_rpy) {
            return Err(KinError::BadTool);
        }
        let mut c = Chain {
            dof: joints.len(),
            origin: [Pose::identity(); MAX_JOINTS],
            axis: [Vector3::z_axis(); MAX_JOINTS],
            kind: [JointKind::Revolute; MAX_JOINTS],
            limits: [Limits {
                lower: 0.0,
                upper: 0.0,
                velocity: 1.0,
                effort: 1.0,
            }; MAX_JOINTS],
            tool: pose_from_xyz_rpy(tool_xyz, tool_rpy),
        };
        for (i, j) in joints.iter().enumerate() {
            if !finite(&j.axis) || !finite(&j.xyz) || !finite(&j.rpy) {
                return Err(KinError::BadJoint(i));
            }
            let axis = Vector3::from(j.axis);
            let norm = axis.norm();
            if norm.is_nan() || norm <= 1e-6 {
                return Err(KinError::BadJoint(i));
            }
            let l = j.limits;
            // Infinite position limits are allowed (continuous joints), NaN is not.
            let ok = l.lower <= l.upper
                && l.velocity > 0.0
                && l.effort > 0.0
                && l.velocity.is_finite()
                && l.effort.is_finite();
            if !ok {
                return Err(KinError::BadLimits(i));
            }
            c.origin[i] = pose_from_xyz_rpy(j.xyz, j.rpy);
            c.axis[i] = Unit::new_unchecked(axis / norm);
            c.kind[i] = j.kind;
            c.limits[i] = l;
        }
        Ok(c)
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.dof
    }

    /// The limits of each joint (`dof` entries).
    pub fn limits(&self) -> &[Limits] {
        &self.limits[..self.dof]
    }

    /// Kind of each joint (`dof` entries).
    pub fn kinds(&self) -> &[JointKind] {
        &self.kind[..self.dof]
    }

    /// The tool pose in the last link's frame.
    pub fn tool_offset(&self) -> Pose {
        self.tool
    }

    /// Forward kinematics of every link and the tool (entries of `q` at and
    /// beyond `dof` are ignored).
    pub fn fk(&self, q: &JointVec) -> Kinematics {
        let mut links = [Pose::identity(); MAX_JOINTS];
        let mut frame = Pose::identity();
        for i in 0..self.dof {
            let motion = match self.kind[i] {
                JointKind::Revolute => {
                    let (s, c) = crate::fmath::sin_cos(0.5 * q[i]);
                    let v = self.axis[i].into_inner() * s;
                    Isometry3::from_parts(
                        Translation3::identity(),
                        UnitQuaternion::new_unchecked(Quaternion::new(c, v.x, v.y, v.z)),
                    )
                }
                JointKind::Prismatic => Isometry3::from_parts(
                    Translation3::from(self.axis[i].into_inner() * q[i]),
                    UnitQuaternion::identity(),
                ),
            };
            frame = frame * self.origin[i] * motion;
            links[i] = frame;
        }
        Kinematics {
            links,
            tool: frame * self.tool,
        }
    }

    /// The geometric Jacobian of the tool point for the frames `k` (from [`Chain::fk`]).
    pub fn jacobian(&self, k: &Kinematics) -> Jacobian {
        let mut j = Jacobian::zeros();
        let p_tool = k.tool.translation.vector;
        for i in 0..self.dof {
            // The joint axis moves with the joint frame; the motion itself
            // leaves the axis (and, for a revolute joint, the origin) fixed.
            let f = &k.links[i];
            let a = f.rotation * self.axis[i].into_inner();
            let (lin, ang) = match self.kind[i] {
                JointKind::Revolute => (a.cross(&(p_tool - f.translation.vector)), a),
                JointKind::Prismatic => (a, Vector3::zeros()),
            };
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&ang);
        }
        j
    }

    /// Whether every joint of `q` lies within its position limits.
    pub fn within_limits(&self, q: &JointVec) -> Result<(), usize> {
        for i in 0..self.dof {
            let l = &self.limits[i];
            if !(q[i] >= l.lower && q[i] <= l.upper) {
                return Err(i);
            }
        }
        Ok(())
    }
}

/// The Franka Emika Panda's table from its DH parameters (REFERENCE section 7),
/// with the flange (d = 0.107 m) as the tool point. The same arm as
/// `fixtures/robots/panda.urdf`.
pub fn panda() -> Chain {
    // Craig's DH: the joint i frame is Rot_x(alpha_{i}) Trans_x(a_{i}) Trans_z(d_i) Rot_z(q_i),
    // which in URDF terms is origin xyz = (a, -sin(alpha) d, cos(alpha) d), rpy = (alpha, 0, 0).
    const A: [f32; 7] = [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088];
    const D: [f32; 7] = [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0];
    const H: f32 = core::f32::consts::FRAC_PI_2;
    const ALPHA: [f32; 7] = [0.0, -H, H, H, -H, H, H];
    const LO: [f32; 7] = [
        -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
    ];
    const HI: [f32; 7] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
    const VEL: [f32; 7] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
    const EFF: [f32; 7] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];
    let mut joints = [JointSpec::REVOLUTE_Z; 7];
    for (i, j) in joints.iter_mut().enumerate() {
        let (s, c) = crate::fmath::sin_cos(ALPHA[i]);
        // Exact zeros where the product should vanish, so the table reads cleanly.
        let y = if D[i] == 0.0 { 0.0 } else { -s * D[i] };
        let z = if D[i] == 0.0 { 0.0 } else { c * D[i] };
        j.xyz = [A[i], y, z];
        j.rpy = [ALPHA[i], 0.0, 0.0];
        j.limits = Limits {
            lower: LO[i],
            upper: HI[i],
            velocity: VEL[i],
            effort: EFF[i],
        };
    }
    // Infallible for this constant table; a test proves it.
    match Chain::new(&joints, [0.0, 0.0, 0.107], [0.0; 3]) {
        Ok(c) => c,
        Err(_) => unreachable_chain(),
    }
}

#[cold]
fn unreachable_chain() -> Chain {
    // Not reachable: the constant Panda table is valid (tested). Kept panic-free.
    Chain {
        dof: 1,
        origin: [Pose::identity(); MAX_JOINTS],
        axis: [Vector3::z_axis(); MAX_JOINTS],
        kind: [JointKind::Revolute; MAX_JOINTS],
        limits: [Limits {
            lower: -1.0,
            upper: 1.0,
            velocity: 1.0,
            effort: 1.0,
        }; MAX_JOINTS],
        tool: Pose::identity(),
    }
}

/// A pose from a position (m) and a `w, x, y, z` quaternion, normalised here;
/// `None` if a number is not finite or the quaternion has zero length.
pub fn pose_from_wxyz(position: &[f32; 3], wxyz: &[f32; 4]) -> Option<Pose> {
    if !position.iter().chain(wxyz.iter()).all(|x| x.is_finite()) {
        return None;
    }
    let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
    let n = q.norm();
    if n.is_nan() || n <= 1e-6 {
        return None;
    }
    Some(Pose::from_parts(
        Translation3::new(position[0], position[1], position[2]),
        UnitQuaternion::new_unchecked(q / n),
    ))
}

/// The Panda's "ready" configuration (inside every joint's limits).
pub fn panda_ready() -> JointVec {
    joint_vec(&[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
}

/// A joint vector from a slice (missing entries zero, extra ignored).
pub fn joint_vec(q: &[f32]) -> JointVec {
    let mut v = JointVec::zeros();
    for (d, s) in v.iter_mut().zip(q) {
        *d = *s;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix4;
    use proptest::prelude::*;

    /// Craig DH transform, computed independently of the URDF-style table, in f64.
    fn dh(a: f64, d: f64, alpha: f64, theta: f64) -> Matrix4<f64> {
        let (sa, ca) = alpha.sin_cos();
        let (st, ct) = theta.sin_cos();
        Matrix4::new(
            ct,
            -st,
            0.0,
            a,
            st * ca,
            ct * ca,
            -sa,
            -sa * d,
            st * sa,
            ct * sa,
            ca,
            ca * d,
            0.0,
            0.0,
            0.0,
            1.0,
        )
    }

    fn panda_dh(q: &[f64; 7]) -> Matrix4<f64> {
        let a = [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088, 0.0];
        let d = [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0, 0.107];
        let h = core::f64::consts::FRAC_PI_2;
        let alpha = [0.0, -h, h, h, -h, h, h, 0.0];
        let mut t = Matrix4::identity();
        for i in 0..8 {
            let th = if i < 7 { q[i] } else { 0.0 };
            t *= dh(a[i], d[i], alpha[i], th);
        }
        t
    }

    fn q_strategy() -> impl Strategy<Value = [f64; 7]> {
        let c = panda();
        let l: std::vec::Vec<(f64, f64)> = c
            .limits()
            .iter()
            .map(|l| (l.lower as f64, l.upper as f64))
            .collect();
        (
            l[0].0..l[0].1,
            l[1].0..l[1].1,
            l[2].0..l[2].1,
            l[3].0..l[3].1,
            l[4].0..l[4].1,
            l[5].0..l[5].1,
            l[6].0..l[6].1,
        )
            .prop_map(|(a, b, c, d, e, f, g)| [a, b, c, d, e, f, g])
    }

    fn as_vec(q: &[f64; 7]) -> JointVec {
        let mut v = JointVec::zeros();
        for i in 0..7 {
            v[i] = q[i] as f32;
        }
        v
    }

    proptest! {
        #[test]
        fn panda_fk_matches_dh(q in q_strategy()) {
            let c = panda();
            let k = c.fk(&as_vec(&q));
            let t = panda_dh(&q);
            let m = k.tool.to_homogeneous();
            for r in 0..3 {
                for col in 0..4 {
                    prop_assert!((m[(r, col)] as f64 - t[(r, col)]).abs() < 2e-5,
                        "({r},{col}) {} vs {}", m[(r, col)], t[(r, col)]);
                }
            }
        }

        #[test]
        fn jacobian_matches_finite_differences(q in q_strategy()) {
            let c = panda();
            let q32 = as_vec(&q);
            let j = c.jacobian(&c.fk(&q32));
            // Central differences of the f64 DH model: independent of both fk and jacobian.
            let h = 1e-6;
            for i in 0..7 {
                let (mut qp, mut qm) = (q, q);
                qp[i] += h;
                qm[i] -= h;
                let (tp, tm) = (panda_dh(&qp), panda_dh(&qm));
                let t = panda_dh(&q);
                for r in 0..3 {
                    let dp = (tp[(r, 3)] - tm[(r, 3)]) / (2.0 * h);
                    prop_assert!((j[(r, i)] as f64 - dp).abs() < 1e-4, "lin {r},{i}");
                }
                // Angular velocity from dR R^T (skew-symmetric).
                let rp = tp.fixed_view::<3, 3>(0, 0).into_owned();
                let rm = tm.fixed_view::<3, 3>(0, 0).into_owned();
                let r0 = t.fixed_view::<3, 3>(0, 0).into_owned();
                let w = (rp - rm) / (2.0 * h) * r0.transpose();
                let omega = [w[(2, 1)], w[(0, 2)], w[(1, 0)]];
                for r in 0..3 {
                    prop_assert!((j[(3 + r, i)] as f64 - omega[r]).abs() < 1e-4, "ang {r},{i}");
                }
            }
        }
    }

    #[test]
    fn prismatic_joint_moves_along_its_axis() {
        let lim = Limits {
            lower: 0.0,
            upper: 1.0,
            velocity: 1.0,
            effort: 10.0,
        };
        let joints = [
            JointSpec {
                kind: JointKind::Prismatic,
                axis: [0.0, 0.0, 2.0],
                xyz: [0.0; 3],
                rpy: [0.0; 3],
                limits: lim,
            },
            JointSpec {
                kind: JointKind::Revolute,
                axis: [0.0, 0.0, 1.0],
                xyz: [0.5, 0.0, 0.0],
                rpy: [0.0; 3],
                limits: lim,
            },
        ];
        let c = Chain::new(&joints, [0.1, 0.0, 0.0], [0.0; 3]).unwrap();
        let k = c.fk(&joint_vec(&[0.3, core::f32::consts::FRAC_PI_2]));
        let p = k.tool.translation.vector;
        assert!((p - Vector3::new(0.5, 0.1, 0.3)).norm() < 1e-6, "{p}");
        let j = c.jacobian(&k);
        assert_eq!(
            j.column(0).into_owned(),
            nalgebra::Vector6::new(0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
        );
        assert!((j[(0, 1)] + 0.1).abs() < 1e-6 && (j[(5, 1)] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn bad_tables_are_refused() {
        let lim = Limits {
            lower: 0.0,
            upper: 1.0,
            velocity: 1.0,
            effort: 1.0,
        };
        let j = JointSpec {
            kind: JointKind::Revolute,
            axis: [0.0; 3],
            xyz: [0.0; 3],
            rpy: [0.0; 3],
            limits: lim,
        };
        assert_eq!(
            Chain::new(&[j], [0.0; 3], [0.0; 3]),
            Err(KinError::BadJoint(0))
        );
        assert_eq!(
            Chain::new(&[], [0.0; 3], [0.0; 3]),
            Err(KinError::JointCount(0))
        );
        let ok = JointSpec {
            axis: [1.0, 0.0, 0.0],
            ..j
        };
        let bad = JointSpec {
            limits: Limits { lower: 2.0, ..lim },
            ..ok
        };
        assert_eq!(
            Chain::new(&[ok, bad], [0.0; 3], [0.0; 3]),
            Err(KinError::BadLimits(1))
        );
        assert_eq!(
            Chain::new(&[ok], [f32::NAN, 0.0, 0.0], [0.0; 3]),
            Err(KinError::BadTool)
        );
        assert_eq!(
            Chain::new(&[ok; 9], [0.0; 3], [0.0; 3]),
            Err(KinError::JointCount(9))
        );
        assert_eq!(panda().dof(), 7);
    }
}
