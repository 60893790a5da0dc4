//! The 1 kHz torque law: joint impedance, Cartesian impedance with a
//! nullspace term (the franka_ros example's form), first-order filtering of
//! targets and gains, torque and torque-rate limits applied last, and a
//! latched safe stop (pure damping) on any fault.
//!
//! One [`Controller::step`] per control tick: measured state in, torques
//! out. The waypoint queue ([`crate::traj::Planner`]) lives inside; a joint
//! waypoint is tracked with the joint law, a Cartesian one with the
//! Cartesian law; when the queue runs dry the last reference is held.

use crate::fmath;
use crate::kin::{Chain, JointKind, JointVec, Kinematics, MAX_JOINTS, Pose};
use crate::traj::{CartesianBounds, JointBounds, Planner, Reference, TrajError, Waypoint};
use nalgebra::{SMatrix, UnitQuaternion, Vector3, Vector6};

mod safety;

/// What the controller does with the arm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Mode {
    /// Not started: torques are the bias (coriolis/gravity) compensation only.
    Idle,
    /// Joint impedance around the joint reference.
    Joint,
    /// Cartesian impedance around the tool reference, plus the nullspace term.
    Cartesian,
    /// Latched after a fault: pure damping toward zero velocity.
    SafeStop,
}

/// Fault flags (a bit set); any of them latches [`Mode::SafeStop`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Faults(pub u16);

impl Faults {
    /// A measured value (or a computed torque) was NaN or infinite.
    pub const NON_FINITE: u16 = 1 << 0;
    /// A joint is outside its position limits.
    pub const JOINT_LIMIT: u16 = 1 << 1;
    /// The state stamp did not advance for too many cycles.
    pub const STALE_STATE: u16 = 1 << 2;
    /// No heartbeat from the host within the watchdog time.
    pub const WATCHDOG: u16 = 1 << 3;
    /// Emergency stop requested; stays set until [`Controller::reset_estop`].
    pub const ESTOP: u16 = 1 << 4;
    /// A measured joint speed beyond [`Config::velocity_limit`] of the joint's rated speed.
    pub const VELOCITY: u16 = 1 << 5;
    /// The measured state strayed farther from the reference than [`Config::tracking_limit`].
    pub const TRACKING: u16 = 1 << 6;
    /// A waypoint's segment would have taken longer than
    /// [`crate::traj::MAX_SEGMENT_S`] at the speed bounds.
    pub const SEGMENT_TOO_LONG: u16 = 1 << 7;
    /// The firmware panicked (sent once by its panic handler, with zero torque).
    pub const PANIC: u16 = 1 << 8;
    /// Whether no flag is set.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
    /// Whether flag `f` is set.
    pub fn has(self, f: u16) -> bool {
        self.0 & f != 0
    }
}

/// The measured state of the arm for one cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmState {
    /// Joint positions.
    pub q: JointVec,
    /// Joint velocities.
    pub dq: JointVec,
    /// Bias torques to compensate: Coriolis (the Panda compensates gravity
    /// itself); on a simulator, gravity plus Coriolis.
    pub coriolis: JointVec,
    /// Measurement counter; must advance every cycle (a repeat counts as stale).
    pub stamp: u32,
}

/// Joint impedance gains.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointGains {
    /// Stiffness, Nm/rad.
    pub k: JointVec,
    /// Damping, Nm s/rad.
    pub d: JointVec,
}

impl JointGains {
    /// libfranka's joint impedance example: k = 600 600 600 600 250 150 50,
    /// d = 50 50 50 50 30 25 15.
    pub fn panda() -> Self {
        let k = [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0, 0.0];
        let d = [50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0, 0.0];
        Self {
            k: JointVec::from(k),
            d: JointVec::from(d),
        }
    }
}

/// Cartesian impedance gains; damping is critical for unit mass (2 sqrt(k)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CartesianGains {
    /// Translational stiffness, N/m.
    pub translational: f32,
    /// Rotational stiffness, Nm/rad.
    pub rotational: f32,
    /// Nullspace stiffness toward the nullspace posture, Nm/rad.
    pub nullspace: f32,
}

impl CartesianGains {
    /// franka_ros's Cartesian impedance example: 200 N/m, 10 Nm/rad, nullspace 0.5.
    pub const FRANKA: Self = Self {
        translational: 200.0,
        rotational: 10.0,
        nullspace: 0.5,
    };
}

