/* What both glues share: the default co-simulation step (RK4 over the
 * continuous states, for plants that have them) and the state vectors that
 * model exchange exposes. Included by fmi2_glue.c and fmi3_glue.c. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

static const double start_values[NR > 0 ? NR : 1] = START_VALUES;
static const int causality[NR > 0 ? NR : 1] = CAUSALITIES; /* CAUS_* from vars.h */

/* A new instance at its start values (NULL when out of memory). */
static Model *model_new(const char *name, const void *cb, void *env, int me, int logging_on) {
    Model *m = (Model *)calloc(1, sizeof(Model));
    size_t n = strlen(name) + 1;
    if (!m) return NULL;
    m->instance_name = (char *)malloc(n);
    if (!m->instance_name) { free(m); return NULL; }
    memcpy(m->instance_name, name, n);
    m->cb = cb;
    m->env = env;
    m->me = me;
    m->logging_on = logging_on;
    memcpy(m->r, start_values, sizeof start_values);
    m->state = MODEL_STATE_INSTANTIATED;
    return m;
}

static void model_free(Model *m) {
    if (!m) return;
    free(m->instance_name);
    free(m);
}

/* An FMU state (fmi2GetFMUstate / fmi3GetFMUState): a copy of what the model is, its values,
 * time and mode; the instance's name and callbacks stay the instance's. */
typedef struct { double r[NR > 0 ? NR : 1]; double time; int state, terminate; } ModelSnapshot;

static ModelSnapshot *model_snapshot(Model *m, ModelSnapshot *into) {
    ModelSnapshot *s = into ? into : (ModelSnapshot *)malloc(sizeof(ModelSnapshot));
    if (!s) return NULL;
    memcpy(s->r, m->r, sizeof s->r);
    s->time = m->time;
    s->state = m->state;
    s->terminate = m->terminate;
    return s;
}

static void model_restore(Model *m, const ModelSnapshot *s) {
    memcpy(m->r, s->r, sizeof s->r);
    m->time = s->time;
    m->state = s->state;
    m->terminate = s->terminate;
}

/* Back to the start values (fmi2Reset, fmi3Reset). */
static void model_reset(Model *m) {
    memcpy(m->r, start_values, sizeof start_values);
    m->state = MODEL_STATE_INSTANTIATED;
    m->time = 0.0;
    m->terminate = 0;
}

#ifndef CS_MAX_SUBSTEP
#define CS_MAX_SUBSTEP 1e-3
#endif
#define CS_MIN_SUBSTEP 1e-6   /* a declared sub-step is never below this */

#if NX > 0
static const int state_vr[NX] = STATE_VRS;
static const int deriv_vr[NX] = DERIVATIVE_VRS;
#endif

/* States whose start is a parameter's value (initial = "P0" in the table) take it
 * when initialization ends. */
static void init_states(Model *m) {
#ifdef STATE_INIT
    static const int pairs[][2] = STATE_INIT;
    for (size_t i = 0; i < sizeof pairs / sizeof pairs[0]; i++) m->r[pairs[i][0]] = m->r[pairs[i][1]];
#else
    (void)m;
#endif
}

static void get_states(Model *m, double *x) {
#if NX > 0
    for (int i = 0; i < NX; i++) x[i] = m->r[state_vr[i]];
#else
    (void)m; (void)x;
#endif
}

static void set_states(Model *m, const double *x) {
#if NX > 0
    for (int i = 0; i < NX; i++) m->r[state_vr[i]] = x[i];
#else
    (void)m; (void)x;
#endif
}

static void get_derivatives(Model *m, double *dx) {
#if NX > 0
    model_derivatives(m);
    for (int i = 0; i < NX; i++) dx[i] = m->r[deriv_vr[i]];
#else
    (void)m; (void)dx;
#endif
}

#if NX == 0
void model_derivatives(Model *m) { (void)m; }
#endif

#ifndef MODEL_HAS_STEP
ModelStatus model_step(Model *m, double t, double h) {
#if NX > 0
    double hmax = CS_MAX_SUBSTEP;
#ifdef CS_SUBSTEP
    {   /* the plant's own sub-step (model.toml's substep, from its time constants) */
        const double hs = CS_SUBSTEP(m);
        if (hs > 0.0 && hs < INFINITY) hmax = hs > CS_MIN_SUBSTEP ? hs : CS_MIN_SUBSTEP;
    }
#endif
    int n = (int)ceil(h / hmax - 1e-9), i, s;
    double x[NX], k1[NX], k2[NX], k3[NX], k4[NX], y[NX], dt;
    if (n < 1) n = 1;
    dt = h / n;
    get_states(m, x);
    for (s = 0; s < n; s++) {
        get_derivatives(m, k1);
        for (i = 0; i < NX; i++) y[i] = x[i] + 0.5 * dt * k1[i];
        set_states(m, y); get_derivatives(m, k2);
        for (i = 0; i < NX; i++) y[i] = x[i] + 0.5 * dt * k2[i];
        set_states(m, y); get_derivatives(m, k3);
        for (i = 0; i < NX; i++) y[i] = x[i] + dt * k3[i];
        set_states(m, y); get_derivatives(m, k4);
        for (i = 0; i < NX; i++) x[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        set_states(m, x);
    }
#endif
    (void)t; (void)h;
    model_outputs(m);
    return MODEL_OK;
}
#endif
