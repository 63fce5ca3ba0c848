/* The compiled forms of the slaves of nesc_cosim/plant.py: FMI 3.0
 * co-simulation and model exchange (FMI 2.0 and 3.0) in the shape of FMI 2.0
 * co-simulation (set_real, do_step, get_real with fmi2's signatures and
 * statuses), so that _stepper.c steps every FMU through the same three
 * pointers. Each function does what its Python twin in plant.py does, the same
 * floating-point operations in the same order (built with -ffp-contract=off). */
#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

enum { TERMINATED = 6, EVENT_NEEDED = 7, CVODE_FAILED = 8 };
enum { FN_SET_TIME, FN_SET_X, FN_GET_DX, FN_COMPLETED, FN_UPDATE, FN_GET_Z, FN_GET_X, FN_ENTER_EVENT, FN_ENTER_CONT };

typedef struct {
    void *inst;
    int64_t fmi, nx, nz, nsub;
    void *set, *get, *do_step;
    void *set_time, *set_x, *get_dx, *get_x, *get_z, *completed, *enter_event, *update, *enter_cont;
    double *x, *k, *y, *z, *zprev;   /* k: 4 rows of max(1, nx) */
    double next_event;
    int64_t has_next_event, events, last_fn;
    void *cv;                        /* Cv * (below): CVODE integrates; NULL: RK4 */
} Slave;

typedef int (*set2_t)(void *, const unsigned *, size_t, const double *);
typedef int (*get2_t)(void *, const unsigned *, size_t, double *);
typedef int (*set3_t)(void *, const unsigned *, size_t, const double *, size_t);
typedef int (*get3_t)(void *, const unsigned *, size_t, double *, size_t);
typedef int (*step3_t)(void *, double, double, bool, bool *, bool *, bool *, double *);
typedef int (*time_t_)(void *, double);
typedef int (*vec_t)(void *, double *, size_t);
typedef int (*cvec_t)(void *, const double *, size_t);
typedef int (*inst_t)(void *);
typedef int (*completed2_t)(void *, int, int *, int *);
typedef int (*completed3_t)(void *, bool, bool *, bool *);
typedef struct { int need, term, nominals, values, has_next; double next; } EventInfo2;
typedef int (*update2_t)(void *, EventInfo2 *);
typedef int (*update3_t)(void *, bool *, bool *, bool *, bool *, bool *, double *);

static void cv_note_inputs(Slave *s, const unsigned *vr, size_t n, const double *v);

int slave_set(Slave *s, const unsigned *vr, size_t n, const double *v) {
    if (s->cv) cv_note_inputs(s, vr, n, v);
    return s->fmi == 3 ? ((set3_t)s->set)(s->inst, vr, n, v, n) : ((set2_t)s->set)(s->inst, vr, n, v);
}

int slave_get(Slave *s, const unsigned *vr, size_t n, double *v) {
    return s->fmi == 3 ? ((get3_t)s->get)(s->inst, vr, n, v, n) : ((get2_t)s->get)(s->inst, vr, n, v);
}

int cs3_step(Slave *s, double t, double h, int flag) {
    bool ehn = false, term = false, early = false;
    double last = 0.0;
    int st;
    (void)flag;
    st = ((step3_t)s->do_step)(s->inst, t, h, true, &ehn, &term, &early, &last);
    if (st > 1) return st;
    if (term) return TERMINATED;
    if (ehn) return EVENT_NEEDED;
    return st;
}

static int fail(Slave *s, int64_t fn, int st) { s->last_fn = fn; return st; }

