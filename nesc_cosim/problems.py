"""The benchmark matrix's problems and algorithms: scenario templates scalable in N, each with
its Nash equilibrium from a formula (checked against the full-information solver in the tests),
and the payoff-based algorithms as changes to a template's agents.

A template returns a scenario as a dict (what ``scenario.from_dict`` reads); ``bench`` writes
it to a TOML file, so every cell of the matrix is a scenario a user can run on its own.

Algorithms (the equations are in nesc_cosim/controllers.py; interpretations here):
- ``nesc``: Krilasevic & Grammatico, the paper's NESC (oscillator, filter xi, extra state z).
- ``frihauf``: Frihauf, Krstic & Basar (2012) as the paper uses it: u' = -gamma eps F.
- ``frihauf-filtered``: the paper's filtered variant: u' = -gamma eps xi, xi' = gamma (F - xi).
- ``frihauf-washout``: Frihauf's update on the cost through a high-pass (washout) filter at a
  fifth of the agent's dither frequency. (Named ``stankovic`` before: Stankovic, Johansson &
  Stipanovic (IEEE TAC 2012) use such a filter, but their scheme is a discrete-time stochastic
  ES with decreasing step sizes, which this is not; the name said more than the code did.)
- ``krstic-wang``: the classic extremum-seeking loop of Krstic & Wang (Automatica 2000) run by
  each agent: high-pass filter on the cost, demodulation, low-pass filter (xi), integrator.
  Its demodulation phase is the plant's phase lag at each agent's dither frequency, atan(omega
  tau) for the lag-market's first-order generators (the lag ``tune`` measures as tau) and
  4 atan(omega D / 4) for the delay-market's four-lag delay (0 on the static plants).
- ``pseudogradient``: plain pseudogradient play u' = -gamma eps F(u) on the exact gradient (each
  agent measures its own dJ_i/du_i, an output of every problem's FMU): the negative control.
  On a merely monotone game (the bilinear one) it does not converge: its orbit keeps its
  radius (the paper's argument for NESC), and with F held over each step it grows slowly.
- ``nesc-full``: NESC's dynamics on the exact gradient, no dither (named ``gradient`` before):
  NESC's full-information counterpart, the best its payoff-based version could do.
- ``fixed-time``: the fixed-time NE seeking of Poveda, Krstic & Basar (IEEE TAC 68(4), 2023), each
  agent on its own filtered estimate: u' = -gamma eps (xi/|xi|^(1/2) + xi |xi|^(1/2)).
- ``newton``: Newton-based ES (Ghaffari, Krstic & Nesic, Automatica 2012) per agent: a Riccati
  estimate Gamma of 1 / (d^2 J_i / du_i^2) scales the gradient estimate (z0 = 1 for every agent);
  the cost goes through the paper's high-pass filter (washout at a fifth of kappa, as frihauf-washout):
  without it the cost's mean times N(t) swamps the Hessian estimate, which then changes sign and
  the Riccati filter diverges (measured on the quadratic row: diverged at t = 0.48 s).
- ``tikhonov``: Tikhonov-regularised ES for merely monotone games (after Tatarenko & Kamgarpour,
  CDC 2019): Frihauf's update plus delta(t) (u - u0), delta = reg / sqrt(1 + t / reg_time), at the
  declaration's defaults (reg 0.1, reg_time 100 s).
Their deviations from the papers are in nesc_cosim/controllers.py.

Besides its gain (gamma), each algorithm but two has one parameter of its own that a tuned bench
searches (OWN): epsilon, the rate of u over the filter's corner, where a law has a filter (nesc,
nesc-full, frihauf-filtered, krstic-wang, fixed-time, newton); the washout corner of
frihauf-washout (Hz, kappa / 5 in the template); tikhonov's regularisation weight reg. frihauf and
pseudogradient have none: their laws take gamma and epsilon only as the product gamma eps, which
the gain already scales.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

ESC = ("nesc", "frihauf", "frihauf-filtered", "frihauf-washout", "krstic-wang", "fixed-time", "newton", "tikhonov")
FULL = ("pseudogradient", "nesc-full")          # full information: the exact gradient, no dither
ALGORITHMS = ESC + FULL
RENAMED = {"stankovic": "frihauf-washout (Frihauf's update on a washed-out cost; Stankovic et al.'s scheme is a "
                        "discrete-time stochastic one with decreasing steps, not implemented)",
           "gradient": "nesc-full (NESC on the exact gradient); pseudogradient is plain pseudogradient play"}
# each algorithm's own parameter besides its gain (the agent field a tuned bench scales; see above)
OWN = {"nesc": "epsilon", "nesc-full": "epsilon", "frihauf-filtered": "epsilon", "krstic-wang": "epsilon",
       "fixed-time": "epsilon", "newton": "epsilon", "frihauf-washout": "washout", "tikhonov": "reg"}
SOURCES = {
    "nesc": "Krilasevic & Grammatico, An extremum seeking algorithm for monotone Nash equilibrium problems",
    "frihauf": "Frihauf, Krstic & Basar, Nash equilibrium seeking in noncooperative games, IEEE TAC 2012",
    "frihauf-filtered": "the paper's filtered variant of Frihauf et al.",
    "frihauf-washout": "Frihauf, Krstic & Basar (IEEE TAC 2012) on a high-pass filtered cost",
    "krstic-wang": "Krstic & Wang, Stability of extremum seeking feedback for general nonlinear dynamic "
                   "systems, Automatica 2000 (per agent: high-pass, demodulation with the plant's phase lag, "
                   "low-pass, integrator)",
    "pseudogradient": "full-information pseudogradient play u' = -gamma eps dJ_i/du_i (the negative control)",
    "nesc-full": "NESC's dynamics on the measured dJ_i/du_i (its full-information counterpart)",
    "fixed-time": "Poveda, Krstic & Basar, Fixed-time Nash equilibrium seeking in time-varying networks, "
                  "IEEE TAC 68(4), 2023 (per agent, exponents 1/2)",
    "newton": "Ghaffari, Krstic & Nesic, Multivariable Newton-based extremum seeking, Automatica 48(8), 2012 "
              "(per agent, on its own cost)",
    "tikhonov": "Tatarenko & Kamgarpour, Learning Nash equilibria in monotone games, IEEE CDC 2019 (Tikhonov "
                "regularisation, here in continuous time towards u0)",
}


def kappas(n: int, base: float) -> list[float]:
    """Distinct dither frequencies (Hz) with no two sums or differences equal to a third."""
    ratios = [1.0, 1.36, 0.79, 1.17, 0.91, 1.53, 0.68, 1.26, 1.08, 0.84]
    return [round(base * ratios[i % len(ratios)] * (1.0 + 0.013 * (i // len(ratios))), 6) for i in range(n)]


def apply_algorithm(agent: dict, algorithm: str, gradient_var: str) -> dict:
    """An ESC agent of a template turned into ``algorithm``."""
    a = dict(agent)
    if algorithm in FULL:
        # what it would have measured stays its cost (payoff), for its regret
        a["payoff" if agent.get("kind") == "payoff" else "cost"] = agent["measures"]
        for k in ("a", "kappa", "kind", "washout"):
            a.pop(k, None)
        a.update(algorithm="gradient" if algorithm == "nesc-full" else "pseudogradient", kind="gradient",
                 measures=gradient_var)
        if algorithm == "pseudogradient":       # u' = -gamma eps F, the rate of Frihauf's u' = -gamma eps F
            a["gamma"] = a["gamma"] * a.get("epsilon", 1.0)
        return a
    base = {"frihauf-washout": "frihauf", "krstic-wang": "frihauf-filtered"}.get(algorithm, algorithm)
    a["algorithm"] = base
    if algorithm == "newton":          # z is its inverse-Hessian estimate: the law's own start, not the template's
        a.pop("z0", None)
    if algorithm in ("frihauf-washout", "krstic-wang", "newton"):   # newton: Ghaffari et al.'s high-pass on y
        a["washout"] = round(a["kappa"] / 5.0, 6)
    return a


@dataclass(frozen=True)
class Problem:
    name: str
    describe: str
    template: Callable[..., dict]        # (N, **params) -> scenario dict with nesc agents
    nash: Callable[..., list]            # (N, **params) -> the NE, one value per agent (a point of the set)
    defaults: dict
    pseudogradient: Callable[..., list] | None = None   # (N, u, **params) -> F(u), one value per agent
    nash_directions: Callable[..., list] | None = None  # (N, **params) -> directions of the NE set ([] a point)
    lower: float = -math.inf             # the players' lower bound (the gap is the natural map's residual)


# --------------------------------------------------------------- games --

def _noisy(raw: dict, sigma: float) -> dict:
    """Gaussian measurement noise of std sigma on the ESC agents' measured costs (one sample per
    step, drawn from each member's seed): what makes the seeds of a cell differ."""
    if sigma > 0:
        raw["noise"] = {"sigma": sigma, "agents": [n for n, a in raw["agents"].items() if "_gradient" in a]}
    return raw