/// Why a command was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CommandError {
    /// A gain is negative or not finite.
    BadGains,
    /// The waypoint queue refused the waypoint.
    Traj(TrajError),
    /// Motion commands are refused in safe stop until `start`.
    SafeStopped,
    /// A watchdog time outside [`WATCHDOG_S`] (zero included).
    BadWatchdog,
    /// `start` refused: the e-stop is latched until [`Controller::reset_estop`].
    EStopLatched,
}

/// The watchdog times a host may set, seconds: it can be shortened or
/// lengthened, never turned off. In-process links that have no wire to
/// watch set [`Config::watchdog_cycles`] to 0 when they build the controller.
pub const WATCHDOG_S: (f32, f32) = (0.010, 0.250);

/// How far the measured state may stray from the reference before the
/// controller stops (0 turns a bound off).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackingLimit {
    /// Largest joint error of the joint law, rad (or m on a prismatic joint).
    pub joint: f32,
    /// Largest tool position error of the Cartesian law, m.
    pub cartesian: f32,
}

/// Fixed settings of a controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Config {
    /// Control period, seconds.
    pub dt: f32,
    /// Per-cycle weight of a new target/gain in the first-order filter (0..=1).
    pub filter: f32,
    /// Largest torque change per second, Nm/s.
    pub torque_rate: JointVec,
    /// Damping of the safe-stop law, Nm s/rad.
    pub safe_damping: JointVec,
    /// Largest bias torque the safe-stop law passes on, Nm: a sender's bias
    /// term cannot drive a stopped arm.
    pub safe_bias_limit: JointVec,
    /// Largest torque change per second in safe stop, Nm/s (faster than
    /// `torque_rate`, so the stop is not held up by the normal ramp).
    pub safe_torque_rate: JointVec,
    /// Measured joint speed that faults, as a fraction of each joint's
    /// rated speed (0: off)...
    pub velocity_limit: f32,
    /// ...when it lasts more than this many cycles in a row (one noisy
    /// sample of a measured speed is not a runaway).
    pub velocity_cycles: u32,
    /// Tracking error that faults.
    pub tracking_limit: TrackingLimit,
    /// Cycles without a heartbeat before the watchdog trips (0: never).
    pub watchdog_cycles: u32,
    /// Cycles with a repeated state stamp before the state counts as stale.
    pub stale_cycles: u32,
    /// Damping of the pseudo-inverse of J^T (franka_ros: 0.2).
    pub pinv_damping: f32,
    /// Joint and Cartesian speed/acceleration bounds for the planner.
    pub joint_bounds: JointBounds,
    /// Tool speed/acceleration bounds for the planner.
    pub cartesian_bounds: CartesianBounds,
    /// Joint-limit barrier (both laws): within this many radians of a
    /// revolute joint's limit the law stops pushing toward it and a torque
    /// pushes the joint back, so that a target or a light contact does not
    /// drive a compliant arm into its limit and a safe stop (stay under
    /// the planner's IK margin, 0.08 rad, so reachable targets are not
    /// bent). 0 turns it off.
    pub limit_margin: f32,
    /// The same for prismatic joints, metres.
    pub limit_margin_linear: f32,
    /// The barrier's torque at the limit, as a fraction of each joint's
    /// effort limit (it ramps up linearly over the margin).
    pub limit_torque: f32,
}

impl Config {
    /// The Panda at 1 kHz: franka_ros filter 0.005, 1000 Nm/s (1 Nm per cycle),
    /// 50 ms watchdog, Franka's 20 missed cycles, half the rated speeds; a
    /// joint-limit barrier over the last 0.05 rad reaching half the effort
    /// limit (6 Nm on the wrist joints). Safe stop: bias within half the
    /// effort limits, 20 Nm per cycle (87 Nm to 0 in 5 cycles). Faults at
    /// the rated speeds (for more than 3 cycles), 1 rad or 0.3 m of
    /// tracking error (a blocked arm, not a lagging one).
    pub fn panda() -> Self {
        let chain = crate::kin::panda();
        let mut half_effort = JointVec::zeros();
        for (i, l) in chain.limits().iter().enumerate() {
            half_effort[i] = 0.5 * l.effort;
        }
        Self {
            dt: 1e-3,
            filter: 0.005,
            torque_rate: JointVec::from_element(1000.0),
            safe_damping: JointGains::panda().d,
            safe_bias_limit: half_effort,
            safe_torque_rate: JointVec::from_element(20_000.0),
            velocity_limit: 1.0,
            velocity_cycles: 3,
            tracking_limit: TrackingLimit {
                joint: 1.0,
                cartesian: 0.3,
            },
            watchdog_cycles: 50,
            stale_cycles: 20,
            pinv_damping: 0.2,
            joint_bounds: JointBounds::panda(0.5),
            cartesian_bounds: CartesianBounds::CAUTIOUS,
            limit_margin: 0.05,
            limit_margin_linear: 0.003,
            limit_torque: 0.5,
        }
    }
}

