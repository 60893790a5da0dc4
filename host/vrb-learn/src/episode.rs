//! One episode in the simulated kitchen, as a robot would run it: reset the
//! scene (a new trial: objects a few millimetres apart, the light slightly
//! changed), the arm at the camera's observation posture, capture an RGB-D
//! image with sensor noise from a fixed rig camera, crop the detector's
//! object box (squared, then a random sub-crop), ask a prior, move the arm
//! home, choose a plan with the rig's calibration and the noisy depth,
//! execute it on the simulated arm, move the arm back and look again.
//! Simulator truth scores the episode (the task's joints) and draws the
//! robot mask for the environment change; the policy never reads it.
//! Every way an episode can fail (no plan, a safe stop, a simulator error)
//! is recorded with its reason; the caller goes on.

use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vrb_model::predict::{Engine, PixelBox};
use vrb_robot::act::{Choice, Chosen, ImageAffordance, Rejected, choose_plan};
use vrb_robot::link::{Guarded, execute_with};
use vrb_robot::primitive::{PrimitiveConfig, Robot};
use vrb_sim::link::SimLink;
use vrb_sim::observe::{Capture, HandleTruth, Observation, handle_truth, observe};
use vrb_sim::rig::{Rig, RigCamera};
use vrb_sim::{Kitchen, Renderer, SceneId, Task};

use crate::change::{ChangeConfig, environment_change};
use crate::crop::{CropRule, detector_crop, sub_crop};
use crate::prior::{PriorKind, Travel, propose};

/// Simulated seconds an arm move between postures may take.
const MOVE_S: f64 = 6.0;

/// The kitchen, the camera rig, a renderer per image size, and which
/// camera the episodes look through.
pub struct SimWorld {
    kitchen: Option<Kitchen>,
    renderers: Vec<((u32, u32), Renderer)>,
    rig: Rig,
    camera: Option<String>,
    crop: CropRule,
}

/// What went wrong setting the world up.
#[derive(Debug, thiserror::Error)]
#[error("simulator: {0}")]
pub struct WorldError(pub String);

fn werr(e: impl std::fmt::Display) -> WorldError {
    WorldError(e.to_string())
}

impl SimWorld {
    /// The kitchen with the committed rig; `camera`: a rig camera's name, or
    /// `None` for each task's default camera.
    pub fn new(camera: Option<&str>) -> Result<Self, WorldError> {
        Self::with_rig(Rig::kitchen().map_err(werr)?, camera)
    }

    /// The kitchen with another rig.
    pub fn with_rig(rig: Rig, camera: Option<&str>) -> Result<Self, WorldError> {
        if let Some(c) = camera {
            rig.camera(c).map_err(werr)?;
        }
        Ok(Self {
            kitchen: Some(Kitchen::new().map_err(werr)?),
            renderers: Vec::new(),
            rig,
            camera: camera.map(str::to_string),
            crop: CropRule::default(),
        })
    }

    /// How the detector's box becomes the model's crop in this world's views.
    pub fn set_crop_rule(&mut self, rule: CropRule) {
        self.crop = rule;
    }

    /// The kitchen (between episodes).
    pub fn kitchen(&mut self) -> Option<&mut Kitchen> {
        self.kitchen.as_mut()
    }

    /// The rig camera a task's episodes look through.
    pub fn camera_for(&self, task: Task) -> Result<RigCamera, WorldError> {
        match &self.camera {
            Some(c) => self.rig.camera(c).cloned().map_err(werr),
            None => self.rig.for_task(task).cloned().map_err(werr),
        }
    }

    /// The image size of a task's camera.
    pub fn image_size(&self, task: Task) -> Result<(u32, u32), WorldError> {
        Ok(self.camera_for(task)?.size())
    }

    fn renderer(&mut self, k: &Kitchen, size: (u32, u32)) -> Result<&mut Renderer, WorldError> {
        let i = match self.renderers.iter().position(|(s, _)| *s == size) {
            Some(i) => i,
            None => {
                let r = Renderer::new(k, size.0, size.1).map_err(werr)?;
                self.renderers.push((size, r));
                self.renderers.len() - 1
            }
        };
        Ok(&mut self.renderers[i].1)
    }

