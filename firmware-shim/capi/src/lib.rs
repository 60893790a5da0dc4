//! vrb-core's impedance controller behind a C ABI, for existing C firmware.
//!
//! No heap: the caller gives the storage (`vrb_controller_size()` bytes,
//! aligned to `vrb_controller_align()`), typically a static buffer. Every
//! function checks its pointers and returns a `VRB_*` status code; none can
//! panic on input. The header is `include/vrb_firmware.h`; a test in the main
//! workspace checks that it declares exactly the functions defined here, and
//! the C example checks the struct sizes at run time.
#![no_std]

use core::mem::{align_of, size_of};
use vrb_core::control::{ArmState, CommandError, Config, Controller, Mode};
use vrb_core::kin::{JointVec, panda};
use vrb_core::traj::{TrajError, Waypoint};

/// Success.
pub const VRB_OK: i32 = 0;
/// A pointer was null.
pub const VRB_ERR_NULL: i32 = -1;
/// The storage is misaligned.
pub const VRB_ERR_ALIGN: i32 = -2;
/// The storage is too small.
pub const VRB_ERR_SIZE: i32 = -3;
/// The waypoint queue is full.
pub const VRB_ERR_QUEUE_FULL: i32 = -4;
/// A waypoint is outside the joint limits.
pub const VRB_ERR_OUT_OF_LIMITS: i32 = -5;
/// A number is NaN or infinite (or a duration negative).
pub const VRB_ERR_NON_FINITE: i32 = -6;
/// The segment would be too long.
pub const VRB_ERR_TOO_LONG: i32 = -7;
/// Motion refused in safe stop.
pub const VRB_ERR_SAFE_STOPPED: i32 = -8;
/// Start refused: the e-stop is latched until `vrb_controller_reset_estop`.
pub const VRB_ERR_ESTOP_LATCHED: i32 = -9;
/// A Cartesian waypoint outside the workspace box.
pub const VRB_ERR_OUT_OF_WORKSPACE: i32 = -10;
/// A watchdog time outside 10 to 250 ms.
pub const VRB_ERR_BAD_WATCHDOG: i32 = -11;

/// Version of this ABI (bumped on any change to the header).
pub const VRB_ABI_VERSION: u32 = 2;

/// The measured state for one cycle (8 joint slots; unused ones zero).
#[repr(C)]
#[derive(Clone, Copy)]
pub struct VrbArmState {
    /// Joint positions, rad.
    pub q: [f32; 8],
    /// Joint velocities, rad/s.
    pub dq: [f32; 8],
    /// Bias torques to compensate, Nm.
    pub coriolis: [f32; 8],
    /// Measurement counter (must advance every cycle).
    pub stamp: u32,
}

/// What one cycle commands.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct VrbOutput {
    /// Torques, Nm (within limits, rate-limited).
    pub tau: [f32; 8],
    /// Tool position in the base frame, m.
    pub tool_position: [f32; 3],
    /// Tool orientation, w x y z.
    pub tool_quaternion_wxyz: [f32; 4],
    /// 0 idle, 1 joint, 2 Cartesian, 3 safe stop.
    pub mode: u32,
    /// Fault bits (vrb-core `Faults`).
    pub faults: u32,
}

/// The opaque controller (lives in caller storage).
pub struct VrbController(Controller);

fn code(e: CommandError) -> i32 {
    match e {
        CommandError::Traj(TrajError::QueueFull) => VRB_ERR_QUEUE_FULL,
        CommandError::Traj(TrajError::OutOfLimits(_)) => VRB_ERR_OUT_OF_LIMITS,
        CommandError::Traj(TrajError::NonFinite) | CommandError::BadGains => VRB_ERR_NON_FINITE,
        CommandError::Traj(TrajError::TooLong) => VRB_ERR_TOO_LONG,
        CommandError::SafeStopped => VRB_ERR_SAFE_STOPPED,
        CommandError::EStopLatched => VRB_ERR_ESTOP_LATCHED,
        CommandError::Traj(TrajError::OutOfWorkspace) => VRB_ERR_OUT_OF_WORKSPACE,
        CommandError::BadWatchdog => VRB_ERR_BAD_WATCHDOG,
    }
}