/// What one cycle produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Output {
    /// Commanded torques (finite, within limits; zero beyond `dof`).
    pub tau: JointVec,
    /// The law that produced them.
    pub mode: Mode,
    /// Latched faults.
    pub faults: Faults,
    /// Tool pose of the measured state.
    pub tool: Pose,
}

/// Filtered quantities: what the law uses, moving toward the targets.
#[derive(Clone, Copy, Debug)]
struct Filtered {
    q: JointVec,
    dq: JointVec,
    pose: Pose,
    twist: Vector6<f32>,
    joint: JointGains,
    k_cart: Vector6<f32>,
    d_cart: Vector6<f32>,
    k_ns: f32,
}

/// The controller: planner, filters, laws, limits and fault latch.
#[derive(Clone, Debug)]
pub struct Controller {
    chain: Chain,
    cfg: Config,
    planner: Planner,
    hold_mode: Mode,
    mode: Mode,
    faults: Faults,
    f: Filtered,
    joint_target: JointGains,
    cart_target: CartesianGains,
    /// Stiffness and damping vectors of `cart_target` (damping computed once, not per cycle).
    cart_target_kd: (Vector6<f32>, Vector6<f32>),
    q_nullspace: JointVec,
    tau_max: JointVec,
    tau_prev: JointVec,
    /// Each joint's last finite measured speed (what safe stop damps
    /// against when the measurement turns non-finite).
    dq_finite: JointVec,
    /// Cycles in a row with a joint over its speed limit.
    over_speed: u32,
    started: bool,
    last_stamp: Option<u32>,
    stale: u32,
    since_heartbeat: u32,
}

fn finite_n(v: &JointVec, n: usize) -> bool {
    v.iter().take(n).all(|x| x.is_finite())
}

fn cart_vectors(g: &CartesianGains) -> (Vector6<f32>, Vector6<f32>) {
    let (t, r) = (g.translational, g.rotational);
    let k = Vector6::new(t, t, t, r, r, r);
    (k, k.map(|x| 2.0 * fmath::sqrt(x)))
}

/// Solves `m x = b` for a symmetric positive definite 6 x 6 `m` by LDL^T
/// (no square roots); `None` if a pivot is not positive and finite.
fn solve_spd6(m: &SMatrix<f32, 6, 6>, b: &Vector6<f32>) -> Option<Vector6<f32>> {
    let mut l = SMatrix::<f32, 6, 6>::identity();
    let mut d = [0.0f32; 6];
    for j in 0..6 {
        let mut dj = m[(j, j)];
        for k in 0..j {
            dj -= l[(j, k)] * l[(j, k)] * d[k];
        }
        if !(dj > 0.0 && dj.is_finite()) {
            return None;
        }
        d[j] = dj;
        for i in j + 1..6 {
            let mut v = m[(i, j)];
            for k in 0..j {
                v -= l[(i, k)] * l[(j, k)] * d[k];
            }
            l[(i, j)] = v / dj;
        }
    }
    let mut y = *b;
    for i in 0..6 {
        for k in 0..i {
            y[i] -= l[(i, k)] * y[k];
        }
    }
    for i in 0..6 {
        y[i] /= d[i];
    }
    for i in (0..6).rev() {
        for k in i + 1..6 {
            y[i] -= l[(k, i)] * y[k];
        }
    }
    Some(y)
}

/// franka_ros's orientation error: flip `current` into `desired`'s hemisphere,
/// take the vector part of current^-1 desired, and express it in the base frame
/// with the sign that makes -K e a restoring torque.
pub fn orientation_error(
    current: &UnitQuaternion<f32>,
    desired: &UnitQuaternion<f32>,
) -> Vector3<f32> {
    let mut c = *current;
    if c.coords.dot(&desired.coords) < 0.0 {
        c = UnitQuaternion::new_unchecked(-c.into_inner());
    }
    let e = c.inverse() * desired;
    -(c * e.imag())
}

