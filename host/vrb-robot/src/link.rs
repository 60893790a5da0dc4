//! One interface to an arm, whatever carries it (the simulator in-process,
//! the firmware over a serial line, joint drives on CAN), an e-stop latch
//! that sits in front of any link, and the executor that runs a
//! [`Plan`](crate::primitive::Plan) through a link.
//!
//! Safety contract of every link: calls time out rather than block; a lost
//! connection is an error, and the controller side stops on its own (the
//! firmware's watchdog; the simulator stops with the process). The
//! [`Guarded`] wrapper adds the host side: after an e-stop (asked for, or a
//! safe stop seen in the state) nothing is sent until [`Guarded::rearm`].

use std::time::Duration;

use nalgebra::Isometry3;
use serde::Serialize;
use vrb_core::control::{CartesianGains, Faults, Mode};
use vrb_core::kin::Chain;
use vrb_core::traj::Waypoint;

use crate::primitive::{Plan, StepKind};

/// The arm's state as a link reports it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LinkState {
    /// Joint positions (rad or m).
    pub q: Vec<f64>,
    /// Joint velocities.
    pub dq: Vec<f64>,
    /// Tool pose in the base frame.
    pub tool: Isometry3<f64>,
    /// Controller mode.
    pub mode: Mode,
    /// Latched faults.
    pub faults: Faults,
    /// Waypoints queued plus running.
    pub queue_depth: usize,
    /// Gripper opening per finger, metres (NaN when the link has no gripper feedback).
    pub gripper_m: f64,
}

/// What can go wrong on a link.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)]
pub enum LinkError {
    /// No answer in time.
    #[error("{link}: timed out after {after:?} waiting for {what}")]
    Timeout {
        link: String,
        /// What was awaited.
        what: String,
        /// How long.
        after: Duration,
    },
    /// The connection is gone.
    #[error("{link}: disconnected: {why}")]
    Disconnected { link: String, why: String },
    /// The controller refused a command.
    #[error("{link}: refused: {why}")]
    Refused { link: String, why: String },
    /// The host-side latch is set: nothing is sent until re-armed.
    #[error("e-stop latched: re-arm before sending commands")]
    EStopped,
    /// The arm stopped itself (faults latched on the controller).
    #[error("{link}: the controller is in safe stop (faults {faults:#06x})")]
    SafeStop {
        link: String,
        /// Fault bits.
        faults: u16,
    },
}

/// An arm behind some transport.
pub trait ArmLink {
    /// A name for messages (`sim`, `serial:/dev/ttyACM0`, `can:can0`).
    fn name(&self) -> String;
    /// The kinematic chain the controller uses.
    fn chain(&self) -> Chain;
    /// The latest state.
    fn state(&mut self) -> Result<LinkState, LinkError>;
    /// Clears faults and starts holding the current pose (queue emptied).
    fn start(&mut self) -> Result<(), LinkError>;
    /// Queues a waypoint.
    fn push(&mut self, w: Waypoint) -> Result<(), LinkError>;
    /// Sets the Cartesian impedance (the controller blends to it).
    fn set_cartesian_gains(&mut self, g: CartesianGains) -> Result<(), LinkError>;
    /// Whether the link drives a gripper (the plan's Close/Open steps are
    /// skipped, and reported so, when it does not).
    fn has_gripper(&self) -> bool {
        true
    }
    /// Opens (true) or closes the gripper; returns when it has moved or after `timeout`.
    fn gripper(&mut self, open: bool, timeout: Duration) -> Result<(), LinkError>;
    /// Lets the arm run until the queue is empty (or `timeout`); the state then.
    fn wait_idle(&mut self, timeout: Duration) -> Result<LinkState, LinkError>;
    /// Emergency stop on the controller (latched there until `reset_estop`).
    fn estop(&mut self) -> Result<(), LinkError>;
    /// Releases the controller's e-stop latch (its `start` is refused until then).
    fn reset_estop(&mut self) -> Result<(), LinkError>;
}

