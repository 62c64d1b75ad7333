/* twolink_run.c -- the exported controller in a real-time loop against a rig.
 *
 *   twolink_run --rig udp://HOST:PORT --duration S [--log FILE.csv] [--stats FILE.json]
 *               [--residual | --law] [--watchdog N] [--no-rt] [--quiet]
 *
 * Every control period (TWOLINK_RUN_CONTROL_NS, an absolute deadline on CLOCK_MONOTONIC,
 * clock_nanosleep TIMER_ABSTIME) it reads the sensor samples that arrived, feeds each new one
 * to the law (twolink_sense), evaluates the reference (twolink_reference.c), computes the
 * torque (twolink_control, or twolink_residual_control for the exported residual agent),
 * limits it to TWOLINK_RUN_TORQUE_LIMIT_1/2 and writes it to the rig (twolink_rig.h). Against
 * a lockstep rig it runs at the rig's pace instead (one control period per message of
 * samples, no clock). SCHED_FIFO and mlockall are asked for and, where not permitted, the
 * runner says so and runs without. A period whose torque went out after the period's end is
 * an overrun (deadline_miss = 1 in the log); when the loop wakes more than a whole period
 * late it does not run the missed periods in a burst: it skips to the period running now
 * (periods_skipped in the statistics; k and t stay on the wall clock's grid). The watchdog
 * counts the periods run without a fresh sample.
 *
 * It stops with ZERO torque sent at once, the reason on stderr and as the log's last line
 * ("# stop: ..."), the log flushed and the statistics written, on each of (exit code):
 *   TWOLINK_EXIT_WATCHDOG   4  no fresh sample for TWOLINK_RUN_WATCHDOG_PERIODS periods
 *                              (lockstep: none within TWOLINK_RUN_LOCKSTEP_TIMEOUT_MS)
 *   TWOLINK_EXIT_ANGLE      5  a non-finite angle, or one beyond the software end stops
 *                              TWOLINK_RUN_Q<j>_MIN / _MAX
 *   TWOLINK_EXIT_CONTROLLER 6  the law latched a fault (twolink_fault) or gave a non-finite
 *                              torque
 *   TWOLINK_EXIT_RIG_CLOSED 7  the rig said BYE or ERROR before the end
 *   TWOLINK_EXIT_IO         8  a send, a receive or the log failed
 *   TWOLINK_EXIT_SIGINT   130  SIGINT;  TWOLINK_EXIT_SIGTERM 143  SIGTERM
 * and 0 at the end of the duration, 2 for bad arguments (one line), 3 when the rig cannot be
 * reached or refuses the runner's periods.
 *
 * The log is the rig-log format twolink identify reads (twolink_gym.riglog): t [s] (the
 * runner's clock since the start; against a lockstep rig the control instant k T_c), q1, q2
 * (the angles the law used [rad]), tau1, tau2 (the torque sent [N m]), q1_des, q2_des,
 * dq1_meas, dq2_meas, then the columns identify ignores: k, deadline_miss (1 when the torque
 * went out after the period's end), latency_us (from the period's release to the torque
 * sent), samples (new samples this period).
 *
 * C99 + POSIX; the only heap use is twolink_rig_open's, before the loop.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <math.h>
#include <sched.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/utsname.h>
#include <time.h>
#include <unistd.h>

#include "twolink_controller.h"
#include "twolink_reference.h"
#include "twolink_rig.h"
#include "twolink_run_config.h"
#if TWOLINK_RUN_HAS_RESIDUAL
#include "twolink_residual.h"
#endif

#define TWOLINK_EXIT_OK 0
#define TWOLINK_EXIT_USAGE 2
#define TWOLINK_EXIT_NO_RIG 3
#define TWOLINK_EXIT_WATCHDOG 4
#define TWOLINK_EXIT_ANGLE 5
#define TWOLINK_EXIT_CONTROLLER 6
#define TWOLINK_EXIT_RIG_CLOSED 7
#define TWOLINK_EXIT_IO 8
#define TWOLINK_EXIT_SIGINT 130
#define TWOLINK_EXIT_SIGTERM 143

#define MAX_SAMPLES 256          /* samples read per control period */
#define HIST_BIN_NS 250          /* latency histogram: 0.25 us bins ... */
#define HIST_BINS 200000         /* ... up to 50 ms; later ones in the last bin */
#define MAX_DURATION_S 1.0e6

