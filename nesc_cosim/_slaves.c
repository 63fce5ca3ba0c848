/* The compiled forms of the slaves of nesc_cosim/plant.py: FMI 3.0
 * co-simulation and model exchange (FMI 2.0 and 3.0) in the shape of FMI 2.0
 * co-simulation (set_real, do_step, get_real with fmi2's signatures and
 * statuses), so that _stepper.c steps every FMU through the same three
 * pointers. Each function does what its Python twin in plant.py does, the same
 * floating-point operations in the same order (built with -ffp-contract=off). */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

enum { TERMINATED = 6, EVENT_NEEDED = 7 };
enum { FN_SET_TIME, FN_SET_X, FN_GET_DX, FN_COMPLETED, FN_UPDATE, FN_GET_Z, FN_GET_X, FN_ENTER_EVENT, FN_ENTER_CONT };

typedef struct {
    void *inst;
    int64_t fmi, nx, nz, nsub;
    void *set, *get, *do_step;
    void *set_time, *set_x, *get_dx, *get_x, *get_z, *completed, *enter_event, *update, *enter_cont;
    double *x, *k, *y, *z, *zprev;   /* k: 4 rows of max(1, nx) */
    double next_event;
    int64_t has_next_event, events, last_fn;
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

int slave_set(Slave *s, const unsigned *vr, size_t n, const double *v) {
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
        if (s->fmi == 2) {
            int enter = 0, term = 0;
            st = ((completed2_t)s->completed)(s->inst, 1, &enter, &term);
            if (st > 1) return fail(s, FN_COMPLETED, st);
            if (term) return fail(s, FN_COMPLETED, TERMINATED);
            event = enter != 0;
        } else {
            bool enter = false, term = false;
            st = ((completed3_t)s->completed)(s->inst, true, &enter, &term);
            if (st > 1) return fail(s, FN_COMPLETED, st);
            if (term) return fail(s, FN_COMPLETED, TERMINATED);
            event = enter;
        }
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
