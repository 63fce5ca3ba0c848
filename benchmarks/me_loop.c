/* The limit for a model-exchange plant: a hand-written C loop that integrates
 * an FMI 2.0 model-exchange FMU with RK4 (inputs held), making the same FMI
 * calls as nesc-cosim's me_step, with nothing else around it. Built by the
 * benchmark with gcc; not part of the package. */
#include <dlfcn.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

typedef void *(*inst_t)(const char *, int, const char *, const char *, const void *, int, int);
typedef int (*f0_t)(void *);
typedef int (*setup_t)(void *, int, double, double, int, double);
typedef int (*time_t_)(void *, double);
typedef int (*vec_t)(void *, double *, size_t);
typedef int (*cvec_t)(void *, const double *, size_t);
typedef int (*real_t)(void *, const unsigned *, size_t, double *);
typedef int (*creal_t)(void *, const unsigned *, size_t, const double *);
typedef int (*completed_t)(void *, int, int *, int *);
typedef struct { int need, term, nominals, values, has_next; double next; } EventInfo2;
typedef int (*update_t)(void *, EventInfo2 *);

static void logger(void *env, const char *name, int status, const char *cat, const char *msg, ...) {
    (void)env; (void)name; (void)status; (void)cat; (void)msg;
}

typedef struct { void *logger, *alloc, *free, *step_finished, *env; } Callbacks;

#include <stdlib.h>
static void *alloc(size_t n, size_t s) { return calloc(n, s); }

/* Integrates `steps` communication steps of h with nsub RK4 sub-steps; returns
 * the seconds spent, or a negative number on a failure; *out gets output vr_out. */
double me_loop(const char *so, const char *guid, const char *resource, unsigned vr_in, double u,
               unsigned vr_out, long steps, long nsub, double h, double *out) {
    void *dll = dlopen(so, RTLD_NOW | RTLD_LOCAL);
    Callbacks cb = {(void *)logger, (void *)alloc, (void *)free, NULL, NULL};
    inst_t instantiate; setup_t setup; f0_t enter_init, exit_init, enter_cont, terminate;
    time_t_ set_time; cvec_t set_x; vec_t get_dx, get_x; real_t get_real; creal_t set_real;
    completed_t completed; update_t update;
    void *c;
    double x[16], y[16], k1[16], k2[16], k3[16], k4[16];
    size_t nx = 1;
    struct timespec a, b;
    long k, i, j;
    EventInfo2 info;
    if (!dll) return -1.0;
    instantiate = (inst_t)dlsym(dll, "fmi2Instantiate");
    setup = (setup_t)dlsym(dll, "fmi2SetupExperiment");
    enter_init = (f0_t)dlsym(dll, "fmi2EnterInitializationMode");
    exit_init = (f0_t)dlsym(dll, "fmi2ExitInitializationMode");
    enter_cont = (f0_t)dlsym(dll, "fmi2EnterContinuousTimeMode");
    terminate = (f0_t)dlsym(dll, "fmi2Terminate");
    set_time = (time_t_)dlsym(dll, "fmi2SetTime");
    set_x = (cvec_t)dlsym(dll, "fmi2SetContinuousStates");
    get_dx = (vec_t)dlsym(dll, "fmi2GetDerivatives");
    get_x = (vec_t)dlsym(dll, "fmi2GetContinuousStates");
    get_real = (real_t)dlsym(dll, "fmi2GetReal");
    set_real = (creal_t)dlsym(dll, "fmi2SetReal");
    completed = (completed_t)dlsym(dll, "fmi2CompletedIntegratorStep");
    update = (update_t)dlsym(dll, "fmi2NewDiscreteStates");
    c = instantiate("limit", 0, guid, resource, &cb, 0, 0);
    if (!c) return -2.0;
    setup(c, 0, 0.0, 0.0, 0, 0.0);
    enter_init(c); exit_init(c);
    do { update(c, &info); } while (info.need);
    enter_cont(c);
    get_x(c, x, nx);
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (k = 0; k < steps; k++) {
        const double t = (double)k * h;
        set_real(c, &vr_in, 1, &u);
        for (i = 0; i < nsub; i++) {
            const double t0 = t + (double)i * (h / (double)nsub);
            const double t1 = i == nsub - 1 ? t + h : t + (double)(i + 1) * (h / (double)nsub);
            const double hh = t1 - t0, half = 0.5 * hh, sixth = hh / 6.0;
            int enter = 0, term = 0;
            set_time(c, t0); set_x(c, x, nx); get_dx(c, k1, nx);
            for (j = 0; j < (long)nx; j++) y[j] = x[j] + k1[j] * half;
            set_time(c, t0 + half); set_x(c, y, nx); get_dx(c, k2, nx);
            for (j = 0; j < (long)nx; j++) y[j] = x[j] + k2[j] * half;
            set_x(c, y, nx); get_dx(c, k3, nx);
            for (j = 0; j < (long)nx; j++) y[j] = x[j] + k3[j] * hh;
            set_time(c, t1); set_x(c, y, nx); get_dx(c, k4, nx);
            for (j = 0; j < (long)nx; j++) x[j] = x[j] + sixth * (((k1[j] + 2.0 * k2[j]) + 2.0 * k3[j]) + k4[j]);
            set_x(c, x, nx);
            completed(c, 1, &enter, &term);
        }
        get_real(c, &vr_out, 1, out);
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    terminate(c);
    return (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec);
}