def _one_fmu_game(title: str, inst: str, fmu: str, N: int, parameters: dict, *, player: str, drive: str,
                  measure: str, gradient: str, kind: str, stop_time: float, window: float, a: float, gamma: float,
                  epsilon: float, kappa: float, sigma: float, u0: float, extra: dict | None = None) -> dict:
    """A game in one FMU of N players: player i drives ``inst.<drive>_i``, measures
    ``inst.<measure>_i`` (its cost or payoff) and, as the baseline, ``inst.<gradient>_i``."""
    raw = {"title": title, "run": {"step": 0.01, "stop_time": stop_time},
           "analysis": {"window": window},
           "fmus": {inst: {"fmu": fmu, "build": {"N": N}, "parameters": parameters}}, "agents": {}}
    for i, kap in enumerate(kappas(N, kappa)):
        raw["agents"][f"{player}{i + 1}"] = {"algorithm": "nesc", "drives": f"{inst}.{drive}_{i + 1}",
                                             "measures": f"{inst}.{measure}_{i + 1}", "kind": kind, "a": a,
                                             "gamma": gamma, "epsilon": epsilon, "kappa": kap, "u0": u0,
                                             **(extra or {}), "_gradient": f"{inst}.{gradient}_{i + 1}"}
    return _noisy(raw, sigma)


