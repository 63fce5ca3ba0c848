/* The limit: a hand-written C loop for the fixed-demand market family (N producers, one market
 * FMU, N NESC producers and a gradient regulator per member, K members), making the same FMI
 * calls as nesc-cosim's compiled engine (per member and step: each FMU's inputs in one
 * fmi2SetReal, fmi2DoStep, its outputs in one fmi2GetReal) with the same controller arithmetic
 * in the same order, and the same noise (numpy's random_standard_normal on each member's own
 * Generator, nothing drawn for sigma = 0), and the same full-rate analysis (nesc_cosim/metrics.py:
 * the dither-period average over a ring, the distance to the NE, the window sums, the costs'
 * sums). Nothing else:
 * no trace, no fault wording, no generic wiring. Its trajectories and metrics are bit-identical to
 * nesc-cosim's (the benchmark checks).
 * Built by the benchmark with gcc; not part of the package. */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <time.h>

#include "numpy/random/bitgen.h"
extern double random_standard_normal(bitgen_t *bitgen_state);

typedef int (*set_real_t)(void *, const unsigned *, size_t, const double *);
typedef int (*do_step_t)(void *, double, double, int);
typedef int (*get_real_t)(void *, const unsigned *, size_t, double *);

typedef struct {
    int64_t K, N;                 /* members, producers; n = N + 1 agents (the regulator last) */
    double t0, h;
    void **prod;                  /* K x N producer instances */
    void **market;                /* K market instances */
    set_real_t p_set, m_set;
    do_step_t p_step, m_step;
    get_real_t p_get, m_get;
    const unsigned *p_vin;        /* producer inputs: u, lambda */
    const unsigned *p_vout;       /* producer output: J */
    const unsigned *m_vin;        /* market inputs: u_1 .. u_N, lambda */
    const unsigned *m_vout;       /* market output: grad */
    double *X;                    /* 4 x K x n: z, u, xi, F (the current state on return) */
    double *Xn;                   /* 4 x K x n: the other buffer (they swap each step) */
    const double *T;              /* 3 x 4 x K x n */
    double *mc, *ms;              /* K x n oscillator */
    const double *rc, *rs, *amp, *coef, *sigma;
    bitgen_t **bg;                /* K, or NULL: no noise */
    double *buf;                  /* K x (N + 2) scratch */
    /* the analysis: arrays of a metrics.Metrics (its names), K x n unless said */
    int64_t kw, band;
    double tol;
    double *ring, *psum, *avg;    /* ring: each element's last m values, one after the other */
    int64_t *rpos;
    const int64_t *rbeg, *rend;   /* each element's ring, [rbeg, rend) */
    const int64_t *mlen, *Mmax;   /* Mmax: K */
    const double *f, *inv_p, *ne, *inv_scale;
    int64_t *last_out;            /* K */
    double *ierr, *dmax, *dlast;  /* K */
    double *ref, *Ws, *Ws2, *As, *Rs2, *Rmax, *Rmin;
    int64_t L;
    double *csum;                 /* K x n: each agent's measured output summed, noise-free (the regrets) */
} Limit;

/* Runs `steps` communication steps; returns the seconds spent, or -(1 + step) on an FMI error.
 * L->X points at the current state afterwards. */