static volatile sig_atomic_t g_signal = 0;

static void on_signal(int signo)
{
    g_signal = signo;
}

static int64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* Everything the loop keeps, in one place (static storage: no heap). */
typedef struct run {
    /* arguments */
    const char *rig_uri, *log_path, *stats_path;
    double duration;
    int use_residual, watchdog, no_rt, quiet;
    /* the rig and the law */
    twolink_rig *rig;
    twolink_rig_start start;
    twolink_rig_counters counters;
    twolink_state law;
#if TWOLINK_RUN_HAS_RESIDUAL
    twolink_residual_state res;
#endif
    FILE *log;
    /* real time */
    int fifo, locked;
    char rt_note[256];
    /* counters */
    long n_steps, steps_done, overruns, skipped, samples, samples_lost, stale_max;
    long duplicates;
    int64_t last_t_ns;
    int have_sample;
    double lat_max, lat_sum;
    uint32_t hist[HIST_BINS];
    /* the stop */
    int exit_code;
    char reason[320];
    double t_detect, t_zero_sent;
    long k_stop;
    int64_t t0;
} run;

static run R;

static void usage_line(void)
{
    fprintf(stderr, "usage: twolink_run --rig udp://HOST:PORT --duration S [--log FILE.csv] "
                    "[--stats FILE.json] [--residual | --law] [--watchdog N] [--no-rt] "
                    "[--quiet]\n");
}

static int bad_arg(const char *fmt, ...)
{
    va_list ap;
    fprintf(stderr, "twolink_run: error: ");
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fprintf(stderr, "\n");
    return TWOLINK_EXIT_USAGE;
}