def _monotone(N: int, q: float = 0.0, k: float = 1.0, stop_time: float = 4000.0, gamma: float = 0.1,
              epsilon: float = 0.2, a: float = 0.1, kappa: float = 0.61, sigma: float = 0.002) -> dict:
    star = _monotone_ne(N)
    return _one_fmu_game(f"monotone game, N = {N}, q = {q:g}", "game", "MonotoneGame", N,
                         {"q": q, "k": k, **{f"a_{i + 1}": star[i] for i in range(N)}}, player="player", drive="u",
                         measure="J", gradient="g", kind="cost", stop_time=stop_time, window=stop_time / 6.0, a=a,
                         gamma=gamma, epsilon=epsilon, kappa=kappa, sigma=sigma, u0=0.0)


def _monotone_ne(N: int, **_) -> list:
    return [2.0 if i % 2 == 0 else -3.0 for i in range(N)]     # the paper's (2, -3), repeated


def _monotone_F(N: int, u: list, q: float = 0.0, k: float = 1.0, **_) -> list:
    """F(u) = (q I + k S)(u - a), S the skew path matrix (S_i,i+1 = 1, S_i+1,i = -1)."""
    e = [ui - ai for ui, ai in zip(u, _monotone_ne(N))]
    return [q * e[i] + k * ((e[i + 1] if i + 1 < N else 0.0) - (e[i - 1] if i > 0 else 0.0)) for i in range(N)]