static int event_iteration(Slave *s) {
    int st, need, term, changed, has_next;
    double next;
    st = ((inst_t)s->enter_event)(s->inst);
    if (st > 1) return fail(s, FN_ENTER_EVENT, st);
    for (;;) {
        if (s->fmi == 2) {
            EventInfo2 info;
            st = ((update2_t)s->update)(s->inst, &info);
            if (st > 1) return fail(s, FN_UPDATE, st);
            need = info.need; term = info.term; changed = info.values; has_next = info.has_next; next = info.next;
        } else {
            bool b[5] = {false, false, false, false, false};
            double nt = 0.0;
            st = ((update3_t)s->update)(s->inst, &b[0], &b[1], &b[2], &b[3], &b[4], &nt);
            if (st > 1) return fail(s, FN_UPDATE, st);
            need = b[0]; term = b[1]; changed = b[3]; has_next = b[4]; next = nt;
        }
        if (term) return fail(s, FN_UPDATE, TERMINATED);
        if (!need) break;
    }
    st = ((inst_t)s->enter_cont)(s->inst);
    if (st > 1) return fail(s, FN_ENTER_CONT, st);
    if (s->nx && changed) {
        st = ((vec_t)s->get_x)(s->inst, s->x, (size_t)s->nx);
        if (st > 1) return fail(s, FN_GET_X, st);
    }
    s->has_next_event = has_next != 0;
    s->next_event = next;
    if (s->nz) {
        st = ((vec_t)s->get_z)(s->inst, s->zprev, (size_t)s->nz);
        if (st > 1) return fail(s, FN_GET_Z, st);
    }
    s->events++;
    return 0;
}

/* completedIntegratorStep, either standard: whether the FMU asks for an event (in *event). */
static int completed_step(Slave *s, int *event) {
    int st;
    if (s->fmi == 2) {
        int enter = 0, term = 0;
        st = ((completed2_t)s->completed)(s->inst, 1, &enter, &term);
        if (st > 1) return fail(s, FN_COMPLETED, st);
        if (term) return fail(s, FN_COMPLETED, TERMINATED);
        *event = enter != 0;
    } else {
        bool enter = false, term = false;
        st = ((completed3_t)s->completed)(s->inst, true, &enter, &term);
        if (st > 1) return fail(s, FN_COMPLETED, st);
        if (term) return fail(s, FN_COMPLETED, TERMINATED);
        *event = enter;
    }
    return st;
}

/* One communication step [t, t + dt] of a model-exchange FMU, inputs held. */
int me_step(Slave *s, double t, double dt, int flag) {
    const int64_t nx = s->nx, nz = s->nz, nsub = s->nsub, w = nx > 0 ? nx : 1;
    double *x = s->x, *y = s->y, *k1 = s->k, *k2 = s->k + w, *k3 = s->k + 2 * w, *k4 = s->k + 3 * w;
    time_t_ set_time = (time_t_)s->set_time;
    cvec_t set_x = (cvec_t)s->set_x;
    vec_t get_dx = (vec_t)s->get_dx;
    int64_t i, j;
    int st;
    (void)flag;
    for (i = 0; i < nsub; i++) {
        const double t0 = t + (double)i * (dt / (double)nsub);
        const double t1 = i == nsub - 1 ? t + dt : t + (double)(i + 1) * (dt / (double)nsub);
        const double hh = t1 - t0;
        int event;
        if (nx) {
            const double half = 0.5 * hh, sixth = hh / 6.0;
            if ((st = set_time(s->inst, t0)) > 1) return fail(s, FN_SET_TIME, st);
            if ((st = set_x(s->inst, x, (size_t)nx)) > 1) return fail(s, FN_SET_X, st);
            if ((st = get_dx(s->inst, k1, (size_t)nx)) > 1) return fail(s, FN_GET_DX, st);
            for (j = 0; j < nx; j++) { double d = k1[j] * half; y[j] = x[j] + d; }
            if ((st = set_time(s->inst, t0 + half)) > 1) return fail(s, FN_SET_TIME, st);
            if ((st = set_x(s->inst, y, (size_t)nx)) > 1) return fail(s, FN_SET_X, st);
            if ((st = get_dx(s->inst, k2, (size_t)nx)) > 1) return fail(s, FN_GET_DX, st);
            for (j = 0; j < nx; j++) { double d = k2[j] * half; y[j] = x[j] + d; }
            if ((st = set_x(s->inst, y, (size_t)nx)) > 1) return fail(s, FN_SET_X, st);
            if ((st = get_dx(s->inst, k3, (size_t)nx)) > 1) return fail(s, FN_GET_DX, st);
            for (j = 0; j < nx; j++) { double d = k3[j] * hh; y[j] = x[j] + d; }
            if ((st = set_time(s->inst, t1)) > 1) return fail(s, FN_SET_TIME, st);
            if ((st = set_x(s->inst, y, (size_t)nx)) > 1) return fail(s, FN_SET_X, st);
            if ((st = get_dx(s->inst, k4, (size_t)nx)) > 1) return fail(s, FN_GET_DX, st);
            for (j = 0; j < nx; j++) {
                double acc = k2[j] * 2.0, b;
                acc = k1[j] + acc;
                b = k3[j] * 2.0;
                acc = acc + b;
                acc = acc + k4[j];
                acc = acc * sixth;
                x[j] = x[j] + acc;
            }
            if ((st = set_x(s->inst, x, (size_t)nx)) > 1) return fail(s, FN_SET_X, st);
        } else if ((st = set_time(s->inst, t1)) > 1) {
            return fail(s, FN_SET_TIME, st);
        }
        if ((st = completed_step(s, &event)) > 1) return st;
        if (!event && s->has_next_event && s->next_event <= t1) event = 1;
        if (nz) {
            if ((st = ((vec_t)s->get_z)(s->inst, s->z, (size_t)nz)) > 1) return fail(s, FN_GET_Z, st);
            for (j = 0; j < nz; j++) {
                if (!event && ((s->z[j] > 0.0) != (s->zprev[j] > 0.0))) event = 1;
                s->zprev[j] = s->z[j];
            }
        }
        if (event && (st = event_iteration(s)) > 1) return st;
    }
    return 0;
}