/// Any link behind the host-side e-stop latch.
pub struct Guarded<L: ArmLink> {
    inner: L,
    latched: bool,
}

impl<L: ArmLink> Guarded<L> {
    /// Wraps a link; the latch starts released.
    pub fn new(inner: L) -> Self {
        Self {
            inner,
            latched: false,
        }
    }

    /// The wrapped link.
    pub fn inner_mut(&mut self) -> &mut L {
        &mut self.inner
    }

    /// Unwraps the link.
    pub fn into_inner(self) -> L {
        self.inner
    }

    /// Whether the latch is set.
    pub fn is_latched(&self) -> bool {
        self.latched
    }

    /// E-stops the controller and sets the latch (set even if the link is gone).
    pub fn estop(&mut self) -> Result<(), LinkError> {
        self.latched = true;
        self.inner.estop()
    }

    /// Releases both latches (the controller's e-stop, then this one) and
    /// restarts the controller.
    pub fn rearm(&mut self) -> Result<(), LinkError> {
        self.inner.reset_estop()?;
        self.latched = false;
        self.inner.start()
    }

    fn check(&mut self) -> Result<(), LinkError> {
        if self.latched {
            return Err(LinkError::EStopped);
        }
        Ok(())
    }

    /// The state; a safe stop seen here sets the latch.
    pub fn state(&mut self) -> Result<LinkState, LinkError> {
        let s = self.inner.state()?;
        if s.mode == Mode::SafeStop {
            self.latched = true;
        }
        Ok(s)
    }

    /// Starts the controller (refused while latched: use [`Guarded::rearm`]).
    pub fn start(&mut self) -> Result<(), LinkError> {
        self.check()?;
        self.inner.start()
    }

    /// Queues a waypoint (refused while latched).
    pub fn push(&mut self, w: Waypoint) -> Result<(), LinkError> {
        self.check()?;
        self.inner.push(w)
    }

    /// Sets the Cartesian impedance (refused while latched).
    pub fn set_cartesian_gains(&mut self, g: CartesianGains) -> Result<(), LinkError> {
        self.check()?;
        self.inner.set_cartesian_gains(g)
    }

    /// Moves the gripper (refused while latched; nothing to do without one).
    pub fn gripper(&mut self, open: bool, timeout: Duration) -> Result<(), LinkError> {
        self.check()?;
        if !self.inner.has_gripper() {
            return Ok(());
        }
        self.inner.gripper(open, timeout)
    }

    /// Waits for the queue to drain; a safe stop on the way sets the latch.
    pub fn wait_idle(&mut self, timeout: Duration) -> Result<LinkState, LinkError> {
        self.check()?;
        let s = self.inner.wait_idle(timeout)?;
        if s.mode == Mode::SafeStop {
            self.latched = true;
            return Err(LinkError::SafeStop {
                link: self.inner.name(),
                faults: s.faults.0,
            });
        }
        Ok(s)
    }
}

/// What executing a plan did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Execution {
    /// Steps completed.
    pub steps_done: usize,
    /// Distance from each motion step's target when it finished, metres.
    pub errors_m: Vec<f64>,
    /// The final state.
    pub last: LinkState,
    /// Whether the gripper steps ran (false: the link has no gripper).
    pub gripper: bool,
}

/// Slack on top of a segment's planned time before waiting counts as a failure.
const WAIT_SLACK: Duration = Duration::from_secs(3);

/// Runs `plan` through `link` with the plan's Cartesian stiffness: the
/// free-space moves are queued as joint waypoints, the rest as Cartesian
/// ones, the gripper is actuated at `Close`/`Open`, and each group of motions is
/// awaited before the next gripper action. An error (timeout, safe stop,
/// lost link) e-stops the controller and latches the guard.
pub fn execute<L: ArmLink>(link: &mut Guarded<L>, plan: &Plan) -> Result<Execution, LinkError> {
    execute_with(link, plan, &mut |_| {})
}

