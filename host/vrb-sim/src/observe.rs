//! What a robot's camera gives the affordance pipeline in the simulator: an
//! RGB image, a depth image in metres, the camera's calibration in the
//! robot base frame, and a task box around the object's handle.
//!
//! The image is taken with the arm out of the picture, as a real set-up
//! takes it from an observation pose, so that neither the model nor the
//! depth sees the gripper in front of the handle. The task box stands in for
//! the object detector the paper crops with: a square of `box_side` pixels
//! centred on the projected handle site, shifted to lie inside the image.

use image::RgbImage;
use vrb_robot::camera::{Calibration, DepthImage};

use crate::SimError;
use crate::kitchen::Kitchen;
use crate::render::{Layers, Renderer};
use crate::tasks::Task;

/// One observation.
pub struct Observation {
    /// The RGB image.
    pub rgb: RgbImage,
    /// Depth, metres.
    pub depth: DepthImage,
    /// The camera's calibration (base frame).
    pub calibration: Calibration,
    /// `[x, y, w, h]` around the task's handle, when it projects into the image.
    pub task_box: Option<[u32; 4]>,
}

/// The camera name that [`place_task_camera`] moves.
pub const TASK_CAMERA: &str = "ego";

/// Puts the head camera where a person would stand to use the task's
/// handle ([`crate::human::nominal_view`]): a static RGB-D camera at
/// standing height in front of the task, the viewpoint of the human videos
/// the model learnt from. Returns its world pose.
pub fn place_task_camera(kitchen: &mut Kitchen, task: Task) -> Result<(), SimError> {
    let handle = kitchen.site_position(task.handle_site())?;
    let (eye, look) = crate::human::nominal_view(&handle);
    kitchen.set_head(&crate::human::look_at(&eye, &look));
    kitchen.hide_hand();
    kitchen.forward();
    Ok(())
}

/// Renders `camera` without the arm and describes it.
pub fn observe(
    kitchen: &mut Kitchen,
    renderer: &mut Renderer,
    camera: &str,
    task: Task,
    box_side: u32,
) -> Result<Observation, SimError> {
    let layers = Layers {
        depth: true,
        robot_mask: false,
        hand_mask: false,
        robot: false,
        hand: false,
    };
    let f = renderer.render(kitchen, camera, layers)?;
    let (w, h) = (f.width, f.height);
    let rgb = RgbImage::from_raw(w, h, f.rgb)
        .ok_or_else(|| SimError::Render("frame size does not match its pixels".into()))?;
    let depth = DepthImage {
        width: w,
        height: h,
        metres: f.depth.unwrap_or_default(),
    };
    let task_box = task_box(kitchen, &f.camera, task, box_side)?;
    Ok(Observation {
        rgb,
        depth,
        calibration: f.camera.calibration(&kitchen.world_from_base()),
        task_box,
    })
}

/// What a camera sees with the arm in the picture: the RGB image and which
/// pixels show the robot (the simulator's segmentation; a real set-up draws
/// the arm from its URDF pose), for measuring how the scene changed.
pub struct RobotView {
    /// The RGB image, arm drawn.
    pub rgb: RgbImage,
    /// Row-major, true where the robot is the visible surface.
    pub robot_mask: Vec<bool>,
}

/// Renders `camera` with the arm and its mask.
pub fn observe_with_robot(
    kitchen: &mut Kitchen,
    renderer: &mut Renderer,
    camera: &str,
) -> Result<RobotView, SimError> {
    let layers = Layers {
        depth: false,
        robot_mask: true,
        hand_mask: false,
        robot: true,
        hand: false,
    };
    let f = renderer.render(kitchen, camera, layers)?;
    let rgb = RgbImage::from_raw(f.width, f.height, f.rgb)
        .ok_or_else(|| SimError::Render("frame size does not match its pixels".into()))?;
    let robot_mask = f
        .robot_mask
        .ok_or_else(|| SimError::Render("no robot mask rendered".into()))?;
    Ok(RobotView { rgb, robot_mask })
}

/// A `box_side` square (clamped to the image) centred on the task's handle
/// as `camera` sees it, `[x, y, w, h]`; `None` when the handle is out of view.
pub fn task_box(
    kitchen: &Kitchen,
    camera: &crate::camera::CameraInfo,
    task: Task,
    box_side: u32,
) -> Result<Option<[u32; 4]>, SimError> {
    let handle = kitchen.site_position(task.handle_site())?;
    let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
    Ok(camera.project(&handle).and_then(|(u, v, _)| {
        let s = box_side.min(w).min(h);
        if !camera.in_image(u, v) {
            return None;
        }
        let x = (u - s as f64 / 2.0).round().clamp(0.0, (w - s) as f64) as u32;
        let y = (v - s as f64 / 2.0).round().clamp(0.0, (h - s) as f64) as u32;
        Some([x, y, s, s])
    }))
}