/* ---- model exchange by SUNDIALS' CVODE (the build fmpy ships), both engines ----------------
 * The entry points come in a table from plant.py (no SUNDIALS headers or link step here); the
 * prototypes are SUNDIALS 7's (sunrealtype double, sunindextype int64_t, SUNComm int). */
typedef int (*cv_rhs_t)(double, void *, void *, void *);
typedef int (*cv_root_t)(double, void *, double *, void *);
typedef struct {
    int (*ctx_create)(int, void **);
    int (*ctx_clear_err)(void *);
    int (*ctx_free)(void **);
    void *(*nv_make)(int64_t, double *, void *);
    double *(*nv_data)(void *);
    void (*nv_destroy)(void *);
    void *(*create)(int, void *);
    int (*init)(void *, cv_rhs_t, double, void *);
    int (*reinit)(void *, double, void *);
    int (*svtol)(void *, double, void *);
    int (*root_init)(void *, int, cv_root_t);
    int (*set_user_data)(void *, void *);
    int (*set_max_steps)(void *, long);
    int (*set_no_root_warn)(void *);
    int (*set_stop_time)(void *, double);
    int (*cvode)(void *, double, void *, double *, int);
    void (*free)(void **);
    void *(*dense)(int64_t, int64_t, void *);
    void *(*lin_dense)(void *, void *, void *);
    int (*set_ls)(void *, void *, void *);
    int (*ls_free)(void *);
    void (*mat_destroy)(void *);
    int (*set_max_step)(void *, double);
} CvApi;

typedef struct {
    CvApi *api;
    void *mem, *ctx, *x, *tol, *A, *LS;
    double *abstol;         /* max(1, nx): rtol times each state's nominal */
    double rtol, max_step;
    int64_t flag, cb_status, cb_fn, steps;
    double *scratch;        /* nscratch: the values and references of the last set */
    unsigned *scratch_vr;
    int64_t nscratch, nlast, restart;
} Cv;

/* CVODE is restarted where the right-hand side jumps: after an event, and at the start of a
 * step whose inputs differ from those of the last set (the same references, the same values:
 * kept here; nothing is read back from the FMU). Unchanged inputs: CVODE goes on with its step
 * size and order, as fmpy's own loop does between events. */
