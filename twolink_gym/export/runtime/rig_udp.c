/* rig_udp.c -- twolink_rig.h over UDP: protocol v1 of docs/deploy.md ("The protocol").
 *
 * One datagram per message, little-endian, each with the 24-byte header: magic u32
 * 0x4B4C5754, version u16 = 1, type u16, seq u32 (+1 per message sent), flags u32, t_ns i64
 * (the sender's clock). The runner sends HELLO (its periods) and waits for START; then it
 * reads SAMPLES and sends TORQUE; at the end it sends the final TORQUE (flag STOP, zero
 * torque) and BYE. Sequence numbers of what the rig sends are checked: a gap counts the
 * messages lost, a repeated number is a duplicate and an older one is out of order (both
 * dropped). A message of another version, or of a size its type does not have, is refused
 * (the run stops: the rig and the runner do not speak the same protocol).
 *
 * C99 + POSIX (sockets, poll, clock_gettime). No heap after twolink_rig_open.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <netdb.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/types.h>
#include <time.h>
#include <unistd.h>

#include "twolink_rig.h"

#define RIG_MAGIC 0x4B4C5754u
#define RIG_VERSION 1u
enum { MSG_HELLO = 1, MSG_START = 2, MSG_SAMPLES = 3, MSG_TORQUE = 4, MSG_BYE = 5,
       MSG_ERROR = 6 };
#define FLAG_STOP 1u
#define HEADER_SIZE 24
#define MAX_DATAGRAM 2048
#define MAX_TEXT 200

struct twolink_rig {
    int fd;
    uint32_t seq;          /* our next sequence number */
    uint32_t last_seq;     /* the rig's last one */
    int have_seq;
    twolink_rig_counters counters;
    char error[256];
};

/* --- little-endian encoding, whatever the host's byte order --- */

static void put_u16(unsigned char *p, uint16_t v)
{
    p[0] = (unsigned char)(v & 0xFFu);
    p[1] = (unsigned char)(v >> 8);
}

static void put_u32(unsigned char *p, uint32_t v)
{
    int i;
    for (i = 0; i < 4; ++i) p[i] = (unsigned char)((v >> (8 * i)) & 0xFFu);
}

static void put_u64(unsigned char *p, uint64_t v)
{
    int i;
    for (i = 0; i < 8; ++i) p[i] = (unsigned char)((v >> (8 * i)) & 0xFFu);
}

static void put_f64(unsigned char *p, double x)
{
    uint64_t v;
    memcpy(&v, &x, sizeof v);
    put_u64(p, v);
}

static uint16_t get_u16(const unsigned char *p)
{
    return (uint16_t)(p[0] | (p[1] << 8));
}

static uint32_t get_u32(const unsigned char *p)
{
    uint32_t v = 0;
    int i;
    for (i = 3; i >= 0; --i) v = (v << 8) | p[i];
    return v;
}

static uint64_t get_u64(const unsigned char *p)
{
    uint64_t v = 0;
    int i;
    for (i = 7; i >= 0; --i) v = (v << 8) | p[i];
    return v;
}

static int64_t get_i64(const unsigned char *p)
{
    const uint64_t u = get_u64(p);
    int64_t v;
    memcpy(&v, &u, sizeof v);
    return v;
}

static double get_f64(const unsigned char *p)
{
    const uint64_t u = get_u64(p);
    double x;
    memcpy(&x, &u, sizeof x);
    return x;
}

static int64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static size_t header(twolink_rig *r, unsigned char *p, int type, uint32_t flags)
{
    const int64_t t = now_ns();
    uint64_t u;
    memcpy(&u, &t, sizeof u);
    put_u32(p, RIG_MAGIC);
    put_u16(p + 4, (uint16_t)RIG_VERSION);
    put_u16(p + 6, (uint16_t)type);
    put_u32(p + 8, r->seq++);
    put_u32(p + 12, flags);
    put_u64(p + 16, u);
    return HEADER_SIZE;
}