impl Controller {
    /// A controller for `chain` with settings `cfg` and default gains
    /// (libfranka joint, franka_ros Cartesian), idle.
    pub fn new(chain: Chain, cfg: Config) -> Self {
        let mut tau_max = JointVec::zeros();
        for (i, l) in chain.limits().iter().enumerate() {
            tau_max[i] = l.effort;
        }
        let joint = JointGains::panda();
        let (k_cart, d_cart) = cart_vectors(&CartesianGains::FRANKA);
        Self {
            planner: Planner::new(cfg.dt, cfg.joint_bounds, cfg.cartesian_bounds),
            chain,
            cfg,
            hold_mode: Mode::Cartesian,
            mode: Mode::Idle,
            faults: Faults::default(),
            f: Filtered {
                q: JointVec::zeros(),
                dq: JointVec::zeros(),
                pose: Pose::identity(),
                twist: Vector6::zeros(),
                joint,
                k_cart,
                d_cart,
                k_ns: CartesianGains::FRANKA.nullspace,
            },
            joint_target: joint,
            cart_target: CartesianGains::FRANKA,
            cart_target_kd: (k_cart, d_cart),
            q_nullspace: JointVec::zeros(),
            tau_max,
            tau_prev: JointVec::zeros(),
            dq_finite: JointVec::zeros(),
            over_speed: 0,
            started: false,
            last_stamp: None,
            stale: 0,
            since_heartbeat: 0,
        }
    }

    /// The chain this controller drives.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// The law used by the last cycle.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Latched faults.
    pub fn faults(&self) -> Faults {
        self.faults
    }

    /// Waypoints queued plus the one running.
    pub fn queue_depth(&self) -> usize {
        self.planner.depth()
    }

    /// Free places in the waypoint queue.
    pub fn queue_free(&self) -> usize {
        self.planner.free()
    }

    /// Selects the law that holds position when no waypoint is running
    /// (`Joint` or `Cartesian`; others are ignored).
    pub fn set_hold_mode(&mut self, m: Mode) {
        if matches!(m, Mode::Joint | Mode::Cartesian) {
            self.hold_mode = m;
        }
    }

    /// New joint gain targets (the law moves toward them through the filter).
    pub fn set_joint_gains(&mut self, g: JointGains) -> Result<(), CommandError> {
        let ok = |v: &JointVec| v.iter().all(|x| x.is_finite() && *x >= 0.0);
        if !ok(&g.k) || !ok(&g.d) {
            return Err(CommandError::BadGains);
        }
        self.joint_target = g;
        Ok(())
    }

    /// New Cartesian gain targets.
    pub fn set_cartesian_gains(&mut self, g: CartesianGains) -> Result<(), CommandError> {
        let ok = |x: f32| x.is_finite() && x >= 0.0;
        if !ok(g.translational) || !ok(g.rotational) || !ok(g.nullspace) {
            return Err(CommandError::BadGains);
        }
        self.cart_target = g;
        self.cart_target_kd = cart_vectors(&g);
        Ok(())
    }

    /// Queues a waypoint.
    pub fn push(&mut self, w: Waypoint) -> Result<(), CommandError> {
        if self.mode == Mode::SafeStop {
            return Err(CommandError::SafeStopped);
        }
        self.planner.push(w).map_err(CommandError::Traj)
    }

    /// Stops motion smoothly: drops queued waypoints and holds where the reference is.
    pub fn stop(&mut self) {
        self.planner.clear();
    }

    /// The settings in use.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// One control cycle.
    pub fn step(&mut self, s: &ArmState) -> Output {
        let n = self.chain.dof();
        self.check(s);
        // The measured pose is reported even in safe stop, unless q itself is unusable.
        let kin = if finite_n(&s.q, n) {
            self.chain.fk(&s.q)
        } else {
            self.chain.fk(&JointVec::zeros())
        };
        let raw = match (self.started, self.mode) {
            (_, Mode::SafeStop) => self.safe_torque(s),
            (false, _) => self.bias(s),
            (true, _) => {
                if self.mode == Mode::Idle {
                    self.snap(s, &kin);
                }
                self.track(s, &kin)
            }
        };
        let raw = if raw.iter().take(n).all(|x| x.is_finite()) {
            raw
        } else {
            self.fault(Faults::NON_FINITE);
            self.safe_torque(s)
        };
        let tau = self.limit(raw);
        self.tau_prev = tau;
        Output {
            tau,
            mode: self.mode,
            faults: self.faults,
            tool: kin.tool,
        }
    }