static void cv_note_inputs(Slave *s, const unsigned *vr, size_t n, const double *v) {
    Cv *c = (Cv *)s->cv;
    size_t i;
    int same = (int64_t)n == c->nlast;
    if (!n) return;
    if ((int64_t)n > c->nscratch) { c->restart = 1; c->nlast = -1; return; }
    for (i = 0; i < n && same; i++) same = c->scratch_vr[i] == vr[i] && c->scratch[i] == v[i];
    if (same) return;
    c->restart = 1;
    for (i = 0; i < n; i++) { c->scratch_vr[i] = vr[i]; c->scratch[i] = v[i]; }
    c->nlast = (int64_t)n;
}

enum { CV_BDF = 2, CV_NORMAL = 1, CV_ROOT_RETURN = 2, FN_CVODE = 9 };

static int cv_rhs(double t, void *y, void *ydot, void *ud) {
    Slave *s = (Slave *)ud;
    Cv *c = (Cv *)s->cv;
    double *dd = c->api->nv_data(ydot);
    int st;
    if ((st = ((time_t_)s->set_time)(s->inst, t)) > 1) { c->cb_status = st; c->cb_fn = FN_SET_TIME; return -1; }
    if (!s->nx) { dd[0] = 0.0; return 0; }
    if ((st = ((cvec_t)s->set_x)(s->inst, c->api->nv_data(y), (size_t)s->nx)) > 1) {
        c->cb_status = st; c->cb_fn = FN_SET_X; return -1;
    }
    if ((st = ((vec_t)s->get_dx)(s->inst, dd, (size_t)s->nx)) > 1) { c->cb_status = st; c->cb_fn = FN_GET_DX; return -1; }
    return 0;
}

static int cv_root(double t, void *y, double *gout, void *ud) {
    Slave *s = (Slave *)ud;
    Cv *c = (Cv *)s->cv;
    int st;
    if ((st = ((time_t_)s->set_time)(s->inst, t)) > 1) { c->cb_status = st; c->cb_fn = FN_SET_TIME; return -1; }
    if (s->nx && (st = ((cvec_t)s->set_x)(s->inst, c->api->nv_data(y), (size_t)s->nx)) > 1) {
        c->cb_status = st; c->cb_fn = FN_SET_X; return -1;
    }
    if ((st = ((vec_t)s->get_z)(s->inst, gout, (size_t)s->nz)) > 1) { c->cb_status = st; c->cb_fn = FN_GET_Z; return -1; }
    return 0;
}

static int cv_fail(Slave *s, int flag) {
    Cv *c = (Cv *)s->cv;
    c->flag = flag;
    if (c->cb_status > 1) return fail(s, c->cb_fn, (int)c->cb_status);   /* the FMU failed inside CVODE */
    return fail(s, FN_CVODE, CVODE_FAILED);
}

/* CVODE's memory for one instance, its state vector over s->x (BDF, dense Newton, roots on
 * the event indicators); called once, after initialization's event iteration. 0 or a flag. */
int me_cvode_init(Slave *s, double t0) {
    Cv *c = (Cv *)s->cv;
    CvApi *a = c->api;
    const int64_t w = s->nx > 0 ? s->nx : 1;
    int r;
    if (!s->nx) s->x[0] = 1.0;      /* no states: one dummy of constant value, as fmpy does */
    if ((r = a->ctx_create(0, &c->ctx)) != 0) return r;
    a->ctx_clear_err(c->ctx);        /* no SUNDIALS prints: the master reports failures in one line */
    c->x = a->nv_make(w, s->x, c->ctx);
    c->tol = a->nv_make(w, c->abstol, c->ctx);
    if (!c->x || !c->tol || !(c->mem = a->create(CV_BDF, c->ctx))) return -20;
    if ((r = a->init(c->mem, cv_rhs, t0, c->x)) < 0) return r;
    if ((r = a->svtol(c->mem, c->rtol, c->tol)) < 0) return r;
    if (s->nz && (r = a->root_init(c->mem, (int)s->nz, cv_root)) < 0) return r;
    if ((r = a->set_user_data(c->mem, s)) < 0) return r;
    if (!(c->A = a->dense(w, w, c->ctx)) || !(c->LS = a->lin_dense(c->x, c->A, c->ctx))) return -20;
    if ((r = a->set_ls(c->mem, c->LS, c->A)) < 0) return r;
    if ((r = a->set_max_steps(c->mem, 100000)) < 0) return r;
    if (c->max_step > 0.0 && (r = a->set_max_step(c->mem, c->max_step)) < 0) return r;
    if ((r = a->set_no_root_warn(c->mem)) < 0) return r;
    return 0;
}

