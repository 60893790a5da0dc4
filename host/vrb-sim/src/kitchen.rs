//! The Franka Kitchen: MuJoCo model and state, the torque-driven Panda under
//! vrb-core's controller (the firmware's code), task state, and the mocap hand
//! and head of the human videos.

use std::path::Path;

use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use vrb_core::control::{ArmState, Config, Controller, Mode, Output};
use vrb_core::kin::{self, Chain, JointKind, JointSpec, JointVec, Limits};

use crate::SimError;
use crate::assets::{self, ARM_TORQUE_LIMITS};
use crate::tasks::Task;
use crate::variation::{MOVABLE_BODIES, Perturbation, SceneId, VARIED_CAMERAS, Variation};

/// Control (and physics) period: the controller runs at 1 kHz.
pub const TIMESTEP: f64 = 1e-3;

/// The Panda's joint speed limits, rad/s (Franka's datasheet).
pub const ARM_SPEED_LIMITS: [f32; 7] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];

/// Controller cycles on the braked arm before physics runs (the torque rate
/// limit of 1 Nm per cycle needs ~90 cycles to reach the 87 Nm range).
pub const BRAKE_CYCLES: u32 = 100;

/// Passive viscous damping of the arm's joints, Nm s/rad.
pub const ARM_JOINT_DAMPING: f64 = 0.5;

/// Geom groups after loading: what a render shows or hides.
pub mod group {
    /// The robot (arm, hand, fingers, pedestal).
    pub const ROBOT: usize = 0;
    /// The kitchen.
    pub const SCENE: usize = 1;
    /// The synthetic human hand (palm, fingers, thumb).
    pub const HAND: usize = 5;
    /// The synthetic forearm (drawn with the hand, not part of the hand mask).
    pub const ARM: usize = 2;
}

/// Gripper opening, metres per finger (0 closed, 0.04 open).
pub const GRIPPER_OPEN: f64 = 0.04;
/// How far inside its limits each arm joint starts after a reset, rad.
pub const KEYFRAME_MARGIN: f64 = 0.05;

type Data = MjData<Box<MjModel>>;

/// Ids resolved once from names.
#[derive(Clone, Debug)]
struct Ids {
    link0: usize,
    robot_root: usize,
    hand_mocap: usize,
    forearm_mocap: usize,
    head_mocap: usize,
    rig_mocap: usize,
    rig_camera: usize,
    kettle_qpos: usize,
    movable: [usize; 3],
    cameras: [usize; 3],
    /// The robot's visual meshes (~134k triangles) and collision hulls (~2.4k).
    robot_visual: Vec<usize>,
    robot_collision: Vec<usize>,
}

fn body_id(m: &MjModel, name: &str) -> Result<usize, SimError> {
    m.name_to_id(MjtObjBase::mjOBJ_BODY, name)
        .ok_or_else(|| SimError::Model(format!("no body `{name}` in the kitchen model")))
}

fn mocap_id(m: &MjModel, name: &str) -> Result<usize, SimError> {
    let b = body_id(m, name)?;
    usize::try_from(m.body_mocapid()[b])
        .map_err(|_| SimError::Model(format!("body `{name}` is not a mocap body")))
}

/// The id of a named object of the model.
pub fn object_id(m: &MjModel, ty: MjtObjBase, name: &str) -> Result<usize, SimError> {
    m.name_to_id(ty, name)
        .ok_or_else(|| SimError::Model(format!("no {ty:?} `{name}` in the kitchen model")))
}

