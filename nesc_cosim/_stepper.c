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

#define JUMP 10.0   /* master.Ensemble.JUMP */
#define JUMPS 2     /* master.Ensemble.JUMPS */

#include "numpy/random/bitgen.h" /* numpy's bit generators (plain C; distributions.h needs Python.h) */
/* numpy's normal sampler, from numpy/random/lib/libnpyrandom.a: Generator.standard_normal's numbers */
extern double random_standard_normal(bitgen_t *bitgen_state);

/* Built as is, the loop reads the ensemble's structure from its Ctx. Built with -DNESC_SPEC and
 * a generated header (fastpath.specialized), the structure - agents, signal columns, flags and
 * index tables - is compile-time constants: gcc unrolls the loops over the agents and folds the
 * index tables (measured: 1.35x -> 1.2x the hand-written limit on the market). */
#ifdef NESC_SPEC
#define SPEC(name, dyn) ((int64_t)SPEC_##name)
#define SPEC_TAB(name, dyn) (spec_##name)
#else
#define SPEC(name, dyn) (dyn)
#define SPEC_TAB(name, dyn) (dyn)
#endif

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
    int64_t bounded;       /* keep the applied action and u in [lo, hi], the dither shrunk to the room left */
    const double *lo, *hi; /* K x n */
    int64_t nusrc;         /* agents' nominal actions as connection sources */
    const int64_t *u_src, *u_dst; /* channel -> SIG column */
    int64_t washed;        /* washout filters on the measurements */
    const double *wc;      /* K x n: 1 - exp(-w h), 0 where off */
    double *eta, *Yw;      /* K x n: filter state, high-passed measurement */
    int64_t nchk;          /* the exchanged outputs (measured, connected): checked for finiteness */
    const int64_t *chk;    /* their SIG columns */
    int64_t nrec;          /* recorded FMU variables ([record] variables) */
    const int64_t *rec_cols; /* their SIG columns */
    double *trace_vars;    /* rows x K x nrec */
    /* the full-rate analysis (nesc_cosim/metrics.py says what each is) */
    int64_t band, nd, kw, L;
    double *ring, *psum, *avg;  /* each element's ring of its last m values, one after the other; K x n */
    int64_t *rpos;         /* K x n: flat index of u_{k-m} in the ring (the slot u_k takes) */
    const int64_t *mlen, *Mmax; /* K x n, K */
    const double *f, *inv_p, *ne, *inv_scale, *Q; /* K x n; Q: K x nd x n */
    double tol;
    double *r;             /* K x n scratch (the projection onto an NE set) */
    int64_t *last_out;     /* K */
    double *ierr, *dmax, *dlast; /* K */
    double *ref, *Ws, *Ws2, *As, *Rs2, *Rmax, *Rmin; /* K x n */
    /* where an exchanged output grows without bound (master.Ensemble._growth_watch) */
    int64_t gwatch;        /* some member not yet recorded */
    const double *glim;    /* K x nchk: the bound of each checked output */
    const double *alim;    /* K x n: the range of each applied action */
    int64_t *gstep, *gcol, *gok; /* K: first step beyond (-1: none), its column, actions in range */
    double *gval;          /* K: the value */
    /* inputs fed from tables: their SIG columns, and their values over the slice (rows from step tab_k0) */
    int64_t ntab, tab_k0;
    const int64_t *tab_dst;
    const double *tab_block;
    double amin;           /* bounds: the shrunk dither's floor, a fraction of a (master.BOUND_DITHER_FLOOR) */
    double *coefb;         /* K x n: bounded agents' demodulation gains this step, coef a / a_eff */
    int64_t demod;         /* some agent demodulates with a phase: F = c y (dc mu_1 + ds mu_2) */
    const double *dc, *ds; /* K x n: cos and sin of each agent's demodulation phase */
    int64_t nonlinear;     /* some agent's law has a nonlinear part (controllers.NonlinearStep) */
    const int64_t *law;    /* K x n: 0 linear, 1 fixed-time, 2 newton, 3 tikhonov */
    const double *nl_q, *nl_r, *nl_w, *nl_c, *nl_itau, *anchor; /* K x n: controllers.nonlinear_constants, u0 */
    double *H;             /* K x n: newton's Hessian estimate */
    double *sample_avg;    /* samples x K x n: the period averages (avg) at the sampled steps */
    const double *hlim;    /* K x nchk: the square root of the growth bound (relative to the start) */
    int64_t *hstep;        /* K: the first step an output passed it (-1: none) */
    const int64_t *rbeg, *rend;   /* K x n: each element's ring, [rbeg, rend) */
    double *hu;            /* K x n: the applied actions on the step before hstep */
    const double *mlim;    /* K x n: how far they may move in a step and count as still */
    double *pu;            /* K x n: the previous step's applied actions (members still watched) */
    int64_t *jump;         /* K: outputs jumped JUMP-fold on JUMPS steps in a row, the actions still on the first */
    int64_t *jrun, *jstill;   /* K: the current run of such steps, and whether its first had them still */
    const double *jlim;    /* K x nchk: JUMP times the start: smaller jumps are not looked at */
    double *po;            /* K x nchk: the previous step's |outputs| */
    int64_t delayed, DL;   /* measurement delays: the ring's length, the longest delay + 1 steps */
    const int64_t *dsteps; /* K x n: each element's delay in steps */
    double *dbuf;          /* DL x K x n: slot k % DL holds step k's measurement */
    int64_t costed;        /* some agent has a cost: its regret's integral is summed */
    const int64_t *cost_idx; /* per agent: the SIG column of its cost */
    double *csum;          /* K x n: the sums of the costs after each step (noise-free) */
} Ctx;