void me_cvode_free(Slave *s) {
    Cv *c = (Cv *)s->cv;
    CvApi *a = c->api;
    if (c->mem) a->free(&c->mem);
    if (c->LS) a->ls_free(c->LS);
    if (c->A) a->mat_destroy(c->A);
    if (c->x) a->nv_destroy(c->x);
    if (c->tol) a->nv_destroy(c->tol);
    if (c->ctx) a->ctx_free(&c->ctx);
    c->mem = c->LS = c->A = c->x = c->tol = c->ctx = NULL;
}

/* One communication step [t, t + dt] by CVODE, inputs held: restarted at t if they changed,
 * stopped exactly at the step's end and at the FMU's time events, state events
 * located by CVODE's root finding; every event handled by event iteration, then restarted. */
int me_cvode_step(Slave *s, double t, double dt, int flag) {
    Cv *c = (Cv *)s->cv;
    CvApi *a = c->api;
    const double tend = t + dt;
    double time = t, tret = t;
    int r, st;
    (void)flag;
    c->cb_status = 0;
    if (s->has_next_event && s->next_event <= t) {
        /* a time event between the last step's end and this start (t + dt of one step and the
         * next step's t differ in the last bit): handled here, at once */
        if ((st = ((time_t_)s->set_time)(s->inst, t)) > 1) return fail(s, FN_SET_TIME, st);
        if ((st = event_iteration(s)) > 1) return st;
        if (!s->nx) s->x[0] = 1.0;
        c->restart = 1;
    }
    if (c->restart) {
        c->restart = 0;
        if ((r = a->reinit(c->mem, t, c->x)) < 0) return cv_fail(s, r);
    }
    while (time < tend) {
        double tnext = tend;
        int event;
        if (s->has_next_event && s->next_event > time && s->next_event < tend) tnext = s->next_event;
        if ((r = a->set_stop_time(c->mem, tnext)) < 0) return cv_fail(s, r);
        r = a->cvode(c->mem, tnext, c->x, &tret, CV_NORMAL);
        if (r < 0) return cv_fail(s, r);
        time = r == CV_ROOT_RETURN ? tret : tnext;
        c->steps++;
        if ((st = ((time_t_)s->set_time)(s->inst, time)) > 1) return fail(s, FN_SET_TIME, st);
        if (s->nx && (st = ((cvec_t)s->set_x)(s->inst, s->x, (size_t)s->nx)) > 1) return fail(s, FN_SET_X, st);
        if ((st = completed_step(s, &event)) > 1) return st;
        if (r == CV_ROOT_RETURN || (s->has_next_event && s->next_event <= time)) event = 1;
        if (event) {
            if ((st = event_iteration(s)) > 1) return st;
            if (!s->nx) s->x[0] = 1.0;
            if ((r = a->reinit(c->mem, time, c->x)) < 0) return cv_fail(s, r);
        }
    }
    return 0;
}