static int parse_args(int argc, char **argv)
{
    int i;
    R.use_residual = TWOLINK_RUN_HAS_RESIDUAL;
    R.watchdog = TWOLINK_RUN_WATCHDOG_PERIODS;
    R.duration = -1.0;
    for (i = 1; i < argc; ++i) {
        const char *a = argv[i];
        const int has_value = i + 1 < argc;
        if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
            usage_line();
            printf("The exported %s controller in a real-time loop (docs/deploy.md, \"Run it "
                   "on the rig\").\nExit codes: 0 done, 2 bad arguments, 3 no rig, 4 watchdog, "
                   "5 angle out of range or non-finite,\n6 controller fault, 7 the rig "
                   "stopped, 8 I/O error, 130 SIGINT, 143 SIGTERM.\n", TWOLINK_RUN_CONTROLLER);
            exit(0);
        } else if (strcmp(a, "--rig") == 0 || strcmp(a, "--log") == 0
                   || strcmp(a, "--stats") == 0 || strcmp(a, "--duration") == 0
                   || strcmp(a, "--watchdog") == 0) {
            const char *v;
            if (!has_value) return bad_arg("%s needs a value", a);
            v = argv[++i];
            if (strcmp(a, "--rig") == 0) {
                R.rig_uri = v;
            } else if (strcmp(a, "--log") == 0) {
                R.log_path = v;
            } else if (strcmp(a, "--stats") == 0) {
                R.stats_path = v;
            } else if (strcmp(a, "--duration") == 0) {
                char *end;
                const double d = strtod(v, &end);
                if (end == v || *end != '\0' || !(d > 0.0) || !(d <= MAX_DURATION_S))
                    return bad_arg("--duration must be a number of seconds in (0, %g], got "
                                   "'%s'", MAX_DURATION_S, v);
                R.duration = d;
            } else {
                char *end;
                const long n = strtol(v, &end, 10);
                if (end == v || *end != '\0' || n < 1 || n > 100000)
                    return bad_arg("--watchdog must be an integer number of control periods "
                                   "in [1, 100000], got '%s'", v);
                R.watchdog = (int)n;
            }
        } else if (strcmp(a, "--residual") == 0) {
            if (!TWOLINK_RUN_HAS_RESIDUAL)
                return bad_arg("--residual: this export has no residual agent (export one "
                               "with twolink export --model)");
            R.use_residual = 1;
        } else if (strcmp(a, "--law") == 0) {
            R.use_residual = 0;
        } else if (strcmp(a, "--no-rt") == 0) {
            R.no_rt = 1;
        } else if (strcmp(a, "--quiet") == 0) {
            R.quiet = 1;
        } else {
            return bad_arg("unknown argument '%s' (twolink_run --help)", a);
        }
    }
    if (R.rig_uri == NULL) return bad_arg("--rig udp://HOST:PORT is required");
    if (R.duration < 0.0) return bad_arg("--duration S is required");
    if (strncmp(R.rig_uri, "udp://", 6) != 0)
        return bad_arg("--rig must be udp://HOST:PORT, got '%s'", R.rig_uri);
    {
        const char *colon = strrchr(R.rig_uri + 6, ':');
        char *end;
        long port;
        if (colon == NULL || colon == R.rig_uri + 6)
            return bad_arg("--rig must be udp://HOST:PORT, got '%s'", R.rig_uri);
        port = strtol(colon + 1, &end, 10);
        if (end == colon + 1 || *end != '\0' || port < 1 || port > 65535)
            return bad_arg("--rig: the port must be in [1, 65535], got '%s'", colon + 1);
    }
    return 0;
}

/* SCHED_FIFO and locked memory where permitted; a note either way. */
static void real_time_setup(void)
{
    char a[128] = "", b[128] = "";
    if (R.no_rt) {
        snprintf(R.rt_note, sizeof R.rt_note, "real time not asked for (--no-rt)");
        return;
    }
#if defined(__SANITIZE_ADDRESS__)
    snprintf(a, sizeof a, "mlockall skipped (AddressSanitizer build)");
#else
    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) {
        R.locked = 1;
        snprintf(a, sizeof a, "memory locked (mlockall)");
    } else {
        snprintf(a, sizeof a, "could not lock memory (mlockall: %s)", strerror(errno));
    }
#endif
    {
        struct sched_param sp;
        memset(&sp, 0, sizeof sp);
        sp.sched_priority = TWOLINK_RUN_PRIORITY;
        if (sched_setscheduler(0, SCHED_FIFO, &sp) == 0) {
            R.fifo = 1;
            snprintf(b, sizeof b, "SCHED_FIFO priority %d", TWOLINK_RUN_PRIORITY);
        } else {
            snprintf(b, sizeof b, "could not get SCHED_FIFO (%s): running with the normal "
                     "scheduler", strerror(errno));
        }
    }
    snprintf(R.rt_note, sizeof R.rt_note, "%s; %s", b, a);
}

static void law_init(void)
{
    twolink_real q0[2], dq0[2];
    q0[0] = (twolink_real)R.start.q0[0];
    q0[1] = (twolink_real)R.start.q0[1];
    dq0[0] = (twolink_real)R.start.dq0[0];
    dq0[1] = (twolink_real)R.start.dq0[1];
#if TWOLINK_RUN_HAS_RESIDUAL
    if (R.use_residual) {
        twolink_residual_init(&R.res, q0, dq0);
        return;
    }
#endif
    twolink_init(&R.law, q0, dq0);
}

static void law_sense(const double q[2])
{
    twolink_real qq[2];
    qq[0] = (twolink_real)q[0];
    qq[1] = (twolink_real)q[1];
#if TWOLINK_RUN_HAS_RESIDUAL
    if (R.use_residual) {
        twolink_residual_sense(&R.res, qq);
        return;
    }
#endif
    twolink_sense(&R.law, qq);
}

