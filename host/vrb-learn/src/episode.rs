//! One episode in the simulated kitchen: reset the scene, look through the
//! task camera, ask a prior for an affordance in the (jittered) task box,
//! choose a plan, execute it on the simulated arm, and record what happened.
//! Every way an episode can fail (no plan, a safe stop, a simulator error)
//! is recorded with its reason; the caller goes on.

use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vrb_model::predict::{Engine, PixelBox};
use vrb_robot::act::{Choice, Chosen, ImageAffordance, Rejected, choose_plan};
use vrb_robot::link::{Guarded, execute};
use vrb_robot::primitive::{PrimitiveConfig, Robot};
use vrb_sim::link::SimLink;
use vrb_sim::observe::{TASK_CAMERA, observe, observe_with_robot, place_task_camera};
use vrb_sim::{Kitchen, Renderer, SceneId, Task};

use crate::change::{ChangeConfig, environment_change};
use crate::prior::{PriorKind, propose};

/// Square side of the task box, pixels (the labels' crops are 150 px).
pub const TASK_BOX: u32 = 150;
/// Image size of the task camera (EPIC-KITCHENS' frames).
pub const TASK_IMAGE: (u32, u32) = (456, 256);
/// Image size of the scene cameras.
pub const SCENE_IMAGE: (u32, u32) = (640, 480);

/// The kitchen, a renderer and the camera the episodes look through.
pub struct SimWorld {
    kitchen: Option<Kitchen>,
    renderer: Renderer,
    camera: String,
    size: (u32, u32),
}

/// What went wrong setting the world up.
#[derive(Debug, thiserror::Error)]
#[error("simulator: {0}")]
pub struct WorldError(pub String);

impl SimWorld {
    /// The kitchen with `camera`: `task` (in front of the task at standing
    /// height, the human videos' viewpoint) or a scene camera (`front`, ...).
    pub fn new(camera: &str) -> Result<Self, WorldError> {
        let kitchen = Kitchen::new().map_err(|e| WorldError(e.to_string()))?;
        let size = if camera == "task" {
            TASK_IMAGE
        } else {
            SCENE_IMAGE
        };
        let renderer =
            Renderer::new(&kitchen, size.0, size.1).map_err(|e| WorldError(e.to_string()))?;
        Ok(Self {
            kitchen: Some(kitchen),
            renderer,
            camera: camera.to_string(),
            size,
        })
    }

    /// The kitchen (between episodes).
    pub fn kitchen(&mut self) -> Option<&mut Kitchen> {
        self.kitchen.as_mut()
    }
}

/// One episode's settings.
#[derive(Clone, Debug)]
pub struct EpisodeSpec {
    /// The task.
    pub task: Task,
    /// The scene variation.
    pub scene: SceneId,
    /// Seed of everything random in the episode (crop jitter, prior, plan choice).
    pub seed: u64,
    /// Jitter the task box (later attempts) or not (the first).
    pub jitter: bool,
    /// A crop box instead of the task box.
    pub crop: Option<PixelBox>,
    /// Spread of the contact sampling around the model's means, as a
    /// fraction of the crop side (0: the means themselves).
    pub contact_sigma: f64,
    /// A camera calibration instead of the simulated camera's own.
    pub calibration: Option<vrb_robot::camera::Calibration>,
}

/// What an episode did.
#[derive(Clone, Debug, Serialize)]
pub struct Episode {
    /// The crop the prior saw.
    pub crop: PixelBox,
    /// The prior's proposal (image pixels).
    pub affordance: ImageAffordance,
    /// Distance to the task's goal before.
    pub distance_before: f64,
    /// And after.
    pub distance_after: f64,
    /// Success by the task's rule.
    pub success: bool,
    /// The plan, when one was found.
    #[serde(skip)]
    pub chosen: Option<Chosen>,
    /// Tries refused while choosing.
    pub rejected: Vec<Rejected>,
    /// Distance from each motion group's target when it finished, metres.
    pub tracking_error_m: Vec<f64>,
    /// Why it failed to run to the end, or what of it was not measured (the
    /// last frame, the environment change), if anything.
    pub failure: Option<String>,
    /// The task's handle in the base frame, metres (the simulator knows).
    pub handle_base_m: Option<[f64; 3]>,
    /// The first image (what the prior saw).
    #[serde(skip)]
    pub first: Option<RgbImage>,
    /// The last image, after the motion (same camera).
    #[serde(skip)]
    pub last: Option<RgbImage>,
    /// Environment change from the first to the last frame with the arm in
    /// view and masked out ([`crate::change`]), when the plan ran.
    pub change: Option<f64>,
}

