/* twolink_rig.h -- the rig behind one small I/O interface, for twolink_run.c.
 *
 * Two implementations ship beside it: rig_udp.c (protocol v1 over UDP, docs/deploy.md: a
 * rig emulator such as `twolink rig serve`, or a bridge to your drives that speaks it) and
 * rig_stub.c (a documented skeleton to fill in with your own drives' I/O). Link exactly one.
 *
 * Units: time [ns] on the rig's clock, angles [rad] (from the upward vertical, joint 2
 * relative to link 1), torque [N m] at the joint.
 */
#ifndef TWOLINK_RIG_H
#define TWOLINK_RIG_H

#include <stddef.h>
#include <stdint.h>

typedef struct twolink_rig twolink_rig; /* opaque: each implementation defines it */

/* One sensor sample: its instant on the rig's clock [ns] and the sensed angles [rad]. */
typedef struct twolink_rig_sample {
    int64_t t_ns;
    double q[2];
} twolink_rig_sample;

/* What the rig said when the run started. */
typedef struct twolink_rig_start {
    double q0[2];       /* the plant's start [rad] */
    double dq0[2];      /* [rad/s] */
    int64_t control_ns; /* the rig's control and sensing periods [ns] */
    int64_t sense_ns;
    int lockstep;       /* 1: the rig advances one control period per twolink_rig_write */
} twolink_rig_start;

/* Counters of the link, for the runner's statistics. */
typedef struct twolink_rig_counters {
    long messages_lost;  /* gaps in the rig's sequence numbers */
    long duplicates;     /* messages received twice (dropped) */
    long reordered;      /* messages older than one already received (dropped) */
} twolink_rig_counters;

/* Return codes of twolink_rig_read and twolink_rig_write (>= 0: fine). */
#define TWOLINK_RIG_CLOSED (-1)      /* the rig said BYE or ERROR (twolink_rig_error says) */
#define TWOLINK_RIG_IO (-2)          /* a send or receive failed */
#define TWOLINK_RIG_INTERRUPTED (-3) /* a signal arrived while waiting */

/* Connect to the rig at uri, announce the periods [ns] this runner was built for, and wait
 * up to timeout_s for its start. NULL on failure, with the reason in err. */
twolink_rig *twolink_rig_open(const char *uri, int64_t control_ns, int64_t sense_ns,
                              double timeout_s, twolink_rig_start *start, char *err,
                              size_t err_len);

/* Read the samples that arrived: wait up to timeout_ns (0: do not wait) for the first
 * message of samples, then take every one already there. Writes at most max samples to out
 * in the order received; returns how many (0: none came), or a TWOLINK_RIG_* code. */
int twolink_rig_read(twolink_rig *rig, twolink_rig_sample *out, int max, int64_t timeout_ns);

/* Command torque tau [N m] for control step k; stop = 1 marks the final (zero) command.
 * 0, or a TWOLINK_RIG_* code. */
int twolink_rig_write(twolink_rig *rig, uint64_t k, const double tau[2], int stop);

/* The reason of the last TWOLINK_RIG_CLOSED / TWOLINK_RIG_IO, as text. */
const char *twolink_rig_error(const twolink_rig *rig);

/* The link's counters so far. */
void twolink_rig_counters_get(const twolink_rig *rig, twolink_rig_counters *c);

/* Say goodbye (reason: the runner's exit code; text: why) and release the rig. */
void twolink_rig_close(twolink_rig *rig, int reason, const char *text);

#endif /* TWOLINK_RIG_H */