static const twolink_state *law_base(void)
{
#if TWOLINK_RUN_HAS_RESIDUAL
    if (R.use_residual) return &R.res.base;
#endif
    return &R.law;
}

/* The torque of control instant t [s]; the reference used in qd. */
static void law_control(double t, double qd_out[2], double tau_out[2])
{
    double qd[2], dqd[2], ddqd[2];
    twolink_real a[2], b[2], c[2], tau[2];
    int j;
    twolink_reference(t, qd, dqd, ddqd);
    for (j = 0; j < 2; ++j) {
        a[j] = (twolink_real)qd[j];
        b[j] = (twolink_real)dqd[j];
        c[j] = (twolink_real)ddqd[j];
        qd_out[j] = qd[j];
    }
#if TWOLINK_RUN_HAS_RESIDUAL
    if (R.use_residual) {
        double p[TWOLINK_RESIDUAL_N_PREVIEW], pq[2], pdq[2], pddq[2];
        twolink_real prev[2 * TWOLINK_RESIDUAL_N_PREVIEW];
        int i;
        twolink_residual_preview_times(p);
        for (i = 0; i < TWOLINK_RESIDUAL_N_PREVIEW; ++i) {
            twolink_reference(t + p[i], pq, pdq, pddq);
            prev[2 * i] = (twolink_real)pq[0];
            prev[2 * i + 1] = (twolink_real)pq[1];
        }
        twolink_residual_control(&R.res, a, b, c, prev, tau);
        tau_out[0] = (double)tau[0];
        tau_out[1] = (double)tau[1];
        return;
    }
#endif
    twolink_control(&R.law, a, b, c, tau);
    tau_out[0] = (double)tau[0];
    tau_out[1] = (double)tau[1];
}

static double seconds_since_start(int64_t t)
{
    return (double)(t - R.t0) * 1e-9;
}

static void hist_add(double lat_ns)
{
    long bin = lat_ns < 0 ? 0 : (long)(lat_ns / HIST_BIN_NS);
    if (bin >= HIST_BINS) bin = HIST_BINS - 1;
    R.hist[bin]++;
    if (lat_ns > R.lat_max) R.lat_max = lat_ns;
    R.lat_sum += lat_ns;
}

/* The latency [us] below which a fraction q of the periods fell (upper edge of its bin). */
static double hist_quantile(double q)
{
    long i, seen = 0;
    const long n = R.steps_done;
    long need;
    if (n <= 0) return 0.0;
    need = (long)ceil(q * (double)n);
    if (need < 1) need = 1;
    for (i = 0; i < HIST_BINS; ++i) {
        seen += (long)R.hist[i];
        if (seen >= need) {
            const double edge = (double)(i + 1) * HIST_BIN_NS * 1e-3;
            return edge < R.lat_max * 1e-3 ? edge : R.lat_max * 1e-3;
        }
    }
    return R.lat_max * 1e-3;
}

static void json_string(FILE *f, const char *s)
{
    fputc('"', f);
    for (; *s; ++s) {
        if (*s == '"' || *s == '\\') fprintf(f, "\\%c", *s);
        else if ((unsigned char)*s < 0x20) fprintf(f, "\\u%04x", (unsigned)(unsigned char)*s);
        else fputc(*s, f);
    }
    fputc('"', f);
}