def _monotone_set(N: int, q: float = 0.0, **_) -> list:
    """At q = 0 and odd N the skew path matrix is singular, with kernel (1, 0, 1, 0, ..., 1): the NEs
    are the line a + c (1, 0, 1, ..., 1). Otherwise the NE is the point a."""
    return [[1.0 if i % 2 == 0 else 0.0 for i in range(N)]] if q == 0.0 and N % 2 == 1 else []


def _exp_game(N: int, k: float = 1.0, stop_time: float = 1500.0, gamma: float = 0.2, epsilon: float = 0.3,
              a: float = 0.6, kappa: float = 0.61, sigma: float = 0.002) -> dict:
    star = _exp_ne(N)
    return _one_fmu_game(f"exponential-cost game, N = {N}, a = {a:g}", "game", "ExpGame", N,
                         {"k": k, **{f"a_{i + 1}": star[i] for i in range(N)}}, player="player", drive="u",
                         measure="J", gradient="g", kind="cost", stop_time=stop_time, window=stop_time / 6.0, a=a,
                         gamma=gamma, epsilon=epsilon, kappa=kappa, sigma=sigma, u0=0.0)


def _exp_ne(N: int, **_) -> list:
    return [1.0 if i % 2 == 0 else -1.0 for i in range(N)]


def _exp_F(N: int, u: list, k: float = 1.0, **_) -> list:
    """F_i(u) = exp(e_i) - 1 + k (S e)_i, e = u - a."""
    e = [ui - ai for ui, ai in zip(u, _exp_ne(N))]
    return [math.exp(e[i]) - 1.0 + k * ((e[i + 1] if i + 1 < N else 0.0) - (e[i - 1] if i > 0 else 0.0))
            for i in range(N)]


def exp_biased_point(N: int, a: float, k: float = 1.0) -> list:
    """Where a dither of amplitude a (cosine, demodulated at its own frequency) leads the averaged
    dynamics of the exponential-cost game: exp(e_i) c - 1 + k (S e)_i = 0 with c = 2 I1(a) / a
    = 1 + a^2/8 + a^4/192 + ... (the demodulated first harmonic of exp(e + a cos theta) is exp(e)
    2 I1(a) / a, I1 the modified Bessel function): u* = a shifted by about -ln(c)."""
    import numpy as np
    from scipy.optimize import fsolve
    from scipy.special import i1

    c = 2.0 * i1(a) / a

    def F(e):
        Se = np.array([(e[i + 1] if i + 1 < N else 0.0) - (e[i - 1] if i > 0 else 0.0) for i in range(N)])
        return np.exp(e) * c - 1.0 + k * Se

    e = fsolve(F, np.zeros(N), xtol=1e-12)
    return [float(x + y) for x, y in zip(e, _exp_ne(N))]


def _ev_desired(N: int) -> list:
    base = [12.0, 7.0, 10.0, 15.0, 9.0, 11.0, 8.0, 13.0, 6.0, 14.0]
    return [base[i % len(base)] for i in range(N)]


def _ev(N: int, p0: float = 1.0, c: float = 0.2, q: float = 1.0, stop_time: float = 1500.0, gamma: float = 0.1,
        epsilon: float = 0.2, a: float = 0.5, kappa: float = 0.61, sigma: float = 0.002) -> dict:
    d = _ev_desired(N)
    return _one_fmu_game(f"electric-vehicle charging, N = {N}", "grid", "EVCharging", N,
                         {"p0": p0, "c": c, "q": q, **{f"d_{i + 1}": d[i] for i in range(N)}}, player="ev",
                         drive="u", measure="J", gradient="g", kind="cost", stop_time=stop_time,
                         window=stop_time / 6.0, a=a, gamma=gamma, epsilon=epsilon, kappa=kappa, sigma=sigma, u0=0.0)


def _ev_ne(N: int, p0: float = 1.0, c: float = 0.2, q: float = 1.0, **_) -> list:
    d = _ev_desired(N)
    S = (q * sum(d) - N * p0) / (q + (N + 1) * c)
    return [(q * di - p0 - c * S) / (c + q) for di in d]