    /// Resets `k` for trial `seed` of `scene`, the arm at `cam`'s observation
    /// posture (a reset puts it there, as the robot waits there between
    /// trials), and captures the view.
    fn capture(
        &mut self,
        k: &mut Kitchen,
        cam: &RigCamera,
        task: Task,
        scene: SceneId,
        seed: u64,
        at_goal: bool,
    ) -> Result<Observation, WorldError> {
        cam.place(k);
        k.reset_trial(scene, Some(seed));
        k.set_arm(&cam.observe_q);
        if at_goal {
            k.set_task_joints(task, task.goal()).map_err(werr)?;
        }
        k.run_for(0.3);
        self.look(k, cam, task, seed)
    }

    fn look(
        &mut self,
        k: &mut Kitchen,
        cam: &RigCamera,
        task: Task,
        seed: u64,
    ) -> Result<Observation, WorldError> {
        let r = self.renderer(k, cam.size())?;
        observe(k, r, cam, task, &Capture::real(seed)).map_err(werr)
    }

    /// [`SimWorld::view`] of trial `seed` and the simulator's truth about
    /// the handle in that view (for scoring affordances only).
    pub fn scored_view(
        &mut self,
        task: Task,
        scene: SceneId,
        seed: u64,
        radius_m: f64,
    ) -> Result<(RgbImage, Option<PixelBox>, HandleTruth), WorldError> {
        let cam = self.camera_for(task)?;
        let (o, t) = self.with_kitchen(|w, k| {
            let o = w.capture(k, &cam, task, scene, seed, false)?;
            let r = w.renderer(k, cam.size())?;
            let t = handle_truth(k, r, task, radius_m).map_err(werr)?;
            Ok((o, t))
        })?;
        let crop = o.object_box.map(|b| detector_crop(self.crop, b, &o));
        Ok((o.rgb, crop, t))
    }

    /// What the episodes' camera sees after a reset (a capture of trial
    /// `seed`; `at_goal`: with the task's joints at their goal) and the
    /// detector's squared crop.
    pub fn view(
        &mut self,
        task: Task,
        scene: SceneId,
        seed: u64,
        at_goal: bool,
    ) -> Result<(RgbImage, Option<PixelBox>), WorldError> {
        let (o, crop) = self.observe_view(task, scene, seed, at_goal)?;
        Ok((o.rgb, crop))
    }

    /// [`SimWorld::view`] with the whole observation (depth, calibration).
    pub fn observe_view(
        &mut self,
        task: Task,
        scene: SceneId,
        seed: u64,
        at_goal: bool,
    ) -> Result<(Observation, Option<PixelBox>), WorldError> {
        let cam = self.camera_for(task)?;
        let o = self.with_kitchen(|w, k| w.capture(k, &cam, task, scene, seed, at_goal))?;
        let crop = o.object_box.map(|b| detector_crop(self.crop, b, &o));
        Ok((o, crop))
    }

    /// `f` with the kitchen lent out of the world (the renderers and the
    /// rig stay borrowable beside it); the kitchen is put back either way.
    fn with_kitchen<T>(
        &mut self,
        f: impl FnOnce(&mut Self, &mut Kitchen) -> Result<T, WorldError>,
    ) -> Result<T, WorldError> {
        let mut k = self
            .kitchen
            .take()
            .ok_or_else(|| WorldError("the kitchen was lost in an earlier episode".into()))?;
        let r = f(self, &mut k);
        self.kitchen = Some(k);
        r
    }

    /// The goal image alone.
    pub fn goal_image(&mut self, task: Task, scene: SceneId) -> Result<RgbImage, WorldError> {
        Ok(self.view(task, scene, GOAL_SEED, true)?.0)
    }
}

/// The capture seed of goal images.
pub const GOAL_SEED: u64 = 0x60a1;