static int write_stats(void)
{
    FILE *f;
    struct utsname un;
    const twolink_rig_counters c = R.counters;
    if (R.stats_path == NULL) return 0;
    f = fopen(R.stats_path, "w");
    if (f == NULL) {
        fprintf(stderr, "twolink_run: cannot write --stats %s: %s\n", R.stats_path,
                strerror(errno));
        return -1;
    }
    if (uname(&un) != 0) memset(&un, 0, sizeof un);
    fprintf(f, "{\n \"controller\": ");
    json_string(f, R.use_residual ? TWOLINK_RUN_CONTROLLER " + residual agent"
                                  : TWOLINK_RUN_CONTROLLER);
    fprintf(f, ",\n \"lockstep\": %s,\n", R.start.lockstep ? "true" : "false");
    fprintf(f, " \"control_period_s\": %.9g,\n \"periods\": %ld,\n \"periods_planned\": %ld,\n",
            TWOLINK_RUN_CONTROL_NS * 1e-9, R.steps_done, R.n_steps);
    fprintf(f, " \"latency_us\": {\"p50\": %.6g, \"p99\": %.6g, \"max\": %.6g, \"mean\": %.6g},\n",
            hist_quantile(0.5), hist_quantile(0.99), R.lat_max * 1e-3,
            R.steps_done > 0 ? R.lat_sum / (double)R.steps_done * 1e-3 : 0.0);
    fprintf(f, " \"overruns\": %ld,\n \"periods_skipped\": %ld,\n \"samples\": %ld,\n"
               " \"samples_lost\": %ld,\n", R.overruns, R.skipped, R.samples, R.samples_lost);
    fprintf(f, " \"samples_duplicate_or_old\": %ld,\n \"stale_periods_max\": %ld,\n",
            R.duplicates, R.stale_max);
    fprintf(f, " \"messages_lost\": %ld,\n \"messages_duplicate\": %ld,\n"
               " \"messages_reordered\": %ld,\n", c.messages_lost, c.duplicates, c.reordered);
    fprintf(f, " \"watchdog_periods\": %d,\n \"end_stops\": [[%.17g, %.17g], [%.17g, %.17g]],\n",
            R.watchdog, (double)TWOLINK_RUN_Q1_MIN, (double)TWOLINK_RUN_Q1_MAX,
            (double)TWOLINK_RUN_Q2_MIN, (double)TWOLINK_RUN_Q2_MAX);
    fprintf(f, " \"torque_limit\": [%.17g, %.17g],\n", (double)TWOLINK_RUN_TORQUE_LIMIT_1,
            (double)TWOLINK_RUN_TORQUE_LIMIT_2);
    fprintf(f, " \"sched_fifo\": %s,\n \"mlockall\": %s,\n \"real_time\": ",
            R.fifo ? "true" : "false", R.locked ? "true" : "false");
    json_string(f, R.rt_note);
    fprintf(f, ",\n \"kernel\": ");
    json_string(f, un.release);
    fprintf(f, ",\n \"kernel_version\": ");
    json_string(f, un.version);
    fprintf(f, ",\n \"exit_code\": %d,\n \"reason\": ", R.exit_code);
    json_string(f, R.reason);
    if (R.exit_code != TWOLINK_EXIT_OK) {
        fprintf(f, ",\n \"stop\": {\"k\": %ld, \"t_detect_s\": %.9f, \"t_zero_sent_s\": %.9f}",
                R.k_stop, R.t_detect, R.t_zero_sent);
    }
    fprintf(f, "\n}\n");
    if (fclose(f) != 0) return -1;
    return 0;
}

/* The end of the run: zero torque first, then the log line, the log flushed, the stats.
 * Returns the exit code. */