def _ev_F(N: int, u: list, p0: float = 1.0, c: float = 0.2, q: float = 1.0, **_) -> list:
    d, S = _ev_desired(N), sum(u)
    return [p0 + c * S + c * ui + q * (ui - di) for ui, di in zip(u, d)]


def _market(N: int, stop_time: float = 3000.0, gamma: float = 0.02, epsilon: float = 1 / 3, a: float = 20.0,
            kappa: float = 0.15, lag: float = 0.0, sigma: float = 250.0, delay: float = 0.0,
            capacity: float = 0.0) -> dict:
    U = _market_U(N)
    raw = {"title": f"fixed-demand market, N = {N}" + (f", generators with lag {lag:g} s" if lag else "")
                    + (f", generators with a delay of {delay:g} s" if delay else "")
                    + (f", producer 1 behind a line of capacity {capacity:g} kW" if capacity else ""),
           "run": {"step": 0.01, "stop_time": stop_time}, "analysis": {"window": stop_time / 12.0},
           "fmus": {"market": {"fmu": "Market", "build": {"N": N}, "parameters": {"U_d": _market_demand(N)}}},
           "agents": {}, "connections": []}
    names = []
    for i, kap in enumerate(kappas(N, kappa)):
        p = f"producer{i + 1}"
        names.append(p)
        if lag or delay:
            raw["fmus"][p] = ({"fmu": "LagGenerator", "parameters": {"Pref": U[i], "tau": lag}} if lag else
                              {"fmu": "DelayGenerator", "parameters": {"Pref": U[i], "D": delay}})
            raw["connections"].append({"from": f"{p}.P", "to": f"market.u_{i + 1}"})
            drives = [f"{p}.u"]
        else:
            raw["fmus"][p] = {"fmu": "Producer", "parameters": {"U": U[i]}}
            drives = [f"{p}.u", f"market.u_{i + 1}"]
        raw["agents"][p] = {"algorithm": "nesc", "drives": drives, "measures": f"{p}.J", "kind": "cost", "a": a,
                            "gamma": gamma, "epsilon": epsilon, "kappa": kap, "_gradient": f"{p}.dJ"}
    raw["agents"]["regulator"] = {"algorithm": "gradient", "kind": "gradient", "gamma": gamma, "epsilon": epsilon,
                                  "drives": [f"{p}.lambda" for p in names] + ["market.lambda"],
                                  "measures": "market.grad"}
    if capacity:    # a coupled constraint u_1 <= C: producer 1 is paid lambda - mu, mu >= 0 set by dual ascent
        raw["fmus"]["line"] = {"fmu": "Line", "parameters": {"C": capacity}}
        raw["agents"]["producer1"]["drives"].append("line.flow")
        reg = raw["agents"]["regulator"]["drives"]
        reg[reg.index("producer1.lambda")] = "line.lambda"
        raw.setdefault("connections", []).append({"from": "line.price", "to": "producer1.lambda"})
        raw["agents"]["operator"] = {"algorithm": "gradient", "kind": "gradient", "gamma": gamma,
                                     "epsilon": epsilon, "drives": ["line.mu"], "measures": "line.grad",
                                     "u_min": 0.0}
    if not raw["connections"]:
        del raw["connections"]
    if lag or delay:    # the full-information solver waits for the generators to settle (5 time constants and more)
        raw["solver"] = {"max_settle_time": 40.0 * max(lag, delay)}
    return _noisy(raw, sigma)


def _market_F(N: int, u: list, capacity: float = 0.0, **_) -> list:
    """Producers: dJ_i/du_i = 2 (u_i - U_i) - lambda (producer 1 behind a line: - (lambda - mu));
    the regulator: sum u_i - U_d; the line's operator: C - u_1."""
    U, lam = _market_U(N), u[N]
    mu = u[N + 1] if capacity else 0.0
    F = [2.0 * (u[i] - U[i]) - (lam - mu if i == 0 else lam) for i in range(N)] + [sum(u[:N]) - _market_demand(N)]
    return F + ([capacity - u[0]] if capacity else [])


