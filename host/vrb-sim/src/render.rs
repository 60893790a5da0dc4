//! Offscreen rendering (EGL; Mesa's llvmpipe on a CPU): RGB, depth in metres
//! and a robot mask from a named camera, with the camera's intrinsics and pose.

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

use crate::SimError;
use crate::camera::{CameraInfo, Intrinsics};
use crate::kitchen::{Kitchen, group, object_id};

/// What to render beside RGB, and what to show.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layers {
    /// Depth in metres along the optical axis.
    pub depth: bool,
    /// Which pixels show the robot (one more render).
    pub robot_mask: bool,
    /// Which pixels show the synthetic hand (not the forearm; one more render).
    pub hand_mask: bool,
    /// Draw the robot (off for the human videos: the robot is out of the scene).
    pub robot: bool,
    /// Draw the synthetic hand and forearm.
    pub hand: bool,
}

impl Layers {
    /// RGB only, robot drawn, hand drawn.
    pub const RGB: Layers = Layers {
        depth: false,
        robot_mask: false,
        hand_mask: false,
        robot: true,
        hand: true,
    };
    /// RGB and depth.
    pub const RGBD: Layers = Layers {
        depth: true,
        ..Layers::RGB
    };
    /// RGB, depth and the robot mask.
    pub const ALL: Layers = Layers {
        depth: true,
        robot_mask: true,
        ..Layers::RGB
    };
}

/// One rendered view.
#[derive(Clone, Debug)]
pub struct Rendering {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Row-major RGB, top row first.
    pub rgb: Vec<u8>,
    /// Row-major depth in metres, if asked.
    pub depth: Option<Vec<f32>>,
    /// Row-major: true where the robot is the visible surface, if asked.
    pub robot_mask: Option<Vec<bool>>,
    /// Row-major: true where the hand (not the forearm) is the visible surface, if asked.
    pub hand_mask: Option<Vec<bool>>,
    /// The camera at this size.
    pub camera: CameraInfo,
}

impl Rendering {
    /// Depth at a pixel (metres), if depth was rendered and the pixel is inside.
    pub fn depth_at(&self, u: u32, v: u32) -> Option<f32> {
        if u >= self.width || v >= self.height {
            return None;
        }
        self.depth
            .as_ref()
            .map(|d| d[(v * self.width + u) as usize])
    }
}

/// An offscreen renderer of one size for one kitchen model.
pub struct Renderer {
    inner: MjRenderer,
    width: u32,
    height: u32,
}

fn render_err(e: RendererError) -> SimError {
    SimError::Render(format!(
        "{e} ({e:?}); offscreen rendering needs EGL (Debian: libegl1 libegl-mesa0 libgl1-mesa-dri, installed by `make setup`)"
    ))
}

impl Renderer {
    /// A renderer for `width` x `height` images (start-up: about a second on a CPU).
    pub fn new(kitchen: &Kitchen, width: u32, height: u32) -> Result<Self, SimError> {
        Self::for_model(kitchen.data().model(), width, height)
    }

    /// A renderer for any MuJoCo model (a human-video scene, say).
    pub fn for_model(model: &MjModel, width: u32, height: u32) -> Result<Self, SimError> {
        if width == 0 || height == 0 || width > 2560 || height > 1920 {
            return Err(SimError::Input(format!(
                "image size {width}x{height}: each side must be 1..=2560 x 1..=1920 (the scene's offscreen buffer)"
            )));
        }
        let inner = MjRenderer::builder()
            .width(width)
            .height(height)
            .rgb(true)
            .depth(true)
            .build(model)
            .map_err(render_err)?;
        Ok(Self {
            inner,
            width,
            height,
        })
    }

    /// The intrinsics and pose of a named camera at this renderer's size.
    pub fn camera_info(&self, kitchen: &Kitchen, camera: &str) -> Result<CameraInfo, SimError> {
        camera_info(kitchen, camera, self.width, self.height)
    }