/* The nonlinear part of the fixed-time, newton and tikhonov laws after the linear step: the same
 * operations, in the same order, as controllers.NonlinearStep (bit-identical results). d is this
 * step's demodulated factor c y (c (y - eta) with a washout), mc the dither's mu_1. */
static void nonlinear_step(const Ctx *x, double t, const double *Z, const double *U, const double *XI,
                           const double *cf, const double *y, const double *mc, double *Zn, double *Un) {
    const int64_t KN = x->K * x->n;
    const int64_t *law = x->law;
    int64_t e;
    for (e = 0; e < KN; e++) {
        const int64_t l = law[e];
        if (l == 1) {
            double ax = fabs(XI[e]), s = sqrt(ax), v;
            if (ax > 0.0) {
                double v1 = XI[e] / s, v2 = XI[e] * s;
                v = v1 + v2;
            } else {
                v = 0.0;
            }
            v = x->nl_q[e] * v;
            Un[e] = Un[e] + v;
        } else if (l == 2) {
            const double G = Z[e], H = x->H[e];
            double m2 = mc[e] * mc[e], d = cf[e] * y[e], hin, dh, gh, p;
            m2 = m2 - 0.5;
            hin = d * x->nl_c[e];
            hin = hin * m2;
            dh = hin - H;
            dh = x->nl_w[e] * dh;
            gh = G * H;
            gh = 1.0 - gh;
            gh = G * gh;
            gh = x->nl_r[e] * gh;
            Zn[e] = Zn[e] + gh;
            p = G * XI[e];
            p = x->nl_q[e] * p;
            Un[e] = Un[e] + p;
            x->H[e] = H + dh;
        } else if (l == 3) {
            double den = t * x->nl_itau[e], du, p;
            den = 1.0 + den;
            den = sqrt(den);
            den = x->nl_r[e] / den;
            du = U[e] - x->anchor[e];
            p = den * du;
            Un[e] = Un[e] + p;
        }
    }
}

/* The analysis update at step k with the state U = u_k: the same operations, in the same order,
 * as metrics.Metrics.step (bit-identical results). */
