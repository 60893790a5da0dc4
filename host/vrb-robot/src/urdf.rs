//! URDF (read with urdf-rs) to vrb-core's chain table.
//!
//! The chain runs from the URDF's root link to a tip link (given, or the one
//! leaf when the tree does not branch). Fixed joints are folded into the next
//! moving joint's origin, and those after the last moving joint into the tool
//! offset, so the tool point is the tip link's origin.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use urdf_rs::JointType;
use vrb_core::kin::{Chain, JointKind, JointSpec, KinError, Limits, MAX_JOINTS};

/// Why a URDF could not become a chain.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)]
pub enum UrdfError {
    /// The file could not be read or parsed.
    #[error("{path}: {msg}")]
    Parse {
        path: String,
        /// urdf-rs's message.
        msg: String,
    },
    /// No link is free of a parent, or more than one is.
    #[error("{path}: expected one root link, found {found:?}")]
    Root {
        path: String,
        /// The parentless links.
        found: Vec<String>,
    },
    /// The tip link is not in the file.
    #[error("{path}: no link named {tip:?}")]
    UnknownTip {
        path: String,
        /// The requested tip.
        tip: String,
    },
    /// The tree branches and no tip was given.
    #[error("{path}: the tree branches; choose a tip link among {leaves:?}")]
    Branching {
        path: String,
        /// Leaf links.
        leaves: Vec<String>,
    },
    /// A joint on the chain is of a kind the core does not model.
    #[error(
        "{path}: joint {joint:?} is {kind}; only revolute, continuous, prismatic and fixed are supported"
    )]
    Unsupported {
        path: String,
        joint: String,
        /// Its type.
        kind: String,
    },
    /// More moving joints than the core holds, or none.
    #[error("{path}: {n} moving joints between root and tip; the core holds 1 to {max}")]
    JointCount {
        path: String,
        /// How many were found.
        n: usize,
        /// [`MAX_JOINTS`].
        max: usize,
    },
    /// A joint's numbers were refused by the core.
    #[error("{path}: joint {joint:?}: {why}")]
    Joint {
        path: String,
        joint: String,
        /// What is wrong.
        why: String,
    },
}

/// A chain read from a URDF, with the names it came with.
#[derive(Clone, Debug)]
pub struct RobotChain {
    /// The URDF robot name.
    pub name: String,
    /// Moving joints, base to tip.
    pub joint_names: Vec<String>,
    /// The root link.
    pub base_link: String,
    /// The tip link (the tool point).
    pub tip_link: String,
    /// The core's table.
    pub chain: Chain,
}

fn iso(p: &urdf_rs::Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        UnitQuaternion::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]),
    )
}

fn xyz_rpy(p: &Isometry3<f64>) -> ([f32; 3], [f32; 3]) {
    let t = p.translation.vector;
    let (r, pi, y) = p.rotation.euler_angles();
    (
        [t.x as f32, t.y as f32, t.z as f32],
        [r as f32, pi as f32, y as f32],
    )
}

/// Reads `path` and builds the chain from the root to `tip` (or the single leaf).
pub fn load(path: &Path, tip: Option<&str>) -> Result<RobotChain, UrdfError> {
    let label = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| UrdfError::Parse {
        path: label.clone(),
        msg: e.to_string(),
    })?;
    from_str(&text, tip, &label)
}

/// [`load`] from URDF text; `label` names the source in errors.
pub fn from_str(text: &str, tip: Option<&str>, label: &str) -> Result<RobotChain, UrdfError> {
    let path = label.to_string();
    let robot = urdf_rs::read_from_string(text).map_err(|e| UrdfError::Parse {
        path: path.clone(),
        msg: e.to_string(),
    })?;
    let (root, tip, joints) = root_to_tip(&robot, tip, &path)?;
    let (specs, names, tool) = joint_specs(&joints, &path)?;
    if specs.is_empty() || specs.len() > MAX_JOINTS {
        return Err(UrdfError::JointCount {
            path,
            n: specs.len(),
            max: MAX_JOINTS,
        });
    }
    let (txyz, trpy) = xyz_rpy(&tool);
    let chain = Chain::new(&specs, txyz, trpy).map_err(|e| {
        let (i, why) = match e {
            KinError::BadJoint(i) => (i, "zero axis or a non-finite origin".to_string()),
            KinError::BadLimits(i) => (
                i,
                "limits need lower <= upper and positive velocity and effort".to_string(),
            ),
            KinError::JointCount(n) => (0, format!("{n} joints")),
            KinError::BadTool => (
                specs.len() - 1,
                "non-finite fixed transform to the tip".to_string(),
            ),
        };
        UrdfError::Joint {
            path: path.clone(),
            joint: names.get(i).cloned().unwrap_or_default(),
            why,
        }
    })?;
    Ok(RobotChain {
        name: robot.name,
        joint_names: names,
        base_link: root,
        tip_link: tip,
        chain,
    })
}