def _market_U(N: int) -> list:
    base = [172.0, 47.0, 66.0]
    return [base[i] if i < 3 else 50.0 + 7.0 * i for i in range(N)]


def _market_demand(N: int) -> float:
    return 350.0 if N == 3 else round(sum(_market_U(N)) + 65.0 * N / 3.0, 6)


def _market_ne(N: int, capacity: float = 0.0, **_) -> list:
    """u_i = U_i + lambda/2 (each producer's best response), sum u_i = U_d (the regulator):
    lambda* = 2 (U_d - sum U) / N. Behind a line of capacity C that binds (U_1 + lambda*/2 > C), the
    generalized NE with the shared multiplier mu: u_1 = C, the others share U_d - C at
    lambda = 2 (U_d - C - sum_{i>1} U_i) / (N - 1), and mu = lambda - 2 (C - U_1) >= 0."""
    U = _market_U(N)
    lam = 2.0 * (_market_demand(N) - sum(U)) / N
    if not capacity:
        return [u + lam / 2.0 for u in U] + [lam]
    if U[0] + lam / 2.0 <= capacity:
        return [u + lam / 2.0 for u in U] + [lam, 0.0]
    lam = 2.0 * (_market_demand(N) - capacity - sum(U[1:])) / (N - 1)
    return [capacity] + [u + lam / 2.0 for u in U[1:]] + [lam, lam - 2.0 * (capacity - U[0])]


def _cournot(N: int, stop_time: float = 1500.0, gamma: float = 0.2, epsilon: float = 0.2, a: float = 0.2,
             kappa: float = 0.6, sigma: float = 0.01) -> dict:
    c = _cournot_costs(N)
    return _one_fmu_game(f"Cournot oligopoly, N = {N}", "market", "Cournot", N,
                         {"alpha": 12.0, "beta": 1.0, **{f"c_{i + 1}": c[i] for i in range(N)}}, player="firm",
                         drive="q", measure="profit", gradient="g", kind="payoff", stop_time=stop_time,
                         window=stop_time / 8.0, a=a, gamma=gamma, epsilon=epsilon, kappa=kappa, sigma=sigma,
                         u0=1.0, extra={"u_min": 0.0})


def _cournot_F(N: int, u: list, **_) -> list:
    """d(-profit_i)/dq_i = -(p - c_i - beta q_i), p = alpha - beta sum q."""
    c, price = _cournot_costs(N), 12.0 - sum(u)
    return [-(price - c[i] - u[i]) for i in range(N)]


def _cournot_costs(N: int) -> list:
    """Unit costs; the last firm's is so high that it drops out (its NE quantity is 0)."""
    return [2.0 + 0.5 * i for i in range(N - 1)] + [11.0]


def _cournot_ne(N: int, **_) -> list:
    """q_i* = (alpha - (m + 1) c_i + sum_{active} c_j) / ((m + 1) beta) over the m active firms;
    a firm whose formula gives q < 0 is inactive (q* = 0, at its bound), and the rest solved again."""
    alpha, beta, c = 12.0, 1.0, _cournot_costs(N)
    active = list(range(N))
    while True:
        m = len(active)
        s = sum(c[j] for j in active)
        q = {i: (alpha - (m + 1) * c[i] + s) / ((m + 1) * beta) for i in active}
        drop = [i for i, v in q.items() if v < 0]
        if not drop:
            return [max(0.0, q.get(i, 0.0)) for i in range(N)]
        active = [i for i in active if i not in drop]


