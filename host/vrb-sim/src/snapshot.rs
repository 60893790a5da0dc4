//! One rendered view of the kitchen for a task (`vrb-host sim render`): the
//! scene reset, the arm at a rig camera's observation posture, optionally
//! the task at its goal, and the images, the camera's calibration and the
//! detector stand-in's object box, with a report (`Serialize` + `Display`).

use std::fmt;
use std::path::Path;

use serde::Serialize;

use crate::{Kitchen, Layers, Renderer, Rendering, SceneId, SimError, Task, Visual};

/// What to render.
#[derive(Clone, Debug)]
#[allow(missing_docs)]
pub struct SnapshotSpec {
    /// The task whose state and object box are reported.
    pub task: Task,
    pub scene: SceneId,
    /// A rig camera (`fixtures/kitchen/cameras.json`: its pose, size and
    /// the arm's observation posture) or a scene camera of the model.
    pub camera: String,
    /// Image size for a scene camera (a rig camera has its own).
    pub size: (u32, u32),
    /// The task's joints at their goal.
    pub goal: bool,
    /// Simulated seconds before the image (0 ..= 600).
    pub settle_s: f64,
    /// The shipped visual settings instead of the fast ones.
    pub full_quality: bool,
    /// Draw the robot.
    pub robot: bool,
    /// Render depth.
    pub depth: bool,
    /// Render the robot mask.
    pub mask: bool,
}

/// The rendered view and the kitchen it was taken in.
pub struct Snapshot {
    /// The kitchen after the render.
    pub kitchen: Kitchen,
    /// The images and the camera.
    pub frame: Rendering,
    /// The task object's box `[x, y, w, h]` in pixels, if in view.
    pub object_box: Option<[u32; 4]>,
}

/// Renders `spec`.
pub fn take(spec: &SnapshotSpec) -> Result<Snapshot, SimError> {
    if !(0.0..=600.0).contains(&spec.settle_s) {
        let s = spec.settle_s;
        return Err(SimError::Input(format!("--settle {s}: must be 0..=600 s")));
    }
    let mut k = Kitchen::new()?;
    if spec.full_quality {
        k.set_visual(Visual::Full);
    }
    let rig = crate::rig::Rig::kitchen()?;
    let rig_cam = rig.cameras.iter().find(|c| c.name == spec.camera);
    if let Some(c) = rig_cam {
        c.place(&mut k);
    }
    k.reset(spec.scene);
    let (cam_name, (width, height)) = match rig_cam {
        Some(c) => {
            k.set_arm(&c.observe_q);
            (crate::rig::RIG_CAMERA, c.size())
        }
        None => (spec.camera.as_str(), spec.size),
    };
    if spec.goal {
        k.set_task_joints(spec.task, spec.task.goal())?;
    }
    k.run_for(spec.settle_s);
    let mut r = Renderer::new(&k, width, height)?;
    let layers = Layers {
        depth: spec.depth,
        robot_mask: spec.mask,
        robot: spec.robot,
        ..Layers::RGB
    };
    let frame = r.render(&mut k, cam_name, layers)?;
    let object_box = crate::detect::object_box(&k, &frame.camera, spec.task)?
        .map(|b| b.map(|v| v.round() as u32))
        .map(|[x0, y0, x1, y1]| [x0, y0, x1 - x0, y1 - y0]);
    Ok(Snapshot {
        kitchen: k,
        frame,
        object_box,
    })
}