/// Jitters a box by up to 10 % in size and position, inside the image
/// (the paper feeds random sub-crops of the task crop).
pub fn jitter(b: PixelBox, image: (u32, u32), rng: &mut impl Rng) -> PixelBox {
    let s = (b.w.min(b.h) as f32 * rng.random_range(0.9..1.1)).round() as u32;
    let s = s.clamp(16, image.0.min(image.1));
    let cx = b.x as f32 + b.w as f32 / 2.0 + rng.random_range(-0.1..0.1) * s as f32;
    let cy = b.y as f32 + b.h as f32 / 2.0 + rng.random_range(-0.1..0.1) * s as f32;
    let x = (cx - s as f32 / 2.0)
        .round()
        .clamp(0.0, (image.0 - s) as f32) as u32;
    let y = (cy - s as f32 / 2.0)
        .round()
        .clamp(0.0, (image.1 - s) as f32) as u32;
    PixelBox { x, y, w: s, h: s }
}

/// Where an episode's affordance comes from.
pub enum Source<'a> {
    /// A prior asked on the episode's image.
    Prior {
        /// Which.
        kind: PriorKind,
        /// The model (every prior but random).
        engine: Option<&'a Engine>,
    },
    /// A stored proposal replayed (k-NN re-runs a collected episode).
    Fixed {
        /// Its crop.
        crop: PixelBox,
        /// Its contacts and waypoints, image pixels.
        affordance: ImageAffordance,
    },
}

/// Runs one episode with a prior (see [`run_source`]).
#[allow(clippy::too_many_arguments)]
pub fn run_episode(
    world: &mut SimWorld,
    prior: PriorKind,
    engine: Option<&Engine>,
    spec: &EpisodeSpec,
    cfg: &PrimitiveConfig,
    choice: &Choice,
    execute_plan: bool,
) -> Result<Episode, WorldError> {
    run_source(
        world,
        &Source::Prior {
            kind: prior,
            engine,
        },
        spec,
        cfg,
        choice,
        execute_plan,
    )
}

impl SimWorld {
    /// What the episodes' camera sees with `task` at its goal (the goal image).
    pub fn goal_image(&mut self, task: Task, scene: SceneId) -> Result<RgbImage, WorldError> {
        Ok(self.look(task, scene, true)?.0)
    }

    /// What an episode's camera sees after the reset (`at_goal`: with the
    /// task's joints at their goal, the camera where it stands at the
    /// start), and the task box at the start.
    pub fn look(
        &mut self,
        task: Task,
        scene: SceneId,
        at_goal: bool,
    ) -> Result<(RgbImage, Option<PixelBox>), WorldError> {
        let err = |e: &dyn std::fmt::Display| WorldError(e.to_string());
        // The goal is cropped where the episodes are: around the handle's start.
        let start_box = if at_goal {
            self.look(task, scene, false)?.1
        } else {
            None
        };
        let k = self
            .kitchen
            .as_mut()
            .ok_or_else(|| WorldError("the kitchen was lost".into()))?;
        k.reset(scene);
        k.run_for(0.3);
        // The camera stands where the episodes' does: in front of the
        // handle at the start, not where the goal has moved it.
        let cam = if self.camera == "task" {
            place_task_camera(k, task).map_err(|e| err(&e))?;
            TASK_CAMERA.to_string()
        } else {
            self.camera.clone()
        };
        if at_goal {
            k.set_task_joints(task, task.goal()).map_err(|e| err(&e))?;
            k.run_for(0.3);
        }
        let o = observe(k, &mut self.renderer, &cam, task, TASK_BOX).map_err(|e| err(&e))?;
        let b = o.task_box.map(|[x, y, w, h]| PixelBox { x, y, w, h });
        Ok((o.rgb, if at_goal { start_box } else { b }))
    }

    /// The image size of the episodes' camera.
    pub fn image_size(&self) -> (u32, u32) {
        self.size
    }
}

