//! The evaluation kitchen's fixed RGB-D cameras: poses and intrinsics read
//! from a committed calibration file, as a person sets up tripods once and
//! calibrates them, never computed from where a task's object is.
//!
//! The file (`fixtures/kitchen/cameras.json`, JSON):
//!
//! ```json
//! { "version": 1,
//!   "cameras": [ { "name": "left", "tasks": ["microwave", "kettle"],
//!                  "calibration": { ...a vrb-robot calibration file... } } ] }
//! ```
//!
//! Each camera lists the tasks whose region it covers (the first camera
//! listing a task is its default). The simulator renders a rig camera
//! through the `rig` mocap camera, which has square pixels and the principal
//! point at the centre: a calibration that says otherwise is refused.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use vrb_robot::camera::{Calibration, CalibrationFile};

use crate::SimError;
use crate::kitchen::Kitchen;
use crate::tasks::Task;

/// The rig file's format version.
pub const RIG_VERSION: u32 = 1;

/// The committed calibration of the evaluation kitchen's cameras.
pub const KITCHEN_RIG: &str = include_str!("../../../fixtures/kitchen/cameras.json");

/// Where [`KITCHEN_RIG`] lives in the repository (for messages).
pub const KITCHEN_RIG_PATH: &str = "fixtures/kitchen/cameras.json";

/// The name of the mocap camera a rig camera is rendered through.
pub const RIG_CAMERA: &str = "rig";

/// One camera as written in the file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigCameraFile {
    /// Its name (`--camera NAME`).
    pub name: String,
    /// The tasks whose region it sees.
    pub tasks: Vec<String>,
    /// The arm's joint posture, rad, that clears this camera's view (where
    /// the arm waits while the camera takes its image).
    pub observe_q: [f64; 7],
    /// Intrinsics and pose in the robot base frame.
    pub calibration: CalibrationFile,
}

/// The file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RigFile {
    /// [`RIG_VERSION`].
    pub version: u32,
    pub cameras: Vec<RigCameraFile>,
}

/// One checked camera.
#[derive(Clone, Debug, PartialEq)]
#[allow(missing_docs)]
pub struct RigCamera {
    pub name: String,
    /// The tasks whose region it sees.
    pub tasks: Vec<Task>,
    /// The arm's posture that clears its view, rad.
    pub observe_q: [f64; 7],
    /// Its calibration (robot base frame).
    pub calibration: Calibration,
}

/// The checked rig.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    /// The cameras, in the file's order.
    pub cameras: Vec<RigCamera>,
}

fn bad(label: &str, what: String) -> SimError {
    SimError::Input(format!("{label}: {what}"))
}

impl Rig {
    /// Parses and checks a rig file's text; `label` names it in errors.
    pub fn parse(text: &str, label: &str) -> Result<Self, SimError> {
        let f: RigFile = serde_json::from_str(text).map_err(|e| bad(label, e.to_string()))?;
        if f.version != RIG_VERSION {
            return Err(bad(
                label,
                format!("version {}, this build reads {RIG_VERSION}", f.version),
            ));
        }
        if f.cameras.is_empty() {
            return Err(bad(label, "no cameras".into()));
        }
        let mut cameras = Vec::new();
        for (i, c) in f.cameras.iter().enumerate() {
            let at = format!("{label}: cameras[{i}] `{}`", c.name);
            if cameras.iter().any(|k: &RigCamera| k.name == c.name) {
                return Err(bad(&at, "a second camera of this name".into()));
            }
            let tasks = c
                .tasks
                .iter()
                .map(|t| {
                    t.parse::<Task>()
                        .map_err(|e| bad(&at, format!("tasks: {e}")))
                })
                .collect::<Result<Vec<_>, _>>()?;
            let calibration = Calibration::from_file(&c.calibration, Path::new(&at))
                .map_err(|e| SimError::Input(e.to_string()))?;
            let k = &calibration.intrinsics;
            let centred = (k.cx - k.width as f64 / 2.0).abs() < 0.5
                && (k.cy - k.height as f64 / 2.0).abs() < 0.5;
            if (k.fx - k.fy).abs() > 1e-6 * k.fy || !centred {
                return Err(bad(
                    &at,
                    format!(
                        "calibration.intrinsics fx {} fy {} cx {} cy {}: the simulator renders square pixels (fx = fy) with the principal point at the centre",
                        k.fx, k.fy, k.cx, k.cy
                    ),
                ));
            }
            if let Some(i) = c.observe_q.iter().position(|q| !q.is_finite()) {
                return Err(bad(&at, format!("observe_q[{i}] is not a number")));
            }
            cameras.push(RigCamera {
                name: c.name.clone(),
                tasks,
                observe_q: c.observe_q,
                calibration,
            });
        }
        Ok(Self { cameras })
    }

