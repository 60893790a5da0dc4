//! What a robot's camera gives the affordance pipeline in the simulator: an
//! RGB image and a depth image as a D415-like sensor reads them
//! ([`crate::sensor`]), the camera's calibration from the rig file (what
//! the robot knows, not the simulator's pose), and the object detector's
//! stand-in box around the task's whole object ([`crate::detect`]).
//!
//! The robot is drawn: the caller moves the arm to the camera's
//! observation posture ([`crate::rig::RigCamera::observe_q`]) first, as a
//! real set-up does; nothing is hidden from the render.

use image::RgbImage;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use vrb_robot::camera::{Calibration, DepthImage};

use crate::SimError;
use crate::detect::{DetectorNoise, object_box};
use crate::kitchen::Kitchen;
use crate::render::{Layers, Renderer, Rendering};
use crate::rig::{RIG_CAMERA, RigCamera};
use crate::sensor::SensorNoise;
use crate::tasks::Task;

/// How one capture is taken.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Capture {
    /// Sensor noise (none: the perfect render, for figures and tests).
    pub noise: Option<SensorNoise>,
    /// The detector stand-in's error model.
    pub detector: DetectorNoise,
    /// Seed of the sensor noise and the detection.
    pub seed: u64,
}

impl Capture {
    /// A D415-like capture with the default detector, seeded.
    pub fn real(seed: u64) -> Self {
        Self {
            noise: Some(SensorNoise::D415),
            detector: DetectorNoise::DEFAULT,
            seed,
        }
    }
}

/// One observation.
pub struct Observation {
    /// The RGB image.
    pub rgb: RgbImage,
    /// Depth, metres (0: no reading).
    pub depth: DepthImage,
    /// The camera's calibration (base frame), from the rig file.
    pub calibration: Calibration,
    /// The detector's `[x, y, w, h]` box of the task's object, when it is in view.
    pub object_box: Option<[u32; 4]>,
    /// Row-major, true where the robot is the visible surface (the
    /// simulator's segmentation; paradigm B masks the arm with it).
    pub robot_mask: Vec<bool>,
}

fn frame_rgb(f: &Rendering) -> Result<RgbImage, SimError> {
    RgbImage::from_raw(f.width, f.height, f.rgb.clone())
        .ok_or_else(|| SimError::Render("frame size does not match its pixels".into()))
}

/// Renders the rig camera `cam` (placed beforehand with
/// [`RigCamera::place`]) with the arm drawn, as the sensor reads it.
pub fn observe(
    kitchen: &mut Kitchen,
    renderer: &mut Renderer,
    cam: &RigCamera,
    task: Task,
    capture: &Capture,
) -> Result<Observation, SimError> {
    let layers = Layers {
        depth: true,
        robot_mask: true,
        hand_mask: false,
        robot: true,
        hand: false,
    };
    let f = renderer.render(kitchen, RIG_CAMERA, layers)?;
    if (f.width, f.height) != cam.size() {
        return Err(SimError::Input(format!(
            "camera `{}` is {}x{} but the renderer is {}x{}",
            cam.name,
            cam.size().0,
            cam.size().1,
            f.width,
            f.height
        )));
    }
    let mut rgb = frame_rgb(&f)?;
    let mut metres = f.depth.clone().unwrap_or_default();
    if let Some(n) = &capture.noise {
        n.apply(
            &mut rgb,
            &mut metres,
            cam.calibration.intrinsics.fy,
            capture.seed,
        );
    }
    let mut rng = ChaCha8Rng::seed_from_u64(capture.seed ^ 0xde7e_c700);
    let object_box = object_box(kitchen, &f.camera, task)?
        .map(|b| capture.detector.detect(b, f.width, f.height, &mut rng));
    Ok(Observation {
        rgb,
        depth: DepthImage {
            width: f.width,
            height: f.height,
            metres,
        },
        calibration: cam.calibration,
        object_box,
        robot_mask: f.robot_mask.unwrap_or_default(),
    })
}

/// Simulator truth about a task's handle in the rig camera (placed
/// beforehand): for scoring affordances, never shown to a policy.
#[derive(Clone, Debug)]
pub struct HandleTruth {
    /// The handle site's pixel, when in front of the camera.
    pub site_px: Option<[f64; 2]>,
    /// Row-major: true where the visible surface lies within `radius_m` of
    /// the handle site (the handle and the part of the door around it).
    pub region: Vec<bool>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
}

/// Renders the rig camera noise-free and marks the handle's region.
pub fn handle_truth(
    kitchen: &mut Kitchen,
    renderer: &mut Renderer,
    task: Task,
    radius_m: f64,
) -> Result<HandleTruth, SimError> {
    let f = renderer.render(kitchen, RIG_CAMERA, Layers::RGBD)?;
    let site = kitchen.site_position(task.handle_site())?;
    let depth = f.depth.as_deref().unwrap_or_default();
    let mut region = vec![false; (f.width * f.height) as usize];
    for (i, z) in depth.iter().enumerate() {
        if *z <= 0.0 || !z.is_finite() {
            continue;
        }
        let (u, v) = (
            (i as u32 % f.width) as f64 + 0.5,
            (i as u32 / f.width) as f64 + 0.5,
        );
        region[i] = (f.camera.lift(u, v, *z as f64) - site).norm() <= radius_m;
    }
    Ok(HandleTruth {
        site_px: f.camera.project(&site).map(|(u, v, _)| [u, v]),
        region,
        width: f.width,
        height: f.height,
    })
}