/// One episode's settings.
#[derive(Clone, Debug)]
#[allow(missing_docs)]
pub struct EpisodeSpec {
    pub task: Task,
    /// The scene variation.
    pub scene: SceneId,
    /// Seed of the trial: the scene's small perturbations, sensor noise,
    /// the detection, the sub-crop, the prior's sampling, the plan's choice.
    pub seed: u64,
    /// Take a random sub-crop of the detector's box (else the squared box).
    pub jitter: bool,
    /// A crop box instead of the detector's.
    pub crop: Option<PixelBox>,
    /// Spread of the contact sampling around the model's means, as a
    /// fraction of the crop side (0: the means themselves).
    pub contact_sigma: f64,
    /// A camera calibration instead of the rig's.
    pub calibration: Option<vrb_robot::camera::Calibration>,
}

impl EpisodeSpec {
    /// A trial as collections and re-runs make them: the detector's box
    /// with a random sub-crop, the rig's calibration, contacts sampled with
    /// `contact_sigma` (0 for a stored action re-run).
    pub fn trial(task: Task, scene: SceneId, seed: u64, contact_sigma: f64) -> Self {
        EpisodeSpec {
            task,
            scene,
            seed,
            jitter: true,
            crop: None,
            contact_sigma,
            calibration: None,
        }
    }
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
    /// Whether the task already counted as a success when the arm reached
    /// the contact, before the fingers closed: the approach alone did it,
    /// not the trajectory (truth, scoring only; none when no grasp ran).
    pub success_at_grasp: Option<bool>,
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
    /// The task's handle in the base frame, metres (simulator truth, for
    /// diagnostics only: the policy never reads it).
    pub handle_base_m: Option<[f64; 3]>,
    /// The first image (what the prior saw).
    #[serde(skip)]
    pub first: Option<RgbImage>,
    /// The last image, after the motion, the arm back at its observation posture.
    #[serde(skip)]
    pub last: Option<RgbImage>,
    /// Environment change from the first to the last frame, the arm masked
    /// out ([`crate::change`]), when the plan ran.
    pub change: Option<f64>,
    /// The rig camera the episode looked through.
    pub camera: String,
    /// How far and which way the task's handle site moves in the image
    /// from this trial's state to the task's goal, pixels (simulator truth,
    /// for scoring only: the policy never reads it).
    pub goal_motion_px: Option<[f64; 2]>,
}

/// Where an episode's affordance comes from.
#[allow(missing_docs)]
pub enum Source<'a> {
    /// A prior asked on the episode's image.
    Prior {
        /// Which.
        kind: PriorKind,
        /// The model (every prior but random).
        engine: Option<&'a Engine>,
        /// The model's trajectories' length (none: as predicted).
        travel: Option<Travel>,
    },
    /// A stored action executed in a new trial (k-NN re-runs a collected
    /// episode, behaviour cloning and elite samples, the RL action space).
    Fixed {
        /// The crop it was proposed in (recorded; the model is not asked).
        crop: PixelBox,
        /// Its contacts and waypoints, pixels of the fixed rig camera.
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
            travel: None,
        },
        spec,
        cfg,
        choice,
        execute_plan,
    )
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
    let cam = world.camera_for(spec.task)?;
    world.with_kitchen(|world, kitchen| {
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
        let obs = world.capture(kitchen, &cam, spec.task, spec.scene, spec.seed, false)?;
        // A stored action runs where it was stored: the rig camera is fixed,
        // so its pixels are the same place, and this trial's depth lifts them.
        let crop = match source {
            Source::Prior { .. } => trial_crop(spec, world.crop, &obs, &mut rng),
            Source::Fixed { crop, .. } => Some(*crop),
        };
        let Some(crop) = crop else {
            return Err(WorldError(format!(
                "the {} is not in the `{}` camera's view: give a crop box",
                spec.task.name(),
                cam.name
            )));
        };
        let mut ep = Episode::begun(kitchen, spec.task, crop, &obs, &cam.name);
        ep.goal_motion_px = goal_motion_px(kitchen, spec.task, &obs.calibration);
        let proposal = match source {
            Source::Prior {
                kind,
                engine,
                travel,
            } => {
                let fx = obs.calibration.intrinsics.fx;
                let len = travel.map(|t| t.pixels_in(crop, &obs.depth, fx));
                let sigma = spec.contact_sigma;
                propose(*kind, *engine, &obs.rgb, crop, sigma, len, &mut rng)
            }
            Source::Fixed { affordance, .. } => Ok(affordance.clone()),
        };
        match proposal {
            Ok(a) => ep.affordance = a,
            Err(e) => {
                ep.failure = Some(format!("prior: {e}"));
                return Ok(ep);
            }
        }
        let calib = spec.calibration.as_ref().unwrap_or(&obs.calibration);
        let plan = plan_from_home(
            kitchen,
            calib,
            &obs,
            &ep.affordance,
            (cfg, choice),
            &mut rng,
        );
        let chosen = match plan {
            Ok(c) => c,
            Err((why, rejected)) => {
                ep.failure = Some(why);
                ep.rejected = rejected;
                return Ok(ep);
            }
        };
        ep.rejected = chosen.rejected.clone();
        if execute_plan {
            run_plan(world, kitchen, &cam, spec, &chosen, &obs, &mut ep)?;
        }
        ep.chosen = Some(chosen);
        Ok(ep)
    })
}