/// The root link, the tip (`tip` or the single leaf) and the joints from
/// the root to the tip in order.
fn root_to_tip<'r>(
    robot: &'r urdf_rs::Robot,
    tip: Option<&str>,
    path: &str,
) -> Result<(String, String, Vec<&'r urdf_rs::Joint>), UrdfError> {
    let path = path.to_string();
    let by_child: HashMap<&str, &urdf_rs::Joint> = robot
        .joints
        .iter()
        .map(|j| (j.child.link.as_str(), j))
        .collect();
    let parents: std::collections::HashSet<&str> = robot
        .joints
        .iter()
        .map(|j| j.parent.link.as_str())
        .collect();
    let mut roots: Vec<String> = robot
        .links
        .iter()
        .filter(|l| !by_child.contains_key(l.name.as_str()))
        .map(|l| l.name.clone())
        .collect();
    if roots.len() != 1 {
        return Err(UrdfError::Root { path, found: roots });
    }
    let tip = match tip {
        Some(t) if robot.links.iter().any(|l| l.name == t) => t.to_string(),
        Some(t) => {
            let tip = t.to_string();
            return Err(UrdfError::UnknownTip { path, tip });
        }
        None => {
            let mut leaves: Vec<String> = robot
                .links
                .iter()
                .filter(|l| !parents.contains(l.name.as_str()))
                .map(|l| l.name.clone())
                .collect();
            if leaves.len() != 1 {
                return Err(UrdfError::Branching { path, leaves });
            }
            leaves.remove(0)
        }
    };
    // Walk up from the tip; the map has one parent joint per child link, so
    // this ends at the root (a cycle would revisit a link: bounded by the count).
    let mut joints = Vec::new();
    let mut link = tip.as_str();
    while let Some(j) = by_child.get(link) {
        joints.push(*j);
        link = j.parent.link.as_str();
        if joints.len() > robot.joints.len() {
            let found = vec![link.to_string()];
            return Err(UrdfError::Root { path, found });
        }
    }
    joints.reverse();
    Ok((roots.remove(0), tip, joints))
}

/// The moving joints as the core's specs (fixed joints folded into the next
/// origin), their names, and the fixed transform left after the last one.
#[allow(clippy::type_complexity)]
fn joint_specs(
    joints: &[&urdf_rs::Joint],
    path: &str,
) -> Result<(Vec<JointSpec>, Vec<String>, Isometry3<f64>), UrdfError> {
    let mut specs = Vec::new();
    let mut names = Vec::new();
    let mut accum = Isometry3::<f64>::identity();
    for j in joints {
        let kind = match j.joint_type {
            JointType::Fixed => {
                accum *= iso(&j.origin);
                continue;
            }
            JointType::Revolute | JointType::Continuous => JointKind::Revolute,
            JointType::Prismatic => JointKind::Prismatic,
            ref other => {
                return Err(UrdfError::Unsupported {
                    path: path.to_string(),
                    joint: j.name.clone(),
                    kind: format!("{other:?}").to_lowercase(),
                });
            }
        };
        let l = &j.limit;
        let (lower, upper) = if j.joint_type == JointType::Continuous {
            (f32::NEG_INFINITY, f32::INFINITY)
        } else {
            (l.lower as f32, l.upper as f32)
        };
        let origin = accum * iso(&j.origin);
        accum = Isometry3::identity();
        let (xyz, rpy) = xyz_rpy(&origin);
        specs.push(JointSpec {
            kind,
            axis: j.axis.xyz.0.map(|a| a as f32),
            xyz,
            rpy,
            limits: Limits {
                lower,
                upper,
                velocity: l.velocity as f32,
                effort: l.effort as f32,
            },
        });
        names.push(j.name.clone());
    }
    Ok((specs, names, accum))
}
