/*
 * A plain FMI 2.0 co-simulation host for the controller FMU (tests and
 * benchmarks/bench_portable.py): it feeds recorded inputs and prints outputs.
 *
 * replay_host <binary.so> <resource-uri> <guid> <n> <vr_y> <vr_u_ref> <vr_direction> <vr_out>...
 *
 * stdin: n lines "y u_ref direction" (y, u_ref as C99 hex floats); stdout: n
 * lines of the Real outputs <vr_out>... (hex floats) after each fmi2DoStep.
 * Log lines go to stderr; the wall time of the n steps (set inputs, doStep,
 * get outputs) as "STEP_NS <ns>" to stderr, and the CPU time of the process
 * (all threads) over them as "STEP_CPU_NS <ns>".
 */
#include "fmi2_host.h"
#include <time.h>
static void logger(void *e, const char *i, int s, const char *c, const char *m, ...)
{
    va_list ap;
    va_start(ap, m);
    fprintf(stderr, "LOG %d %s: ", s, c);
    vfprintf(stderr, m, ap);
    fprintf(stderr, "\n");
    va_end(ap);
}
int main(int argc, char **argv)
{
    if (argc < 9) { fprintf(stderr, "usage: see replay_host.c\n"); return 2; }
    void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!h) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    Fmi2 f;
    fmi2_bind(h, &f);
    CB cb = {logger, calloc, free, NULL, NULL};
    C c = f.inst("replay", 1, argv[3], argv[2], &cb, 0, 0);
    if (!c) { fprintf(stderr, "INSTANCE-NULL\n"); return 4; }
    int n = atoi(argv[4]);
    VR vin[2] = {(VR)atoi(argv[5]), (VR)atoi(argv[6])}, vdir = (VR)atoi(argv[7]);
    int nout = argc - 8;
    VR *vout = calloc((size_t)nout, sizeof *vout);
    double *out = calloc((size_t)nout, sizeof *out);
    double *in = calloc(2 * (size_t)n, sizeof *in);
    int *dir = calloc((size_t)n, sizeof *dir);
    double *all = calloc((size_t)n * (size_t)nout, sizeof *all);
    for (int j = 0; j < nout; j++) vout[j] = (VR)atoi(argv[8 + j]);
    for (int k = 0; k < n; k++)
        if (scanf("%la %la %d", &in[2 * k], &in[2 * k + 1], &dir[k]) != 3) return 6;
    if (f.setup(c, 0, 0.0, 0.0, 0, 0.0) || f.enter(c) || f.leave(c)) return 5;
    const double dt = 0.0025;
    struct timespec t0, t1, c0, c1;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c0);
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (int k = 0; k < n; k++) {
        if (f.setr(c, vin, 2, &in[2 * k]) || f.seti(c, &vdir, 1, &dir[k])
            || f.dostep(c, k * dt, dt, 1) || f.getr(c, vout, (size_t)nout, &all[(size_t)k * nout]))
            return 7;
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c1);
    for (int k = 0; k < n; k++) {
        for (int j = 0; j < nout; j++) printf(j ? " %a" : "%a", all[(size_t)k * nout + j]);
        printf("\n");
    }
    fprintf(stderr, "STEP_NS %lld\n",
            (long long)(t1.tv_sec - t0.tv_sec) * 1000000000LL + (t1.tv_nsec - t0.tv_nsec));
    fprintf(stderr, "STEP_CPU_NS %lld\n",
            (long long)(c1.tv_sec - c0.tv_sec) * 1000000000LL + (c1.tv_nsec - c0.tv_nsec));
    if (f.term(c)) return 8;
    f.freei(c);
    return 0;
}