static int send_all(twolink_rig *r, const unsigned char *p, size_t n)
{
    for (;;) {
        const ssize_t got = send(r->fd, p, n, 0);
        if (got == (ssize_t)n) return 0;
        if (got < 0 && errno == EINTR) continue;
        snprintf(r->error, sizeof r->error, "send to the rig failed: %s",
                 got < 0 ? strerror(errno) : "short datagram");
        return TWOLINK_RIG_IO;
    }
}

/* One datagram's header checked; its type, payload and payload size. -1: not usable. */
static int check_header(twolink_rig *r, const unsigned char *p, ssize_t n, int *type,
                        uint32_t *seq)
{
    if (n < HEADER_SIZE) {
        snprintf(r->error, sizeof r->error, "a datagram of %ld bytes, shorter than the header",
                 (long)n);
        return -1;
    }
    if (get_u32(p) != RIG_MAGIC) {
        snprintf(r->error, sizeof r->error, "a datagram without the protocol's magic");
        return -1;
    }
    if (get_u16(p + 4) != RIG_VERSION) {
        snprintf(r->error, sizeof r->error, "the rig speaks protocol version %u, this runner %u",
                 (unsigned)get_u16(p + 4), RIG_VERSION);
        return -1;
    }
    *type = get_u16(p + 6);
    *seq = get_u32(p + 8);
    return 0;
}

/* Sequence bookkeeping: 1 to use the message, 0 to drop it (duplicate or out of order). */
static int accept_seq(twolink_rig *r, uint32_t seq)
{
    if (r->have_seq) {
        const uint32_t d = seq - r->last_seq;
        if (d == 0) {
            r->counters.duplicates++;
            return 0;
        }
        if (d >= 0x80000000u) {
            r->counters.reordered++;
            return 0;
        }
        r->counters.messages_lost += (long)(d - 1);
    }
    r->have_seq = 1;
    r->last_seq = seq;
    return 1;
}

static void bye_text(twolink_rig *r, const unsigned char *p, ssize_t n, int type)
{
    uint32_t reason = 0;
    int len = 0;
    if (n >= HEADER_SIZE + 8) {
        reason = get_u32(p + HEADER_SIZE);
        len = get_u16(p + HEADER_SIZE + 4);
        if (len > n - HEADER_SIZE - 8) len = (int)(n - HEADER_SIZE - 8);
        if (len > MAX_TEXT) len = MAX_TEXT;
    }
    snprintf(r->error, sizeof r->error, "the rig said %s (%lu): %.*s",
             type == MSG_BYE ? "BYE" : "ERROR", (unsigned long)reason, len,
             (const char *)(p + HEADER_SIZE + 8));
}

