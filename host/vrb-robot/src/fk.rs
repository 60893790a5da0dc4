//! Tool pose and Jacobian of a chain at one configuration, as a report.

use serde::Serialize;
use vrb_core::kin::{Chain, joint_vec};

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
#[allow(missing_docs)]
pub enum FkError {
    /// Wrong number of joint values.
    #[error("--q has {got} values; the chain has {want} joints")]
    Count {
        /// Values given.
        got: usize,
        /// Joints in the chain.
        want: usize,
    },
    /// A value is NaN or infinite.
    #[error("--q value {index} ({value}) is not a finite number")]
    NonFinite {
        /// Position in the list.
        index: usize,
        value: f32,
    },
}

/// The tool pose (base frame) and the geometric Jacobian.
#[derive(Clone, Debug, Serialize)]
pub struct FkReport {
    /// Tool position, metres.
    pub position: [f32; 3],
    /// Tool orientation, unit quaternion `w, x, y, z` (w >= 0).
    pub quaternion_wxyz: [f32; 4],
    /// 6 rows (vx vy vz wx wy wz) by one column per joint, base frame.
    pub jacobian: Vec<Vec<f32>>,
    /// Whether every joint is within its limits.
    pub within_limits: bool,
}

impl std::fmt::Display for FkReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "  position (m)      {:?}", self.position)?;
        writeln!(f, "  quaternion wxyz   {:?}", self.quaternion_wxyz)?;
        writeln!(f, "  within limits     {}", self.within_limits)?;
        writeln!(f, "  jacobian (vx vy vz wx wy wz rows)")?;
        for row in &self.jacobian {
            let cells: Vec<String> = row.iter().map(|x| format!("{x:8.4}")).collect();
            writeln!(f, "    {}", cells.join(" "))?;
        }
        Ok(())
    }
}

/// [`FkReport`] of a chain loaded from a URDF, with where it came from.
#[derive(Clone, Debug, Serialize)]
pub struct UrdfFk {
    /// The robot's name in the URDF.
    pub robot: String,
    /// Joints of the chain.
    pub dof: usize,
    /// First link of the chain.
    pub base_link: String,
    /// Tool link.
    pub tip_link: String,
    /// Pose and Jacobian.
    #[serde(flatten)]
    pub fk: FkReport,
}

impl UrdfFk {
    /// [`fk_report`] of `r`'s chain at `q`.
    pub fn new(r: &crate::urdf::RobotChain, q: &[f32]) -> Result<Self, FkError> {
        Ok(Self {
            robot: r.name.clone(),
            dof: r.chain.dof(),
            base_link: r.base_link.clone(),
            tip_link: r.tip_link.clone(),
            fk: fk_report(&r.chain, q)?,
        })
    }
}

impl std::fmt::Display for UrdfFk {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = self;
        writeln!(
            f,
            "{} ({} joints, {} -> {})",
            s.robot, s.dof, s.base_link, s.tip_link
        )?;
        write!(f, "{}", s.fk)
    }
}

/// Forward kinematics and Jacobian of `chain` at `q` (one value per joint).
pub fn fk_report(chain: &Chain, q: &[f32]) -> Result<FkReport, FkError> {
    if q.len() != chain.dof() {
        return Err(FkError::Count {
            got: q.len(),
            want: chain.dof(),
        });
    }
    if let Some((index, &value)) = q.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(FkError::NonFinite { index, value });
    }
    let qv = joint_vec(q);
    let k = chain.fk(&qv);
    let j = chain.jacobian(&k);
    let t = k.tool.translation.vector;
    let mut r = k.tool.rotation.into_inner();
    if r.w < 0.0 {
        r = -r;
    }
    Ok(FkReport {
        position: [t.x, t.y, t.z],
        quaternion_wxyz: [r.w, r.i, r.j, r.k],
        jacobian: (0..6)
            .map(|row| (0..chain.dof()).map(|c| j[(row, c)]).collect())
            .collect(),
        within_limits: chain.within_limits(&qv).is_ok(),
    })
}