static int finish(int code, long k, const char *fmt, ...)
{
    const double zero[2] = {0.0, 0.0};
    va_list ap;
    const int64_t t_detect = now_ns();
    int io = 0;
    if (R.rig != NULL && twolink_rig_write(R.rig, (uint64_t)(k < 0 ? 0 : k), zero, 1) != 0
        && code == TWOLINK_EXIT_OK)
        code = TWOLINK_EXIT_IO;
    R.t_zero_sent = seconds_since_start(now_ns());
    R.t_detect = seconds_since_start(t_detect);
    R.k_stop = k;
    R.exit_code = code;
    va_start(ap, fmt);
    vsnprintf(R.reason, sizeof R.reason, fmt, ap);
    va_end(ap);
    if (R.log != NULL) {
        if (code == TWOLINK_EXIT_OK)
            fprintf(R.log, "# end: %s\n", R.reason);
        else
            fprintf(R.log, "# stop: %s (exit %d) at t = %.6f s, control step %ld; zero torque "
                    "sent %.1f us later\n", R.reason, code, R.t_detect, k,
                    (R.t_zero_sent - R.t_detect) * 1e6);
        if (fflush(R.log) != 0 || ferror(R.log)) io = 1;
        if (fclose(R.log) != 0) io = 1;
        R.log = NULL;
        if (io && code == TWOLINK_EXIT_OK) {
            code = R.exit_code = TWOLINK_EXIT_IO;
            snprintf(R.reason, sizeof R.reason, "writing the log %s failed", R.log_path);
        }
    }
    if (R.rig != NULL) {
        twolink_rig_counters_get(R.rig, &R.counters);
        twolink_rig_close(R.rig, code, R.reason);
        R.rig = NULL;
    }
    if (write_stats() != 0 && code == TWOLINK_EXIT_OK) code = TWOLINK_EXIT_IO;
    if (code == TWOLINK_EXIT_OK) {
        if (!R.quiet)
            printf("twolink_run: %s; latency p50 %.1f us, p99 %.1f us, max %.1f us; %ld "
                   "overruns; %ld samples lost\n", R.reason, hist_quantile(0.5),
                   hist_quantile(0.99), R.lat_max * 1e-3, R.overruns, R.samples_lost);
    } else {
        fprintf(stderr, "twolink_run: stopped: %s (exit %d); zero torque sent\n", R.reason,
                code);
    }
    return code;
}