static void metrics_step(Ctx *x, int64_t k, const double *restrict U) {
    const int64_t K = x->K, n = SPEC(N, x->n), KN = K * n, L = x->L;
    const int64_t band = SPEC(BAND, x->band), nd = SPEC(ND, x->nd), kw = x->kw;
    /* the analysis' arrays are its own: none aliases another, the state or the Ctx */
    double *const ring = x->ring, *restrict const S = x->psum, *restrict const avg = x->avg;   /* the ring: read and written */
    int64_t *restrict const rpos = x->rpos;
    const int64_t *restrict const mlen = x->mlen;
    const double *restrict const f = x->f, *restrict const inv_p = x->inv_p;
    const int64_t *restrict const rbeg = x->rbeg, *restrict const rend = x->rend;
    int64_t i, m, a;
    const int early = k < L;   /* some agent has not had a whole period yet */
    for (i = 0; i < KN; i++) {  /* (member-major, like the state) */
        const int64_t at = rpos[i];
        const double old = ring[at];
        double v, p;
        ring[at] = U[i];
        v = S[i] + U[i];
        v = v - old;
        S[i] = v;
        p = f[i] * old;
        v = v + p;
        v = v * inv_p[i];
        if (early && k < mlen[i]) v = U[i];
        avg[i] = v;
        rpos[i] = at + 1 == rend[i] ? rbeg[i] : at + 1;
    }
    if (band) {
        const double *const ne = x->ne, *const inv_scale = x->inv_scale, *const Q = x->Q;
        const double tol = x->tol;
        double *const r = x->r;
        for (m = 0; m < K; m++) {
            double dist = 0.0;
            if (nd == 0) {      /* a point: no projection, nothing stored */
                for (a = 0; a < n; a++) {
                    double d = avg[m * n + a] - ne[m * n + a];
                    double v = fabs(d * inv_scale[m * n + a]);
                    if (v != v) v = INFINITY;
                    if (v > dist) dist = v;
                }
            } else {
                double *rm = r + m * n;
                int64_t j;
                for (a = 0; a < n; a++) {
                    double d = avg[m * n + a] - ne[m * n + a];
                    rm[a] = d * inv_scale[m * n + a];
                }
                for (j = 0; j < nd; j++) {
                    const double *q = Q + (m * nd + j) * n;
                    double c = 0.0;
                    for (a = 0; a < n; a++) { double p = q[a] * rm[a]; c = c + p; }
                    for (a = 0; a < n; a++) { double p = q[a] * c; rm[a] = rm[a] - p; }
                }
                for (a = 0; a < n; a++) {
                    double v = fabs(rm[a]);
                    if (v != v) v = INFINITY;
                    if (v > dist) dist = v;
                }
            }
            if (!(dist <= tol) || (early && k < x->Mmax[m])) x->last_out[m] = k;
            x->ierr[m] = x->ierr[m] + dist;
            x->dlast[m] = dist;
            if (k >= kw && dist > x->dmax[m]) x->dmax[m] = dist;
        }
    }
    if (k >= kw) {
        double *const ref = x->ref, *const Ws = x->Ws, *const Ws2 = x->Ws2, *const As = x->As, *const Rs2 = x->Rs2;
        double *const Rmax = x->Rmax, *const Rmin = x->Rmin;
        if (k == kw)
            for (i = 0; i < KN; i++) ref[i] = U[i];
        for (i = 0; i < KN; i++) {
            double e = U[i] - ref[i];
            Ws[i] = Ws[i] + e;
            e = e * e;
            Ws2[i] = Ws2[i] + e;
            e = U[i] - avg[i];
            if (e > Rmax[i]) Rmax[i] = e;
            if (e < Rmin[i]) Rmin[i] = e;
            e = e * e;
            Rs2[i] = Rs2[i] + e;
            e = avg[i] - ref[i];
            As[i] = As[i] + e;
        }
    }
}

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

/* Steps k0 .. k1-1. Returns the number of steps completed (k1 - k0 unless a
 * strict fault stopped the run; then the faulting step is not completed).
 * Every field the loop reads is copied into a local first: the FMU calls are
 * opaque to the compiler, which would otherwise reload each one after every call. */