fn quat(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// The arm as vrb-core's chain, read from the compiled model: each link's
/// pose in its parent, the joint axes, ranges and the datasheet's speed and
/// torque limits; the tool is the model's `end_effector` site.
fn arm_chain(m: &MjModel) -> Result<Chain, SimError> {
    let mut specs = [JointSpec::REVOLUTE_Z; 7];
    for (i, spec) in specs.iter_mut().enumerate() {
        let b = body_id(m, &format!("panda0_link{}", i + 1))?;
        let j = object_id(
            m,
            MjtObjBase::mjOBJ_JOINT,
            &format!("robot:panda0_joint{}", i + 1),
        )?;
        if m.jnt_pos()[j].iter().any(|x| x.abs() > 1e-9) {
            return Err(SimError::Model(format!(
                "joint {} is not at its body's origin",
                i + 1
            )));
        }
        let (r, p, y) = quat(m.body_quat()[b]).euler_angles();
        let range = m.jnt_range()[j];
        *spec = JointSpec {
            kind: JointKind::Revolute,
            axis: m.jnt_axis()[j].map(|v| v as f32),
            xyz: m.body_pos()[b].map(|v| v as f32),
            rpy: [r as f32, p as f32, y as f32],
            limits: Limits {
                lower: range[0] as f32,
                upper: range[1] as f32,
                velocity: ARM_SPEED_LIMITS[i],
                effort: ARM_TORQUE_LIMITS[i] as f32,
            },
        };
    }
    let site = object_id(m, MjtObjBase::mjOBJ_SITE, "end_effector")?;
    let (r, p, y) = quat(m.site_quat()[site]).euler_angles();
    Chain::new(
        &specs,
        m.site_pos()[site].map(|v| v as f32),
        [r as f32, p as f32, y as f32],
    )
    .map_err(|e| SimError::Model(format!("the arm's chain: {e:?}")))
}

/// The kitchen with its robot.
pub struct Kitchen {
    pristine: MjModel,
    data: Data,
    ids: Ids,
    chain: Chain,
    controller: Controller,
    world_from_base: Isometry3<f64>,
    stamp: u32,
    gripper: f64,
    variation: Variation,
    visual: Visual,
    last: Option<Output>,
    rig: Option<(Isometry3<f64>, f64)>,
    trial: Option<u64>,
    home: [f64; 7],
}

impl Ids {
    /// The ids the kitchen uses, with the visible geoms sorted into three
    /// groups (robot, hand, kitchen) in `m`.
    fn find(m: &mut MjModel) -> Result<Self, SimError> {
        let link0 = body_id(m, "panda0_link0")?;
        let mut ids = Ids {
            link0,
            robot_root: m.body_rootid()[link0] as usize,
            hand_mocap: mocap_id(m, "vrb_hand")?,
            forearm_mocap: mocap_id(m, "vrb_forearm")?,
            head_mocap: mocap_id(m, "vrb_head")?,
            rig_mocap: mocap_id(m, "vrb_rig")?,
            rig_camera: object_id(m, MjtObjBase::mjOBJ_CAMERA, crate::rig::RIG_CAMERA)?,
            kettle_qpos: {
                let j = object_id(m, MjtObjBase::mjOBJ_JOINT, "kettle")?;
                m.jnt_qposadr()[j] as usize
            },
            movable: [
                body_id(m, MOVABLE_BODIES[0])?,
                body_id(m, MOVABLE_BODIES[1])?,
                body_id(m, MOVABLE_BODIES[2])?,
            ],
            cameras: [
                object_id(m, MjtObjBase::mjOBJ_CAMERA, VARIED_CAMERAS[0])?,
                object_id(m, MjtObjBase::mjOBJ_CAMERA, VARIED_CAMERAS[1])?,
                object_id(m, MjtObjBase::mjOBJ_CAMERA, VARIED_CAMERAS[2])?,
            ],
            robot_visual: Vec::new(),
            robot_collision: Vec::new(),
        };
        let hand = body_id(m, "vrb_hand")?;
        let forearm = body_id(m, "vrb_forearm")?;
        let nbody = m.ffi().nbody as usize;
        let roots: Vec<usize> = m.body_rootid().iter().map(|&r| r as usize).collect();
        let bodies: Vec<usize> = m.geom_bodyid().iter().map(|&b| b as usize).collect();
        for (g, grp) in m.geom_group_mut().iter_mut().enumerate() {
            let b = bodies[g];
            let robot = b < nbody && roots[b] == ids.robot_root;
            if *grp > 2 {
                if robot && *grp == 3 {
                    ids.robot_collision.push(g);
                }
                continue;
            }
            if robot {
                ids.robot_visual.push(g);
            }
            *grp = if robot {
                group::ROBOT
            } else if b == hand {
                group::HAND
            } else if b == forearm {
                group::ARM
            } else {
                group::SCENE
            } as i32;
        }
        Ok(ids)
    }
}

impl Kitchen {
    /// Loads the kitchen from the assets `make setup` installed.
    pub fn new() -> Result<Self, SimError> {
        Self::load(&assets::assets_dir())
    }

    /// Loads the kitchen from an assets folder (the extracted `kitchen_franka`).
    pub fn load(dir: &Path) -> Result<Self, SimError> {
        let xml = assets::scene_xml(dir)?;
        let mut m = MjModel::from_xml_string(&xml).map_err(|e| {
            SimError::Model(format!("{}: {e}", dir.join(assets::SCENE_FILE).display()))
        })?;
        m.opt_mut().timestep = TIMESTEP;
        // The kitchen damps the arm's joints (100 / 10 Nm s/rad) to steady its
        // position servos; under torque control the controller damps, and the
        // joints keep only a real Panda's order of viscous friction.
        for d in &mut m.dof_damping_mut()[..7] {
            *d = ARM_JOINT_DAMPING;
        }
        let ids = Ids::find(&mut m)?;
        let chain = arm_chain(&m)?;
        let data = MjData::new(Box::new(m.clone()));
        let controller = Controller::new(chain.clone(), Config::panda());
        let mut k = Self {
            pristine: m,
            data,
            ids,
            chain,
            controller,
            world_from_base: Isometry3::identity(),
            stamp: 0,
            gripper: GRIPPER_OPEN,
            variation: Variation::none(),
            visual: Visual::Fast,
            last: None,
            rig: None,
            trial: None,
            home: [0.0; 7],
        };
        k.reset(SceneId::Default);
        Ok(k)
    }

    /// Starts an episode in a scene: a fresh copy of the model with the
    /// scene's variation, the initial keyframe, the robot holding still.
    pub fn reset(&mut self, scene: SceneId) {
        self.reset_trial(scene, None);
    }

    /// [`Kitchen::reset`] for one trial: with a seed, the scene's objects
    /// move by a few millimetres and its light changes slightly
    /// ([`Perturbation`]), so that repeating a stored action is a new trial
    /// rather than a replay of a deterministic simulation.
    pub fn reset_trial(&mut self, scene: SceneId, trial: Option<u64>) {
        let mut v = Variation::of(scene);
        if let Some(seed) = trial {
            Perturbation::of(seed).apply(&mut v);
        }
        let mut m = self.pristine.clone();
        apply_variation(&mut m, &self.ids, &v);
        if let Some((_, f)) = self.rig {
            m.cam_fovy_mut()[self.ids.rig_camera] = f;
        }
        if self.visual == Visual::Fast {
            apply_fast_visual(&mut m, &self.ids.robot_visual, &self.ids.robot_collision);
        }
        self.data = MjData::new(Box::new(m));
        // The keyframe exists in every shipped version of the scene.
        let _ = self.data.reset_keyframe(0);
        // The keyframe puts joint 2 3 mrad from its limit; a torque-controlled
        // arm overshoots that much on its first move and trips the limit
        // fault, so the start is moved inside every limit by a margin.
        for (i, l) in self.chain.limits().iter().enumerate().take(7) {
            let (lo, hi) = (
                l.lower as f64 + KEYFRAME_MARGIN,
                l.upper as f64 - KEYFRAME_MARGIN,
            );
            if lo < hi {
                self.data.qpos_mut()[i] = self.data.qpos()[i].clamp(lo, hi);
            }
        }
        self.home.copy_from_slice(&self.data.qpos()[..7]);
        let k = self.ids.kettle_qpos;
        self.data.qpos_mut()[k] += v.kettle_shift[0];
        self.data.qpos_mut()[k + 1] += v.kettle_shift[1];
        self.hide_hand();
        if let Some((pose, _)) = self.rig {
            set_mocap(&mut self.data, self.ids.rig_mocap, &pose);
        }
        self.data.forward();
        let xp = self.data.xpos()[self.ids.link0];
        let xq = self.data.xquat()[self.ids.link0];
        self.world_from_base =
            Isometry3::from_parts(Translation3::new(xp[0], xp[1], xp[2]), quat(xq));
        let mut cfg = Config::panda();
        // In-process link: no messages to lose, so no watchdog.
        cfg.watchdog_cycles = 0;
        // The simulated arm's contacts (a wrist knocked free of a handle)
        // spin its light wrist joints past their rating for a few ms, which
        // a geared arm does not do: the speed fault here trips at twice it.
        cfg.velocity_limit = 2.0;
        // The planner checks joint targets against the limits of the model
        // the controller runs on (the kitchen's ranges differ from the
        // datasheet's, e.g. joint 6 may go negative here).
        for (i, l) in self.chain.limits().iter().enumerate() {
            cfg.joint_bounds.lower[i] = l.lower;
            cfg.joint_bounds.upper[i] = l.upper;
        }
        self.controller = Controller::new(self.chain.clone(), cfg);
        self.restart_controller();
        self.stamp = 0;
        self.gripper = GRIPPER_OPEN;
        self.variation = v;
        self.trial = trial;
        self.last = None;
        self.release_brakes();
    }

    /// Like a Panda's brakes, which open only once the control loop runs:
    /// the controller runs on the held arm until its torque (rate-limited
    /// from zero) carries the arm's weight, then physics takes over.
    fn release_brakes(&mut self) {
        self.data.forward();
        for _ in 0..BRAKE_CYCLES {
            self.stamp = self.stamp.wrapping_add(1);
            let out = self.controller.step(&self.arm_state());
            self.last = Some(out);
        }
        if let Some(out) = self.last {
            for i in 0..7 {
                self.data.ctrl_mut()[i] = out.tau[i] as f64;
            }
        }
    }

    /// Render quality for later resets (and this one: resets now).
    pub fn set_visual(&mut self, v: Visual) {
        self.visual = v;
        self.reset_trial(self.variation.scene, self.trial);
    }

    /// Places the rig camera (world pose in MuJoCo's camera axes) with its
    /// vertical field of view; it stays through resets. A changed field of
    /// view rebuilds the model (a reset), so set it before an episode's reset.
    pub fn set_rig(&mut self, pose: &Isometry3<f64>, fovy_deg: f64) {
        let refit = self.rig.is_none_or(|(_, f)| f != fovy_deg);
        self.rig = Some((*pose, fovy_deg));
        if refit {
            self.reset_trial(self.variation.scene, self.trial);
        } else {
            set_mocap(&mut self.data, self.ids.rig_mocap, pose);
        }
    }

    /// The scene's variation.
    pub fn variation(&self) -> &Variation {
        &self.variation
    }

    /// The controller (queue waypoints, set gains, stop, e-stop).
    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.controller
    }

    /// The controller, read-only (its state and counters).
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The arm's kinematic chain (base frame = `panda0_link0`).
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// World (MuJoCo) from the robot's base frame.
    pub fn world_from_base(&self) -> Isometry3<f64> {
        self.world_from_base
    }

    /// The arm's measured state as the controller sees it: q, dq, and
    /// MuJoCo's bias forces (gravity + Coriolis) as the term to compensate.
    pub fn arm_state(&self) -> ArmState {
        let mut s = ArmState {
            q: JointVec::zeros(),
            dq: JointVec::zeros(),
            coriolis: JointVec::zeros(),
            stamp: self.stamp,
        };
        for i in 0..7 {
            s.q[i] = self.data.qpos()[i] as f32;
            s.dq[i] = self.data.qvel()[i] as f32;
            s.coriolis[i] = self.data.qfrc_bias()[i] as f32;
        }
        s
    }

    /// One 1 ms cycle: forward dynamics up to the controls, the controller's
    /// law on the measured state, torques to the motors, integration.
    pub fn step(&mut self) -> Output {
        let s = self.begin_cycle();
        let out = self.controller.step(&s);
        self.end_cycle(out.tau.as_slice());
        self.last = Some(out);
        out
    }

    /// The first half of a cycle driven by an outside controller (hardware
    /// in the loop): forward dynamics up to the controls, and the measured
    /// state with a fresh stamp.
    pub fn begin_cycle(&mut self) -> ArmState {
        self.data.step1();
        self.stamp = self.stamp.wrapping_add(1);
        self.arm_state()
    }

    /// The second half: `tau` (7 arm torques, Nm; non-finite ones count as 0)
    /// to the motors, the gripper servo, integration.
    pub fn end_cycle(&mut self, tau: &[f32]) {
        let ctrl = self.data.ctrl_mut();
        for (c, t) in ctrl.iter_mut().zip(tau.iter()).take(7) {
            *c = if t.is_finite() { *t as f64 } else { 0.0 };
        }
        ctrl[7] = self.gripper;
        ctrl[8] = self.gripper;
        self.data.step2();
    }

    /// Steps for `seconds` of simulated time; the last cycle's output.
    pub fn run_for(&mut self, seconds: f64) -> Option<Output> {
        let n = (seconds / TIMESTEP).round().max(0.0) as u64;
        let mut last = self.last;
        for _ in 0..n {
            last = Some(self.step());
        }
        last
    }

    /// Physics only, no controller: torques stay as they were (benchmarks).
    pub fn physics_step(&mut self) {
        self.data.step();
    }

    /// Commands the gripper: per-finger opening in metres (0 closed, 0.04 open).
    pub fn set_gripper(&mut self, opening: f64) {
        self.gripper = opening.clamp(0.0, GRIPPER_OPEN);
    }

    /// Measured per-finger opening, metres.
    pub fn gripper_opening(&self) -> f64 {
        0.5 * (self.data.qpos()[7] + self.data.qpos()[8])
    }

    /// The controller's mode after the last cycle.
    pub fn mode(&self) -> Mode {
        self.controller.mode()
    }

    /// The whole qpos vector (30 entries of the shipped scene).
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// Overwrites a task's joints (scripted states, tests) and recomputes kinematics.
    pub fn set_task_joints(&mut self, task: Task, values: &[f64]) -> Result<(), SimError> {
        let r = task.qpos_range();
        if values.len() != r.len() {
            return Err(SimError::Input(format!(
                "task {task}: {} joint values given, {} expected",
                values.len(),
                r.len()
            )));
        }
        self.data.qpos_mut()[r.clone()].copy_from_slice(values);
        for v in &mut self.data.qvel_mut()[task_dofs(task)] {
            *v = 0.0;
        }
        self.data.forward();
        Ok(())
    }

    /// Sets the arm's joints directly (teleport; the controller is restarted to hold them).
    pub fn set_arm(&mut self, q: &[f64; 7]) {
        self.data.qpos_mut()[..7].copy_from_slice(q);
        for v in &mut self.data.qvel_mut()[..7] {
            *v = 0.0;
        }
        self.data.forward();
        self.restart_controller();
        self.release_brakes();
    }

    /// The simulator's own reset of the arm (between episodes, not a
    /// command): any e-stop released, then started (which cannot then fail).
    fn restart_controller(&mut self) {
        self.controller.reset_estop();
        let _ = self.controller.start();
    }

    /// The arm's posture after a reset (the kitchen's keyframe, inside the limits).
    pub fn home_q(&self) -> [f64; 7] {
        self.home
    }

    /// Moves the arm to `q` with a joint waypoint under the controller
    /// (real motion: the arm may touch things on the way) and waits until it
    /// settles, at most `timeout_s` of simulated time.
    pub fn move_arm(&mut self, q: &[f64; 7], timeout_s: f64) -> Result<(), SimError> {
        let mut target = JointVec::zeros();
        for (t, v) in target.iter_mut().zip(q) {
            *t = *v as f32;
        }
        self.controller
            .push(vrb_core::traj::Waypoint::Joint {
                q: target,
                min_duration: 0.5,
            })
            .map_err(|e| SimError::Input(format!("arm move refused: {e:?}")))?;
        let steps = (timeout_s / TIMESTEP).ceil() as u64;
        let mut drained_at = None;
        for n in 0..steps {
            self.step();
            if self.controller.mode() == Mode::SafeStop {
                return Err(SimError::Input(format!(
                    "the arm safe-stopped moving to {q:?} (faults {:#x})",
                    self.controller.faults().0
                )));
            }
            // As the links wait: the compliant arm lags the reference; once
            // it ends, settle until slow or for at most the links' settle time.
            if self.controller.queue_depth() == 0 {
                let since = *drained_at.get_or_insert(n);
                let slow = self.arm_state().dq.iter().take(7).all(|v| v.abs() < 0.02);
                if slow || (n - since) as f64 * TIMESTEP >= 1.5 {
                    return Ok(());
                }
            }
        }
        let s = self.arm_state();
        let err =
            s.q.iter()
                .zip(q)
                .map(|(a, b)| (*a as f64 - b).abs())
                .fold(0.0, f64::max);
        Err(SimError::Input(format!(
            "the arm did not settle at {q:?} within {timeout_s} s (queue {}, largest joint error {err:.3} rad, mode {:?})",
            self.controller.queue_depth(),
            self.controller.mode()
        )))
    }

    /// L2 distance of a task's joints to its goal.
    pub fn task_distance(&self, task: Task) -> f64 {
        task.distance(self.data.qpos())
    }

    /// Whether a task is done.
    pub fn task_success(&self, task: Task) -> bool {
        task.success(self.data.qpos())
    }

    /// World position of a named site.
    pub fn site_position(&self, name: &str) -> Result<Point3<f64>, SimError> {
        let id = object_id(self.data.model(), MjtObjBase::mjOBJ_SITE, name)?;
        let p = self.data.site_xpos()[id];
        Ok(Point3::new(p[0], p[1], p[2]))
    }

    /// World position of site `site` were the task's joints at `values`;
    /// the state is put back as it was (scoring: where a task's goal puts
    /// its handle).
    pub fn site_with_task_joints(
        &mut self,
        task: Task,
        values: &[f64],
        site: &str,
    ) -> Result<Point3<f64>, SimError> {
        let (r, dofs) = (task.qpos_range(), task_dofs(task));
        let q = self.data.qpos()[r.clone()].to_vec();
        let v = self.data.qvel()[dofs.clone()].to_vec();
        let at = self
            .set_task_joints(task, values)
            .and_then(|()| self.site_position(site));
        self.data.qpos_mut()[r].copy_from_slice(&q);
        self.data.qvel_mut()[dofs].copy_from_slice(&v);
        self.data.forward();
        at
    }

    /// World pose of a named body.
    pub fn body_pose(&self, name: &str) -> Result<Isometry3<f64>, SimError> {
        let id = body_id(self.data.model(), name)?;
        let p = self.data.xpos()[id];
        Ok(Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            quat(self.data.xquat()[id]),
        ))
    }

    /// The tool pose (the `end_effector` site) in the world, from MuJoCo.
    pub fn tool_world(&self) -> Isometry3<f64> {
        let id = object_id(self.data.model(), MjtObjBase::mjOBJ_SITE, "end_effector")
            .expect("the chain was built from this site");
        let p = self.data.site_xpos()[id];
        let r = nalgebra::Matrix3::from_row_slice(&self.data.site_xmat()[id]);
        Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix(&r)),
        )
    }

    /// Places the mocap hand (world pose of its contact frame) and recomputes kinematics.
    pub fn set_hand(&mut self, pose: &Isometry3<f64>) {
        set_mocap(&mut self.data, self.ids.hand_mocap, pose);
    }

    /// Places the forearm: origin at the wrist, its z axis toward the elbow.
    pub fn set_forearm(&mut self, pose: &Isometry3<f64>) {
        set_mocap(&mut self.data, self.ids.forearm_mocap, pose);
    }

    /// Moves the hand and forearm far away, out of every view.
    pub fn hide_hand(&mut self) {
        let away = Isometry3::translation(0.0, -6.0, -3.0);
        set_mocap(&mut self.data, self.ids.hand_mocap, &away);
        set_mocap(&mut self.data, self.ids.forearm_mocap, &away);
    }

    /// Places the head (the `ego` camera's body; the camera looks along its -z).
    pub fn set_head(&mut self, pose: &Isometry3<f64>) {
        set_mocap(&mut self.data, self.ids.head_mocap, pose);
    }

    /// Recomputes positions after direct state edits.
    pub fn forward(&mut self) {
        self.data.forward();
    }

    /// MuJoCo's state (for renderers and advanced use).
    pub fn data_mut(&mut self) -> &mut MjData<Box<MjModel>> {
        &mut self.data
    }

    /// MuJoCo's state.
    pub fn data(&self) -> &MjData<Box<MjModel>> {
        &self.data
    }

    /// The measured tool pose in the base frame by vrb-core's kinematics.
    pub fn tool_base(&self) -> kin::Pose {
        self.chain.fk(&self.arm_state().q).tool
    }

    /// A world point in the robot's base frame.
    pub fn to_base(&self, p: &Point3<f64>) -> Point3<f64> {
        self.world_from_base.inverse_transform_point(p)
    }

    /// A base-frame direction in the world.
    pub fn dir_to_world(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.world_from_base.rotation * v
    }
}