/// Bytes of storage a controller needs.
#[unsafe(no_mangle)]
pub extern "C" fn vrb_controller_size() -> usize {
    size_of::<VrbController>()
}

/// Alignment the storage needs.
#[unsafe(no_mangle)]
pub extern "C" fn vrb_controller_align() -> usize {
    align_of::<VrbController>()
}

/// `sizeof` of the ABI structs: 0 VrbArmState, 1 VrbOutput (0 for others).
#[unsafe(no_mangle)]
pub extern "C" fn vrb_abi_sizeof(which: u32) -> usize {
    match which {
        0 => size_of::<VrbArmState>(),
        1 => size_of::<VrbOutput>(),
        _ => 0,
    }
}

/// [`VRB_ABI_VERSION`].
#[unsafe(no_mangle)]
pub extern "C" fn vrb_abi_version() -> u32 {
    VRB_ABI_VERSION
}

/// Builds a Franka Panda controller (1 kHz, default gains) in `mem`.
///
/// # Safety
/// `mem` must point to `len` writable bytes that outlive every use of the controller.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vrb_controller_init_panda(mem: *mut u8, len: usize) -> i32 {
    if mem.is_null() {
        return VRB_ERR_NULL;
    }
    if !(mem as usize).is_multiple_of(align_of::<VrbController>()) {
        return VRB_ERR_ALIGN;
    }
    if len < size_of::<VrbController>() {
        return VRB_ERR_SIZE;
    }
    // SAFETY: non-null, aligned and large enough (checked); the caller owns it.
    unsafe {
        core::ptr::write(
            mem as *mut VrbController,
            VrbController(Controller::new(panda(), Config::panda())),
        )
    };
    VRB_OK
}

/// The controller in caller storage, if the pointer is non-null.
///
/// # Safety
/// `c` must be null or point to a controller made by `vrb_controller_init_panda`.
unsafe fn ctrl<'a>(c: *mut VrbController) -> Option<&'a mut Controller> {
    // SAFETY: per the caller's contract.
    unsafe { c.as_mut().map(|c| &mut c.0) }
}

/// Clears faults and starts holding the current state; arms the watchdog.
/// After an e-stop: `VRB_ERR_ESTOP_LATCHED` until `vrb_controller_reset_estop`.
///
/// # Safety
/// `c` must be null or a controller from `vrb_controller_init_panda`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vrb_controller_start(c: *mut VrbController) -> i32 {
    // SAFETY: per the contract.
    match unsafe { ctrl(c) } {
        Some(c) => c.start().map_or_else(code, |()| VRB_OK),
        None => VRB_ERR_NULL,
    }
}

/// Releases a latched e-stop (the arm stays in safe stop until start).
///
/// # Safety
/// As [`vrb_controller_start`].
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vrb_controller_reset_estop(c: *mut VrbController) -> i32 {
    // SAFETY: per the contract.
    match unsafe { ctrl(c) } {
        Some(c) => {
            c.reset_estop();
            VRB_OK
        }
        None => VRB_ERR_NULL,
    }
}

/// Sets the watchdog time in milliseconds (10 to 250; 0 and others are
/// refused with `VRB_ERR_BAD_WATCHDOG`).
///
/// # Safety
/// As [`vrb_controller_start`].
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vrb_controller_set_watchdog_ms(c: *mut VrbController, ms: u32) -> i32 {
    // SAFETY: per the contract.
    match unsafe { ctrl(c) } {
        Some(c) => c
            .set_watchdog(ms as f32 * 1e-3)
            .map_or_else(code, |()| VRB_OK),
        None => VRB_ERR_NULL,
    }
}