/* ---- Integer and Boolean variables, for any slave ---------------------------------------
 * A slave with Integer/Boolean (FMI 3: Int8..UInt64, Boolean) variables in its connections or
 * recording is wrapped once: the master sees the same three pointers, every value a double,
 * the typed variables under synthetic references TYPED_BASE + j (FMI 2 numbers references per
 * type, so a Real and an Integer may share one). Real references pass through to the inner
 * slave in one call; each typed one is converted to or from its own type. */
#define TYPED_BASE 0xFFFFFF00u
enum { TY_I32 = 1, TY_B32, TY_BOOL, TY_I8, TY_U8, TY_I16, TY_U16, TY_U32, TY_I64, TY_U64 };

typedef int (*sset_t)(void *, const unsigned *, size_t, const double *);
typedef int (*sget_t)(void *, const unsigned *, size_t, double *);
typedef int (*sstep_t)(void *, double, double, int);
typedef int (*bstat_t)(void *, int, int *);
typedef int (*tv2_t)(void *, const unsigned *, size_t, void *);
typedef int (*tv3_t)(void *, const unsigned *, size_t, void *, size_t);

typedef struct {
    void *inner, *set, *step, *get, *terminated;   /* the inner slave's compiled shape */
    void *raw;                                     /* the FMU instance itself */
    int64_t fmi, ntyped, nbuf;
    const unsigned *tvr;                           /* per typed variable: its own reference */
    const int64_t *tkind;                          /* ... its TY_* */
    void *const *tget, *const *tset;               /* ... its getter and setter */
    unsigned *vr_buf;                              /* nbuf each: the Real part of a call */
    double *dbuf;
} Typed;

typedef union { int8_t i8; uint8_t u8; int16_t i16; uint16_t u16; int32_t i32; uint32_t u32;
                int64_t i64; uint64_t u64; bool b; } AnyInt;

static int typed_get_one(Typed *T, unsigned j, double *out) {
    AnyInt a;
    int st;
    a.u64 = 0;
    st = T->fmi == 3 ? ((tv3_t)T->tget[j])(T->raw, &T->tvr[j], 1, &a, 1)
                     : ((tv2_t)T->tget[j])(T->raw, &T->tvr[j], 1, &a);
    switch (T->tkind[j]) {
        case TY_I32: *out = (double)a.i32; break;
        case TY_B32: *out = a.i32 != 0 ? 1.0 : 0.0; break;
        case TY_BOOL: *out = a.b ? 1.0 : 0.0; break;
        case TY_I8: *out = (double)a.i8; break;
        case TY_U8: *out = (double)a.u8; break;
        case TY_I16: *out = (double)a.i16; break;
        case TY_U16: *out = (double)a.u16; break;
        case TY_U32: *out = (double)a.u32; break;
        case TY_I64: *out = (double)a.i64; break;
        default: *out = (double)a.u64; break;
    }
    return st;
}

static int typed_set_one(Typed *T, unsigned j, double v) {
    AnyInt a;
    a.u64 = 0;
    switch (T->tkind[j]) {
        case TY_I32: a.i32 = (int32_t)v; break;
        case TY_B32: a.i32 = v != 0.0; break;
        case TY_BOOL: a.b = v != 0.0; break;
        case TY_I8: a.i8 = (int8_t)v; break;
        case TY_U8: a.u8 = (uint8_t)v; break;
        case TY_I16: a.i16 = (int16_t)v; break;
        case TY_U16: a.u16 = (uint16_t)v; break;
        case TY_U32: a.u32 = (uint32_t)v; break;
        case TY_I64: a.i64 = (int64_t)v; break;
        default: a.u64 = (uint64_t)v; break;
    }
    return T->fmi == 3 ? ((tv3_t)T->tset[j])(T->raw, &T->tvr[j], 1, &a, 1)
                       : ((tv2_t)T->tset[j])(T->raw, &T->tvr[j], 1, &a);
}

static int worst(int a, int b) { return a > b ? a : b; }

