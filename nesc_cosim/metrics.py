"""What a run comes to, computed in the run at full rate (every communication step), not from
the recording: ``record.every`` changes only what is stored.

For every member m and agent (action) i, at every step k (u_k is the state at t_k, k = 0 .. N):

- the **dither-period average** ū_k: u averaged over the agent's own dither period P = 1/kappa
  (p = P/h steps, generally not whole), as the integral of the step-held u over [t_k - P, t_k]:
  ū_k = (u_{k-m+1} + ... + u_k + f u_{k-m}) / p with m = floor(p), f = p - m. It is defined from
  k = m on (a whole period); before that ū_k = u_k. An agent without a dither (``gradient``) is
  averaged over the slowest dither period of the others. A running sum over a ring of the last
  m + 1 values keeps it O(1) per step.
- the **normalised distance to the NE set**: r = (ū - u*) / scale per coordinate (agents whose
  NE is unknown count 0), with the directions of an NE set (``analysis.nash_directions``, in
  scaled coordinates, orthonormalised) projected out; distance = max |r_i| (inf for NaN).
- **inside** the band: distance <= tolerance and k >= the member's longest m (a whole period of
  every agent). The last step outside is kept: the time to the NE is the first time after it
  (censored when the member is outside at the end). The distance is summed over the run.
- over the **analysis window** (the steps from N - round(window/h) to N): the sums giving the
  exact mean and the RMS spread of u (about the window mean), the ripple (u - ū: RMS and
  peak-to-peak), the mean of ū (its bias against u*) and the largest distance.
- the **cost integral** of every agent with a cost (``Agent.cost``: what it measures, or the output
  ``agents.NAME.cost``/``payoff`` names), without the measurement noise: h times the sum of its value
  after each step (the cost of the action applied over that step, dither included). With the cost
  at the NE, J_i(u*) (the plant settled at the NE point, ``nash.costs_at``), it gives the agent's
  **regret** over the run, R_i = integral of J_i(t) - J_i(u*) dt (for a payoff, P_i(u*) - P_i(t)):
  what seeking cost the agent against having played the NE from the start. It can be negative (the
  others' deviations can favour an agent); the bench reports the worst agent's.

Both engines compute these with the same floating-point operations in the same order (this
module's ``step`` for the plain engine and the final state at t_N, ``_stepper.c``'s
``metrics_step`` for the compiled one), so they agree to the last bit.
"""

from __future__ import annotations

import math

import numpy as np

from .scenario import Scenario


def period_steps(sc: Scenario, h: float | None = None) -> list[float]:
    """Each agent's dither period in steps. An agent without a dither of its own (``gradient``, the
    market's regulator) is averaged over the slowest dither of the others, whose ripple is what
    its action carries (1 step where nobody dithers)."""
    h = sc.step if h is None else h
    own = [1.0 / (a.kappa * h) if a.kind != "gradient" and a.kappa > 0 else 0.0 for a in sc.agents]
    slowest = max(own, default=0.0) or 1.0
    return [p or slowest for p in own]


def window_steps(sc: Scenario) -> int:
    """The analysis window in steps (its first step is N minus this)."""
    return max(1, min(sc.n_steps, int(round(min(sc.analysis_window, sc.stop_time - sc.start_time) / sc.step))))


def periods_in_window(sc: Scenario) -> float:
    """How many periods of the slowest dither the analysis window holds (inf without dithers)."""
    p = max(period_steps(sc))
    return math.inf if p <= 1.0 else window_steps(sc) / p


def scales(sc: Scenario) -> np.ndarray:
    """The per-coordinate scale of the distance to the NE: ``analysis.scale`` where given, else
    max(|u*_i|, 1)."""
    ne = np.array(sc.nash, dtype=float) if sc.nash is not None else np.full(len(sc.agents), np.nan)
    default = np.maximum(np.abs(np.nan_to_num(ne, nan=1.0)), 1.0)
    if sc.scale is None:
        return default
    return np.array([s if s == s else d for s, d in zip(sc.scale, default)], dtype=float)


def directions(sc: Scenario) -> np.ndarray:
    """The NE set's directions in scaled coordinates, orthonormal (d x n; d = 0 for a point)."""
    if not sc.nash_directions:
        return np.zeros((0, len(sc.agents)))
    D = np.array(sc.nash_directions, dtype=float) / scales(sc)
    q, _ = np.linalg.qr(D.T)
    return np.ascontiguousarray(q.T[: len(D)])


def distance_curve(sc: Scenario, avg: np.ndarray) -> np.ndarray:
    """The distance of period averages (rows: times, columns: agents) to the NE (set), per
    coordinate over its scale, as the run's own distance is measured (nan without an NE)."""
    if sc.nash is None:
        return np.full(len(avg), np.nan)
    with np.errstate(all="ignore"):
        r = (np.asarray(avg, dtype=float) - np.array(sc.nash, dtype=float)) / scales(sc)
        for q in directions(sc):               # project out the NE set's directions
            r = r - np.outer(r @ q, q)
        return np.abs(r).max(axis=1)


