//! The controller's stops: the fault checks run every cycle, the latch,
//! the e-stop and its reset, the watchdog, and the safe-stop torque.

use super::{ArmState, CommandError, Controller, Faults, Mode, WATCHDOG_S, finite_n};
use crate::kin::{JointVec, Kinematics};

impl Controller {
    /// Clears latched faults, drops queued waypoints and starts holding the
    /// current state with the hold law; the next cycle re-checks every fault
    /// condition. Also arms the watchdog. Queue waypoints after this.
    /// Refused while the e-stop is latched: that needs
    /// [`Controller::reset_estop`] first, a separate act.
    pub fn start(&mut self) -> Result<(), CommandError> {
        if self.faults.has(Faults::ESTOP) {
            return Err(CommandError::EStopLatched);
        }
        self.faults = Faults::default();
        self.planner.reset();
        self.started = true;
        self.since_heartbeat = 0;
        self.stale = 0;
        self.mode = Mode::Idle; // the next step snaps the filters to the measured state
        Ok(())
    }

    /// Emergency stop: latched safe stop; [`Faults::ESTOP`] stays set (and
    /// reported) until [`Controller::reset_estop`], and `start` is refused until then.
    pub fn estop(&mut self) {
        self.fault(Faults::ESTOP);
    }

    /// Releases the e-stop latch. The arm stays in safe stop until `start`.
    pub fn reset_estop(&mut self) {
        self.faults.0 &= !Faults::ESTOP;
    }

    /// Trips the watchdog from outside (a link that measures silence in its
    /// own clock, e.g. a controller stepped per received state): latched
    /// safe stop with [`Faults::WATCHDOG`] until the next `start`.
    pub fn trip_watchdog(&mut self) {
        self.fault(Faults::WATCHDOG);
    }

    /// Sets the watchdog time; a time outside [`WATCHDOG_S`] (zero, NaN)
    /// is refused and the old one kept.
    pub fn set_watchdog(&mut self, seconds: f32) -> Result<(), CommandError> {
        let (lo, hi) = WATCHDOG_S;
        if !(lo..=hi).contains(&seconds) {
            return Err(CommandError::BadWatchdog);
        }
        // At least one cycle, whatever the period.
        self.cfg.watchdog_cycles = (libm::roundf(seconds / self.cfg.dt) as u32).max(1);
        Ok(())
    }

    /// Feeds the watchdog.
    pub fn heartbeat(&mut self) {
        self.since_heartbeat = 0;
    }

    pub(super) fn fault(&mut self, f: u16) {
        self.faults.0 |= f;
        self.mode = Mode::SafeStop;
        self.started = false;
        self.planner.reset();
    }

    /// The per-cycle checks of the measured state and the clocks.
    pub(super) fn check(&mut self, s: &ArmState) {
        let n = self.chain.dof();
        for i in 0..n {
            if s.dq[i].is_finite() {
                self.dq_finite[i] = s.dq[i];
            }
        }
        if !finite_n(&s.q, n) || !finite_n(&s.dq, n) || !finite_n(&s.coriolis, n) {
            self.fault(Faults::NON_FINITE);
        } else if self.chain.within_limits(&s.q).is_err() {
            self.fault(Faults::JOINT_LIMIT);
        } else if self.too_fast(&s.dq) {
            self.over_speed = self.over_speed.saturating_add(1);
            if self.over_speed > self.cfg.velocity_cycles {
                self.fault(Faults::VELOCITY);
            }
        } else {
            self.over_speed = 0;
        }
        if self.last_stamp == Some(s.stamp) {
            self.stale = self.stale.saturating_add(1);
            if self.stale > self.cfg.stale_cycles && self.mode != Mode::Idle {
                self.fault(Faults::STALE_STATE);
            }
        } else {
            self.stale = 0;
        }
        self.last_stamp = Some(s.stamp);
        if self.started {
            self.since_heartbeat = self.since_heartbeat.saturating_add(1);
            let w = self.cfg.watchdog_cycles;
            if w > 0 && self.since_heartbeat > w {
                self.fault(Faults::WATCHDOG);
            }
        }
    }