    /// Reads a rig file.
    pub fn load(path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::io(path, e))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The committed evaluation-kitchen rig.
    pub fn kitchen() -> Result<Self, SimError> {
        Self::parse(KITCHEN_RIG, KITCHEN_RIG_PATH)
    }

    /// A camera by name.
    pub fn camera(&self, name: &str) -> Result<&RigCamera, SimError> {
        self.cameras.iter().find(|c| c.name == name).ok_or_else(|| {
            let names: Vec<&str> = self.cameras.iter().map(|c| c.name.as_str()).collect();
            SimError::Input(format!("--camera {name}: the rig has {}", names.join(", ")))
        })
    }

    /// The default camera of a task: the first that lists it.
    pub fn for_task(&self, task: Task) -> Result<&RigCamera, SimError> {
        self.cameras
            .iter()
            .find(|c| c.tasks.contains(&task))
            .ok_or_else(|| {
                SimError::Input(format!(
                    "no rig camera lists the task `{}`: give --camera",
                    task.name()
                ))
            })
    }
}

/// MuJoCo cameras look along their -z with y up; OpenCV's along +z with y down.
fn mujoco_from_opencv() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0))
}

impl RigCamera {
    /// The vertical field of view the renderer needs, degrees.
    pub fn fovy_deg(&self) -> f64 {
        let k = &self.calibration.intrinsics;
        2.0 * (k.height as f64 / 2.0 / k.fy).atan().to_degrees()
    }

    /// The image size.
    pub fn size(&self) -> (u32, u32) {
        let k = &self.calibration.intrinsics;
        (k.width, k.height)
    }

    /// World from camera (OpenCV axes), given where the robot's base stands.
    pub fn world_from_camera(&self, world_from_base: &Isometry3<f64>) -> Isometry3<f64> {
        world_from_base * self.calibration.base_from_camera
    }

    /// Points the kitchen's [`RIG_CAMERA`] where this camera is (until the
    /// next reset, which keeps the field of view).
    pub fn place(&self, kitchen: &mut Kitchen) {
        let w = self.world_from_camera(&kitchen.world_from_base());
        let mujoco = Isometry3::from_parts(
            w.translation,
            w.rotation * UnitQuaternion::from_rotation_matrix(&mujoco_from_opencv()),
        );
        kitchen.set_rig(&mujoco, self.fovy_deg());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kitchen_rig_parses_and_covers_every_task() {
        let rig = Rig::kitchen().unwrap();
        for t in Task::ALL {
            let c = rig.for_task(t).unwrap();
            assert!(c.tasks.contains(&t));
        }
        assert!(
            rig.camera("nope")
                .unwrap_err()
                .to_string()
                .contains("the rig has")
        );
    }

    #[test]
    fn bad_rig_files_are_refused_by_field() {
        let good: RigFile = serde_json::from_str(KITCHEN_RIG).unwrap();
        let text = |f: &RigFile| serde_json::to_string(f).unwrap();
        let mut f = good.clone();
        f.cameras[0].tasks.push("dishwasher".into());
        let e = Rig::parse(&text(&f), "cams.json").unwrap_err().to_string();
        assert!(
            e.contains("cams.json") && e.contains("tasks") && e.contains("dishwasher"),
            "{e}"
        );
        let mut f = good.clone();
        f.cameras[0].calibration.intrinsics.cx += 7.0;
        let e = Rig::parse(&text(&f), "cams.json").unwrap_err().to_string();
        assert!(e.contains("principal point"), "{e}");
        let mut f = good.clone();
        f.cameras.push(f.cameras[0].clone());
        let e = Rig::parse(&text(&f), "cams.json").unwrap_err().to_string();
        assert!(e.contains("second camera"), "{e}");
        let e = Rig::parse("{\"version\": 1, \"cameras\": [], \"x\": 1}", "c.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field"), "{e}");
    }
}