impl Snapshot {
    /// Writes the RGB image to `rgb`, and depth (16-bit mm), the robot mask
    /// and the calibration JSON where paths are given; returns the image
    /// files written.
    pub fn save(
        &self,
        rgb: &Path,
        depth: Option<&Path>,
        mask: Option<&Path>,
        calib: Option<&Path>,
    ) -> Result<Vec<String>, SimError> {
        let f = &self.frame;
        if let Some(path) = calib {
            let c = f
                .camera
                .calibration(&self.kitchen.world_from_base())
                .to_file();
            let text = serde_json::to_string_pretty(&c)
                .map_err(|e| SimError::Input(format!("{}: {e}", path.display())))?;
            vrb_durable::write_atomic(path, text.as_bytes())
                .map_err(|source| SimError::io(path, source))?;
        }
        crate::images::save_rgb(rgb, f)?;
        let mut files = vec![rgb.display().to_string()];
        if let Some(p) = depth {
            crate::images::save_depth_mm(p, f)?;
            files.push(p.display().to_string());
        }
        if let Some(p) = mask {
            crate::images::save_mask(p, f)?;
            files.push(p.display().to_string());
        }
        Ok(files)
    }

    /// The report of this view taken for `spec`, its images in `files`.
    pub fn report(&self, spec: &SnapshotSpec, files: Vec<String>) -> SnapshotReport {
        let (k, f) = (&self.kitchen, &self.frame);
        let c = &f.camera;
        let t = c.world_from_camera.translation.vector;
        let q = c.world_from_camera.rotation.into_inner();
        let i = &c.intrinsics;
        SnapshotReport {
            task: spec.task.name(),
            scene: format!("{:?}", spec.scene),
            task_distance: k.task_distance(spec.task),
            task_success: k.task_success(spec.task),
            camera: spec.camera.clone(),
            image_size: [f.width, f.height],
            intrinsics: IntrinsicsReport {
                fx: i.fx,
                fy: i.fy,
                cx: i.cx,
                cy: i.cy,
            },
            world_from_camera_opencv: PoseReport {
                position: [t.x, t.y, t.z],
                quaternion_wxyz: [q.w, q.i, q.j, q.k],
            },
            robot_pixels: f
                .robot_mask
                .as_ref()
                .map(|m| m.iter().filter(|b| **b).count()),
            object_box: self.object_box,
            files,
        }
    }
}

/// `sim render`'s report.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)]
pub struct SnapshotReport {
    pub task: &'static str,
    /// The scene, as `SceneId` prints.
    pub scene: String,
    /// The task's distance to its goal.
    pub task_distance: f64,
    /// Whether it is below the success distance.
    pub task_success: bool,
    /// The camera's name.
    pub camera: String,
    /// `[width, height]` in pixels.
    pub image_size: [u32; 2],
    /// Pinhole intrinsics in pixels.
    pub intrinsics: IntrinsicsReport,
    /// The camera's pose in the world (OpenCV axes).
    pub world_from_camera_opencv: PoseReport,
    /// Pixels showing the robot, with the mask rendered.
    pub robot_pixels: Option<usize>,
    /// The task object's box `[x, y, w, h]`.
    pub object_box: Option<[u32; 4]>,
    /// The image files written.
    pub files: Vec<String>,
}

/// Focal lengths and principal point, pixels.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct IntrinsicsReport {
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

/// A position (m) and a unit quaternion `w, x, y, z`.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PoseReport {
    /// Metres.
    pub position: [f64; 3],
    /// Unit quaternion.
    pub quaternion_wxyz: [f64; 4],
}

impl fmt::Display for SnapshotReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [w, h] = self.image_size;
        writeln!(
            f,
            "{} ({w}x{h}, camera {}, scene {})",
            self.files.join(", "),
            self.camera,
            self.scene
        )?;
        let done = if self.task_success {
            "done"
        } else {
            "not done"
        };
        writeln!(
            f,
            "  task {}: distance to goal {:.3} (success below {}): {done}",
            self.task,
            self.task_distance,
            crate::tasks::SUCCESS_DISTANCE
        )?;
        let i = &self.intrinsics;
        writeln!(
            f,
            "  intrinsics fx {:.1} fy {:.1} cx {:.1} cy {:.1}",
            i.fx, i.fy, i.cx, i.cy
        )?;
        if let Some(n) = self.robot_pixels {
            writeln!(f, "  robot pixels {n}")?;
        }
        Ok(())
    }
}