double limit_run(Limit *L, int64_t steps) {
    const int64_t K = L->K, N = L->N, n = N + 1, KN = K * n;
    struct timespec t_a, t_b;
    int64_t k, m, i, r, e;
    clock_gettime(CLOCK_MONOTONIC, &t_a);
    double *X = L->X, *Xn = L->Xn;
    for (k = 0; k < steps; k++) {
        const double t = L->t0 + (double)k * L->h;
        double *Z = X, *U = X + KN, *XI = X + 2 * KN, *F = X + 3 * KN;
        {   /* the analysis at t_k */
            for (e = 0; e < KN; e++) {
                const int64_t at = L->rpos[e];
                const double old = L->ring[at];
                double v = L->psum[e] + U[e], p;
                L->ring[at] = U[e];
                v = v - old;
                L->psum[e] = v;
                p = L->f[e] * old;
                v = (v + p) * L->inv_p[e];
                if (k < L->mlen[e]) v = U[e];
                L->avg[e] = v;
                L->rpos[e] = at + 1 == L->rend[e] ? L->rbeg[e] : at + 1;
            }
            if (L->band)
                for (m = 0; m < K; m++) {
                    double dist = 0.0;
                    for (i = 0; i < n; i++) {
                        double d = L->avg[m * n + i] - L->ne[m * n + i];
                        d = fabs(d * L->inv_scale[m * n + i]);
                        if (d != d) d = INFINITY;
                        if (d > dist) dist = d;
                    }
                    if (!(dist <= L->tol) || k < L->Mmax[m]) L->last_out[m] = k;
                    L->ierr[m] = L->ierr[m] + dist;
                    L->dlast[m] = dist;
                    if (k >= L->kw && dist > L->dmax[m]) L->dmax[m] = dist;
                }
            if (k >= L->kw) {
                if (k == L->kw)
                    for (e = 0; e < KN; e++) L->ref[e] = U[e];
                for (e = 0; e < KN; e++) {
                    double d = U[e] - L->ref[e];
                    L->Ws[e] = L->Ws[e] + d;
                    L->Ws2[e] = L->Ws2[e] + d * d;
                    d = U[e] - L->avg[e];
                    if (d > L->Rmax[e]) L->Rmax[e] = d;
                    if (d < L->Rmin[e]) L->Rmin[e] = d;
                    L->Rs2[e] = L->Rs2[e] + d * d;
                    d = L->avg[e] - L->ref[e];
                    L->As[e] = L->As[e] + d;
                }
            }
        }
        for (m = 0; m < K; m++) {
            const int64_t o = m * n;
            double *app = L->buf + m * (N + 2);   /* applied actions, then the market's output */
            double in[2], y;
            for (i = 0; i < n; i++) {
                double d = L->amp[o + i] * L->mc[o + i];
                app[i] = U[o + i] + d;
            }
            for (i = 0; i < N; i++) {
                void *c = L->prod[m * N + i];
                in[0] = app[i];
                in[1] = app[N];
                if (L->p_set(c, L->p_vin, 2, in) > 1 || L->p_step(c, t, L->h, 1) > 1 ||
                    L->p_get(c, L->p_vout, 1, &y) > 1)
                    return -(double)(1 + k);
                L->csum[o + i] += y;
                if (L->bg && L->sigma[o + i] != 0.0) {
                    double d = L->sigma[o + i] * random_standard_normal(L->bg[m]);
                    y = y + d;
                }
                {
                    double d = L->coef[o + i] * y;
                    F[o + i] = d * L->mc[o + i];
                }
            }
            if (L->m_set(L->market[m], L->m_vin, (size_t)n, app) > 1 || L->m_step(L->market[m], t, L->h, 1) > 1 ||
                L->m_get(L->market[m], L->m_vout, 1, &y) > 1)
                return -(double)(1 + k);
            L->csum[o + N] += y;
            {
                double d = L->coef[o + N] * y;
                F[o + N] = d * L->mc[o + N];
            }
        }
        /* controllers: X_r = ((T_r0 z + T_r1 u) + T_r2 xi) + T_r3 F, then one exact rotation */
        for (r = 0; r < 3; r++) {
            const double *Tr = L->T + r * 4 * KN;
            double *out = Xn + r * KN;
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
        { double *sw = X; X = Xn; Xn = sw; }
        for (e = 0; e < KN; e++) {
            double c1 = L->mc[e] * L->rc[e], c2 = L->ms[e] * L->rs[e];
            double s1 = L->ms[e] * L->rc[e], s2 = L->mc[e] * L->rs[e];
            L->mc[e] = c1 - c2;
            L->ms[e] = s1 + s2;
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &t_b);
    L->X = X;
    L->Xn = Xn;
    return (double)(t_b.tv_sec - t_a.tv_sec) + 1e-9 * (double)(t_b.tv_nsec - t_a.tv_nsec);
}