    fn draw(
        &mut self,
        data: &mut MjData<Box<MjModel>>,
        cam: usize,
        robot: bool,
        hand: bool,
        arm: bool,
    ) -> Result<(), SimError> {
        self.inner.set_camera(MjvCamera::new_fixed(cam));
        let opts = self.inner.opts_mut();
        opts.geomgroup = [0; 6];
        opts.geomgroup[group::SCENE] = 1;
        opts.geomgroup[group::ROBOT] = robot as u8;
        opts.geomgroup[group::HAND] = hand as u8;
        opts.geomgroup[group::ARM] = arm as u8;
        self.inner.sync_data(data).map_err(render_err)?;
        self.inner.render().map_err(render_err)
    }

    /// Pixels where `depth` is nearer (by 1 mm) than a render drawing only
    /// what `robot` and `hand` say: the part left out is the visible surface there.
    fn nearer_than_without(
        &mut self,
        data: &mut MjData<Box<MjModel>>,
        cam: usize,
        depth: &[f32],
        robot: bool,
        hand: bool,
        arm: bool,
    ) -> Result<Vec<bool>, SimError> {
        self.draw(data, cam, robot, hand, arm)?;
        let without = self
            .inner
            .depth_flat()
            .ok_or_else(|| SimError::Render("no depth buffer".into()))?;
        Ok(depth
            .iter()
            .zip(without)
            .map(|(a, b)| *a < *b - 1e-3)
            .collect())
    }

    /// Renders a named camera of the kitchen.
    pub fn render(
        &mut self,
        kitchen: &mut Kitchen,
        camera: &str,
        layers: Layers,
    ) -> Result<Rendering, SimError> {
        self.render_data(kitchen.data_mut(), camera, layers)
    }

    /// Renders a named camera of any model's data.
    pub fn render_data(
        &mut self,
        data: &mut MjData<Box<MjModel>>,
        camera: &str,
        layers: Layers,
    ) -> Result<Rendering, SimError> {
        let cam = object_id(data.model(), MjtObjBase::mjOBJ_CAMERA, camera)?;
        let info = data_camera_info(data, camera, self.width, self.height)?;
        self.draw(data, cam, layers.robot, layers.hand, layers.hand)?;
        let rgb = self
            .inner
            .rgb_flat()
            .ok_or_else(|| SimError::Render("no RGB buffer".into()))?
            .to_vec();
        let depth = self
            .inner
            .depth_flat()
            .ok_or_else(|| SimError::Render("no depth buffer".into()))?
            .to_vec();
        let robot_mask = match (layers.robot_mask, layers.robot) {
            (false, _) => None,
            (true, false) => Some(vec![false; depth.len()]),
            (true, true) => Some(self.nearer_than_without(
                data,
                cam,
                &depth,
                false,
                layers.hand,
                layers.hand,
            )?),
        };
        let hand_mask = match (layers.hand_mask, layers.hand) {
            (false, _) => None,
            (true, false) => Some(vec![false; depth.len()]),
            (true, true) => {
                Some(self.nearer_than_without(data, cam, &depth, layers.robot, false, true)?)
            }
        };
        let depth = layers.depth.then_some(depth);
        Ok(Rendering {
            width: self.width,
            height: self.height,
            rgb,
            depth,
            robot_mask,
            hand_mask,
            camera: info,
        })
    }
}

/// The intrinsics and pose of a named camera for a given image size.
pub fn camera_info(
    kitchen: &Kitchen,
    camera: &str,
    width: u32,
    height: u32,
) -> Result<CameraInfo, SimError> {
    data_camera_info(kitchen.data(), camera, width, height)
}

/// The intrinsics and pose of a named camera of any model's data.
pub fn data_camera_info(
    d: &MjData<Box<MjModel>>,
    camera: &str,
    width: u32,
    height: u32,
) -> Result<CameraInfo, SimError> {
    let id = object_id(d.model(), MjtObjBase::mjOBJ_CAMERA, camera)?;
    let k = Intrinsics::from_fovy(width, height, d.model().cam_fovy()[id]);
    Ok(CameraInfo::from_mujoco(
        k,
        d.cam_xpos()[id],
        d.cam_xmat()[id],
    ))
}