fn task_dofs(task: Task) -> std::ops::Range<usize> {
    // One dof per qpos entry, except the kettle's free joint (7 qpos, 6 dof).
    match task {
        Task::Kettle => 22..28,
        t => {
            let r = t.qpos_range();
            r.start - 1..r.end - 1
        }
    }
}

fn set_mocap(data: &mut Data, id: usize, pose: &Isometry3<f64>) {
    let t = pose.translation.vector;
    let q = pose.rotation.into_inner();
    data.mocap_pos_mut()[id] = [t.x, t.y, t.z];
    data.mocap_quat_mut()[id] = [q.w, q.i, q.j, q.k];
    data.forward();
}

fn apply_variation(m: &mut MjModel, ids: &Ids, v: &Variation) {
    for (b, s) in ids.movable.iter().zip(&v.body_shift) {
        let p = &mut m.body_pos_mut()[*b];
        p[0] += s[0];
        p[1] += s[1];
    }
    let tints = v.material_tint.len().max(1);
    let scales = v.texture_scale.len().max(1);
    for (i, rgba) in m.mat_rgba_mut().iter_mut().enumerate() {
        let t = v.material_tint.get(i % tints).copied().unwrap_or([1.0; 3]);
        for c in 0..3 {
            rgba[c] = (rgba[c] * t[c]).clamp(0.0, 1.0);
        }
    }
    for (i, rep) in m.mat_texrepeat_mut().iter_mut().enumerate() {
        let s = v.texture_scale.get(i % scales).copied().unwrap_or(1.0);
        rep[0] *= s;
        rep[1] *= s;
    }
    for d in m.light_diffuse_mut() {
        for c in d.iter_mut() {
            *c = (*c * v.light_gain).clamp(0.0, 1.0);
        }
    }
    for d in m.light_dir_mut() {
        let n = Vector3::new(
            d[0] + v.light_dir_shift[0],
            d[1] + v.light_dir_shift[1],
            d[2] + v.light_dir_shift[2],
        );
        if let Some(n) = n.try_normalize(1e-9) {
            *d = [n.x, n.y, n.z];
        }
    }
    m.vis_mut().headlight.ambient = [v.ambient; 3];
    for ((c, s), t) in ids.cameras.iter().zip(&v.camera_shift).zip(&v.camera_tilt) {
        let p = &mut m.cam_pos_mut()[*c];
        for k in 0..3 {
            p[k] += s[k];
        }
        let q = &mut m.cam_quat_mut()[*c];
        let r = UnitQuaternion::from_scaled_axis(Vector3::from(*t)) * quat(*q);
        let r = r.into_inner();
        *q = [r.w, r.i, r.j, r.k];
    }
}

