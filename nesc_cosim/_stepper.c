/* The compiled hot loop of nesc_cosim.master: a run of communication steps of
 * an ensemble, calling the FMUs through their fmi2 function pointers.
 *
 * It performs exactly the floating-point operations of the plain (numpy) path,
 * in the same order, one rounding each (built with -ffp-contract=off and no
 * fast-math), so the two paths give bit-identical trajectories. Every FMI
 * status is inspected; faults are returned to Python, which words them. */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

#include "numpy/random/bitgen.h" /* numpy's bit generators (plain C; distributions.h needs Python.h) */
/* numpy's normal sampler, from numpy/random/lib/libnpyrandom.a: Generator.standard_normal's numbers */
extern double random_standard_normal(bitgen_t *bitgen_state);

typedef int (*set_real_t)(void *, const unsigned *, size_t, const double *);
typedef int (*do_step_t)(void *, double, double, int);
typedef int (*get_real_t)(void *, const unsigned *, size_t, double *);
typedef int (*bool_status_t)(void *, int, int *);

typedef struct {
    void *c;
    set_real_t set_real;
    do_step_t do_step;
    get_real_t get_real;
    const unsigned *vin;
    int64_t nin;
    double *pin;
    const int64_t *in_src; /* for each input: its column in the member's SIG row */
    const unsigned *vout;
    int64_t nout;
    double *pout;          /* into the member's SIG row */
    int64_t member;
    int64_t group;
    bool_status_t terminated; /* fmi2GetBooleanStatus, asked after a Discard (FMI 2.0 CS), or NULL */
} Comp;

typedef struct {
    int64_t K, n, W, ncomp, nheld, strict, retries;
    const int64_t *held_src, *held_dst; /* delayed connections: SIG columns copied at the start of a step */
    double t0, h;
    Comp *comps;           /* group-major (stepping order), member-minor */
    double *SIG;           /* K x W: [applied actions | outputs] */
    const int64_t *meas_idx;
    double *X[2];          /* 4 x K x n each: z, u, xi, F; X[cur] is the current state */
    const double *T;       /* 3 x 4 x K x n */
    double *mc, *ms;       /* oscillator state (cos, sin), K x n */
    const double *rc, *rs; /* one step of rotation, K x n */
    double *amp, *coef;    /* K x n */
    const double *sigma;
    double *Y;             /* K x n */
    int64_t noisy, S;      /* draw noise; noise slots per member (a vector agent's actions share one) */
    bitgen_t **bg;         /* K: each member's numpy bit generator (the Generator's own state) */
    const int64_t *slot;   /* n: agent -> its noise slot */
    const int64_t *draw;   /* K x S: 1 where a slot's sigma is non-zero (nothing is drawn for sigma = 0) */
    double *zs;            /* K x S scratch: this step's standard normal draws */
    int64_t every;
    double *trace_t, *trace_data; /* rows, rows x K x n x 5 */
    int64_t *header;       /* [0] rows written, [1] current step, [2] breadcrumb, [4] rows drained, [5] capacity */
    int64_t next_sample, sample_steps, js;
    double *sample_u;      /* samples x K x n */
    int64_t *failed;       /* K: member has failed */
    int64_t nfaults;
    int64_t *faults;       /* K x 5: step, comp, function (0 set, 1 step, 2 get, 3 non-finite), status, column */
    int64_t cur;
    double *tmp;           /* K x n scratch */
    double *tmp3;          /* 3 x K x n scratch */
    int64_t bounded;       /* clip the applied action and u into [lo, hi] */
    const double *lo, *hi; /* K x n */
    int64_t nusrc;         /* agents' nominal actions as connection sources */
    const int64_t *u_src, *u_dst; /* channel -> SIG column */
    int64_t washed;        /* washout filters on the measurements */
    const double *wc;      /* K x n: 1 - exp(-w h), 0 where off */
    double *eta, *Yw;      /* K x n: filter state, high-passed measurement */
} Ctx;

static void fault(Ctx *x, int64_t k, int64_t j, int64_t fn, int64_t status, int64_t col) {
    int64_t m = j >= 0 ? x->comps[j].member : col / x->W;
    int64_t *f;
    if (x->failed[m]) return;
    f = x->faults + 5 * x->nfaults++;
    f[0] = k; f[1] = j; f[2] = fn; f[3] = status; f[4] = col;
    x->failed[m] = 1;
}