int typed_get(Typed *T, const unsigned *vr, size_t n, double *v) {
    size_t i, nr = 0, k = 0;
    int st = 0;
    for (i = 0; i < n; i++) if (vr[i] < TYPED_BASE) nr++;
    if (nr == n) return ((sget_t)T->get)(T->inner, vr, n, v);
    if ((int64_t)nr > T->nbuf) return 3;
    for (i = 0, nr = 0; i < n; i++) if (vr[i] < TYPED_BASE) T->vr_buf[nr++] = vr[i];
    if (nr && (st = ((sget_t)T->get)(T->inner, T->vr_buf, nr, T->dbuf)) > 1) return st;
    for (i = 0; i < n; i++) {
        if (vr[i] < TYPED_BASE) { v[i] = T->dbuf[k++]; continue; }
        if ((int64_t)(vr[i] - TYPED_BASE) >= T->ntyped) return 3;
        st = worst(st, typed_get_one(T, vr[i] - TYPED_BASE, &v[i]));
        if (st > 1) return st;
    }
    return st;
}

int typed_set(Typed *T, const unsigned *vr, size_t n, const double *v) {
    size_t i, nr = 0;
    int st = 0;
    for (i = 0; i < n; i++) if (vr[i] < TYPED_BASE) nr++;
    if (nr == n) return ((sset_t)T->set)(T->inner, vr, n, v);
    if ((int64_t)nr > T->nbuf) return 3;
    for (i = 0, nr = 0; i < n; i++) {
        if (vr[i] < TYPED_BASE) { T->vr_buf[nr] = vr[i]; T->dbuf[nr++] = v[i]; continue; }
        if ((int64_t)(vr[i] - TYPED_BASE) >= T->ntyped) return 3;
        st = worst(st, typed_set_one(T, vr[i] - TYPED_BASE, v[i]));
        if (st > 1) return st;
    }
    if (nr) st = worst(st, ((sset_t)T->set)(T->inner, T->vr_buf, nr, T->dbuf));
    return st;
}

int typed_step(Typed *T, double t, double h, int flag) { return ((sstep_t)T->step)(T->inner, t, h, flag); }

int typed_terminated(Typed *T, int kind, int *value) {
    return ((bstat_t)T->terminated)(T->inner, kind, value);
}

/* ---- the NE solver's settle loop (nash.SteadyStateEvaluator.measure): its steps in C ----
 * Each step as the Python loop takes it: every connection carried (a held action or one
 * output, get then set), every instance stepped in order, every watched output read into W,
 * the scales grown, then the change per step D = |W - prev| / wscale, its largest (NaN
 * propagating, as numpy's max), the run of zero changes, the window's largest change and each
 * output's: the same operations in the same order as the numpy twin (-ffp-contract=off). It
 * returns at the next window's end (the Python side judges the window), after three zero
 * changes in a row (settled), at the last step allowed, or at an FMU's failure. */
typedef int (*s_set_t)(void *, const unsigned *, size_t, const double *);
typedef int (*s_get_t)(void *, const unsigned *, size_t, double *);
typedef int (*s_step_t)(void *, double, double, int);
typedef int (*s_bool_t)(void *, int, int *);

typedef struct {
    void *c;
    s_set_t set;
    s_step_t step;
    s_get_t get;
    s_bool_t terminated;          /* fmi2GetBooleanStatus (FMI 2.0 CS: asked after a Discard), or NULL */
    const unsigned *vr;           /* the outputs it reads into W */
    int64_t n;
    double *w;
} SettleInst;

typedef struct {
    int64_t ninst, norder, nmoves, nw, passes, window, wscaled, zeros;
    SettleInst *inst;
    const int64_t *order;
    const int64_t *mv_agent, *mv_src, *mv_dst;   /* per connection: the agent it carries (or -1), source, destination */
    const unsigned *mv_svr, *mv_dvr;
    const double *u;
    double *W, *prev, *D, *wscale, *winv, *w0;
    const double *wfloor;
    int64_t *header;              /* the trace header (crumbs for the parent's watchdog), or NULL */
    double t, h, win;
    int64_t err_inst, err_fn, err_status;
    double err_t;
} Settle;