    /// Filters start at the measured state: no jump when tracking begins.
    fn snap(&mut self, s: &ArmState, kin: &Kinematics) {
        self.f.q = s.q;
        self.f.dq = JointVec::zeros();
        self.f.pose = kin.tool;
        self.f.twist = Vector6::zeros();
        self.q_nullspace = s.q;
        self.mode = self.hold_mode;
    }

    fn bias(&self, s: &ArmState) -> JointVec {
        let mut t = JointVec::zeros();
        for i in 0..self.chain.dof() {
            t[i] = if s.coriolis[i].is_finite() {
                s.coriolis[i]
            } else {
                0.0
            };
        }
        t
    }

    fn filter_gains(&mut self) {
        let a = self.cfg.filter;
        let (k, d) = self.cart_target_kd;
        let f = &mut self.f;
        f.joint.k = f.joint.k * (1.0 - a) + self.joint_target.k * a;
        f.joint.d = f.joint.d * (1.0 - a) + self.joint_target.d * a;
        f.k_cart = f.k_cart * (1.0 - a) + k * a;
        f.d_cart = f.d_cart * (1.0 - a) + d * a;
        f.k_ns = f.k_ns * (1.0 - a) + self.cart_target.nullspace * a;
    }

    fn track(&mut self, s: &ArmState, kin: &Kinematics) -> JointVec {
        self.filter_gains();
        let a = self.cfg.filter;
        let reference = self.planner.step(&s.q, &kin.tool);
        // A running waypoint picks its law; otherwise hold with the hold law.
        let law = match reference {
            Some(Reference::Joint { q, dq, .. }) => {
                if self.mode != Mode::Joint {
                    self.f.q = s.q;
                    self.f.dq = JointVec::zeros();
                }
                self.f.q = self.f.q * (1.0 - a) + q * a;
                self.f.dq = self.f.dq * (1.0 - a) + dq * a;
                Mode::Joint
            }
            Some(Reference::Cartesian {
                pose,
                linear,
                angular,
                ..
            }) => {
                if self.mode != Mode::Cartesian {
                    self.f.pose = kin.tool;
                    self.f.twist = Vector6::zeros();
                }
                let p = self.f.pose.translation.vector * (1.0 - a) + pose.translation.vector * a;
                self.f.pose.translation.vector = p;
                self.f.pose.rotation = slerp_small(&self.f.pose.rotation, &pose.rotation, a);
                let mut tw = Vector6::zeros();
                tw.fixed_rows_mut::<3>(0).copy_from(&linear);
                tw.fixed_rows_mut::<3>(3).copy_from(&angular);
                self.f.twist = self.f.twist * (1.0 - a) + tw * a;
                Mode::Cartesian
            }
            None => {
                if self.mode == Mode::Joint {
                    self.f.dq *= 1.0 - a;
                } else {
                    self.f.twist *= 1.0 - a;
                }
                self.mode
            }
        };
        self.mode = law;
        if self.planner.take_refused() {
            self.fault(Faults::SEGMENT_TOO_LONG);
        }
        if self.tracking_exceeded(s, kin) {
            self.fault(Faults::TRACKING);
        }
        if self.mode == Mode::SafeStop {
            return self.safe_torque(s);
        }
        let t = match law {
            Mode::Joint => self.joint_law(s),
            _ => self.cartesian_law(s, kin),
        };
        // The bias (gravity on a simulator) stays whole: fading it would
        // let the joint sag into the limit.
        let bias = self.bias(s);
        self.limit_barrier(s, t - bias) + bias
    }

    /// The law's torque `t` (without the bias) near a joint limit: its part
    /// toward the limit fades out over the margin (a pose target beyond the
    /// limit, or a contact the law pushes against, would otherwise drive
    /// the joint into it), and a torque away from it grows to
    /// `limit_torque` x effort at the limit, plus the safe-stop damping
    /// against motion toward it, scaled alike.
    fn limit_barrier(&self, s: &ArmState, mut t: JointVec) -> JointVec {
        let kinds = self.chain.kinds();
        for (i, l) in self.chain.limits().iter().enumerate() {
            let m = match kinds[i] {
                JointKind::Revolute => self.cfg.limit_margin,
                JointKind::Prismatic => self.cfg.limit_margin_linear,
            };
            if !(m > 0.0 && m.is_finite()) {
                continue;
            }
            let (q, dq) = (s.q[i], s.dq[i]);
            // Depth into the margin (0..=1) and the direction out of it.
            let (depth, out) = if q - l.lower < m {
                ((l.lower + m - q) / m, 1.0)
            } else if l.upper - q < m {
                ((q - (l.upper - m)) / m, -1.0)
            } else {
                continue;
            };
            let depth = depth.clamp(0.0, 1.0);
            let toward = (-dq * out).max(0.0);
            if t[i] * out < 0.0 {
                t[i] *= 1.0 - depth;
            }
            t[i] += out
                * depth
                * (self.cfg.limit_torque * self.tau_max[i] + self.cfg.safe_damping[i] * toward);
        }
        t
    }