/// Visual quality of the renders.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Visual {
    /// No shadows, reflections or multisampling: tens of frames per second on a CPU.
    #[default]
    Fast,
    /// The kitchen's shipped settings (shadows, reflections, 8x multisampling): ~1 fps on a CPU.
    Full,
}

/// Fast settings, in the model the renderer reads: no multisampling,
/// shadows or reflections, and the robot drawn with its collision hulls
/// (2.4k triangles instead of 134k; its visual meshes cost llvmpipe ~25 ms a
/// frame).
fn apply_fast_visual(m: &mut MjModel, robot_visual: &[usize], robot_collision: &[usize]) {
    m.vis_mut().quality.offsamples = 0;
    for s in m.light_castshadow_mut() {
        *s = false;
    }
    for r in m.mat_reflectance_mut() {
        *r = 0.0;
    }
    let colour = robot_visual
        .first()
        .map(|g| m.geom_rgba()[*g])
        .unwrap_or([0.95, 0.99, 0.92, 1.0]);
    for g in robot_visual {
        m.geom_group_mut()[*g] = HIDDEN_GROUP;
    }
    for g in robot_collision {
        m.geom_group_mut()[*g] = group::ROBOT as i32;
        m.geom_rgba_mut()[*g] = [colour[0], colour[1], colour[2], 1.0];
    }
}

/// A geom group no render shows.
const HIDDEN_GROUP: i32 = 3;