/// Runs one episode. `execute_plan: false` stops after choosing (dry run).
/// Errors are the world's own (it cannot render or step); an episode that
/// merely fails is an `Ok` with `failure` set.
pub fn run_source(
    world: &mut SimWorld,
    source: &Source,
    spec: &EpisodeSpec,
    cfg: &PrimitiveConfig,
    choice: &Choice,
    execute_plan: bool,
) -> Result<Episode, WorldError> {
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let err = |e: &dyn std::fmt::Display| WorldError(e.to_string());
    let mut kitchen = world
        .kitchen
        .take()
        .ok_or_else(|| WorldError("the kitchen was lost in an earlier episode".into()))?;
    kitchen.reset(spec.scene);
    kitchen.run_for(0.3);
    let cam = if world.camera == "task" {
        place_task_camera(&mut kitchen, spec.task).map_err(|e| err(&e))?;
        TASK_CAMERA.to_string()
    } else {
        world.camera.clone()
    };
    let obs = match observe(&mut kitchen, &mut world.renderer, &cam, spec.task, TASK_BOX) {
        Ok(o) => o,
        Err(e) => {
            world.kitchen = Some(kitchen);
            return Err(err(&e));
        }
    };
    let Some(base) = spec
        .crop
        .or(obs.task_box.map(|[x, y, w, h]| PixelBox { x, y, w, h }))
    else {
        world.kitchen = Some(kitchen);
        return Err(WorldError(format!(
            "the {} handle is not in the {} camera's view: give a crop box",
            spec.task.name(),
            world.camera
        )));
    };
    let crop = match source {
        Source::Fixed { crop, .. } => *crop,
        Source::Prior { .. } if spec.jitter => jitter(base, world.size, &mut rng),
        Source::Prior { .. } => base,
    };
    let distance_before = kitchen.task_distance(spec.task);
    let handle_base_m = kitchen
        .site_position(spec.task.handle_site())
        .ok()
        .map(|p| {
            let b = kitchen.world_from_base().inverse() * p;
            [b.x, b.y, b.z]
        });
    let mut ep = Episode {
        crop,
        affordance: ImageAffordance {
            contacts: vec![],
            waypoints: vec![],
        },
        distance_before,
        distance_after: distance_before,
        success: false,
        chosen: None,
        rejected: vec![],
        tracking_error_m: vec![],
        failure: None,
        handle_base_m,
        first: Some(obs.rgb.clone()),
        last: None,
        change: None,
    };
    let proposal = match source {
        Source::Prior { kind, engine } => {
            propose(*kind, *engine, &obs.rgb, crop, spec.contact_sigma, &mut rng)
        }
        Source::Fixed { affordance, .. } => Ok(affordance.clone()),
    };
    match proposal {
        Ok(a) => ep.affordance = a,
        Err(e) => {
            ep.failure = Some(format!("prior: {e}"));
            world.kitchen = Some(kitchen);
            return Ok(ep);
        }
    }
    // The rotations are offsets from the arm's pose at the start (the
    // kitchen's keyframe faces the appliances), turned toward the contact.
    let q_now: Vec<f64> = kitchen.qpos()[..7].to_vec();
    let mut robot = Robot::panda(kitchen.chain().clone());
    robot.home = q_now.clone();
    let calib = spec.calibration.as_ref().unwrap_or(&obs.calibration);
    let chosen = choose_plan(
        &robot,
        &q_now,
        calib,
        &obs.depth,
        &ep.affordance,
        cfg,
        choice,
        rng.random(),
    );
    let chosen = match chosen {
        Ok(c) => c,
        Err(e) => {
            ep.failure = Some(e.to_string());
            ep.rejected = e.rejected;
            world.kitchen = Some(kitchen);
            return Ok(ep);
        }
    };
    ep.rejected = chosen.rejected.clone();
    if execute_plan {
        // The scene as a camera sees it with the arm, before and after.
        let before = observe_with_robot(&mut kitchen, &mut world.renderer, &cam);
        let mut link = Guarded::new(SimLink::new(kitchen));
        let exec = execute(&mut link, &chosen.plan);
        kitchen = link.into_inner().into_kitchen();
        match exec {
            Ok(x) => ep.tracking_error_m = x.errors_m,
            Err(e) => ep.failure = Some(format!("execution: {e}")),
        }
        ep.distance_after = kitchen.task_distance(spec.task);
        ep.success = kitchen.task_success(spec.task);
        // What the camera sees afterwards (the arm left out, as before).
        // A frame or a change not measured (a render failed after a fault,
        // say) is kept apart from "nothing changed" and its reason recorded.
        match observe(&mut kitchen, &mut world.renderer, &cam, spec.task, TASK_BOX) {
            Ok(o) => ep.last = Some(o.rgb),
            Err(e) => {
                ep.failure
                    .get_or_insert_with(|| format!("last frame not rendered: {e}"));
            }
        }
        let after = observe_with_robot(&mut kitchen, &mut world.renderer, &cam);
        let change = match (before, after) {
            (Ok(b), Ok(a)) => environment_change(
                &b.rgb,
                &a.rgb,
                &b.robot_mask,
                &a.robot_mask,
                &ChangeConfig::default(),
            )
            .map_err(|e| e.to_string()),
            (Err(e), _) | (_, Err(e)) => Err(e.to_string()),
        };
        match change {
            Ok(c) => ep.change = Some(c),
            Err(e) => {
                ep.failure
                    .get_or_insert_with(|| format!("environment change not measured: {e}"));
            }
        }
    }
    ep.chosen = Some(chosen);
    world.kitchen = Some(kitchen);
    Ok(ep)
}