    fn joint_law(&self, s: &ArmState) -> JointVec {
        let g = &self.f.joint;
        let mut t = self.bias(s);
        for i in 0..self.chain.dof() {
            t[i] += g.k[i] * (self.f.q[i] - s.q[i]) + g.d[i] * (self.f.dq[i] - s.dq[i]);
        }
        t
    }

    fn cartesian_law(&self, s: &ArmState, kin: &Kinematics) -> JointVec {
        let n = self.chain.dof();
        let j = self.chain.jacobian(kin);
        let mut e = Vector6::zeros();
        let ep = kin.tool.translation.vector - self.f.pose.translation.vector;
        e.fixed_rows_mut::<3>(0).copy_from(&ep);
        e.fixed_rows_mut::<3>(3).copy_from(&orientation_error(
            &kin.tool.rotation,
            &self.f.pose.rotation,
        ));
        let v = j * s.dq - self.f.twist;
        let wrench = -self.f.k_cart.component_mul(&e) - self.f.d_cart.component_mul(&v);
        let task = j.transpose() * wrench;
        // Nullspace: (I - J^T pinv(J^T)) t with the damped pinv(J^T) = (J J^T + l^2 I)^-1 J.
        let k = self.f.k_ns;
        let dns = 2.0 * fmath::sqrt(k.max(0.0));
        let mut t0 = JointVec::zeros();
        for i in 0..n {
            t0[i] = k * (self.q_nullspace[i] - s.q[i]) - dns * s.dq[i];
        }
        let l2 = self.cfg.pinv_damping * self.cfg.pinv_damping;
        let m: SMatrix<f32, 6, 6> = j * j.transpose() + SMatrix::<f32, 6, 6>::identity() * l2;
        let ns = match solve_spd6(&m, &(j * t0)) {
            Some(x) => t0 - j.transpose() * x,
            None => JointVec::zeros(),
        };
        let mut t = self.bias(s) + task + ns;
        for x in t.iter_mut().skip(n) {
            *x = 0.0;
        }
        t
    }

    /// Torque rate (safe stop's own, faster one in safe stop), then
    /// magnitude; both hold because the previous torque is within range.
    fn limit(&self, raw: JointVec) -> JointVec {
        let rate = if self.mode == Mode::SafeStop {
            &self.cfg.safe_torque_rate
        } else {
            &self.cfg.torque_rate
        };
        let mut t = JointVec::zeros();
        for i in 0..self.chain.dof().min(MAX_JOINTS) {
            let step = rate[i] * self.cfg.dt;
            let prev = self.tau_prev[i];
            let r = raw[i].clamp(prev - step, prev + step);
            t[i] = r.clamp(-self.tau_max[i], self.tau_max[i]);
        }
        t
    }
}