twolink_rig *twolink_rig_open(const char *uri, int64_t control_ns, int64_t sense_ns,
                              double timeout_s, twolink_rig_start *start, char *err,
                              size_t err_len)
{
    char host[256];
    const char *rest, *colon;
    struct addrinfo hints, *ai = NULL;
    twolink_rig *r;
    unsigned char buf[MAX_DATAGRAM];
    size_t n;
    int64_t deadline;
    int rc;

    if (strncmp(uri, "udp://", 6) != 0) {
        snprintf(err, err_len, "--rig must be udp://HOST:PORT, got '%s'", uri);
        return NULL;
    }
    rest = uri + 6;
    colon = strrchr(rest, ':');
    if (colon == NULL || colon == rest || (size_t)(colon - rest) >= sizeof host
        || colon[1] == '\0') {
        snprintf(err, err_len, "--rig must be udp://HOST:PORT, got '%s'", uri);
        return NULL;
    }
    memcpy(host, rest, (size_t)(colon - rest));
    host[colon - rest] = '\0';
    {
        char *end;
        const long port = strtol(colon + 1, &end, 10);
        if (*end != '\0' || port < 1 || port > 65535) {
            snprintf(err, err_len, "--rig: the port must be in [1, 65535], got '%s'", colon + 1);
            return NULL;
        }
    }
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_DGRAM;
    rc = getaddrinfo(host, colon + 1, &hints, &ai);
    if (rc != 0 || ai == NULL) {
        snprintf(err, err_len, "--rig: cannot resolve '%s': %s", host, gai_strerror(rc));
        return NULL;
    }
    r = (twolink_rig *)calloc(1, sizeof *r);
    if (r == NULL) {
        freeaddrinfo(ai);
        snprintf(err, err_len, "out of memory");
        return NULL;
    }
    r->fd = socket(ai->ai_family, ai->ai_socktype, ai->ai_protocol);
    if (r->fd < 0 || connect(r->fd, ai->ai_addr, ai->ai_addrlen) != 0) {
        snprintf(err, err_len, "--rig: cannot open a UDP socket to %s: %s", uri,
                 strerror(errno));
        if (r->fd >= 0) close(r->fd);
        free(r);
        freeaddrinfo(ai);
        return NULL;
    }
    freeaddrinfo(ai);
    n = header(r, buf, MSG_HELLO, 0);
    put_u64(buf + n, (uint64_t)control_ns);
    put_u64(buf + n + 8, (uint64_t)sense_ns);
    if (send_all(r, buf, n + 16) != 0) {
        snprintf(err, err_len, "%s", r->error);
        twolink_rig_close(r, -1, NULL);
        return NULL;
    }
    deadline = now_ns() + (int64_t)(timeout_s * 1e9);
    for (;;) {
        struct pollfd pfd;
        int type;
        uint32_t seq;
        ssize_t got;
        const int64_t left = deadline - now_ns();
        if (left <= 0) {
            snprintf(err, err_len, "no START from the rig at %s within %g s (is it running?)",
                     uri, timeout_s);
            twolink_rig_close(r, -1, NULL);
            return NULL;
        }
        pfd.fd = r->fd;
        pfd.events = POLLIN;
        rc = poll(&pfd, 1, (int)(left / 1000000 + 1));
        if (rc < 0 && errno == EINTR) {
            snprintf(err, err_len, "interrupted while waiting for the rig's START");
            twolink_rig_close(r, -1, NULL);
            return NULL;
        }
        if (rc <= 0) continue;
        got = recv(r->fd, buf, sizeof buf, 0);
        if (got < 0) {
            if (errno == ECONNREFUSED) { /* nothing listens (yet): say hello again */
                struct timespec pause = {0, 50000000};
                nanosleep(&pause, NULL);
                n = header(r, buf, MSG_HELLO, 0);
                put_u64(buf + n, (uint64_t)control_ns);
                put_u64(buf + n + 8, (uint64_t)sense_ns);
                (void)send(r->fd, buf, n + 16, 0);
                continue;
            }
            snprintf(err, err_len, "receive from the rig failed: %s", strerror(errno));
            twolink_rig_close(r, -1, NULL);
            return NULL;
        }
        if (check_header(r, buf, got, &type, &seq) != 0) {
            snprintf(err, err_len, "%s", r->error);
            twolink_rig_close(r, -1, NULL);
            return NULL;
        }
        if (type == MSG_BYE || type == MSG_ERROR) {
            bye_text(r, buf, got, type);
            snprintf(err, err_len, "%s", r->error);
            twolink_rig_close(r, -1, NULL);
            return NULL;
        }
        if (type != MSG_START) continue;
        if (got != HEADER_SIZE + 56) {
            snprintf(err, err_len, "a START of %ld bytes, expected %d", (long)got,
                     HEADER_SIZE + 56);
            twolink_rig_close(r, -1, NULL);
            return NULL;
        }
        accept_seq(r, seq);
        start->q0[0] = get_f64(buf + HEADER_SIZE);
        start->q0[1] = get_f64(buf + HEADER_SIZE + 8);
        start->dq0[0] = get_f64(buf + HEADER_SIZE + 16);
        start->dq0[1] = get_f64(buf + HEADER_SIZE + 24);
        start->control_ns = get_i64(buf + HEADER_SIZE + 32);
        start->sense_ns = get_i64(buf + HEADER_SIZE + 40);
        start->lockstep = get_u32(buf + HEADER_SIZE + 48) != 0;
        return r;
    }
}

