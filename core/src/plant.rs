//! A simple simulated arm for closed-loop tests and the firmware self-test:
//! each joint a rigid inertia with viscous friction, no gravity and no
//! coupling, integrated with semi-implicit Euler. Not a dynamics model of any
//! robot (the MuJoCo kitchen is); it closes the loop so the law can be tested
//! where no robot is.

use crate::control::ArmState;
use crate::kin::{JointVec, MAX_JOINTS};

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