static void quiet(Ctx *x, int64_t m) {
    /* a failed member is stepped no more and its agents go quiet (as in master._drop_failed) */
    int64_t a;
    for (a = 0; a < x->W; a++) x->SIG[m * x->W + a] = 0.0;
    for (a = 0; a < x->n; a++) { x->coef[m * x->n + a] = 0.0; x->amp[m * x->n + a] = 0.0; }
}

static void gather(Ctx *x, const Comp *cp) {
    const double *row = x->SIG + cp->member * x->W;
    int64_t q;
    for (q = 0; q < cp->nin; q++) cp->pin[q] = row[cp->in_src[q]];
}

/* Steps k0 .. k1-1. Returns the number of steps completed (k1 - k0 unless a
 * strict fault stopped the run; then the faulting step is not completed). */
int64_t nesc_run(Ctx *x, int64_t k0, int64_t k1) {
    const int64_t K = x->K, n = x->n, W = x->W, KN = x->K * x->n;
    int64_t k, j, m, a, i;
    for (k = k0; k < k1; k++) {
        const double t = x->t0 + (double)k * x->h;
        double *X = x->X[x->cur], *Xn = x->X[1 - x->cur];
        double *Z = X, *U = X + KN, *XI = X + 2 * KN, *F = X + 3 * KN;
        int64_t nf0 = x->nfaults;
        x->header[1] = k;
        /* 1. applied actions u + a mu_1 into each member's SIG row */
        for (m = 0; m < K; m++)
            for (a = 0; a < n; a++) {
                double d = x->amp[m * n + a] * x->mc[m * n + a];
                double v = U[m * n + a] + d;
                if (x->bounded) {
                    if (v < x->lo[m * n + a]) v = x->lo[m * n + a];
                    if (v > x->hi[m * n + a]) v = x->hi[m * n + a];
                }
                x->SIG[m * W + a] = v;
            }
        for (m = 0; m < K; m++)
            for (i = 0; i < x->nusrc; i++) x->SIG[m * W + x->u_dst[i]] = U[m * n + x->u_src[i]];
        /* 2. inputs, doStep, outputs, in stepping order; delayed connections read the start of the step */
        for (m = 0; m < K; m++)
            for (i = 0; i < x->nheld; i++) x->SIG[m * W + x->held_dst[i]] = x->SIG[m * W + x->held_src[i]];
        for (j = 0; j < x->ncomp; j++) {
            const Comp *cp = &x->comps[j];
            int st;
            if (x->failed[cp->member]) continue;
            gather(x, cp);
            x->header[2] = 3 * j;
            st = cp->set_real(cp->c, cp->vin, (size_t)cp->nin, cp->pin);
            if (st > 1) { fault(x, k, j, 0, st, -1); if (x->strict) return k - k0; continue; }
            x->header[2] = 3 * j + 1;
            st = cp->do_step(cp->c, t, x->h, 1);
            if (st == 2 && cp->terminated) {
                int v = 0;
                if (cp->terminated(cp->c, 3 /* fmi2Terminated */, &v) == 0 && v) st = 6; /* no retry */
            }
            if (st == 2) {
                int64_t r;
                for (r = 0; r < x->retries && st == 2; r++) st = cp->do_step(cp->c, t, x->h, 1);
            }
            if (st > 1) { fault(x, k, j, 1, st, -1); if (x->strict) return k - k0; continue; }
            x->header[2] = 3 * j + 2;
            st = cp->get_real(cp->c, cp->vout, (size_t)cp->nout, cp->pout);
            if (st > 1) { fault(x, k, j, 2, st, -1); if (x->strict) return k - k0; continue; }
        }
        x->header[2] = -1;
        /* non-finite outputs */
        for (m = 0; m < K; m++) {
            const double *row = x->SIG + m * W;
            for (a = n; a < W; a++)
                if (!isfinite(row[a])) {
                    int64_t bits;
                    memcpy(&bits, &row[a], sizeof bits); /* the value itself, for the message */
                    fault(x, k, -1, 3, bits, m * W + a);
                    break;
                }
        }
        if (x->nfaults > nf0) {
            if (x->strict) return k - k0;
            for (i = nf0; i < x->nfaults; i++) {
                const int64_t *f = x->faults + 5 * i;
                quiet(x, f[1] >= 0 ? x->comps[f[1]].member : f[4] / W);
            }
        }
        /* 3. measurements (+ noise), demodulation */
        for (m = 0; m < K; m++)
            for (a = 0; a < n; a++) x->Y[m * n + a] = x->SIG[m * W + x->meas_idx[a]];
        if (x->noisy)   /* the stream of Generator.standard_normal, member by member, step by step */
            for (m = 0; m < K; m++) {
                double *zm = x->zs + m * x->S;
                const int64_t *on = x->draw + m * x->S;
                int64_t s;
                for (s = 0; s < x->S; s++) zm[s] = on[s] ? random_standard_normal(x->bg[m]) : 0.0;
                for (a = 0; a < n; a++) {
                    double d = x->sigma[m * n + a] * zm[x->slot[a]];
                    x->Y[m * n + a] = x->Y[m * n + a] + d;
                }
            }
        if (x->washed) {
            if (k == 0)
                for (i = 0; i < KN; i++) if (x->wc[i] > 0.0) x->eta[i] = x->Y[i];
            for (i = 0; i < KN; i++) {
                double yw = x->Y[i] - x->eta[i], d = x->wc[i] * yw;
                x->Yw[i] = yw;
                x->eta[i] = x->eta[i] + d;
            }
            for (i = 0; i < KN; i++) { double d = x->coef[i] * x->Yw[i]; F[i] = d * x->mc[i]; }
        } else {
            for (i = 0; i < KN; i++) { double d = x->coef[i] * x->Y[i]; F[i] = d * x->mc[i]; }
        }
        /* 4. trace and samples; a ring trace waits until its consumer has taken the row it reuses */
        if (k % x->every == 0) {
            int64_t r = x->header[0], cap = x->header[5];
            double *row;
            while (r - __atomic_load_n(&x->header[4], __ATOMIC_ACQUIRE) >= cap) {
                struct timespec pause = {0, 1000000};
                nanosleep(&pause, NULL);
            }
            row = x->trace_data + (r % cap) * KN * 5;
            x->trace_t[r % cap] = t;
            for (m = 0; m < K; m++)
                for (a = 0; a < n; a++) {
                    i = m * n + a;
                    row[i * 5 + 0] = U[i];
                    row[i * 5 + 1] = Z[i];
                    row[i * 5 + 2] = XI[i];
                    row[i * 5 + 3] = x->SIG[m * W + a];
                    row[i * 5 + 4] = x->Y[i];
                }
            __atomic_store_n(&x->header[0], r + 1, __ATOMIC_RELEASE);
        }
        if (k == x->next_sample) {
            double *s = x->sample_u + x->js * KN;
            for (i = 0; i < KN; i++) s[i] = U[i];
            x->js++;
            x->next_sample += x->sample_steps;
        }
        /* 5. controller update: Xn_r = ((T_r0 z + T_r1 u) + T_r2 xi) + T_r3 F */
        for (a = 0; a < 3; a++) {    /* rows z, u, xi (no integer division per element) */
            const double *Tr = x->T + a * 4 * KN;
            double *out = Xn + a * KN;
            int64_t e;
            for (e = 0; e < KN; e++) {
                double acc = Tr[e] * Z[e];
                double p = Tr[KN + e] * U[e];
                acc = acc + p;
                p = Tr[2 * KN + e] * XI[e];
                acc = acc + p;
                p = Tr[3 * KN + e] * F[e];
                out[e] = acc + p;
            }
        }
        if (x->bounded) {
            double *Un = Xn + KN;
            for (i = 0; i < KN; i++) {
                if (Un[i] < x->lo[i]) Un[i] = x->lo[i];
                if (Un[i] > x->hi[i]) Un[i] = x->hi[i];
            }
        }
        /* oscillator: one exact rotation */
        for (i = 0; i < KN; i++) {
            double c1 = x->mc[i] * x->rc[i], c2 = x->ms[i] * x->rs[i];
            double s1 = x->ms[i] * x->rc[i], s2 = x->mc[i] * x->rs[i];
            x->mc[i] = c1 - c2;
            x->ms[i] = s1 + s2;
        }
        x->cur = 1 - x->cur;
    }
    return k1 - k0;
}