def _source(N: int, c: float = 1.0, stop_time: float = 1500.0, gamma: float = 0.1, epsilon: float = 0.2,
            a: float = 0.2, kappa: float = 0.55, sigma: float = 0.01) -> dict:
    s = _sources(N)
    return _one_fmu_game(f"source seeking, N = {N} agents, coupling {c:g}", "field", "SourceSeeking", N,
                         {"c": c, **{f"s_{i + 1}": s[i] for i in range(N)}}, player="agent", drive="x", measure="J",
                         gradient="g", kind="cost", stop_time=stop_time, window=stop_time / 6.0, a=a, gamma=gamma,
                         epsilon=epsilon, kappa=kappa, sigma=sigma, u0=0.0)


def _source_F(N: int, u: list, c: float = 1.0, **_) -> list:
    """dJ_i/dx_i = 2 (x_i - s_i) + 2 w sum_j (x_i - x_j), w = c / (N - 1)."""
    s, w = _sources(N), (c / (N - 1) if N > 1 else 0.0)
    return [2.0 * (u[i] - s[i]) + 2.0 * w * sum(u[i] - x for x in u) for i in range(N)]


def _sources(N: int) -> list:
    return [round(3.0 * math.cos(1.3 * i) + 1.0, 6) for i in range(N)]


def _source_ne(N: int, c: float = 1.0, **_) -> list:
    """sum x* = sum s, x_i* = (s_i + c/(N-1) sum s) / (1 + c + c/(N-1))."""
    s = _sources(N)
    w = c / (N - 1) if N > 1 else 0.0
    return [(si + w * sum(s)) / (1.0 + c + w) for si in s]


PROBLEMS = {
    "bilinear": Problem("bilinear", "the paper's bilinear game for N players (merely monotone: q = 0; for odd N "
                                    "the NEs are a line)",
                        lambda N, **p: _monotone(N, q=0.0, **p), _monotone_ne, {"N": 2},
                        lambda N, u, **p: _monotone_F(N, u, q=0.0, **p), lambda N, **p: _monotone_set(N, q=0.0)),
    "quadratic": Problem("quadratic", "strongly monotone quadratic game, margin q (q -> 0: the bilinear game)",
                         lambda N, q=1.0, **p: _monotone(N, q=q, **{"stop_time": 1000.0, **p}), _monotone_ne,
                         {"N": 2, "q": 1.0}, _monotone_F, _monotone_set),
    "exp-game": Problem("exp-game", "a strictly monotone game with exponential costs: the dither's O(a^2) bias "
                                    "shows", _exp_game, _exp_ne, {"N": 2}, _exp_F),
    "ev-charging": Problem("ev-charging", "an aggregative game: electric vehicles charging against a price rising "
                                          "with the total load", _ev, _ev_ne, {"N": 3}, _ev_F),
    "market": Problem("market", "the paper's fixed-demand market (N producers, a regulator)", _market, _market_ne,
                      {"N": 3}, _market_F),
    "lag-market": Problem("lag-market", "the market with generators of first-order dynamics (tau = lag)",
                          lambda N, lag=1.0, **p: _market(N, lag=lag, **p), _market_ne, {"N": 3, "lag": 1.0},
                          _market_F),
    "delay-market": Problem("delay-market", "the market with generators behind a transport delay (four lags of "
                                            "delay/4)", lambda N, delay=1.0, **p: _market(N, delay=delay, **p),
                            _market_ne, {"N": 3, "delay": 1.0}, _market_F),
    "congested-market": Problem("congested-market", "the market with producer 1 behind a transmission line of "
                                                    "capacity C: a coupled constraint, a generalized NE",
                                lambda N, capacity=180.0, **p: _market(N, capacity=capacity,
                                                                       **{"stop_time": 6000.0, **p}),
                                lambda N, capacity=180.0, **p: _market_ne(N, capacity=capacity),
                                {"N": 3, "capacity": 180.0},
                                lambda N, u, capacity=180.0, **p: _market_F(N, u, capacity=capacity)),
    "cournot": Problem("cournot", "Cournot oligopoly with payoffs, quantities >= 0 (the last firm drops out)",
                       _cournot, _cournot_ne, {"N": 3}, _cournot_F, lower=0.0),
    "source-seeking": Problem("source-seeking", "source seeking by mobile agents with a coupling cost "
                                                "(Stankovic, Johansson & Stipanovic)", _source, _source_ne,
                              {"N": 3, "c": 1.0}, _source_F),
}