/// The crop of this trial: the given one, or the detector's box squared
/// and (with `jitter`) sub-cropped.
fn trial_crop(
    spec: &EpisodeSpec,
    rule: CropRule,
    obs: &Observation,
    rng: &mut impl Rng,
) -> Option<PixelBox> {
    let base = spec
        .crop
        .or(obs.object_box.map(|b| detector_crop(rule, b, obs)))?;
    Some(if spec.jitter {
        sub_crop(base, rng)
    } else {
        base
    })
}

impl Episode {
    /// An episode observed but not yet acted on: the crop, the task's
    /// distance to its goal, the first frame.
    fn begun(
        kitchen: &Kitchen,
        task: Task,
        crop: PixelBox,
        obs: &Observation,
        camera: &str,
    ) -> Self {
        let distance_before = kitchen.task_distance(task);
        // Diagnostics only: never read by the policy.
        let handle_base_m = kitchen.site_position(task.handle_site()).ok().map(|p| {
            let b = kitchen.world_from_base().inverse() * p;
            [b.x, b.y, b.z]
        });
        Episode {
            crop,
            affordance: ImageAffordance {
                contacts: vec![],
                waypoints: vec![],
            },
            distance_before,
            distance_after: distance_before,
            success: false,
            success_at_grasp: None,
            chosen: None,
            rejected: vec![],
            tracking_error_m: vec![],
            failure: None,
            handle_base_m,
            first: Some(obs.rgb.clone()),
            last: None,
            change: None,
            camera: camera.to_string(),
            goal_motion_px: None,
        }
    }

    /// Cosine between the proposed trajectory's image motion (first to
    /// last waypoint) and [`Episode::goal_motion_px`]: whether the prior
    /// points where the handle has to go. None without either motion.
    pub fn toward_goal(&self) -> Option<f64> {
        let g = self.goal_motion_px?;
        let (w0, w1) = (
            self.affordance.waypoints.first()?,
            self.affordance.waypoints.last()?,
        );
        cosine([w1.u - w0.u, w1.v - w0.v], g)
    }
}

fn cosine(a: [f64; 2], b: [f64; 2]) -> Option<f64> {
    let n = a[0].hypot(a[1]) * b[0].hypot(b[1]);
    (n > 1e-9).then(|| (a[0] * b[0] + a[1] * b[1]) / n)
}

/// The image motion of `task`'s handle site from now to the task's goal
/// through the calibrated camera (truth, for scoring).
fn goal_motion_px(
    kitchen: &mut Kitchen,
    task: Task,
    calib: &vrb_robot::camera::Calibration,
) -> Option<[f64; 2]> {
    let site = task.handle_site();
    let now = kitchen.site_position(site).ok()?;
    let goal = kitchen
        .site_with_task_joints(task, task.goal(), site)
        .ok()?;
    let camera_from_world = (kitchen.world_from_base() * calib.base_from_camera).inverse();
    let px = |p| {
        calib
            .intrinsics
            .project(&(camera_from_world * p))
            .map(|(px, _)| px)
    };
    let (a, b) = (px(now)?, px(goal)?);
    Some([b.u - a.u, b.v - a.v])
}