int64_t nesc_run(Ctx *x, int64_t k0, int64_t k1) {
    const int64_t K = x->K, n = SPEC(N, x->n), W = SPEC(W, x->W), KN = K * n, S = SPEC(S, x->S);
    const int64_t ncomp = x->ncomp, nheld = SPEC(NHELD, x->nheld), nusrc = SPEC(NUSRC, x->nusrc);
    const int64_t every = x->every, strict = x->strict, retries = x->retries;
    const int64_t bounded = SPEC(BOUNDED, x->bounded), washed = SPEC(WASHED, x->washed);
    const int64_t noisy = SPEC(NOISY, x->noisy), sample_steps = x->sample_steps;
    const int64_t *const held_src = SPEC_TAB(held_src, x->held_src), *const held_dst = SPEC_TAB(held_dst, x->held_dst);
    const int64_t *const u_src = SPEC_TAB(u_src, x->u_src), *const u_dst = SPEC_TAB(u_dst, x->u_dst);
    const int64_t *const meas_idx = SPEC_TAB(meas, x->meas_idx);
    const int64_t *const slot = SPEC_TAB(slot, x->slot), *const draw = x->draw;
    const double t0 = x->t0, h = x->h;
    const Comp *const comps = x->comps;
    double *const SIG = x->SIG, *const Y = x->Y, *const mc = x->mc, *const ms = x->ms;
    const double *const rc = x->rc, *const rs = x->rs, *const T = x->T, *const sigma = x->sigma;
    const double *const lo = x->lo, *const hi = x->hi, *const wc = x->wc;
    double *const amp = x->amp, *const coef = x->coef, *const eta = x->eta, *const Yw = x->Yw, *const zs = x->zs;
    const double *const cf = bounded ? x->coefb : coef;   /* this step's demodulation gains */
    const int64_t demod = x->demod;
    const double *const dc = x->dc, *const ds = x->ds;
    /* the demodulating signal: mu_1, or cos(theta - delta) = dc mu_1 + ds mu_2 with a phase */
#define DEMOD(i) (demod ? dc[i] * mc[i] + ds[i] * ms[i] : mc[i])
    double *const trace_t = x->trace_t, *const trace_data = x->trace_data, *const sample_u = x->sample_u;
    bitgen_t **const bg = x->bg;
    int64_t *const header = x->header, *const failed = x->failed;
    const int64_t nchk = SPEC(NCHK, x->nchk), nrec = SPEC(NREC, x->nrec);
    const int64_t *const chk = SPEC_TAB(chk, x->chk), *const rec_cols = SPEC_TAB(rec, x->rec_cols);
    double *const trace_vars = x->trace_vars;
    int64_t next_sample = x->next_sample, js = x->js, cur = x->cur;
    int64_t k, j, m, a, i, done = k1 - k0;
    int64_t next_row = (k0 + every - 1) / every * every;   /* the next traced step (no division per step) */
    for (k = k0; k < k1; k++) {
        const double t = t0 + (double)k * h;
        double *X = x->X[cur], *Xn = x->X[1 - cur];
        double *Z = X, *U = X + KN, *XI = X + 2 * KN, *F = X + 3 * KN;
        int64_t nf0 = x->nfaults;
        const int anyfail = nf0 != 0;
        header[1] = k;
        /* 1. applied actions u + a mu_1 into each member's SIG row */
        if (bounded)   /* master.bounded_applied: the same operations in the same order */
            for (m = 0; m < K; m++)
                for (a = 0; a < n; a++) {
                    const int64_t e = m * n + a;
                    const double A = amp[e], r = U[e] - lo[e], s = hi[e] - U[e], fl = A * x->amin;
                    double room = r < s ? r : s, ae, d, v;
                    ae = room > fl ? room : fl;
                    if (ae > A) ae = A;
                    d = ae * mc[e];
                    v = U[e] + d;
                    if (v < lo[e]) v = lo[e];
                    if (v > hi[e]) v = hi[e];
                    SIG[m * W + a] = v;
                    x->coefb[e] = coef[e] * (A > 0.0 ? A / ae : 1.0);
                }
        else
            for (m = 0; m < K; m++)
                for (a = 0; a < n; a++) {
                    double d = amp[m * n + a] * mc[m * n + a];
                    SIG[m * W + a] = U[m * n + a] + d;
                }
        for (m = 0; m < K; m++)
            for (i = 0; i < nusrc; i++) SIG[m * W + u_dst[i]] = U[m * n + u_src[i]];
        if (x->ntab) {
            const int64_t nt = x->ntab;
            const double *tv = x->tab_block + (k - x->tab_k0) * nt;
            for (m = 0; m < K; m++)
                for (i = 0; i < nt; i++) SIG[m * W + x->tab_dst[i]] = tv[i];
        }
        /* the row of t_k: the state, the applied action, and the outputs and the measurement as they are
         * at t_k (read at the end of the previous step, or after initialisation); a ring trace waits
         * until its consumer has taken the row it reuses */
        if (k == next_row) {
            int64_t r = header[0], cap = header[5];
            next_row += every;
            double *row;
            while (r - __atomic_load_n(&header[4], __ATOMIC_ACQUIRE) >= cap) {
                struct timespec pause = {0, 1000000};
                nanosleep(&pause, NULL);
            }
            row = trace_data + (r % cap) * KN * 5;
            trace_t[r % cap] = t;
            for (m = 0; m < K; m++)
                for (a = 0; a < n; a++) {
                    i = m * n + a;
                    row[i * 5 + 0] = U[i];
                    row[i * 5 + 1] = Z[i];
                    row[i * 5 + 2] = XI[i];
                    row[i * 5 + 3] = SIG[m * W + a];
                    row[i * 5 + 4] = Y[i];
                }
            if (nrec) {
                double *vr = trace_vars + (r % cap) * K * nrec;
                int64_t q;
                for (m = 0; m < K; m++)
                    for (q = 0; q < nrec; q++) vr[m * nrec + q] = SIG[m * W + rec_cols[q]];
            }
            __atomic_store_n(&header[0], r + 1, __ATOMIC_RELEASE);
        }
        metrics_step(x, k, U);
        /* 2. inputs, doStep, outputs, in stepping order; delayed connections read the start of the step */
        for (m = 0; m < K; m++)
            for (i = 0; i < nheld; i++) SIG[m * W + held_dst[i]] = SIG[m * W + held_src[i]];
        for (j = 0; j < ncomp; j++) {
            /* the comp's fields in locals before any store (a store to header, an int64_t,
             * could otherwise alias them and force reloads after every breadcrumb) */
            const Comp *cp = &comps[j];
            void *const c = cp->c;
            const int64_t mem = cp->member;
            const int64_t crumb = 3 * j;
            int st;
            if (anyfail && failed[mem]) continue;
            {
                const int64_t nin = cp->nin;
                const int64_t *const src = cp->in_src;
                double *const pin = cp->pin;
                const double *const row = SIG + mem * W;
                const unsigned *const vin = cp->vin;
                const set_real_t set_real = cp->set_real;
                int64_t q;
                for (q = 0; q < nin; q++) pin[q] = row[src[q]];
                header[2] = crumb;
                st = set_real(c, vin, (size_t)nin, pin);
            }
            if (st > 1) { fault(x, k, j, 0, st, -1); if (strict) { done = k - k0; goto out; } continue; }
            {
                const do_step_t do_step = cp->do_step;
                header[2] = crumb + 1;
                st = do_step(c, t, h, 1);
                if (st == 2 && cp->terminated) {
                    int v = 0;
                    if (cp->terminated(c, 3 /* fmi2Terminated */, &v) == 0 && v) st = 6; /* no retry */
                }
                if (st == 2) {
                    int64_t r;
                    for (r = 0; r < retries && st == 2; r++) st = do_step(c, t, h, 1);
                }
            }
            if (st > 1) { fault(x, k, j, 1, st, -1); if (strict) { done = k - k0; goto out; } continue; }
            {
                const get_real_t get_real = cp->get_real;
                const unsigned *const vout = cp->vout;
                const int64_t nout = cp->nout;
                double *const pout = cp->pout;
                header[2] = crumb + 2;
                st = get_real(c, vout, (size_t)nout, pout);
            }
            if (st > 1) { fault(x, k, j, 2, st, -1); if (strict) { done = k - k0; goto out; } continue; }
        }
        header[2] = -1;
        if (x->nfaults > nf0) {   /* an FMU call failed */
            if (strict) { done = k - k0; goto out; }
            for (i = nf0; i < x->nfaults; i++) {
                const int64_t *f = x->faults + 5 * i;
                quiet(x, f[1] >= 0 ? comps[f[1]].member : f[4] / W);
            }
        }
        /* 3. measurements (+ noise), demodulation, and the non-finite test of the member's exchanged
         * outputs (exponent bits all ones; branch-free), fused per member */
        for (m = 0; m < K; m++) {
            const double *row = SIG + m * W;
            double *Ym = Y + m * n;
            uint64_t bad = 0;
            int64_t q;
            for (q = 0; q < nchk; q++) {
                uint64_t b;
                memcpy(&b, &row[chk[q]], sizeof b);
                bad |= (uint64_t)((b & 0x7ff0000000000000ULL) == 0x7ff0000000000000ULL);
            }
            if (x->gwatch && x->gstep[m] < 0) {  /* the first output beyond its growth bound, once, and */
                const double *gl = x->glim + m * nchk, *hl = x->hlim + m * nchk;   /* beyond its root */
                const double *jl = x->jlim + m * nchk;
                double *po = x->po + m * nchk;
                int64_t jumped = 0, beyond = 0;
                for (q = 0; q < nchk; q++) {   /* an output's JUMP-fold step (beyond jlim < hlim < glim) */
                    const double v = fabs(row[chk[q]]), before = po[q];
                    po[q] = v;
                    if (v > jl[q]) {
                        beyond = 1;
                        if (v > JUMP * before) jumped = 1;
                    }
                }
                if (jumped) {   /* JUMPS such steps in a row, the actions still on the first: its own */
                    if (x->jrun[m] == 0) {
                        int64_t still = 1;
                        for (a = 0; a < n; a++)
                            if (!(fabs(row[a] - x->pu[m * n + a]) <= x->mlim[m * n + a])) still = 0;
                        x->jstill[m] = still;
                    }
                    x->jrun[m] += 1;
                    if (x->jrun[m] >= JUMPS && x->jstill[m]) x->jump[m] = 1;
                } else {
                    x->jrun[m] = 0;
                }
                if (beyond)
                    for (q = 0; q < nchk; q++) {
                        const double v = fabs(row[chk[q]]);
                        if (!(v > hl[q])) continue;
                        if (x->hstep[m] < 0) {
                            x->hstep[m] = k;
                            for (a = 0; a < n; a++) x->hu[m * n + a] = x->pu[m * n + a];
                        }
                        if (v > gl[q]) {
                            int64_t ok = x->jump[m];
                            for (a = 0; a < n; a++)
                                if (!(fabs(row[a]) <= x->alim[m * n + a])) ok = 0;
                            x->gstep[m] = k;
                            x->gcol[m] = chk[q];
                            x->gval[m] = row[chk[q]];
                            x->gok[m] = ok;
                            break;
                        }
                    }
                for (a = 0; a < n; a++) x->pu[m * n + a] = row[a];   /* for the next step's test */
            }
            if (__builtin_expect(bad != 0, 0)) {   /* the first bad column, for the message */
                for (q = 0; q < nchk; q++)
                    if (!isfinite(row[chk[q]])) {
                        int64_t bits;
                        memcpy(&bits, &row[chk[q]], sizeof bits); /* the value itself, for the message */
                        fault(x, k, -1, 3, bits, m * W + chk[q]);
                        break;
                    }
                if (strict) { done = k - k0; goto out; }
                quiet(x, m);   /* its row is zeros now: it measures zero, as a dropped member does */
            }
            if (x->costed) {   /* the costs after the step, noise-free: the regrets' integrals */
                double *cs = x->csum + m * n;
                for (a = 0; a < n; a++) cs[a] += row[x->cost_idx[a]];
            }
            if (noisy) {   /* the stream of Generator.standard_normal, member by member, step by step */
                double *zm = zs + m * S;
                const int64_t *on = draw + m * S;
                for (q = 0; q < S; q++) zm[q] = on[q] ? random_standard_normal(bg[m]) : 0.0;
                for (a = 0; a < n; a++) {
                    double d = sigma[m * n + a] * zm[slot[a]];
                    Ym[a] = row[meas_idx[a]] + d;
                }
            } else {
                for (a = 0; a < n; a++) Ym[a] = row[meas_idx[a]];
            }
            if (x->delayed) {   /* store this step's y, feed the one d steps older: slot (k - d) mod DL, as
                                 * the plain engine (the slots start with the first measurement, at t_0) */
                const int64_t DL = x->DL, e0 = m * n, now = (k % DL) * KN + e0;
                const int64_t *dm = x->dsteps + e0;
                for (a = 0; a < n; a++) {
                    int64_t kk = k - dm[a];
                    x->dbuf[now + a] = Ym[a];
                    kk = kk < 0 ? kk + DL : kk % DL;
                    Ym[a] = x->dbuf[kk * KN + e0 + a];
                }
            }
            if (!washed)
                for (a = 0; a < n; a++) {
                    double d = cf[m * n + a] * Ym[a];
                    F[m * n + a] = d * DEMOD(m * n + a);
                }
        }
        if (washed) {
            if (k == 0)
                for (i = 0; i < KN; i++) if (wc[i] > 0.0) eta[i] = Y[i];
            for (i = 0; i < KN; i++) {
                double yw = Y[i] - eta[i], d = wc[i] * yw;
                Yw[i] = yw;
                eta[i] = eta[i] + d;
            }
            for (i = 0; i < KN; i++) { double d = cf[i] * Yw[i]; F[i] = d * DEMOD(i); }
        }
        if (k == next_sample) {
            double *sm = sample_u + js * KN, *sa = x->sample_avg + js * KN;
            for (i = 0; i < KN; i++) sm[i] = U[i];
            for (i = 0; i < KN; i++) sa[i] = x->avg[i];
            js++;
            next_sample += sample_steps;
        }
        /* 5. controller update: Xn_r = ((T_r0 z + T_r1 u) + T_r2 xi) + T_r3 F */
        for (a = 0; a < 3; a++) {    /* rows z, u, xi (no integer division per element) */
            const double *Tr = T + a * 4 * KN;
            double *o = Xn + a * KN;
            int64_t e;
            for (e = 0; e < KN; e++) {
                double acc = Tr[e] * Z[e];
                double p = Tr[KN + e] * U[e];
                acc = acc + p;
                p = Tr[2 * KN + e] * XI[e];
                acc = acc + p;
                p = Tr[3 * KN + e] * F[e];
                o[e] = acc + p;
            }
        }
        if (x->nonlinear) nonlinear_step(x, t, Z, U, XI, cf, washed ? Yw : Y, mc, Xn, Xn + KN);
        if (bounded) {
            double *Un = Xn + KN;
            for (i = 0; i < KN; i++) {
                if (Un[i] < lo[i]) Un[i] = lo[i];
                if (Un[i] > hi[i]) Un[i] = hi[i];
            }
        }
        /* oscillator: one exact rotation */
        for (i = 0; i < KN; i++) {
            double c1 = mc[i] * rc[i], c2 = ms[i] * rs[i];
            double s1 = ms[i] * rc[i], s2 = mc[i] * rs[i];
            mc[i] = c1 - c2;
            ms[i] = s1 + s2;
        }
        cur = 1 - cur;
    }
out:
    x->next_sample = next_sample;
    x->js = js;
    x->cur = cur;
    return done;
}
