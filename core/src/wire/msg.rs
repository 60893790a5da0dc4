//! The messages. Joint vectors are `[f32; 8]` (entries beyond the arm's
//! degrees of freedom are zero); lengths in metres, angles in radians,
//! quaternions `w, x, y, z`, times in seconds unless a name says otherwise.

use crate::control::{Faults, Mode};
use crate::kin::MAX_JOINTS;
use serde::{Deserialize, Serialize};

/// Bytes of an image crop one [`HostMsg::ImageChunk`] carries at most.
pub const IMAGE_CHUNK: usize = 256;

/// A joint-space vector on the wire.
pub type Joints = [f32; MAX_JOINTS];

/// A frame's header and body.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct Envelope<M> {
    /// [`super::PROTOCOL_VERSION`] of the sender.
    pub version: u8,
    /// Sender's sequence number (wraps).
    pub seq: u16,
    pub msg: M,
}

/// Which law holds the arm when no waypoint runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum HoldMode {
    /// Joint impedance.
    Joint,
    /// Cartesian impedance.
    Cartesian,
}

/// Host to controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub enum HostMsg {
    /// Feeds the controller's watchdog.
    Heartbeat,
    /// Selects the holding law.
    SetHoldMode(HoldMode),
    /// Joint impedance gains (stiffness Nm/rad, damping Nm s/rad).
    SetJointGains {
        /// Stiffness.
        k: Joints,
        /// Damping.
        d: Joints,
    },
    /// Cartesian impedance gains (N/m, Nm/rad, nullspace Nm/rad).
    SetCartesianGains {
        /// Translational stiffness.
        translational: f32,
        /// Rotational stiffness.
        rotational: f32,
        /// Nullspace stiffness.
        nullspace: f32,
    },
    /// Appends a joint waypoint.
    PushJoint {
        /// Joint positions.
        q: Joints,
        /// Shortest duration of the segment.
        min_duration: f32,
    },
    /// Appends a Cartesian waypoint of the tool in the base frame.
    PushCartesian {
        /// Position, metres.
        position: [f32; 3],
        /// Orientation, unit quaternion `w, x, y, z`.
        quaternion_wxyz: [f32; 4],
        /// Shortest duration of the segment.
        min_duration: f32,
    },
    /// Gripper target.
    Gripper {
        /// Opening between the fingers, metres.
        width: f32,
        /// Grasp force, newtons (0: position control).
        force: f32,
    },
    /// Clears faults and starts holding the current state (refused with
    /// [`ErrorCode::EStopLatched`] until [`HostMsg::ResetEStop`] after an e-stop).
    Start,
    /// Drops queued waypoints and holds the current reference.
    Stop,
    /// Latched safe stop.
    EStop,
    /// State of an external arm for this cycle (hardware in the loop); the
    /// controller answers with [`CtrlMsg::Torques`].
    ArmState {
        /// Positions.
        q: Joints,
        /// Velocities.
        dq: Joints,
        /// Bias torques to compensate.
        coriolis: Joints,
        /// Measurement counter.
        stamp: u32,
    },
    /// Safe stop when no message arrives for this long; outside
    /// [`crate::control::WATCHDOG_S`] (10 to 250 ms; 0 included) it is
    /// refused with [`ErrorCode::BadWatchdog`].
    SetWatchdog {
        /// Timeout, milliseconds.
        timeout_ms: u16,
    },
    /// Send [`CtrlMsg::State`] every `every_cycles` control cycles (0: never).
    SetStateRate {
        /// Period in cycles.
        every_cycles: u16,
    },
    /// Part of an image crop (RGB, row-major) for [`HostMsg::Infer`].
    ImageChunk {
        /// Byte offset in the crop.
        offset: u32,
        data: heapless::Vec<u8, IMAGE_CHUNK>,
    },
    /// Runs the affordance network on the crop uploaded so far.
    Infer,
    /// Releases a latched e-stop (the arm stays in safe stop until [`HostMsg::Start`]).
    ResetEStop,
}

/// Control-cycle timing, in microseconds of the controller's clock.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CycleStats {
    /// The last cycle's compute time.
    pub last_us: f32,
    /// Longest compute time since start.
    pub max_us: f32,
    /// Ticks whose cycle started late (the previous one ran over).
    pub overruns: u32,
    /// Outgoing frames dropped because the transmit buffer was full.
    pub tx_dropped: u32,
}

/// The controller's state, sent at the configured rate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateReport {
    /// Control cycles since boot.
    pub tick: u32,
    /// Positions.
    pub q: Joints,
    /// Velocities.
    pub dq: Joints,
    /// Commanded torques.
    pub tau: Joints,
    /// Tool position in the base frame, metres.
    pub tool_position: [f32; 3],
    /// Tool orientation, `w, x, y, z`.
    pub tool_quaternion_wxyz: [f32; 4],
    /// Law in use.
    pub mode: Mode,
    /// Latched faults.
    pub faults: Faults,
    /// Waypoints queued plus running.
    pub queue_depth: u8,
    /// Gripper opening target, metres.
    pub gripper_width: f32,
    /// Cycle timing.
    pub cycle: CycleStats,
    /// Frames the controller dropped as malformed.
    pub bad_frames: u32,
}

/// Why the controller refused a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ErrorCode {
    /// The waypoint queue is full.
    QueueFull,
    /// Joint `u8` of a waypoint is outside its limits.
    OutOfLimits(u8),
    /// A number is NaN or infinite, or a duration negative.
    NonFinite,
    /// The segment would be longer than the planner allows.
    TooLong,
    /// A gain is negative or not finite.
    BadGains,
    /// Motion refused: the controller is in safe stop.
    SafeStopped,
    /// An image chunk falls outside the model's input crop.
    ImageBounds,
    /// The model could not run (no model, or its error).
    Model,
    /// An inference is running or queued: the crop cannot change now.
    Busy,
    /// A watchdog time outside 10 to 250 ms.
    BadWatchdog,
    /// `Start` refused: the e-stop is latched until [`HostMsg::ResetEStop`].
    EStopLatched,
    /// A Cartesian waypoint outside the controller's workspace box.
    OutOfWorkspace,
}

/// Controller to host.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub enum CtrlMsg {
    /// Periodic state.
    State(StateReport),
    /// The message with this sequence number was applied.
    Ack {
        /// Host sequence number.
        seq: u16,
    },
    /// The message with this sequence number was refused.
    Error {
        /// Host sequence number.
        seq: u16,
        code: ErrorCode,
    },
    /// Torques for an external arm, answering [`HostMsg::ArmState`].
    Torques {
        /// The state's stamp.
        stamp: u32,
        /// Commanded torques.
        tau: Joints,
        /// Law in use.
        mode: Mode,
        /// Latched faults.
        faults: Faults,
    },
    /// The network's raw integer outputs (bit-comparable with the host engine).
    Affordance {
        /// Contacts, normalised Q16 `(x, y)`.
        contacts: heapless::Vec<[i32; 2], { crate::affordance::MAX_CONTACTS }>,
        /// Waypoint integers `dx0, dy0, ...`.
        waypoints: heapless::Vec<i32, { 2 * crate::affordance::MAX_WAYPOINTS }>,
        /// Scale of the waypoint integers.
        waypoint_scale: f32,
        /// Zero point of the waypoint integers.
        waypoint_zero_point: i32,
        /// Controller clock microseconds the inference took.
        elapsed_us: u32,
    },
}
