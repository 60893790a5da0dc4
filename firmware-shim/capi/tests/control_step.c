/* Links libvrb_capi.a like existing C firmware would: checks the ABI, then
 * closes the loop over a simple simulated arm (per-joint inertia) and tracks a
 * Cartesian target; exits 0 on success. */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "vrb_firmware.h"

static _Alignas(16) uint8_t storage[16384];

int main(void) {
    if (vrb_abi_version() != VRB_ABI_VERSION || vrb_abi_sizeof(0) != sizeof(VrbArmState) ||
        vrb_abi_sizeof(1) != sizeof(VrbOutput)) {
        fprintf(stderr, "ABI mismatch between header and library\n");
        return 1;
    }
    if (vrb_controller_size() > sizeof storage || 16 % vrb_controller_align() != 0) {
        fprintf(stderr, "storage too small: need %zu\n", vrb_controller_size());
        return 1;
    }
    if (vrb_controller_init_panda(storage, 8) != VRB_ERR_SIZE || vrb_controller_start(NULL) != VRB_ERR_NULL) {
        fprintf(stderr, "bad arguments not refused\n");
        return 1;
    }
    if (vrb_controller_init_panda(storage, sizeof storage) != VRB_OK) return 1;
    VrbController *c = (VrbController *)storage;
    const float inertia[8] = {0.6f, 0.6f, 0.4f, 0.4f, 0.15f, 0.1f, 0.05f, 0.05f};
    VrbArmState s;
    memset(&s, 0, sizeof s);
    const float ready[7] = {0.0f, -0.785f, 0.0f, -2.356f, 0.0f, 1.571f, 0.785f};
    memcpy(s.q, ready, sizeof ready);
    VrbOutput o;
    vrb_controller_start(c);
    vrb_controller_step(c, &s, &o);
    float target[3] = {o.tool_position[0] + 0.05f, o.tool_position[1] - 0.04f, o.tool_position[2] + 0.03f};
    if (vrb_controller_push_cartesian(c, target, o.tool_quaternion_wxyz, 0.5f) != VRB_OK) return 1;
    const float nan_pos[3] = {NAN, 0.0f, 0.0f};
    if (vrb_controller_push_cartesian(c, nan_pos, o.tool_quaternion_wxyz, 0.5f) != VRB_ERR_NON_FINITE) return 1;
    for (uint32_t t = 1; t < 3000; t++) {
        s.stamp = t;
        vrb_controller_heartbeat(c);
        vrb_controller_step(c, &s, &o);
        for (int j = 0; j < 8; j++) {
            float acc = (o.tau[j] - 0.5f * s.dq[j]) / inertia[j];
            s.dq[j] += acc * 1e-3f;
            s.q[j] += s.dq[j] * 1e-3f;
        }
    }
    float e = 0.0f;
    for (int i = 0; i < 3; i++) e += (o.tool_position[i] - target[i]) * (o.tool_position[i] - target[i]);
    e = sqrtf(e);
    printf("C firmware link: controller %zu bytes, tool error %.2f mm after 3 s, mode %u, faults %#x\n",
           vrb_controller_size(), e * 1e3f, o.mode, o.faults);
    if (!(e < 5e-3f && o.mode == VRB_MODE_CARTESIAN && o.faults == 0)) return 1;
    /* The stops: no watchdog off, no start through an e-stop. */
    if (vrb_controller_set_watchdog_ms(c, 0) != VRB_ERR_BAD_WATCHDOG ||
        vrb_controller_set_watchdog_ms(c, 100) != VRB_OK) {
        fprintf(stderr, "watchdog range not enforced\n");
        return 1;
    }
    vrb_controller_estop(c);
    if (vrb_controller_start(c) != VRB_ERR_ESTOP_LATCHED) {
        fprintf(stderr, "start cleared an e-stop\n");
        return 1;
    }
    if (vrb_controller_reset_estop(c) != VRB_OK || vrb_controller_start(c) != VRB_OK) return 1;
    return 0;
}