def ne_gap(problem: str, params: dict, u) -> float:
    """The NE gap at u: max |u - proj(u - F(u))| (the natural map's residual; |F(u)| without bounds),
    or NaN where the problem has no pseudogradient formula."""
    pr = PROBLEMS[problem]
    if pr.pseudogradient is None or any(x != x for x in u):
        return math.nan
    p = {**pr.defaults, **params}
    N = int(p.pop("N"))
    F = pr.pseudogradient(N, list(u), **p)        # each takes the template's parameters it needs (**_)
    return max(abs(ui - max(pr.lower, ui - fi)) for ui, fi in zip(u, F))


def scenario_dict(problem: str, algorithm: str, params: dict, gain: float = 1.0, tolerance: float = 0.01,
                  own: float = 1.0, delay: float = 0.0) -> dict:
    """The scenario of one cell: the problem's template with its ESC agents turned into
    ``algorithm``, their gamma scaled by ``gain`` and the algorithm's own parameter (OWN) by
    ``own``, their measurements delayed by ``delay`` seconds (Krstic-Wang's demodulation phase
    takes the delay's lag omega D as its design rule says: the phase between dither and response);
    the NE from the formula as [nash] (with the directions of the NE set where it is one), judged
    at ``tolerance``."""
    if own != 1.0 and algorithm not in OWN:
        raise ValueError(f"{algorithm} has no parameter of its own besides its gain")
    pr = PROBLEMS[problem]
    p = {**pr.defaults, **params}
    N = int(p.pop("N"))
    raw = pr.template(N, **p)
    ne = pr.nash(N, **p)
    raw.setdefault("analysis", {})["tolerance"] = tolerance
    dirs = pr.nash_directions(N, **p) if pr.nash_directions is not None else []
    agents = {}
    for name, a in raw["agents"].items():
        grad = a.pop("_gradient", None)
        if a["algorithm"] != "gradient" or grad is not None:        # the regulator is not a player here
            a = apply_algorithm(a, algorithm, grad)
            a["gamma"] = round(a["gamma"] * gain, 12)
            if own != 1.0:
                field = OWN[algorithm]
                a[field] = round(a.get(field, _AGENT_DEFAULTS[field]) * own, 12)
            if algorithm == "krstic-wang" and (p.get("lag") or p.get("delay")):   # the plant's phase lag
                w = 2.0 * math.pi * a["kappa"]
                a["demod_phase"] = round(math.atan(w * float(p["lag"])) if p.get("lag") else
                                         4.0 * math.atan(w * float(p["delay"]) / 4.0), 12)   # four lags of D/4
            if delay:
                a["delay"] = delay
                if algorithm == "krstic-wang":          # the measurement's own lag, omega D, on top
                    a["demod_phase"] = round(a.get("demod_phase", 0.0) + 2.0 * math.pi * a["kappa"] * delay, 12)
        agents[name] = a
    raw["agents"] = agents
    if algorithm in FULL:
        raw.pop("noise", None)         # the full-information baselines measure their gradient exactly
    raw["nash"] = dict(zip(agents, ne))
    if dirs:
        raw["analysis"]["nash_directions"] = [{a: v for a, v in zip(agents, d) if v} for d in dirs]
    raw["title"] += f", {algorithm}" + (f", gain {gain:g}" if gain != 1.0 else "") \
        + (f", {OWN[algorithm]} x{own:g}" if own != 1.0 else "") + (f", measured {delay:g} s late" if delay else "")
    return raw


def _agent_defaults() -> dict:
    import dataclasses

    from .scenario import Agent
    return {f.name: f.default for f in dataclasses.fields(Agent)}


_AGENT_DEFAULTS = _agent_defaults()