def exponential_rate(t: np.ndarray, d: np.ndarray, tolerance: float) -> float:
    """The exponential rate (1/s) of a distance curve: minus the least-squares slope of log d over
    the stretch where it falls from half its start to the tolerance (to its least value when it
    never gets there); nan with fewer than 5 points in that stretch or a curve that does not fall."""
    d = np.asarray(d, dtype=float)
    ok = np.isfinite(d) & (d > 0)
    if ok.sum() < 5 or not d[0] > 0:
        return math.nan
    start = np.flatnonzero(ok & (d <= 0.5 * d[0]))
    if not len(start):
        return math.nan
    i0 = int(start[0])
    below = np.flatnonzero(ok[i0:] & (d[i0:] <= tolerance))
    i1 = i0 + int(below[0]) if len(below) else i0 + int(np.nanargmin(np.where(ok[i0:], d[i0:], np.inf)))
    sel = np.arange(i0, i1 + 1)
    sel = sel[ok[sel]]
    if len(sel) < 5:
        return math.nan
    slope = np.polyfit(np.asarray(t, dtype=float)[sel], np.log(d[sel]), 1)[0]
    return float(-slope) if slope < 0 else math.nan


class Metrics:
    """The running state of the full-rate analysis of K members (arrays the compiled engine
    writes through pointers as well)."""

    def __init__(self, members: list[Scenario]):
        sc = members[0]
        K, n = len(members), len(sc.agents)
        self.K, self.n, self.N = K, n, sc.n_steps
        self.h, self.t0 = sc.step, sc.start_time
        p = np.array([period_steps(m) for m in members], dtype=float)
        self.mlen = np.floor(p).astype(np.int64)
        self.f = p - self.mlen
        self.inv_p = 1.0 / p
        self.L = int(self.mlen.max()) + 1
        self.Mmax = self.mlen.max(axis=1).astype(np.int64)              # (K,): a whole period of every agent
        # each element's own ring of its last m values (m = its period in whole steps), one after the
        # other: the slot read (u_{k-m}) is the slot written (u_k), and an element's slots are adjacent,
        # so a step touches one cache line per element (a ring of rows, L x K x n, touched one line per
        # element and row: a cache miss per element and step once the ring outgrew the cache)
        m = np.maximum(self.mlen, 1)
        self.rbeg = np.ascontiguousarray((np.cumsum(m) - m.ravel()).reshape(K, n), dtype=np.int64)
        self.rend = np.ascontiguousarray(self.rbeg + m, dtype=np.int64)
        self.ring = np.zeros(int(m.sum()))
        self.rpos = self.rbeg.copy()        # where u_{k-m} sits, advanced by one each step
        self.wrap = np.zeros((K, n), dtype=bool)
        self.old = np.zeros((K, n))
        self.psum, self.avg = np.zeros((K, n)), np.zeros((K, n))
        # the band: distance to the NE set, per member
        self.band = all(m.nash is not None for m in members)
        ne = np.array([m.nash if m.nash is not None else [math.nan] * n for m in members], dtype=float)
        self.known = ~np.isnan(ne)
        self.ne = np.where(self.known, ne, 0.0)
        self.scale = np.array([scales(m) for m in members])
        self.inv_scale = np.where(self.known, 1.0 / self.scale, 0.0)
        Q = [directions(m) for m in members]
        self.d = Q[0].shape[0]
        self.Q = np.ascontiguousarray(np.array(Q).reshape(K, self.d, n))  # K x d x n
        self.tol = float(sc.tolerance)
        self.last_out = np.full(K, -1, dtype=np.int64)
        self.ierr, self.dmax, self.dlast = np.zeros(K), np.zeros(K), np.zeros(K)
        self.r, self.x, self.c = np.zeros((K, n)), np.zeros((K, n)), np.zeros(K)
        # the analysis window
        self.kw = sc.n_steps - window_steps(sc)
        self.ref = np.zeros((K, n))
        self.Ws, self.Ws2, self.As, self.Rs2 = (np.zeros((K, n)) for _ in range(4))
        self.Rmax, self.Rmin = np.full((K, n), -math.inf), np.full((K, n), math.inf)
        self.e, self.tmp = np.zeros((K, n)), np.zeros((K, n))
        self.early = self.mlen > 0        # scratch: k < m, per element
        # the cost integrals: each step's cost after it (both engines add the same values in order)
        self.csum = np.zeros((K, n))
        self.costed = np.array([a.cost is not None for a in sc.agents], dtype=bool)
        self.cost_sign = np.array([a.cost_sign for a in sc.agents], dtype=float)

    def step(self, k: int, U: np.ndarray) -> None:
        """The update at step k with the state u_k (the plain engine's; _stepper.c does the same)."""
        add, sub, mul = np.add, np.subtract, np.multiply
        ring, rpos, S, avg, tmp, old = self.ring, self.rpos, self.psum, self.avg, self.tmp, self.old
        np.take(ring, rpos, out=old)
        ring[rpos] = U
        add(S, U, out=S)
        sub(S, old, out=S)
        mul(self.f, old, out=tmp)
        add(S, tmp, out=avg)
        mul(avg, self.inv_p, out=avg)
        np.less(k, self.mlen, out=self.early)
        if k < self.L:
            np.copyto(avg, U, where=self.early)
        rpos += 1
        np.equal(rpos, self.rend, out=self.wrap)
        np.copyto(rpos, self.rbeg, where=self.wrap)
        if self.band:
            r, x = self.r, self.x
            sub(avg, self.ne, out=r)
            mul(r, self.inv_scale, out=r)
            for j in range(self.d):            # project out the NE set's directions, one at a time
                Qj = self.Q[:, j, :]
                c = self.c
                c[:] = 0.0
                for a in range(self.n):
                    c += Qj[:, a] * r[:, a]
                for a in range(self.n):
                    r[:, a] -= Qj[:, a] * c
            np.abs(r, out=x)
            x[np.isnan(x)] = math.inf
            dist = x.max(axis=1)
            outside = ~(dist <= self.tol)
            if k < self.L:
                outside |= k < self.Mmax
            self.last_out[outside] = k
            add(self.ierr, dist, out=self.ierr)
            self.dlast[:] = dist
            if k >= self.kw:
                np.copyto(self.dmax, dist, where=dist > self.dmax)
        if k >= self.kw:
            if k == self.kw:
                self.ref[:] = U
            e = self.e
            sub(U, self.ref, out=e)
            add(self.Ws, e, out=self.Ws)
            mul(e, e, out=e)
            add(self.Ws2, e, out=self.Ws2)
            sub(U, avg, out=e)
            np.copyto(self.Rmax, e, where=e > self.Rmax)
            np.copyto(self.Rmin, e, where=e < self.Rmin)
            mul(e, e, out=e)
            add(self.Rs2, e, out=self.Rs2)
            sub(avg, self.ref, out=e)
            add(self.As, e, out=self.As)

    def finish(self, k_end: int, ne_cost: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The per-member results, after the update of step ``k_end`` (N for a whole run): plain
        arrays (members first), as stored in a sweep's chunks. ``ne_cost``: each member's and
        agent's cost at the NE (K x n, nan where not known), for the regrets."""
        cnt = float(max(0, k_end - self.kw + 1))
        with np.errstate(all="ignore"):
            mean_d = self.Ws / cnt
            var = self.Ws2 / cnt - mean_d * mean_d
            out = {
                "mean": self.ref + mean_d,
                "spread": np.sqrt(np.maximum(var, 0.0)),
                "ripple_rms": np.sqrt(self.Rs2 / cnt),
                "ripple_pp": self.Rmax - self.Rmin,
                "avg_mean": self.ref + self.As / cnt,
                "avg_final": self.avg.copy(),
            }
        if cnt == 0:
            for v in out.values():
                v[...] = np.nan
        if self.band:   # against the nearest NE of the set (the point itself where the NE is one)
            with np.errstate(all="ignore"):
                r = (out["avg_mean"] - self.ne) * self.inv_scale
                for j in range(self.d):
                    Qj = self.Q[:, j, :]
                    r = r - Qj * (Qj * r).sum(axis=1, keepdims=True)
                out["bias"] = np.where(self.known, r * self.scale, np.nan)
        else:
            out["bias"] = np.full((self.K, self.n), np.nan)
        out["scale"] = self.scale.copy()
        # per member: the last step outside the band (-1: never), the largest distance over the window,
        # the distance at the end, the distance integrated over the run (distance x s)
        out["last_out"] = self.last_out.copy() if self.band else np.full(self.K, -2, np.int64)
        out["dist_window"] = self.dmax.copy() if self.band and cnt else np.full(self.K, np.nan)
        out["dist_final"] = self.dlast.copy() if self.band else np.full(self.K, np.nan)
        out["dist_integral"] = self.ierr * self.h if self.band else np.full(self.K, np.nan)
        out["steps"] = np.full(self.K, k_end, np.int64)
        # the cost integrals over [t_0, t_k_end] (k_end steps) and the regrets against the NE's costs
        out["cost_integral"] = np.where(self.costed, self.csum * self.h, np.nan)
        with np.errstate(all="ignore"):
            star = np.full((self.K, self.n), np.nan) if ne_cost is None else np.asarray(ne_cost, dtype=float)
            out["regret"] = self.cost_sign * (out["cost_integral"] - (k_end * self.h) * star)
        return out
