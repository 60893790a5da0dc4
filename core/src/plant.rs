//! A simple simulated arm for closed-loop tests and the firmware self-test:
//! each joint a rigid inertia with viscous friction, no gravity and no
//! coupling, integrated with semi-implicit Euler. Not a dynamics model of any
//! robot (the MuJoCo kitchen is); it closes the loop so the law can be tested
//! where no robot is.

use crate::control::{ArmState, Config, Controller, Output};
use crate::kin::{Chain, JointVec, MAX_JOINTS, Pose};
use crate::traj::Waypoint;

/// Per-joint inertia and friction, and the current state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plant {
    /// Joint positions.
    pub q: JointVec,
    /// Joint velocities.
    pub dq: JointVec,
    /// Inertia per joint, kg m² (> 0).
    pub inertia: JointVec,
    /// Viscous friction per joint, Nm s/rad.
    pub friction: JointVec,
}

impl Plant {
    /// Inertias of the order of the Panda's (heavier at the shoulder), at rest at `q`.
    pub fn panda_like(q: JointVec) -> Self {
        let inertia = [0.6, 0.6, 0.4, 0.4, 0.15, 0.1, 0.05, 0.05];
        Self {
            q,
            dq: JointVec::zeros(),
            inertia: JointVec::from(inertia),
            friction: JointVec::from_element(0.5),
        }
    }

    /// The measured state with the given stamp (no bias torques in this plant).
    pub fn state(&self, stamp: u32) -> ArmState {
        ArmState {
            q: self.q,
            dq: self.dq,
            coriolis: JointVec::zeros(),
            stamp,
        }
    }

    /// Advances by `dt` under torques `tau` (non-finite torques count as zero).
    pub fn apply(&mut self, tau: &JointVec, dt: f32) {
        for i in 0..MAX_JOINTS {
            let t = if tau[i].is_finite() { tau[i] } else { 0.0 };
            let acc = (t - self.friction[i] * self.dq[i]) / self.inertia[i];
            self.dq[i] += acc * dt;
            self.q[i] += self.dq[i] * dt;
        }
    }
}

/// A closed-loop benchmark scenario: a controller on the test plant whose
/// tool shuttles between its start pose and a point 8.7 cm away, so a
/// Cartesian segment is always being interpolated (the expensive cycle).
pub struct Shuttle {
    /// The controller under test.
    pub ctrl: Controller,
    /// The plant it drives.
    pub arm: Plant,
    ends: [Pose; 2],
    next: usize,
    tick: u32,
}

impl Shuttle {
    /// `chain` starting at rest at `q0`, Panda settings, started.
    pub fn new(chain: Chain, q0: JointVec) -> Self {
        let home = chain.fk(&q0).tool;
        let mut away = home;
        away.translation.vector += nalgebra::Vector3::new(0.05, 0.05, -0.05);
        let mut ctrl = Controller::new(chain, Config::panda());
        let _ = ctrl.start();
        Self {
            ctrl,
            arm: Plant::panda_like(q0),
            ends: [away, home],
            next: 0,
            tick: 0,
        }
    }

    /// Queues the next end when the queue is empty, feeds the watchdog, and
    /// returns this cycle's measured state.
    pub fn next_state(&mut self) -> ArmState {
        if self.ctrl.queue_depth() == 0 {
            let pose = self.ends[self.next];
            self.next ^= 1;
            let _ = self.ctrl.push(Waypoint::Cartesian {
                pose,
                min_duration: 0.2,
            });
        }
        self.ctrl.heartbeat();
        self.tick = self.tick.wrapping_add(1);
        self.arm.state(self.tick)
    }

    /// Applies the cycle's torques to the plant.
    pub fn finish(&mut self, out: &Output) {
        self.arm.apply(&out.tau, self.ctrl.config().dt);
    }
}