int main(int argc, char **argv)
{
    static twolink_rig_sample buf[MAX_SAMPLES];
    const int64_t period = TWOLINK_RUN_CONTROL_NS;
    char err[320];
    long k, stale = 0;
    int rc;
    struct sigaction sa;

    rc = parse_args(argc, argv);
    if (rc != 0) return rc;
    if (R.log_path != NULL) {
        static char logbuf[1 << 20];
        R.log = fopen(R.log_path, "w");
        if (R.log == NULL) return bad_arg("--log: cannot write '%s': %s", R.log_path,
                                          strerror(errno));
        setvbuf(R.log, logbuf, _IOFBF, sizeof logbuf);
        fprintf(R.log, "# twolink_run: %s%s, reference %s\n", TWOLINK_RUN_CONTROLLER,
                R.use_residual ? " + residual agent" : "", TWOLINK_RUN_REFERENCE);
        fprintf(R.log, "t,q1,q2,tau1,tau2,q1_des,q2_des,dq1_meas,dq2_meas,k,deadline_miss,"
                       "latency_us,samples\n");
    }
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal; /* no SA_RESTART: a signal ends any wait at once */
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    real_time_setup();
    if (!R.quiet) fprintf(stderr, "twolink_run: %s\n", R.rt_note);
    R.n_steps = (long)llround(R.duration * 1e9 / (double)period);
    if (R.n_steps < 1) R.n_steps = 1;

    R.t0 = now_ns();
    R.rig = twolink_rig_open(R.rig_uri, TWOLINK_RUN_CONTROL_NS, TWOLINK_RUN_SENSE_NS,
                             TWOLINK_RUN_START_TIMEOUT_S, &R.start, err, sizeof err);
    if (R.rig == NULL) {
        if (g_signal) return finish(g_signal == SIGINT ? TWOLINK_EXIT_SIGINT
                                    : TWOLINK_EXIT_SIGTERM, -1, "signal %d before the start",
                                    (int)g_signal);
        return finish(TWOLINK_EXIT_NO_RIG, -1, "%s", err);
    }
    if (R.start.control_ns != TWOLINK_RUN_CONTROL_NS || R.start.sense_ns != TWOLINK_RUN_SENSE_NS)
        return finish(TWOLINK_EXIT_NO_RIG, -1, "the rig runs at control %lld ns / sensing %lld "
                      "ns, this runner at %lld / %lld ns", (long long)R.start.control_ns,
                      (long long)R.start.sense_ns, (long long)TWOLINK_RUN_CONTROL_NS,
                      (long long)TWOLINK_RUN_SENSE_NS);
    law_init();
    if (!R.quiet)
        fprintf(stderr, "twolink_run: %s%s against %s (%s), %ld periods of %.4g ms\n",
                TWOLINK_RUN_CONTROLLER, R.use_residual ? " + residual agent" : "", R.rig_uri,
                R.start.lockstep ? "lockstep" : "real time", R.n_steps, period * 1e-6);

    R.t0 = now_ns();
    for (k = 0; k < R.n_steps; ++k) {
        const int64_t release = R.t0 + k * period;
        int64_t wake, done;
        int n, i, fresh = 0;
        double tau[2], qd[2], qm_dq[4];
        twolink_real qm[2], dqm[2];
        double lat;
        int miss;
        if (!R.start.lockstep) {
            struct timespec ts;
            ts.tv_sec = (time_t)(release / 1000000000);
            ts.tv_nsec = (long)(release % 1000000000);
            while (!g_signal && clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
            }
        }
        if (g_signal) break;
        n = twolink_rig_read(R.rig, buf, MAX_SAMPLES,
                             R.start.lockstep ? (int64_t)TWOLINK_RUN_LOCKSTEP_TIMEOUT_MS * 1000000
                                              : 0);
        wake = now_ns();
        if (n == TWOLINK_RIG_INTERRUPTED || g_signal) break;
        if (n == TWOLINK_RIG_CLOSED)
            return finish(TWOLINK_EXIT_RIG_CLOSED, k, "%s", twolink_rig_error(R.rig));
        if (n < 0) return finish(TWOLINK_EXIT_IO, k, "%s", twolink_rig_error(R.rig));
        for (i = 0; i < n; ++i) {
            const twolink_rig_sample *s = &buf[i];
            if (R.have_sample && s->t_ns <= R.last_t_ns) { /* duplicate or out of order */
                R.duplicates++;
                continue;
            }
            if (!(isfinite(s->q[0]) && isfinite(s->q[1])))
                return finish(TWOLINK_EXIT_ANGLE, k, "non-finite angle (q1 = %g, q2 = %g rad) "
                              "in the sample of t = %.6f s", s->q[0], s->q[1], s->t_ns * 1e-9);
            if (s->q[0] < TWOLINK_RUN_Q1_MIN || s->q[0] > TWOLINK_RUN_Q1_MAX
                || s->q[1] < TWOLINK_RUN_Q2_MIN || s->q[1] > TWOLINK_RUN_Q2_MAX)
                return finish(TWOLINK_EXIT_ANGLE, k, "angle beyond the end stops: q1 = %.6g "
                              "rad in [%.6g, %.6g], q2 = %.6g rad in [%.6g, %.6g] (sample of "
                              "t = %.6f s)", s->q[0], (double)TWOLINK_RUN_Q1_MIN,
                              (double)TWOLINK_RUN_Q1_MAX, s->q[1], (double)TWOLINK_RUN_Q2_MIN,
                              (double)TWOLINK_RUN_Q2_MAX, s->t_ns * 1e-9);
            if (R.have_sample) {
                const int64_t gap = s->t_ns - R.last_t_ns;
                const long missing = (long)((gap + TWOLINK_RUN_SENSE_NS / 2)
                                            / TWOLINK_RUN_SENSE_NS) - 1;
                if (missing > 0) R.samples_lost += missing;
            }
            R.have_sample = 1;
            R.last_t_ns = s->t_ns;
            law_sense(s->q);
            fresh++;
        }
        R.samples += fresh;
        stale = fresh > 0 ? 0 : stale + 1;
        if (stale > R.stale_max) R.stale_max = stale;
        if (R.start.lockstep && fresh == 0)
            return finish(TWOLINK_EXIT_WATCHDOG, k, "watchdog: no fresh sample from the "
                          "lockstep rig within %d ms", TWOLINK_RUN_LOCKSTEP_TIMEOUT_MS);
        if (stale >= R.watchdog)
            return finish(TWOLINK_EXIT_WATCHDOG, k, "watchdog: no fresh sample for %ld control "
                          "periods (limit %d)", stale, R.watchdog);
        law_control((double)((int64_t)k * TWOLINK_RUN_CONTROL_TICKS) * TWOLINK_RUN_TICK_S, qd,
                    tau);
        if (twolink_fault(law_base()))
            return finish(TWOLINK_EXIT_CONTROLLER, k, "controller fault (twolink_fault): a "
                          "non-finite command or state in the law");
        if (!(isfinite(tau[0]) && isfinite(tau[1])))
            return finish(TWOLINK_EXIT_CONTROLLER, k, "controller fault: non-finite torque "
                          "(%g, %g) N m", tau[0], tau[1]);
        /* the runner's own limit, whatever the law did */
        tau[0] = tau[0] > TWOLINK_RUN_TORQUE_LIMIT_1 ? TWOLINK_RUN_TORQUE_LIMIT_1 : tau[0];
        tau[0] = tau[0] < -TWOLINK_RUN_TORQUE_LIMIT_1 ? -TWOLINK_RUN_TORQUE_LIMIT_1 : tau[0];
        tau[1] = tau[1] > TWOLINK_RUN_TORQUE_LIMIT_2 ? TWOLINK_RUN_TORQUE_LIMIT_2 : tau[1];
        tau[1] = tau[1] < -TWOLINK_RUN_TORQUE_LIMIT_2 ? -TWOLINK_RUN_TORQUE_LIMIT_2 : tau[1];
        if (twolink_rig_write(R.rig, (uint64_t)k, tau, 0) != 0)
            return finish(TWOLINK_EXIT_IO, k, "%s", twolink_rig_error(R.rig));
        done = now_ns();
        lat = (double)(done - (R.start.lockstep ? wake : release));
        miss = !R.start.lockstep && done > release + period;
        R.overruns += miss;
        R.steps_done++;
        hist_add(lat);
        if (R.log != NULL) {
            twolink_measured(law_base(), qm, dqm);
            qm_dq[0] = (double)qm[0];
            qm_dq[1] = (double)qm[1];
            qm_dq[2] = (double)dqm[0];
            qm_dq[3] = (double)dqm[1];
            fprintf(R.log, "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%ld,%d,%.3f,%d\n",
                    R.start.lockstep ? (double)((int64_t)k * TWOLINK_RUN_CONTROL_TICKS)
                                           * TWOLINK_RUN_TICK_S
                                     : seconds_since_start(wake),
                    qm_dq[0], qm_dq[1], tau[0], tau[1], qd[0], qd[1], qm_dq[2], qm_dq[3], k,
                    miss, lat * 1e-3, fresh);
        }
        if (!R.start.lockstep) { /* a whole period missed: skip to the one running now */
            const long now_k = (long)((now_ns() - R.t0) / period);
            if (now_k > k + 1) {
                R.skipped += now_k - (k + 1);
                k = now_k - 1;
            }
        }
    }
    if (g_signal)
        return finish(g_signal == SIGINT ? TWOLINK_EXIT_SIGINT : TWOLINK_EXIT_SIGTERM, k,
                      "%s", g_signal == SIGINT ? "SIGINT" : "SIGTERM");
    return finish(TWOLINK_EXIT_OK, k, "done: %ld control periods run, %ld skipped (%g s)",
                  R.steps_done, R.skipped, (double)k * period * 1e-9);
}
