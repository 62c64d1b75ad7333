/* rig_stub.c -- twolink_rig.h for your own drives: a documented skeleton to fill in.
 *
 * Build the runner with it instead of rig_udp.c: `make twolink_run_stub`. As shipped it
 * compiles and refuses to start (twolink_rig_open says what to do), so nothing moves until
 * you have written the four functions below for your hardware. The runner (twolink_run.c)
 * calls them from its real-time loop, so keep them short and non-blocking beyond the
 * timeouts they are given:
 *
 *   twolink_rig_open   once: open the drives and the encoders, put the drives in torque mode
 *                      with ZERO torque, read the arm's angles q0 [rad] (from the upward
 *                      vertical, joint 2 relative to link 1; docs/design.md section 1) and
 *                      set start->q0 (start->dq0 = 0 at rest), start->control_ns and
 *                      start->sense_ns to the periods you run at (the runner checks them
 *                      against the ones it was built for), start->lockstep = 0.
 *   twolink_rig_read   every control period: the angle samples taken since the last call,
 *                      each with its instant on a monotonic clock [ns] (e.g. the encoder
 *                      interface's timestamp, or clock_gettime(CLOCK_MONOTONIC) when you
 *                      read it). Return 0 when there is no new sample: the runner's watchdog
 *                      counts the periods without one.
 *   twolink_rig_write  every control period: command the joint torques tau [N m] (after
 *                      the harmonic drive; positive in the direction of positive angle).
 *                      The runner has already limited them to TWOLINK_RUN_TORQUE_LIMIT_1/2.
 *                      stop = 1 is the last command (zero torque): keep the drives at zero.
 *   twolink_rig_close  command zero torque, disable the drives, release everything.
 *
 * The runner stops with zero torque on its own faults (watchdog, end stops, non-finite
 * angles, controller fault, SIGINT/SIGTERM); your drive should ALSO stop on its own when
 * twolink_rig_write stops coming (a drive-side watchdog), since a crashed process sends
 * nothing.
 */
#define _POSIX_C_SOURCE 200809L

#include <stdio.h>
#include <stdlib.h>

#include "twolink_rig.h"

struct twolink_rig {
    int unused; /* your drives' handles */
};

twolink_rig *twolink_rig_open(const char *uri, int64_t control_ns, int64_t sense_ns,
                              double timeout_s, twolink_rig_start *start, char *err,
                              size_t err_len)
{
    (void)uri;
    (void)control_ns;
    (void)sense_ns;
    (void)timeout_s;
    (void)start;
    snprintf(err, err_len, "rig_stub.c is a skeleton: fill in its functions for your drives "
             "(see its first comment), or build with rig_udp.c (make twolink_run)");
    return NULL;
}

int twolink_rig_read(twolink_rig *rig, twolink_rig_sample *out, int max, int64_t timeout_ns)
{
    (void)rig;
    (void)out;
    (void)max;
    (void)timeout_ns;
    return 0; /* TODO: the samples since the last call */
}

int twolink_rig_write(twolink_rig *rig, uint64_t k, const double tau[2], int stop)
{
    (void)rig;
    (void)k;
    (void)tau;
    (void)stop;
    return 0; /* TODO: command tau to the drives */
}

const char *twolink_rig_error(const twolink_rig *rig)
{
    (void)rig;
    return "rig_stub.c: not filled in";
}

void twolink_rig_counters_get(const twolink_rig *rig, twolink_rig_counters *c)
{
    (void)rig;
    c->messages_lost = 0;
    c->duplicates = 0;
    c->reordered = 0;
}

void twolink_rig_close(twolink_rig *rig, int reason, const char *text)
{
    (void)reason;
    (void)text;
    free(rig); /* TODO: zero torque, disable the drives */
}