enum { SETTLE_WINDOW = 0, SETTLE_ZEROS = 1, SETTLE_END = 2, SETTLE_FAILED = 3 };

static inline void settle_crumb(Settle *s, int64_t code) {
    if (s->header) { s->header[3] = 1; s->header[2] = code; s->header[6] += 1; }
}

/* numpy's maximum(x, y): NaN where either is */
static inline double np_maximum(double x, double y) { return (x != x || y != y) ? NAN : (y > x ? y : x); }

static int64_t settle_fail(Settle *s, int64_t i, int64_t fn, int st, double t) {
    s->err_inst = i; s->err_fn = fn; s->err_status = st; s->err_t = t;
    return SETTLE_FAILED;
}

/* From step *k (done) on, until a return condition; *k is the last step done. */
int64_t nesc_settle(Settle *s, int64_t *k, int64_t kmax) {
    double buf[1];
    int64_t j, m, i;
    int st;
    while (*k < kmax) {
        const int64_t kk = *k + 1;
        const double t = s->t;
        for (m = 0; m < s->nmoves; m++) {
            const int64_t a = s->mv_agent[m], di = s->mv_dst[m];
            if (a >= 0) {
                buf[0] = s->u[a];
            } else {
                const int64_t si = s->mv_src[m];
                settle_crumb(s, 3 * si + 2);
                st = s->inst[si].get(s->inst[si].c, s->mv_svr + m, 1, buf);
                if (st > 1) return settle_fail(s, si, 2, st, t);
            }
            settle_crumb(s, 3 * di);
            st = s->inst[di].set(s->inst[di].c, s->mv_dvr + m, 1, buf);
            if (st > 1) return settle_fail(s, di, 0, st, t);
        }
        for (j = 0; j < s->norder; j++) {
            SettleInst *p = s->inst + s->order[j];
            settle_crumb(s, 3 * s->order[j] + 1);
            st = p->step(p->c, t, s->h, 1);
            if (st > 1) {
                if (st == 2 && p->terminated) {
                    int v = 0;
                    if (p->terminated(p->c, 3 /* fmi2Terminated */, &v) == 0 && v) st = TERMINATED;
                }
                return settle_fail(s, s->order[j], 1, st, t);
            }
        }
        s->t = t + s->h;
        for (i = 0; i < s->ninst; i++) {
            SettleInst *p = s->inst + i;
            if (!p->n) continue;
            settle_crumb(s, 3 * i + 2);
            st = p->get(p->c, p->vr, (size_t)p->n, p->w);
            if (st > 1) return settle_fail(s, i, 2, st, s->t);
        }
        double *W = s->W, *D = s->D, *ws = s->wscale;
        for (j = 0; j < s->nw; j++) ws[j] = np_maximum(fabs(W[j]), s->wscaled ? ws[j] : s->wfloor[j]);
        s->wscaled = 1;
        *k = kk;
        if (kk == 1) {
            for (j = 0; j < s->nw; j++) s->w0[j] = W[j];
        } else if (kk >= s->passes) {
            double delta = -INFINITY;      /* numpy's max: NaN where any is */
            int nan = 0;
            for (j = 0; j < s->nw; j++) {
                const double d = fabs(W[j] - s->prev[j]) / ws[j];
                D[j] = d;
                if (d != d) nan = 1;
                else if (d > delta) delta = d;
            }
            if (nan) delta = NAN;
            s->zeros = delta == 0.0 ? s->zeros + 1 : 0;
            if (s->zeros >= 3) return SETTLE_ZEROS;
            s->win = delta == delta ? (delta > s->win ? delta : s->win) : INFINITY;
            for (j = 0; j < s->nw; j++) s->winv[j] = np_maximum(s->winv[j], D[j]);
            if (kk % s->window == 0) return SETTLE_WINDOW;   /* prev is updated by the caller after its judgement */
        }
        for (j = 0; j < s->nw; j++) s->prev[j] = W[j];
    }
    return SETTLE_END;
}