/// Feeds the watchdog (50 ms by default).
///
/// # Safety
/// As [`vrb_controller_start`].
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vrb_controller_heartbeat(c: *mut VrbController) -> i32 {
    // SAFETY: per the contract.
    match unsafe { ctrl(c) } {
        Some(c) => {
            c.heartbeat();
            VRB_OK
        }
        None => VRB_ERR_NULL,
    }
}

/// Latched safe stop.
///
/// # Safety
/// As [`vrb_controller_start`].
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vrb_controller_estop(c: *mut VrbController) -> i32 {
    // SAFETY: per the contract.
    match unsafe { ctrl(c) } {
        Some(c) => {
            c.estop();
            VRB_OK
        }
        None => VRB_ERR_NULL,
    }
}

/// Queues a joint waypoint (`q`: 8 floats).
///
/// # Safety
/// As [`vrb_controller_start`]; `q` null or 8 readable floats.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vrb_controller_push_joint(
    c: *mut VrbController,
    q: *const f32,
    min_duration: f32,
) -> i32 {
    // SAFETY: per the contract.
    let (Some(c), Some(q)) = (unsafe { ctrl(c) }, unsafe { q.cast::<[f32; 8]>().as_ref() }) else {
        return VRB_ERR_NULL;
    };
    match c.push(Waypoint::Joint {
        q: JointVec::from(*q),
        min_duration,
    }) {
        Ok(()) => VRB_OK,
        Err(e) => code(e),
    }
}

/// Queues a Cartesian waypoint of the tool (`position`: 3 floats, m;
/// `quaternion_wxyz`: 4 floats, normalised here).
///
/// # Safety
/// As [`vrb_controller_start`]; the arrays null or readable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vrb_controller_push_cartesian(
    c: *mut VrbController,
    position: *const f32,
    quaternion_wxyz: *const f32,
    min_duration: f32,
) -> i32 {
    // SAFETY: per the contract.
    let refs = unsafe {
        (
            ctrl(c),
            position.cast::<[f32; 3]>().as_ref(),
            quaternion_wxyz.cast::<[f32; 4]>().as_ref(),
        )
    };
    let (Some(c), Some(p), Some(q)) = refs else {
        return VRB_ERR_NULL;
    };
    let Some(pose) = vrb_core::kin::pose_from_wxyz(p, q) else {
        return VRB_ERR_NON_FINITE;
    };
    match c.push(Waypoint::Cartesian { pose, min_duration }) {
        Ok(()) => VRB_OK,
        Err(e) => code(e),
    }
}

/// One control cycle: `state` in, `out` written.
///
/// # Safety
/// As [`vrb_controller_start`]; `state` readable, `out` writable (or null).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vrb_controller_step(
    c: *mut VrbController,
    state: *const VrbArmState,
    out: *mut VrbOutput,
) -> i32 {
    // SAFETY: per the contract.
    let refs = unsafe { (ctrl(c), state.as_ref(), out.as_mut()) };
    let (Some(c), Some(s), Some(o)) = refs else {
        return VRB_ERR_NULL;
    };
    let r = c.step(&ArmState {
        q: JointVec::from(s.q),
        dq: JointVec::from(s.dq),
        coriolis: JointVec::from(s.coriolis),
        stamp: s.stamp,
    });
    o.tau.copy_from_slice(r.tau.as_slice());
    let t = r.tool.translation.vector;
    o.tool_position = [t.x, t.y, t.z];
    let q = r.tool.rotation.into_inner();
    o.tool_quaternion_wxyz = [q.w, q.i, q.j, q.k];
    o.mode = match r.mode {
        Mode::Idle => 0,
        Mode::Joint => 1,
        Mode::Cartesian => 2,
        Mode::SafeStop => 3,
    };
    o.faults = r.faults.0 as u32;
    VRB_OK
}

#[cfg(not(test))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    // Unreachable from input (every entry point checks it); stop here if ever reached.
    loop {
        core::hint::spin_loop();
    }
}