/// [`execute`], calling `at_grasp` on the link once the arm has reached the
/// contact, before the fingers close (a simulator reads its task state
/// there: did the approach alone move the part?).
pub fn execute_with<L: ArmLink>(
    link: &mut Guarded<L>,
    plan: &Plan,
    at_grasp: &mut dyn FnMut(&mut L),
) -> Result<Execution, LinkError> {
    let r = run(link, plan, at_grasp);
    if r.is_err() {
        let _ = link.estop();
    }
    r
}

/// Waits for the queued motions and records how far the last one ended from its target.
fn flush<L: ArmLink>(
    link: &mut Guarded<L>,
    pending: &mut Vec<&crate::primitive::Step>,
    errors: &mut Vec<f64>,
) -> Result<LinkState, LinkError> {
    let total: f64 = pending.iter().map(|s| s.duration_s).sum();
    let s = link.wait_idle(Duration::from_secs_f64(total) + WAIT_SLACK)?;
    if let Some(step) = pending.last() {
        errors.push((s.tool.translation.vector - step.pose.translation.vector).norm());
    }
    pending.clear();
    Ok(s)
}

fn run<L: ArmLink>(
    link: &mut Guarded<L>,
    plan: &Plan,
    at_grasp: &mut dyn FnMut(&mut L),
) -> Result<Execution, LinkError> {
    link.start()?;
    link.set_cartesian_gains(plan.stiffness.gains())?;
    link.gripper(true, Duration::from_secs(2))?;
    let mut errors = Vec::new();
    let mut pending: Vec<&crate::primitive::Step> = Vec::new();
    let (mut done, mut grasped) = (0, false);
    let mut last = link.state()?;
    for step in &plan.steps {
        match step.kind {
            StepKind::Close | StepKind::Open => {
                last = flush(link, &mut pending, &mut errors)?;
                if step.kind == StepKind::Close && !grasped {
                    grasped = true;
                    at_grasp(link.inner_mut());
                }
                link.gripper(step.kind == StepKind::Open, Duration::from_secs(2))?;
            }
            StepKind::PreGrasp | StepKind::Contact => {
                link.push(Waypoint::Joint {
                    q: vrb_core::kin::joint_vec(
                        &step.q.iter().map(|&v| v as f32).collect::<Vec<_>>(),
                    ),
                    min_duration: step.duration_s as f32,
                })?;
                pending.push(step);
            }
            _ => {
                link.push(Waypoint::Cartesian {
                    pose: step.pose.cast::<f32>(),
                    min_duration: step.duration_s as f32,
                })?;
                pending.push(step);
            }
        }
        done += 1;
    }
    if !pending.is_empty() {
        last = flush(link, &mut pending, &mut errors)?;
    }
    Ok(Execution {
        steps_done: done,
        errors_m: errors,
        last,
        gripper: link.inner_mut().has_gripper(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A link that records what reaches it.
    struct Recorder {
        sent: Vec<String>,
        mode: Mode,
    }

    impl ArmLink for Recorder {
        fn name(&self) -> String {
            "recorder".into()
        }
        fn chain(&self) -> Chain {
            vrb_core::kin::panda()
        }
        fn state(&mut self) -> Result<LinkState, LinkError> {
            Ok(LinkState {
                q: vec![0.0; 7],
                dq: vec![0.0; 7],
                tool: Isometry3::identity(),
                mode: self.mode,
                faults: Faults::default(),
                queue_depth: 0,
                gripper_m: f64::NAN,
            })
        }
        fn start(&mut self) -> Result<(), LinkError> {
            self.sent.push("start".into());
            self.mode = Mode::Cartesian;
            Ok(())
        }
        fn push(&mut self, _: Waypoint) -> Result<(), LinkError> {
            self.sent.push("push".into());
            Ok(())
        }
        fn set_cartesian_gains(&mut self, g: CartesianGains) -> Result<(), LinkError> {
            self.sent.push(format!("gains {}", g.translational));
            Ok(())
        }
        fn gripper(&mut self, open: bool, _: Duration) -> Result<(), LinkError> {
            self.sent.push(format!("gripper {open}"));
            Ok(())
        }
        fn wait_idle(&mut self, _: Duration) -> Result<LinkState, LinkError> {
            self.state()
        }
        fn reset_estop(&mut self) -> Result<(), LinkError> {
            self.sent.push("reset".into());
            Ok(())
        }
        fn estop(&mut self) -> Result<(), LinkError> {
            self.sent.push("estop".into());
            self.mode = Mode::SafeStop;
            Ok(())
        }
    }

    #[test]
    fn a_plan_runs_with_its_stiffness() {
        let mut g = Guarded::new(Recorder {
            sent: vec![],
            mode: Mode::Idle,
        });
        let plan = Plan {
            rotation: crate::primitive::Robot::panda(vrb_core::kin::panda()).rotations()[0].clone(),
            steps: vec![],
            stiffness: crate::primitive::Stiffness {
                translational: 450.0,
                rotational: 20.0,
            },
        };
        execute(&mut g, &plan).unwrap();
        assert_eq!(g.inner_mut().sent, ["start", "gains 450", "gripper true"]);
    }

    #[test]
    fn the_grasp_hook_runs_once_with_the_arm_at_the_contact_before_the_fingers_close() {
        use crate::primitive::Step;
        let mut g = Guarded::new(Recorder {
            sent: vec![],
            mode: Mode::Idle,
        });
        let kinds = [
            StepKind::PreGrasp,
            StepKind::Contact,
            StepKind::Close,
            StepKind::Follow(0),
            StepKind::Open,
            StepKind::Close,
            StepKind::Retreat,
        ];
        let step = |kind| Step {
            kind,
            pose: Isometry3::identity(),
            q: vec![0.0; 7],
            duration_s: 0.1,
        };
        let plan = Plan {
            rotation: crate::primitive::Robot::panda(vrb_core::kin::panda()).rotations()[0].clone(),
            steps: kinds.into_iter().map(step).collect(),
            stiffness: crate::primitive::Stiffness {
                translational: 450.0,
                rotational: 20.0,
            },
        };
        execute_with(&mut g, &plan, &mut |l| l.sent.push("at grasp".into())).unwrap();
        let sent = &g.inner_mut().sent;
        assert_eq!(
            sent[3..],
            [
                "push",
                "push",
                "at grasp",
                "gripper false",
                "push",
                "gripper true",
                "gripper false",
                "push"
            ],
            "{sent:?}"
        );
    }

    #[test]
    fn nothing_is_sent_after_an_estop_until_rearmed() {
        let mut g = Guarded::new(Recorder {
            sent: vec![],
            mode: Mode::Idle,
        });
        g.start().unwrap();
        g.estop().unwrap();
        let w = Waypoint::Cartesian {
            pose: vrb_core::kin::Pose::identity(),
            min_duration: 1.0,
        };
        assert!(matches!(g.push(w), Err(LinkError::EStopped)));
        assert!(matches!(g.start(), Err(LinkError::EStopped)));
        assert!(matches!(
            g.gripper(true, Duration::ZERO),
            Err(LinkError::EStopped)
        ));
        assert_eq!(g.inner_mut().sent, ["start", "estop"]);
        g.rearm().unwrap();
        g.push(w).unwrap();
        assert_eq!(
            g.inner_mut().sent,
            ["start", "estop", "reset", "start", "push"]
        );
        // A safe stop reported by the controller latches too.
        g.inner_mut().mode = Mode::SafeStop;
        g.state().unwrap();
        assert!(g.is_latched());
        assert!(matches!(g.push(w), Err(LinkError::EStopped)));
    }
}