/// First-order filter step on the rotation group (`a` small): slerp by `a`
/// along the shortest arc, without nalgebra's panic at 180 degrees.
fn slerp_small(
    from: &UnitQuaternion<f32>,
    to: &UnitQuaternion<f32>,
    a: f32,
) -> UnitQuaternion<f32> {
    let mut rel = from.inverse() * to;
    if rel.coords.w < 0.0 {
        rel = UnitQuaternion::new_unchecked(-rel.into_inner());
    }
    from * UnitQuaternion::from_scaled_axis(rel.scaled_axis() * a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kin::{joint_vec, panda};
    use crate::plant::Plant;
    use nalgebra::Translation3;
    use proptest::prelude::*;

    fn home() -> JointVec {
        crate::kin::panda_ready()
    }

    fn state(q: JointVec, stamp: u32) -> ArmState {
        ArmState {
            q,
            dq: JointVec::zeros(),
            coriolis: JointVec::zeros(),
            stamp,
        }
    }

    #[test]
    fn ldlt_solves_like_lu() {
        let j = panda().jacobian(&panda().fk(&home()));
        let m: SMatrix<f32, 6, 6> = j * j.transpose() + SMatrix::<f32, 6, 6>::identity() * 0.04;
        let b = Vector6::new(1.0, -2.0, 0.5, 0.3, 0.0, -1.0);
        let x = solve_spd6(&m, &b).unwrap();
        assert!((m * x - b).norm() < 1e-4, "{}", m * x - b);
        assert!(solve_spd6(&SMatrix::<f32, 6, 6>::zeros(), &b).is_none());
    }

    #[test]
    fn orientation_error_is_restoring_and_hemisphere_blind() {
        let d = UnitQuaternion::identity();
        let c = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2);
        let e = orientation_error(&c, &d);
        // Rotated +z: the error points +z, so -K e turns it back.
        assert!(e.z > 0.09 && e.x.abs() < 1e-6 && e.y.abs() < 1e-6, "{e}");
        let flipped = UnitQuaternion::new_unchecked(-c.into_inner());
        assert!((orientation_error(&flipped, &d) - e).norm() < 1e-6);
    }

    #[test]
    fn holds_and_tracks_a_cartesian_target_on_a_simulated_arm() {
        let chain = panda();
        let mut c = Controller::new(chain.clone(), Config::panda());
        let mut arm = Plant::panda_like(home());
        c.start().unwrap();
        let start_pose = chain.fk(&home()).tool;
        let target = Pose::from_parts(
            Translation3::from(start_pose.translation.vector + Vector3::new(0.05, -0.05, 0.05)),
            start_pose.rotation * UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2),
        );
        c.push(Waypoint::Cartesian {
            pose: target,
            min_duration: 0.5,
        })
        .unwrap();
        let mut out = None;
        for tick in 0..4000u32 {
            c.heartbeat();
            let o = c.step(&arm.state(tick));
            arm.apply(&o.tau, 1e-3);
            out = Some(o);
        }
        let o = out.unwrap();
        assert!(o.faults.is_empty(), "{:?}", o.faults);
        let pos_err = (o.tool.translation.vector - target.translation.vector).norm();
        let rot_err = o.tool.rotation.angle_to(&target.rotation);
        // Stated tolerance: 5 mm and 0.05 rad after 4 s (no gravity error in this plant).
        assert!(pos_err < 5e-3, "position error {pos_err}");
        assert!(rot_err < 0.05, "rotation error {rot_err}");
    }

    /// A joint held 0.01 rad inside its upper limit while an outside torque
    /// (a contact) pushes it outward; the final `q` and the faults.
    fn pushed_toward_a_limit(cfg: Config) -> (f32, f32, Faults) {
        let chain = panda();
        let upper = chain.limits()[5].upper;
        let mut c = Controller::new(chain, cfg);
        let mut q = home();
        q[5] = upper - 0.01;
        let mut arm = Plant::panda_like(q);
        c.set_hold_mode(Mode::Joint);
        c.start().unwrap();
        for tick in 0..3000u32 {
            c.heartbeat();
            let o = c.step(&arm.state(tick));
            let mut tau = o.tau;
            tau[5] += 4.0;
            arm.apply(&tau, 1e-3);
        }
        (arm.q[5], upper, c.faults())
    }

    #[test]
    fn the_limit_barrier_keeps_a_pushed_joint_off_its_limit() {
        let (q, upper, faults) = pushed_toward_a_limit(Config::panda());
        assert!(faults.is_empty(), "{faults:?}");
        assert!(q < upper, "{q} >= {upper}");
        // Without it the same push ends in a safe stop at the limit.
        let off = Config {
            limit_margin: 0.0,
            ..Config::panda()
        };
        let (_, _, faults) = pushed_toward_a_limit(off);
        assert!(faults.has(Faults::JOINT_LIMIT), "{faults:?}");
    }

    #[test]
    fn tracks_joint_waypoints() {
        let mut c = Controller::new(panda(), Config::panda());
        let mut arm = Plant::panda_like(home());
        c.start().unwrap();
        let mut goal = home();
        goal[0] += 0.4;
        goal[3] += 0.3;
        c.push(Waypoint::Joint {
            q: goal,
            min_duration: 0.0,
        })
        .unwrap();
        for tick in 0..4000u32 {
            c.heartbeat();
            let o = c.step(&arm.state(tick));
            arm.apply(&o.tau, 1e-3);
        }
        let err = (arm.q - goal).norm();
        assert!(err < 2e-3, "joint error {err}");
        assert_eq!(c.mode(), Mode::Joint);
    }

    #[test]
    fn an_outside_watchdog_latches_until_start() {
        let mut c = Controller::new(panda(), Config::panda());
        c.start().unwrap();
        c.step(&state(home(), 0));
        c.trip_watchdog();
        assert!(c.faults().has(Faults::WATCHDOG));
        assert_eq!(c.step(&state(home(), 1)).mode, Mode::SafeStop);
        c.start().unwrap();
        c.heartbeat();
        assert!(c.step(&state(home(), 2)).faults.is_empty());
    }

    #[test]
    fn faults_latch_safe_stop() {
        let mut c = Controller::new(panda(), Config::panda());
        c.start().unwrap();
        c.step(&state(home(), 0));
        // Watchdog: no heartbeat for 50 cycles.
        for t in 1..=51 {
            c.step(&state(home(), t));
        }
        assert!(c.faults().has(Faults::WATCHDOG));
        assert_eq!(c.mode(), Mode::SafeStop);
        assert_eq!(
            c.push(Waypoint::Joint {
                q: home(),
                min_duration: 0.0
            }),
            Err(CommandError::SafeStopped)
        );
        c.start().unwrap();
        c.heartbeat();
        let mut q = home();
        q[3] = 0.5; // above joint 4's upper limit
        assert!(c.step(&state(q, 100)).faults.has(Faults::JOINT_LIMIT));
        c.start().unwrap();
        for _ in 0..25 {
            c.heartbeat();
            c.step(&state(home(), 200));
        }
        assert!(c.faults().has(Faults::STALE_STATE));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn torque_stays_within_limits_whatever_the_input(
            seq in proptest::collection::vec(
                (proptest::collection::vec(prop_oneof![
                    4 => -4.0f32..4.0,
                    1 => Just(f32::NAN),
                    1 => Just(f32::INFINITY),
                    1 => Just(f32::NEG_INFINITY),
                    1 => -1e30f32..1e30,
                ], 21), any::<bool>(), 0u8..7),
                1..60),
        ) {
            let chain = panda();
            let cfg = Config::panda();
            let mut c = Controller::new(chain.clone(), cfg);
            c.start().unwrap();
            let mut prev = JointVec::zeros();
            for (i, (v, hb, cmd)) in seq.iter().enumerate() {
                let s = ArmState {
                    q: joint_vec(&v[0..7]),
                    dq: joint_vec(&v[7..14]),
                    coriolis: joint_vec(&v[14..21]),
                    stamp: i as u32,
                };
                if *hb { c.heartbeat(); }
                match cmd {
                    1 => { let _ = c.push(Waypoint::Joint { q: home(), min_duration: 0.0 }); }
                    2 => { let _ = c.start(); }
                    4 => c.estop(),
                    5 => c.reset_estop(),
                    6 => { let _ = c.set_watchdog(v[1]); }
                    3 => { let _ = c.set_cartesian_gains(CartesianGains { translational: v[0].abs() * 1e3, rotational: 5.0, nullspace: 1.0 }); }
                    _ => {}
                }
                let o = c.step(&s);
                let bad = !finite_n(&s.q, 7) || !finite_n(&s.dq, 7) || !finite_n(&s.coriolis, 7);
                if bad { prop_assert_eq!(o.mode, Mode::SafeStop); }
                for j in 0..7 {
                    let lim = chain.limits()[j].effort;
                    prop_assert!(o.tau[j].is_finite());
                    prop_assert!(o.tau[j].abs() <= lim);
                    let rate = if o.mode == Mode::SafeStop { cfg.safe_torque_rate } else { cfg.torque_rate };
                    prop_assert!((o.tau[j] - prev[j]).abs() <= rate[j] * cfg.dt * 1.0001);
                    if o.mode == Mode::SafeStop {
                        // Bounded bias plus damping only: never more than the bias bound
                        // against the measured motion.
                        let v = s.dq[j];
                        if v.is_finite() && o.tau[j].abs() < lim - 1e-3 && (o.tau[j] - prev[j]).abs() < rate[j] * cfg.dt * 0.999 {
                            prop_assert!((o.tau[j] + cfg.safe_damping[j] * v).abs() <= cfg.safe_bias_limit[j] + 1e-2);
                        }
                    }
                }
                prop_assert_eq!(o.tau[7], 0.0);
                prev = o.tau;
            }
        }
    }
}