    fn too_fast(&self, dq: &JointVec) -> bool {
        let f = self.cfg.velocity_limit;
        if f.is_nan() || f <= 0.0 {
            return false;
        }
        let limits = self.chain.limits();
        (0..self.chain.dof()).any(|i| dq[i].abs() > f * limits[i].velocity)
    }

    /// Whether the measured state is farther from the law's (filtered)
    /// reference than [`super::Config::tracking_limit`].
    pub(super) fn tracking_exceeded(&self, s: &ArmState, kin: &Kinematics) -> bool {
        let lim = self.cfg.tracking_limit;
        match self.mode {
            Mode::Joint if lim.joint > 0.0 => {
                (0..self.chain.dof()).any(|i| (self.f.q[i] - s.q[i]).abs() > lim.joint)
            }
            Mode::Cartesian if lim.cartesian > 0.0 => {
                let e = kin.tool.translation.vector - self.f.pose.translation.vector;
                e.norm() > lim.cartesian
            }
            _ => false,
        }
    }

    /// Safe stop: the bias within [`super::Config::safe_bias_limit`] (a
    /// non-finite one dropped) and damping on every joint, against the
    /// last finite speed where the measurement is not finite.
    pub(super) fn safe_torque(&self, s: &ArmState) -> JointVec {
        let mut t = JointVec::zeros();
        for i in 0..self.chain.dof() {
            let lim = self.cfg.safe_bias_limit[i].abs();
            let bias = if s.coriolis[i].is_finite() {
                s.coriolis[i].clamp(-lim, lim)
            } else {
                0.0
            };
            let v = if s.dq[i].is_finite() {
                s.dq[i]
            } else {
                self.dq_finite[i]
            };
            t[i] = bias - self.cfg.safe_damping[i] * v;
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Config, Output};
    use super::*;
    use crate::kin::{panda, panda_ready};
    use crate::traj::{JointBounds, Waypoint};

    fn state(q: JointVec, dq: JointVec, coriolis: JointVec, stamp: u32) -> ArmState {
        ArmState {
            q,
            dq,
            coriolis,
            stamp,
        }
    }

    fn at_rest(stamp: u32) -> ArmState {
        state(panda_ready(), JointVec::zeros(), JointVec::zeros(), stamp)
    }

    /// A started controller holding in joint mode, with a waypoint that
    /// moves joint 0 by `by` rad queued at tick 0.
    fn moving_joint_0(cfg: Config, by: f32) -> Controller {
        let mut c = Controller::new(panda(), cfg);
        c.set_hold_mode(Mode::Joint);
        c.start().unwrap();
        c.step(&at_rest(0));
        let mut q = panda_ready();
        q[0] += by;
        c.push(Waypoint::Joint {
            q,
            min_duration: 0.0,
        })
        .unwrap();
        c
    }

    fn started() -> Controller {
        let mut c = Controller::new(panda(), Config::panda());
        c.start().unwrap();
        c.step(&at_rest(0));
        c
    }

    #[test]
    fn the_watchdog_cannot_be_turned_off_or_set_past_its_range() {
        let mut c = started();
        for bad in [0.0, 0.005, 0.3, 65.0, f32::NAN, -0.05] {
            assert_eq!(c.set_watchdog(bad), Err(CommandError::BadWatchdog), "{bad}");
            assert_eq!(c.config().watchdog_cycles, 50, "{bad} changed it");
        }
        assert_eq!(c.set_watchdog(0.010), Ok(()));
        assert_eq!(c.config().watchdog_cycles, 10);
        assert_eq!(c.set_watchdog(0.250), Ok(()));
        assert_eq!(c.config().watchdog_cycles, 250);
    }

    #[test]
    fn safe_stop_bounds_a_senders_bias_and_damps_every_joint() {
        let mut c = started();
        c.estop();
        let huge = JointVec::from_element(1e6);
        let mut dq = JointVec::zeros();
        dq[0] = f32::NAN;
        // The last finite speed of joint 0 was 0; give it one first.
        let mut moving = JointVec::zeros();
        moving[0] = 1.0;
        c.step(&state(panda_ready(), moving, JointVec::zeros(), 1));
        let mut out: Option<Output> = None;
        for t in 2..40 {
            out = Some(c.step(&state(panda_ready(), dq, huge, t)));
        }
        let o = out.unwrap();
        let cfg = Config::panda();
        for i in 1..7 {
            assert!(
                o.tau[i] <= cfg.safe_bias_limit[i] + 1e-4,
                "joint {i}: {}",
                o.tau[i]
            );
        }
        // Joint 0: bounded bias minus damping against its last finite speed.
        let want = cfg.safe_bias_limit[0] - cfg.safe_damping[0] * 1.0;
        assert!((o.tau[0] - want).abs() < 1e-3, "{} vs {want}", o.tau[0]);
    }

    #[test]
    fn safe_stop_ramps_down_from_full_torque_within_five_cycles() {
        // A joint-0 target far off: the joint law's torque climbs at 1 Nm
        // per cycle to the effort limit.
        let mut c = moving_joint_0(Config::panda(), 1.0);
        let mut t = 1;
        let mut tau0 = 0.0;
        // Hold the measured state still: the error, and the torque, grow.
        while t < 5000 && tau0 < 80.0 {
            c.heartbeat();
            tau0 = c.step(&at_rest(t)).tau[0].abs();
            t += 1;
        }
        assert!(tau0 >= 80.0, "torque reached only {tau0}");
        c.estop();
        let mut cycles = 0;
        while c.step(&at_rest(t)).tau[0].abs() > 1e-3 {
            t += 1;
            cycles += 1;
            assert!(cycles <= 5, "still {} after {cycles}", c.tau_prev[0]);
        }
    }

    #[test]
    fn start_does_not_clear_an_estop_reset_does() {
        let mut c = started();
        c.estop();
        assert_eq!(c.start(), Err(CommandError::EStopLatched));
        assert!(c.step(&at_rest(1)).faults.has(Faults::ESTOP));
        assert_eq!(c.mode(), Mode::SafeStop);
        c.reset_estop();
        let o = c.step(&at_rest(2));
        assert!(!o.faults.has(Faults::ESTOP));
        assert_eq!(
            o.mode,
            Mode::SafeStop,
            "a reset alone does not move the arm"
        );
        c.start().unwrap();
        c.heartbeat();
        assert!(c.step(&at_rest(3)).faults.is_empty());
    }

    #[test]
    fn a_measured_speed_beyond_the_rating_faults() {
        let mut c = started();
        let mut dq = JointVec::zeros();
        dq[3] = 0.9 * panda().limits()[3].velocity;
        c.heartbeat();
        assert!(
            c.step(&state(panda_ready(), dq, JointVec::zeros(), 1))
                .faults
                .is_empty()
        );
        dq[3] = 1.1 * panda().limits()[3].velocity;
        // One noisy sample is not a runaway; more than 3 cycles in a row is.
        let mut o = c.step(&at_rest(2));
        for t in 3..7 {
            c.heartbeat();
            assert!(o.faults.is_empty(), "tripped before cycle {t}");
            o = c.step(&state(panda_ready(), dq, JointVec::zeros(), t));
        }
        assert!(o.faults.has(Faults::VELOCITY), "{:?}", o.faults);
        assert_eq!(o.mode, Mode::SafeStop);
    }

    #[test]
    fn an_arm_that_does_not_follow_its_reference_faults() {
        let mut c = moving_joint_0(Config::panda(), 1.5);
        // The arm is held still (a blocked joint): the filtered reference
        // runs away from it until the bound trips.
        let mut faults = Faults::default();
        for t in 1..5000 {
            c.heartbeat();
            faults = c.step(&at_rest(t)).faults;
            if !faults.is_empty() {
                break;
            }
        }
        assert!(faults.has(Faults::TRACKING), "{faults:?}");
    }

    #[test]
    fn a_segment_too_long_for_the_bounds_faults() {
        let mut cfg = Config::panda();
        cfg.joint_bounds = JointBounds::panda(0.5);
        cfg.joint_bounds.velocity = JointVec::from_element(1e-3);
        let mut c = moving_joint_0(cfg, 1.0);
        c.heartbeat();
        let o = c.step(&at_rest(1));
        assert!(o.faults.has(Faults::SEGMENT_TOO_LONG), "{:?}", o.faults);
    }
}
