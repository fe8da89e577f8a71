/* rt_loop.c: the pkmcross control step in a fixed-rate loop that measures itself.

   usage: rt_loop controller.pkm run.txt [cycles] [rate_hz]

   Replays a recorded run (run.txt: one line per control period, "t qa_1..qa_n
   qa_dot_1..qa_dot_n", '#' lines ignored; written by `pkmcross export`) through pkm_step at
   rate_hz (default: the controller's rate) for `cycles` periods (default: the run's
   length; the run restarts, with pkm_reset, when it ends). Wakes at absolute times
   (clock_nanosleep TIMER_ABSTIME, CLOCK_MONOTONIC); asks for SCHED_FIFO priority 50 and
   locked memory (mlockall) and says when they are not granted. Prints the step latency
   percentiles (p50, p99, p99.9, max), the period jitter (wake-up time minus the scheduled
   time: p50, p99, p99.9, max) and the deadline misses (a step that ended after the next
   period began). Exit status 0, or 1 on a usage or file error, or 2 when a step refused
   its input. */
#include <errno.h>
#include <math.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>
#include "pkmcross.h"

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e9 + ts.tv_nsec;
}

static int cmp(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double pct(const double *s, long n, double p) {
    long i = (long)ceil(p / 100.0 * n) - 1;
    if (i < 0) i = 0;
    if (i >= n) i = n - 1;
    return s[i];
}

static double *read_run(const char *path, int n, long *rows) {
    FILE *f = fopen(path, "r");
    if (!f) { fprintf(stderr, "rt_loop: %s: cannot be opened\n", path); return NULL; }
    long cap = 1024, k = 0;
    int w = 1 + 2 * n;
    double *d = malloc(sizeof(double) * (size_t)(cap * w));
    char line[4096];
    while (d && fgets(line, sizeof line, f)) {
        if (line[0] == '#' || line[0] == '\n') continue;
        if (k == cap) { cap *= 2; d = realloc(d, sizeof(double) * (size_t)(cap * w)); if (!d) break; }
        char *p = line, *e;
        for (int j = 0; j < w; j++) {
            d[k * w + j] = strtod(p, &e);
            if (e == p) { fprintf(stderr, "rt_loop: %s: line %ld has fewer than %d numbers\n", path, k + 1, w); free(d); fclose(f); return NULL; }
            p = e;
        }
        k++;
    }
    fclose(f);
    if (!d || k == 0) { fprintf(stderr, "rt_loop: %s: no samples\n", path); free(d); return NULL; }
    *rows = k;
    return d;
}

int main(int argc, char **argv) {
    if (argc < 3) {
        fprintf(stderr, "usage: %s controller.pkm run.txt [cycles] [rate_hz]\n", argv[0]);
        return 1;
    }
    char err[512];
    pkm_controller *c = pkm_open(argv[1], err, sizeof err);
    if (!c) { fprintf(stderr, "rt_loop: %s\n", err); return 1; }
    int n = pkm_n_dof(c);
    long rows;
    double *run = read_run(argv[2], n, &rows);
    if (!run) return 1;
    long cycles = argc > 3 ? atol(argv[3]) : rows;
    double rate = argc > 4 ? atof(argv[4]) : pkm_rate(c);
    if (cycles < 1 || !(rate > 0)) { fprintf(stderr, "rt_loop: cycles must be >= 1 and rate > 0\n"); return 1; }
    double *lat = malloc(sizeof(double) * (size_t)cycles), *jit = malloc(sizeof(double) * (size_t)cycles);
    if (!lat || !jit) { fprintf(stderr, "rt_loop: out of memory for %ld cycles\n", cycles); return 1; }
    memset(lat, 0, sizeof(double) * (size_t)cycles);     /* touch the pages before locking */
    memset(jit, 0, sizeof(double) * (size_t)cycles);

    struct sched_param sp;
    memset(&sp, 0, sizeof sp);
    sp.sched_priority = 50;
    int fifo = sched_setscheduler(0, SCHED_FIFO, &sp) == 0;
    int fifo_errno = errno;
    int locked = mlockall(MCL_CURRENT | MCL_FUTURE) == 0;
    int lock_errno = errno;
    printf("controller %s: n_dof %d, reference %.3f..%.3f s; run %s: %ld samples\n", argv[1], n,
           pkm_t_start(c), pkm_t_end(c), argv[2], rows);
    printf("SCHED_FIFO 50: %s; mlockall: %s\n",
           fifo ? "granted" : strerror(fifo_errno), locked ? "granted" : strerror(lock_errno));
    if (!fifo || !locked)
        printf("note: without SCHED_FIFO and locked memory the figures are those of an ordinary "
               "time-shared process (run as root or with CAP_SYS_NICE/CAP_IPC_LOCK, or raise "
               "rtprio/memlock in limits.conf)\n");

    int w = 1 + 2 * n;
    double tau[16];
    long misses = 0, refused = 0;
    double period = 1e9 / rate;
    struct timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    double t_sched = next.tv_sec * 1e9 + next.tv_nsec;
    for (long i = 0; i < cycles; i++) {
        t_sched += period;
        next.tv_nsec += (long)period;     /* integer ns: rates dividing 1e9 keep no drift */
        while (next.tv_nsec >= 1000000000L) { next.tv_nsec -= 1000000000L; next.tv_sec++; }
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) == EINTR) {}
        double t_wake = now_ns();
        double sched_ns = next.tv_sec * 1e9 + next.tv_nsec;
        long k = i % rows;
        if (k == 0) pkm_reset(c);
        const double *r = run + k * w;
        int code = pkm_step(c, r[0], r + 1, r + 1 + n, tau);
        double t_done = now_ns();
        if (code != 0) refused++;
        lat[i] = t_done - t_wake;
        jit[i] = t_wake - sched_ns;
        if (t_done > sched_ns + period) misses++;
    }
    (void)t_sched;
    qsort(lat, (size_t)cycles, sizeof(double), cmp);
    qsort(jit, (size_t)cycles, sizeof(double), cmp);
    printf("cycles %ld at %.1f Hz (period %.1f us)\n", cycles, rate, period / 1e3);
    printf("step latency us: p50 %.3f  p99 %.3f  p99.9 %.3f  max %.3f\n", pct(lat, cycles, 50) / 1e3,
           pct(lat, cycles, 99) / 1e3, pct(lat, cycles, 99.9) / 1e3, lat[cycles - 1] / 1e3);
    printf("period jitter us (wake-up - scheduled): p50 %.3f  p99 %.3f  p99.9 %.3f  max %.3f\n",
           pct(jit, cycles, 50) / 1e3, pct(jit, cycles, 99) / 1e3, pct(jit, cycles, 99.9) / 1e3,
           jit[cycles - 1] / 1e3);
    printf("deadline misses %ld of %ld (%.4f %%); refused steps %ld\n", misses, cycles,
           100.0 * misses / cycles, refused);
    pkm_close(c);
    free(run); free(lat); free(jit);
    return refused ? 2 : 0;
}