/// Moves the arm from the observation posture to home (the rotations are
/// offsets from it: the kitchen's keyframe faces the appliances) and
/// chooses a plan from there; on failure, why and the refused tries.
fn plan_from_home(
    kitchen: &mut Kitchen,
    calib: &vrb_robot::camera::Calibration,
    obs: &Observation,
    affordance: &ImageAffordance,
    (cfg, choice): (&PrimitiveConfig, &Choice),
    rng: &mut ChaCha8Rng,
) -> Result<Chosen, (String, Vec<Rejected>)> {
    let home = kitchen.home_q();
    if let Err(e) = kitchen.move_arm(&home, MOVE_S) {
        return Err((format!("moving home: {e}"), vec![]));
    }
    let q_now: Vec<f64> = kitchen.qpos()[..7].to_vec();
    let mut robot = Robot::panda(kitchen.chain().clone());
    robot.home = home.to_vec();
    let seed = rng.random();
    choose_plan(
        &robot, &q_now, calib, &obs.depth, affordance, cfg, choice, seed,
    )
    .map_err(|e| (e.to_string(), e.rejected))
}

/// Executes `chosen`, scores it, moves the arm back to the observation
/// posture and looks again.
fn run_plan(
    world: &mut SimWorld,
    kitchen: &mut Kitchen,
    cam: &RigCamera,
    spec: &EpisodeSpec,
    chosen: &Chosen,
    first: &Observation,
    ep: &mut Episode,
) -> Result<(), WorldError> {
    let mut at_grasp = None;
    let exec = execute_with(
        &mut Guarded::new(SimLink::new(&mut *kitchen)),
        &chosen.plan,
        &mut |l| at_grasp = Some(l.kitchen().task_success(spec.task)),
    );
    ep.success_at_grasp = at_grasp;
    match exec {
        Ok(x) => ep.tracking_error_m = x.errors_m,
        Err(e) => ep.failure = Some(format!("execution: {e}")),
    }
    ep.distance_after = kitchen.task_distance(spec.task);
    ep.success = kitchen.task_success(spec.task);
    // The arm goes back out of the view for the last image (a safe-stopped
    // arm is restarted first, as an operator would).
    if kitchen.mode() == vrb_core::control::Mode::SafeStop {
        let c = kitchen.controller_mut();
        c.reset_estop();
        let _ = c.start(); // cannot fail once the e-stop is released
    }
    if let Err(e) = kitchen.move_arm(&cam.observe_q, MOVE_S) {
        ep.failure
            .get_or_insert_with(|| format!("moving back to observe: {e}"));
    }
    let last = world.look(kitchen, cam, spec.task, spec.seed ^ 0x1a57);
    match last {
        Ok(o) => {
            let change = environment_change(
                &first.rgb,
                &o.rgb,
                &first.robot_mask,
                &o.robot_mask,
                &ChangeConfig::default(),
            );
            match change {
                Ok(c) => ep.change = Some(c),
                Err(e) => {
                    ep.failure
                        .get_or_insert_with(|| format!("environment change not measured: {e}"));
                }
            }
            ep.last = Some(o.rgb);
        }
        Err(e) => {
            ep.failure
                .get_or_insert_with(|| format!("last frame not rendered: {e}"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::cosine;

    #[test]
    fn the_cosine_of_image_motions_is_signed_and_undefined_at_rest() {
        assert_eq!(cosine([3.0, 0.0], [7.0, 0.0]), Some(1.0));
        assert_eq!(cosine([0.0, -2.0], [0.0, 5.0]), Some(-1.0));
        assert!(cosine([1.0, 1.0], [1.0, -1.0]).unwrap().abs() < 1e-12);
        assert_eq!(cosine([0.0, 0.0], [1.0, 0.0]), None);
        assert_eq!(cosine([1.0, 0.0], [0.0, 0.0]), None);
    }
}
