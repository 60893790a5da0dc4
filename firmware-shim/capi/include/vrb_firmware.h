/* vrb_firmware.h: vrb-core's impedance controller for C firmware.
 *
 * Link libvrb_capi.a (built for the host or for thumbv7em-none-eabihf).
 * No heap: give the controller vrb_controller_size() bytes aligned to
 * vrb_controller_align() (a static buffer). Call vrb_controller_step() once
 * per control period (1 kHz) and vrb_controller_heartbeat() at least every
 * 50 ms, or the watchdog latches safe stop (pure damping) until the next
 * vrb_controller_start(). Every function returns VRB_OK or a negative
 * VRB_ERR_* code; none aborts on bad input.
 *
 * Kept in sync with capi/src/lib.rs by tests/tests/c_header.rs (function
 * names) and by capi/tests/control_step.c (struct sizes, at run time).
 */
#ifndef VRB_FIRMWARE_H
#define VRB_FIRMWARE_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define VRB_ABI_VERSION 2u

#define VRB_OK 0
#define VRB_ERR_NULL (-1)
#define VRB_ERR_ALIGN (-2)
#define VRB_ERR_SIZE (-3)
#define VRB_ERR_QUEUE_FULL (-4)
#define VRB_ERR_OUT_OF_LIMITS (-5)
#define VRB_ERR_NON_FINITE (-6)
#define VRB_ERR_TOO_LONG (-7)
#define VRB_ERR_SAFE_STOPPED (-8)
#define VRB_ERR_ESTOP_LATCHED (-9)    /* start refused until vrb_controller_reset_estop */
#define VRB_ERR_OUT_OF_WORKSPACE (-10)
#define VRB_ERR_BAD_WATCHDOG (-11)   /* outside 10 to 250 ms */

#define VRB_MODE_IDLE 0u
#define VRB_MODE_JOINT 1u
#define VRB_MODE_CARTESIAN 2u
#define VRB_MODE_SAFE_STOP 3u

#define VRB_FAULT_NON_FINITE (1u << 0)
#define VRB_FAULT_JOINT_LIMIT (1u << 1)
#define VRB_FAULT_STALE_STATE (1u << 2)
#define VRB_FAULT_WATCHDOG (1u << 3)
#define VRB_FAULT_ESTOP (1u << 4)
#define VRB_FAULT_VELOCITY (1u << 5)
#define VRB_FAULT_TRACKING (1u << 6)
#define VRB_FAULT_SEGMENT_TOO_LONG (1u << 7)

/* The measured state for one cycle; 8 joint slots, unused ones zero. */
typedef struct VrbArmState {
    float q[8];        /* rad */
    float dq[8];       /* rad/s */
    float coriolis[8]; /* bias torques to compensate, Nm */
    uint32_t stamp;    /* must advance every cycle */
} VrbArmState;

/* What one cycle commands. */
typedef struct VrbOutput {
    float tau[8];                  /* Nm, within limits and rate-limited */
    float tool_position[3];        /* m, base frame */
    float tool_quaternion_wxyz[4];
    uint32_t mode;                 /* VRB_MODE_* */
    uint32_t faults;               /* VRB_FAULT_* bits */
} VrbOutput;

typedef struct VrbController VrbController;

size_t vrb_controller_size(void);
size_t vrb_controller_align(void);
/* 0: sizeof(VrbArmState), 1: sizeof(VrbOutput) as the library sees them. */
size_t vrb_abi_sizeof(uint32_t which);
uint32_t vrb_abi_version(void);

int32_t vrb_controller_init_panda(uint8_t *mem, size_t len);
int32_t vrb_controller_start(VrbController *c);
int32_t vrb_controller_heartbeat(VrbController *c);
int32_t vrb_controller_estop(VrbController *c);
int32_t vrb_controller_reset_estop(VrbController *c);
int32_t vrb_controller_set_watchdog_ms(VrbController *c, uint32_t ms);
int32_t vrb_controller_push_joint(VrbController *c, const float q[8], float min_duration);
int32_t vrb_controller_push_cartesian(VrbController *c, const float position[3],
                                      const float quaternion_wxyz[4], float min_duration);
int32_t vrb_controller_step(VrbController *c, const VrbArmState *state, VrbOutput *out);

#ifdef __cplusplus
}
#endif

#endif /* VRB_FIRMWARE_H */