int twolink_rig_read(twolink_rig *r, twolink_rig_sample *out, int max, int64_t timeout_ns)
{
    unsigned char buf[MAX_DATAGRAM];
    int count = 0, messages = 0;
    const int64_t deadline = now_ns() + timeout_ns;
    for (;;) {
        ssize_t got;
        int type, i, m;
        uint32_t seq;
        got = recv(r->fd, buf, sizeof buf, MSG_DONTWAIT);
        if (got < 0) {
            if (errno == EINTR) return TWOLINK_RIG_INTERRUPTED;
            if (errno == EAGAIN || errno == EWOULDBLOCK) {
                struct pollfd pfd;
                int64_t left;
                int rc;
                if (messages > 0) return count; /* took every message there was */
                left = deadline - now_ns();
                if (left <= 0) return count;
                pfd.fd = r->fd;
                pfd.events = POLLIN;
                {
                    struct timespec ts;
                    ts.tv_sec = (time_t)(left / 1000000000);
                    ts.tv_nsec = (long)(left % 1000000000);
                    /* poll takes ms; round up so that a short wait still waits */
                    rc = poll(&pfd, 1, (int)(ts.tv_sec * 1000 + (ts.tv_nsec + 999999) / 1000000));
                }
                if (rc < 0 && errno == EINTR) return TWOLINK_RIG_INTERRUPTED;
                if (rc < 0) {
                    snprintf(r->error, sizeof r->error, "poll failed: %s", strerror(errno));
                    return TWOLINK_RIG_IO;
                }
                continue;
            }
            snprintf(r->error, sizeof r->error, "receive from the rig failed: %s",
                     strerror(errno));
            return errno == ECONNREFUSED ? TWOLINK_RIG_CLOSED : TWOLINK_RIG_IO;
        }
        if (check_header(r, buf, got, &type, &seq) != 0) return TWOLINK_RIG_CLOSED;
        if (type == MSG_BYE || type == MSG_ERROR) {
            bye_text(r, buf, got, type);
            return TWOLINK_RIG_CLOSED;
        }
        if (type != MSG_SAMPLES) continue;
        m = got >= HEADER_SIZE + 8 ? get_u16(buf + HEADER_SIZE) : -1;
        if (m < 0 || got != HEADER_SIZE + 8 + 24 * m) {
            snprintf(r->error, sizeof r->error, "a SAMPLES message of %ld bytes does not hold "
                     "its count of samples", (long)got);
            return TWOLINK_RIG_CLOSED;
        }
        if (!accept_seq(r, seq)) continue;
        messages++;
        for (i = 0; i < m && count < max; ++i) {
            const unsigned char *s = buf + HEADER_SIZE + 8 + 24 * i;
            out[count].t_ns = get_i64(s);
            out[count].q[0] = get_f64(s + 8);
            out[count].q[1] = get_f64(s + 16);
            count++;
        }
    }
}

int twolink_rig_write(twolink_rig *r, uint64_t k, const double tau[2], int stop)
{
    unsigned char buf[HEADER_SIZE + 24];
    const size_t n = header(r, buf, MSG_TORQUE, stop ? FLAG_STOP : 0u);
    put_u64(buf + n, k);
    put_f64(buf + n + 8, tau[0]);
    put_f64(buf + n + 16, tau[1]);
    return send_all(r, buf, sizeof buf);
}

const char *twolink_rig_error(const twolink_rig *r)
{
    return r->error;
}

void twolink_rig_counters_get(const twolink_rig *r, twolink_rig_counters *c)
{
    *c = r->counters;
}

void twolink_rig_close(twolink_rig *r, int reason, const char *text)
{
    if (r == NULL) return;
    if (text != NULL && reason >= 0) {
        unsigned char buf[HEADER_SIZE + 8 + MAX_TEXT];
        size_t len = strlen(text);
        const size_t n = header(r, buf, MSG_BYE, 0);
        if (len > MAX_TEXT) len = MAX_TEXT;
        put_u32(buf + n, (uint32_t)reason);
        put_u16(buf + n + 4, (uint16_t)len);
        put_u16(buf + n + 6, 0);
        memcpy(buf + n + 8, text, len);
        (void)send(r->fd, buf, n + 8 + len, 0);
    }
    close(r->fd);
    free(r);
}
