//! The simulator as an [`ArmLink`]: the kitchen in this process, its
//! controller (vrb-core's, as in the firmware) stepped at 1 kHz of simulated
//! time while the host waits. Waiting advances physics, so a timeout here is
//! simulated time.

use std::borrow::BorrowMut;
use std::time::Duration;

use vrb_core::control::{CartesianGains, Mode};
use vrb_core::kin::Chain;
use vrb_core::traj::Waypoint;
use vrb_robot::link::{ArmLink, LinkError, LinkState};

use crate::kitchen::{GRIPPER_OPEN, Kitchen, TIMESTEP};

/// Longest wait for the arm to come to rest after its reference ends.
pub const SETTLE: Duration = Duration::from_millis(1500);

/// The kitchen's Panda behind the link interface; owns the kitchen or
/// borrows it (`SimLink<&mut Kitchen>`).
pub struct SimLink<K: BorrowMut<Kitchen> = Kitchen> {
    kitchen: K,
}

impl<K: BorrowMut<Kitchen>> SimLink<K> {
    /// Wraps a loaded (and reset) kitchen.
    pub fn new(kitchen: K) -> Self {
        Self { kitchen }
    }

    /// Gives the kitchen back.
    pub fn into_kitchen(self) -> K {
        self.kitchen
    }

    /// The kitchen (task state, renders).
    pub fn kitchen(&self) -> &Kitchen {
        self.kitchen.borrow()
    }

    /// The kitchen, mutably.
    pub fn kitchen_mut(&mut self) -> &mut Kitchen {
        self.kitchen.borrow_mut()
    }

    fn run(&mut self, d: Duration) {
        let n = (d.as_secs_f64() / TIMESTEP).round() as u64;
        for _ in 0..n {
            self.kitchen.borrow_mut().step();
        }
    }
}

impl<K: BorrowMut<Kitchen>> ArmLink for SimLink<K> {
    fn name(&self) -> String {
        "sim".into()
    }

    fn chain(&self) -> Chain {
        self.kitchen.borrow().chain().clone()
    }

    fn state(&mut self) -> Result<LinkState, LinkError> {
        let s = self.kitchen.borrow().arm_state();
        let c = self.kitchen.borrow().controller();
        Ok(LinkState {
            q: s.q.iter().take(7).map(|&v| v as f64).collect(),
            dq: s.dq.iter().take(7).map(|&v| v as f64).collect(),
            tool: self.kitchen.borrow().tool_base().cast::<f64>(),
            mode: c.mode(),
            faults: c.faults(),
            queue_depth: c.queue_depth(),
            gripper_m: self.kitchen.borrow().gripper_opening(),
        })
    }

    fn start(&mut self) -> Result<(), LinkError> {
        self.kitchen
            .borrow_mut()
            .controller_mut()
            .start()
            .map_err(|e| LinkError::Refused {
                link: "sim".into(),
                why: format!("start: {e:?}"),
            })?;
        // One cycle so the hold law takes over from the measured state.
        self.kitchen.borrow_mut().step();
        Ok(())
    }

    fn push(&mut self, w: Waypoint) -> Result<(), LinkError> {
        let c = self.kitchen.borrow_mut().controller_mut();
        if c.mode() == Mode::SafeStop {
            return Err(LinkError::SafeStop {
                link: "sim".into(),
                faults: c.faults().0,
            });
        }
        c.push(w).map_err(|e| LinkError::Refused {
            link: "sim".into(),
            why: format!("{e:?}"),
        })
    }

    fn set_cartesian_gains(&mut self, g: CartesianGains) -> Result<(), LinkError> {
        self.kitchen
            .borrow_mut()
            .controller_mut()
            .set_cartesian_gains(g)
            .map_err(|e| LinkError::Refused {
                link: "sim".into(),
                why: format!("Cartesian gains {g:?}: {e:?}"),
            })
    }

    fn gripper(&mut self, open: bool, timeout: Duration) -> Result<(), LinkError> {
        let target = if open { GRIPPER_OPEN } else { 0.0 };
        self.kitchen.borrow_mut().set_gripper(target);
        // Until the fingers stop (or the timeout): closing on a handle stalls short of 0.
        let mut last = self.kitchen.borrow().gripper_opening();
        let mut t = Duration::ZERO;
        while t < timeout {
            self.run(Duration::from_millis(50));
            t += Duration::from_millis(50);
            let now = self.kitchen.borrow().gripper_opening();
            if (now - last).abs() < 1e-4 && t >= Duration::from_millis(200) {
                break;
            }
            last = now;
        }
        Ok(())
    }

    fn wait_idle(&mut self, timeout: Duration) -> Result<LinkState, LinkError> {
        let steps = (timeout.as_secs_f64() / TIMESTEP).ceil() as u64;
        let mut drained_at = None;
        for n in 0..steps {
            self.kitchen.borrow_mut().step();
            let c = self.kitchen.borrow().controller();
            if c.mode() == Mode::SafeStop {
                return self.state();
            }
            // The reference ends when the queue drains; the compliant arm
            // lags it, so let it settle (slow joints, at most SETTLE).
            if c.queue_depth() == 0 {
                let since = *drained_at.get_or_insert(n);
                let slow = self
                    .kitchen
                    .borrow()
                    .arm_state()
                    .dq
                    .iter()
                    .all(|v| v.abs() < 0.02);
                if slow || (n - since) as f64 * TIMESTEP >= SETTLE.as_secs_f64() {
                    return self.state();
                }
            }
        }
        Err(LinkError::Timeout {
            link: "sim".into(),
            what: "the waypoint queue to drain".into(),
            after: timeout,
        })
    }

    fn estop(&mut self) -> Result<(), LinkError> {
        self.kitchen.borrow_mut().controller_mut().estop();
        self.kitchen.borrow_mut().step();
        Ok(())
    }

    fn reset_estop(&mut self) -> Result<(), LinkError> {
        self.kitchen.borrow_mut().controller_mut().reset_estop();
        Ok(())
    }
}
