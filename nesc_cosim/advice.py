"""Tuning advice: where a scenario's settings violate what the theory needs, with numbers,
and values that satisfy it.

The rules, and where they come from:

- **Time-scale separation, dither against plant** (the averaging argument behind every
  ESC, Krstić and Wang 2000; the paper's plants are static maps): the plant must be
  quasi-static at the dither frequency. A plant that settles in T_s seconds (about 4 time
  constants tau) passes the dither attenuated by 1/sqrt(1 + (omega tau)^2) and delayed by
  atan(omega tau); the gradient estimate shrinks accordingly and turns for omega tau > 1.
  Rule: omega tau <= 0.3 (gain >= 0.96, phase <= 17 degrees). Proposed: kappa <= 0.3 / (2 pi tau).
- **The leak of a large cost** (the averaging argument, first harmonic): demodulation turns
  the cost's constant part J0 into (2/a) J0 cos(omega t); the filter xi passes
  ~(2/a) J0 gamma / omega of it, and u, integrating xi at the rate epsilon gamma, ripples
  at the dither frequency with amplitude ~2 gain |J0| epsilon gamma^2 / (a omega^2) (F carries the
  gain). When that reaches the dither amplitude a, the applied dither cancels: |J0| ~ a^2 omega^2
  / (2 gain gamma^2 epsilon) is where a run stalls. Rule: the ripple at most 10 % of a. Proposed:
  gamma <= sqrt(0.1 a^2 omega^2 / (2 gain epsilon |J0|)), or a washout filter (washout = kappa /
  5), the classic remedy, which removes J0 before the demodulation; at a gain the scale rule
  raised, the washout (the rule once left the gain out: two heated rooms at the proposed gain
  4800 rippled by 2.6 a peak to peak).
- **Distinct dither frequencies** (the paper's Assumption on the frequencies; Frihauf, Krstić
  and Başar 2012, Assumption 1): omega_i != omega_j, omega_i != 2 omega_j, omega_i != omega_j
  + omega_k, and 2 omega_i != omega_j + omega_k; near-equal frequencies average out only over
  their beat period 1 / |kappa_i - kappa_j|, which must be short against the controller's
  time scale 1 / (gamma epsilon). Rule: every such relation off by at least 2 %, and the beat
  period at most a tenth of 1 / (gamma epsilon). Proposed: frequencies spread in
  non-harmonic ratios.
- **The dither's bias at the NE, measured** (the averaging argument again: at u* the averaged
  gradient estimate must vanish). A dynamic plant passes the dither's effect on the cost through
  its lag, while a part of the cost that depends on u directly (a price or energy term w u^2)
  does not: the estimate weighs the two parts unevenly, and where they cancel at the NE it does
  not vanish there (two heated rooms with tau = 100-200 s, at omega tau = 0.3: the runs settled
  100-150 W off the NE of 697 W, the time-scale rule above satisfied). The O(a^2) bias of a
  non-quadratic cost shows the same way. Probed: each dithering agent's action at
  u*_i + a cos(2 pi kappa t + phase), the others held at u*, the cost demodulated as the
  controllers do, (2/a) y cos(2 pi kappa t + phase - demod_phase), over whole periods after the
  plant's settling (the mean of y taken out: the periods are whole only to a step); the offset
  it implies is -estimate / its own slope (the estimate's, measured at u* + 1 % of each action's
  scale: a Newton step on the averaged dynamics' rest point). Halving the amplitude tells the
  kinds apart: a lag's weighting error does not depend on a and falls as (omega tau)^2, a cost's
  shape biases as a power of a (a kink in the cost, a tariff's tier switched at a state event:
  ~a^3-4 near the kink; a smooth cost: a^2). Rule: at most half the convergence tolerance
  (analysis.tolerance of the scale). Proposed: kappa scaled by sqrt(the allowed offset over the
  offset), or a scaled by its power's root.
- **The agents' biases together** (the agents are coupled: a market's producers through the
  price). Each agent's bias moves the others' points: the rest point of all the averaged
  estimates together is one Newton step from u* with the estimates' rows (a gradient agent's
  estimate is its measured gradient). Two tiered producers each within their own tolerance
  moved the price by 3 % of it. Rule: every agent within half the tolerance; proposed: every
  biased agent's remedy above, by the factor that brings the worst coordinate there.
- **The noise inside the band**: measurement noise enters F as white noise of variance
  2 gain^2 sigma^2 / a^2 per step (gain^2 sigma^2 for a measured gradient); closed through the
  plant's Jacobian with the controllers' exact one-step maps, the discrete Lyapunov equation gives
  every agent's RMS wander, a coupled agent's too (the paper's noisy market: the price, 0.0588 at
  sigma = 250 against 0.063 measured over 200 runs). Rule: 2 RMS within the tolerance.
- **Small epsilon and gamma** (the paper's singular-perturbation argument: u and z slower
  than the filter xi, the filter slower than the dither): gamma <= 0.2 omega and epsilon <=
  0.5 (measured here: with the paper's epsilon = 1 the bilinear game does not converge).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .scenario import Agent, Scenario

NEAR = 0.02          # relative closeness that counts as a harmonic relation
NEAR_EQUAL = 0.1     # frequencies this close are checked for their beat period
RIPPLE = 0.1         # the leak rule: ripple at most this fraction of a
OMEGA_TAU = 0.3      # the plant rule


@dataclass
class Probe:
    """What probing the plants found for one ESC agent."""
    name: str
    J0: float                   # the measurement at u0 (and, where larger, at the NE)
    slope: float                # dJ/du at u0
    settle: float               # time for the measurement to settle after a step of the action, s
    tau: float                  # the equivalent first-order time constant, s (0: static)
    curvature: float = math.nan # dF_i/du_i at u0 (F: the gradient the agent descends)
    distance: float = math.nan  # |u0 - u*| (u* from [nash], else one Newton step u0 - F/curvature)
    predicted: float = math.nan # the averaged dynamics' time to come within the tolerance of u*, s
    offset: float = math.nan    # the NE offset the dither's estimate at u* implies (-estimate / its slope)
    offset_kappa: float = math.nan   # the dither frequency it was measured at, Hz
    ne: float = math.nan        # u*_i it was measured at
    half: float = math.nan      # the estimate at u* with the dither at a / 2, over the estimate at a
    row: tuple = ()             # the averaged estimate's derivatives at u* in every action (its own: the slope)
    joint: float = math.nan     # where the run settles, off u*_i, all agents' biases together (a linear solve)


class Probes(list):
    """The probes; the joint solve's offsets of every agent (gradient agents too) and the dithering
    agents' cross-sensitivities |dy_i/du_j| at u*, where the NE is known."""

    def __init__(self, *args) -> None:
        super().__init__(*args)
        self.joint: dict = {}       # agent -> where the run settles off u*, all biases together
        self.cross: dict = {}       # (i, j) -> |dy_i/du_j| at u*
        self.flat = False           # the pseudogradient does not change with u at all (its whole Jacobian ~ 0)
        self.jac = None             # dF/du at u* as the controllers see it (the estimates' rows), for the noise rule
        self.ne = None              # the NE the probes were measured at (the scenario's, or the one solved for them)


@dataclass
class Advice:
    warnings: list[str] = field(default_factory=list)
    proposals: dict[str, float] = field(default_factory=dict)     # field path -> value
    probes: list[Probe] = field(default_factory=list)
    noise: dict[str, float] = field(default_factory=dict)        # agent -> the noise's RMS wander of u

    def text(self) -> str:
        lines = []
        if self.probes:
            from .summary import format_table

            biased = any(p.offset == p.offset for p in self.probes)
            noisy = bool(self.noise)
            rows = [("agent", "J (largest of u0, u*)", "dJ/du at u0", "curvature", "settling time s",
                     "time constant s", "predicted time to the NE s")
                    + (("dither's bias at u*: alone", "together") if biased else ())
                    + (("noise wander (RMS)",) if noisy else ())]
            rows += [(p.name, f"{p.J0:.4g}", f"{p.slope:.4g}", f"{p.curvature:.4g}", f"{p.settle:.3g}",
                      f"{p.tau:.3g}", f"{p.predicted:.4g}")
                     + ((f"{p.offset:+.3g}" if p.offset == p.offset else "", f"{p.joint:+.3g}" if p.joint == p.joint
                         else "") if biased else ())
                     + ((f"{self.noise.get(p.name, math.nan):.3g}",) if noisy else ()) for p in self.probes]
            lines.append(format_table(rows))
        if self.warnings:
            lines += ["", *[f"warning: {w}" for w in self.warnings]]
        else:
            lines += ["", "no warnings: the settings satisfy the rules (see nesc_cosim/advice.py for their sources)"]
        if self.proposals:
            lines += ["", "proposed (as --set arguments):",
                      "  " + " ".join(f"--set {k}={v:.4g}" for k, v in self.proposals.items())]
        return "\n".join(lines)


def _esc(sc: Scenario) -> list[Agent]:
    return [a for a in sc.agents if a.kind != "gradient"]


def _field(a: Agent, key: str) -> str | None:
    """The --set path of an agent's setting (None for an action's own kappa: a list entry)."""
    if a.group:
        return None if key == "kappa" else f"agents.{a.group}.{key}"
    return f"agents.{a.name}.{key}"


def _now(adv: "Advice", a: Agent, key: str) -> float:
    """An agent's setting as proposed so far, else as the scenario has it."""
    return adv.proposals.get(_field(a, key) or "", getattr(a, key))


def _propose(adv: "Advice", a: Agent, key: str, value: float) -> None:
    path = _field(a, key)
    if path is not None:
        adv.proposals[path] = value


def static(sc: Scenario) -> Advice:
    """The rules that need no FMU: frequencies, epsilon, gamma."""
    adv = Advice()
    esc = _esc(sc)
    for a in esc:
        w = 2 * math.pi * a.kappa
        if a.epsilon > 0.5:
            adv.warnings.append(f"agent '{a.name}': epsilon = {a.epsilon:g} is not small (the theory needs u and z "
                                "slower than the filter xi; measured: epsilon = 1 keeps the bilinear game from "
                                "converging): use epsilon <= 0.5, e.g. 0.2")
            _propose(adv, a, "epsilon", 0.2)
        if a.gamma > 0.2 * w:
            adv.warnings.append(f"agent '{a.name}': gamma = {a.gamma:g} is not small against the dither's "
                                f"omega = {w:.3g} rad/s (the filter xi must be slower than the dither): use "
                                f"gamma <= {0.2 * w:.3g}")
            _propose(adv, a, "gamma", 0.2 * w)
    from .metrics import periods_in_window
    from .summary import MIN_PERIODS

    periods = periods_in_window(sc)
    if periods < MIN_PERIODS:
        slow = min((a for a in esc if a.kappa > 0), key=lambda a: a.kappa)
        adv.warnings.append(f"the analysis window ({sc.analysis_window:g} s) holds {periods:.3g} periods of the "
                            f"slowest dither (agent '{slow.name}', {1 / slow.kappa:.3g} s): the run cannot be "
                            f"judged; use analysis.window >= {MIN_PERIODS / slow.kappa:.3g} s (and a run at least "
                            "that long)")
    rel = _frequency_relations(esc)
    for text in rel:
        adv.warnings.append(text)
    if rel:
        for a, k in zip(esc, spread_frequencies(esc)):
            if abs(k - a.kappa) > 1e-12:
                _propose(adv, a, "kappa", k)
    return adv


def _close(x: float, y: float) -> bool:
    return abs(x - y) <= NEAR * max(abs(x), abs(y))


def _frequency_relations(esc: list[Agent]) -> list[str]:
    out = []
    for i, a in enumerate(esc):
        for j, b in enumerate(esc):
            if j <= i:
                continue
            ka, kb = a.kappa, b.kappa
            if abs(ka - kb) <= NEAR_EQUAL * max(ka, kb):
                beat = 1.0 / abs(ka - kb) if ka != kb else math.inf
                slow = 1.0 / min(a.gamma * a.epsilon, b.gamma * b.epsilon)
                if beat > 0.1 * slow:
                    out.append(f"agents '{a.name}' and '{b.name}': kappa {ka:g} and {kb:g} Hz are "
                               f"{abs(ka - kb) / max(ka, kb) * 100:.2g} % apart: their beat period "
                               f"{beat:.3g} s is not short against the controllers' time scale 1/(gamma epsilon) "
                               f"= {slow:.3g} s, so their gradient estimates mix")
            for p, q, name in ((a, b, "twice"), (b, a, "twice")):
                if _close(p.kappa, 2 * q.kappa):
                    out.append(f"agents '{p.name}' and '{q.name}': kappa {p.kappa:g} Hz is {name} {q.kappa:g} Hz "
                               "(a harmonic: the second harmonic of one dither demodulates into the other's estimate)")
    for i, a in enumerate(esc):
        for j, b in enumerate(esc):
            for k, c in enumerate(esc):
                if len({i, j, k}) == 3 and j < k and _close(a.kappa, b.kappa + c.kappa):
                    out.append(f"agents '{a.name}', '{b.name}', '{c.name}': kappa {a.kappa:g} = {b.kappa:g} + "
                               f"{c.kappa:g} Hz (a sum relation: the product of two dithers demodulates into the third)")
    return out


def spread_frequencies(esc: list[Agent], top: float | None = None) -> list[float]:
    """Frequencies as high as the agents' highest (or ``top``), in ratios that satisfy every relation above."""
    top = max(a.kappa for a in esc) if top is None else top
    ratios = [1.0, 0.71, 0.53, 0.37, 0.29, 0.23, 0.19, 0.155, 0.13, 0.11, 0.095, 0.083]
    out = []
    r = 0
    while len(out) < len(esc):
        k = top * (ratios[r] if r < len(ratios) else ratios[-1] * 0.87 ** (r - len(ratios) + 1))
        trial = out + [k]
        ok = all(abs(x - y) > NEAR_EQUAL * max(x, y) and not _close(x, 2 * y) and not _close(y, 2 * x)
                 for i, x in enumerate(trial) for y in trial[i + 1:])
        ok = ok and all(not _close(x, y + z) for x in trial for y in trial for z in trial
                        if len({x, y, z}) == 3)
        if ok:
            out.append(k)
        r += 1
    order = sorted(range(len(esc)), key=lambda i: -esc[i].kappa)
    result = [0.0] * len(esc)
    for rank, i in enumerate(order):
        result[i] = out[rank]
    return result


def probe(sc: Scenario, header=None) -> list[Probe]:
    """Probe the plants (fresh instances, as the NE solver does): the measurement and its slope
    at u0 (and at the NE, where known), and the settling time after a step of each action."""
    from .nash import SteadyStateEvaluator, pseudogradient

    ev = SteadyStateEvaluator(sc, header=header)
    try:
        u0 = np.array([a.u0 for a in sc.agents], float)
        y0 = ev.measure(u0)
        F0 = pseudogradient(ev, u0)
        known = sc.nash is not None and not any(np.isnan(sc.nash)) and not sc.nash_directions
        ne = np.array(sc.nash, float) if known else None
        yne = ev.measure(ne) if known else y0
        out, estimates = Probes(), {}
        for j, a in enumerate(sc.agents):
            if a.kind == "gradient":
                continue
            settle, tau = _step_response(ev, u0, j, max(a.a, 1e-3))
            d = 1e-3 * max(1.0, abs(u0[j]))
            up, dn = u0.copy(), u0.copy()
            up[j] += d
            dn[j] -= d
            curv = float((pseudogradient(ev, up)[j] - pseudogradient(ev, dn)[j]) / (2 * d))
            if sc.nash is not None and sc.nash[j] == sc.nash[j]:
                dist = abs(u0[j] - sc.nash[j])
            else:
                dist = abs(F0[j] / curv) if curv else math.inf
            pr = Probe(a.name, float(max(abs(y0[j]), abs(yne[j]))), float(F0[j] if a.kind == "cost" else -F0[j]),
                       settle, tau, curv, float(dist))
            if tau > 0 and a.kappa > 0 and curv > 0 and known:
                # at the frequency the time-scale rule leaves (the kappa it proposes, if it does)
                k = min(a.kappa, OMEGA_TAU / (2 * math.pi * tau))
                e0 = _estimate_at_ne(ev, ne, j, a, k, settle)
                pr.row = tuple(_estimate_row(ev, ne, j, a, k, settle, e0))
                slope = pr.row[j] if pr.row[j] > 0 else curv
                pr.offset, pr.offset_kappa, pr.ne = -e0 / slope, k, float(ne[j])
                pr.half = _estimate_at_ne(ev, ne, j, a, k, settle, amplitude=a.a / 2) / e0 if e0 else math.nan
                estimates[j] = e0
            out.append(pr)
        out.flat = _flat(ev, sc, u0, F0, out)
        if known:
            out.ne = tuple(float(v) for v in ne)
            out.joint = _joint(ev, sc, ne, yne, out, estimates)
            out.cross = _cross(ev, sc, ne, sorted(estimates))
            if out.jac is None and any(a.noise_sigma > 0 for a in sc.agents):
                out.jac = _jacobian(ev, ne)       # a static plant: the estimates average to F itself
        return out
    finally:
        ev.close()


def _estimate_row(ev, ne: np.ndarray, j: int, a: Agent, kappa: float, settle: float, e0: float) -> np.ndarray:
    """d(agent j's averaged estimate)/du_k at u*, for every k, by forward differences of 1 % of
    each action's scale (the average over the dither is smooth, even where the cost has a kink)."""
    row = np.empty(len(ne))
    for k in range(len(ne)):
        d = 0.01 * max(1.0, abs(ne[k]))
        u = ne.copy()
        u[k] += d
        row[k] = (_estimate_at_ne(ev, u, j, a, kappa, settle) - e0) / d
    return row


def _flat(ev, sc: Scenario, u0: np.ndarray, F0: np.ndarray, probes: list) -> bool:
    """Whether the pseudogradient does not depend on u at u0: every agent's curvature 0 and, with
    several agents, the whole Jacobian too (the bilinear game's diagonal is 0, its coupling not).
    A cost linear in u (a feedthrough measured as a cost) has no NE; tune said "no warnings"."""
    size = float(np.max(np.abs(F0))) if len(F0) else 0.0
    if not size or not probes:
        return False
    tiny = 1e-6 * size / max(1.0, float(np.max(np.abs(u0))))
    if any(not abs(p.curvature) <= tiny for p in probes):
        return False
    if len(probes) == len(u0) == 1:
        return True                                  # the one curvature is the whole Jacobian
    return bool(np.max(np.abs(_jacobian(ev, u0))) <= tiny)


def _jacobian(ev, u: np.ndarray) -> np.ndarray:
    """dF/du at u by central differences of the pseudogradient (F as the agents descend it)."""
    from .nash import central_jacobian, pseudogradient

    return central_jacobian(lambda x: pseudogradient(ev, x), u, 1e-3)


def noise_spread(sc: Scenario, adv: "Advice", jac: np.ndarray | None) -> dict[str, float]:
    """Each agent's stationary RMS wander of u about its rest point from the measurement noise
    (agents.NAME.noise_sigma / [noise]), with the settings proposed so far: the controllers'
    exact one-step maps (Phi, Gamma) closed through F = gain (jac (u - u*) + noise), the noise
    white per step with variance gain^2 (2/a^2) sigma^2 for a dithering agent (the demodulation
    (2/a) s n cos, cos^2 averaged to 1/2), gain^2 sigma^2 for a measured gradient; its covariance
    from the discrete Lyapunov equation. The wander is slow (the filter and u are slower than the
    dither), so the period averages the verdict judges move by about as much. {} without noise,
    for a nonlinear law or an unstable linearisation."""
    from scipy.linalg import solve_discrete_lyapunov

    from . import controllers

    if jac is None or not any(a.noise_sigma > 0 for a in sc.agents):
        return {}
    n = len(sc.agents)
    Phi, Gam = np.zeros((3 * n, 3 * n)), np.zeros((3 * n, n))
    G, V = np.zeros(n), np.zeros(n)
    for i, a in enumerate(sc.agents):
        if controllers.law(a) != controllers.LINEAR:
            return {}
        now = dataclasses.replace(a, gamma=_now(adv, a, "gamma"), epsilon=_now(adv, a, "epsilon"))
        T = controllers.transition(now, sc.step)
        Phi[3 * i:3 * i + 3, 3 * i:3 * i + 3], Gam[3 * i:3 * i + 3, i] = T[:, :3], T[:, 3]
        G[i] = _now(adv, a, "gain")
        amp = _now(adv, a, "a")
        V[i] = G[i] ** 2 * a.noise_sigma ** 2 * (2.0 / amp ** 2 if a.kind != "gradient" else 1.0)
    S = np.zeros((n, 3 * n))
    S[np.arange(n), 3 * np.arange(n) + 1] = 1.0           # u of each agent
    A = Phi + Gam @ np.diag(G) @ np.asarray(jac, float) @ S
    if not np.all(np.isfinite(A)) or np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        return {}
    P = solve_discrete_lyapunov(A, Gam @ np.diag(V) @ Gam.T)
    return {name: float(np.sqrt(max(P[3 * i + 1, 3 * i + 1], 0.0))) for i, name in enumerate(sc.agent_names)}


def _cross(ev, sc: Scenario, ne: np.ndarray, dithering: list[int]) -> dict:
    """|dy_i/du_j| at u* between dithering agents (steady state, central differences): how much of
    agent j's dither reaches agent i's measurement (a lag passes at most this much)."""
    from .nash import central_jacobian

    if len(dithering) < 2:
        return {}
    dy = central_jacobian(ev.measure, ne, 1e-3, cols=dithering)
    return {(sc.agent_names[i], sc.agent_names[k]): float(abs(dy[i, k])) for k in dithering for i in dithering
            if i != k}


def _joint(ev, sc: Scenario, ne: np.ndarray, yne: np.ndarray, probes: list, estimates: dict) -> dict:
    """Where the averaged dynamics of all agents together come to rest: the root of the agents'
    averaged estimates, one Newton step from u* (a gradient agent's estimate is its measured
    gradient, its row by central differences). The agents are coupled, so one agent's bias moves
    the others' points too (a market's price: each producer's own offset within its tolerance,
    the price settled 3 % off). {} where a row is missing or the matrix is singular."""
    from .nash import central_jacobian

    n = len(ne)
    by = {p.name: p for p in probes}
    M, e = np.zeros((n, n)), np.zeros(n)
    # (the measurements' Jacobian once for every gradient agent's row: each row took its own 2n
    # settled evaluations of the same points)
    dy = central_jacobian(ev.measure, ne, 1e-4) if any(a.kind == "gradient" for a in sc.agents) else None
    for j, a in enumerate(sc.agents):
        if a.kind == "gradient":
            e[j], M[j] = yne[j], dy[j]
        elif j in estimates and a.name in by and len(by[a.name].row) == n:
            e[j], M[j] = estimates[j], by[a.name].row
        else:
            return {}
    probes.jac = M
    try:
        du = -np.linalg.solve(M, e)
    except np.linalg.LinAlgError:
        return {}
    if not np.all(np.isfinite(du)):
        return {}
    for p in probes:
        p.joint = float(du[sc.agent_names.index(p.name)])
    return dict(zip(sc.agent_names, map(float, du)))


def _estimate_at_ne(ev, ne: np.ndarray, j: int, a: Agent, kappa: float, settle: float,
                    amplitude: float | None = None) -> float:
    """Agent j's averaged gradient estimate at the NE with its dither at ``kappa`` (the others held at
    u*): (2/a) y cos(theta - demod_phase), theta = 2 pi kappa t + phase, averaged over whole periods
    after the plant has settled to the dither, the action applied over each step from its start as
    the engines do. Its sign is the descent gradient's (a payoff's is turned)."""
    sc = ev.sc
    h = sc.step
    per = max(1, int(round(1.0 / (kappa * h))))            # steps per dither period
    skip = per * int(math.ceil(max(settle, 0.0) * 1.25 / (per * h) + 1))
    n = skip + 4 * per
    ev.measure(ne)                                         # from the NE's steady state
    u = ne.copy()
    w = 2 * math.pi * kappa
    amp = a.a if amplitude is None else amplitude
    syc = sy = sc_ = 0.0
    for k in range(n):
        theta = w * (ev.t - sc.start_time) + a.phase
        u[j] = ne[j] + amp * math.cos(theta)
        for r in sc.agents[j].drives:
            ev._set(r, float(u[j]))
        ev._step_all(u)
        if k >= skip:
            y, c = ev._get(sc.agents[j].measures), math.cos(theta - a.demod_phase)
            syc, sy, sc_ = syc + y * c, sy + y, sc_ + c
    m = n - skip
    # (the mean of y taken out: the periods are whole only to a step, and a large mean cost leaking
    # through the rest, (2/a) J mean(cos), came out as big as the bias itself, and changed with the
    # phase the probe started at)
    g = (2.0 / amp) * (syc - sy * sc_ / m) / m
    return g if a.kind == "cost" else -g


def _step_response(ev, u0: np.ndarray, j: int, du: float) -> tuple[float, float]:
    """(settling time to 2 %, equivalent time constant) of agent j's measurement after a step du."""
    sc = ev.sc
    base = ev.measure(u0)[j]
    u = u0.copy()
    u[j] += du
    for a, value in zip(sc.agents, u):
        for r in a.drives:
            ev._set(r, float(value))
    ys = []
    for _ in range(ev.max_steps):
        ev._step_all(u)
        ys.append(ev._get(sc.agents[j].measures))
        if len(ys) > ev.passes + 3 and abs(ys[-1] - ys[-2]) <= 1e-12 * (1 + abs(ys[-1])) \
                and abs(ys[-2] - ys[-3]) <= 1e-12 * (1 + abs(ys[-1])):
            break
    ys = np.array(ys)
    final = ys[-1]
    change = final - base
    if abs(change) < 1e-300:
        return 0.0, 0.0
    err = np.abs(ys - final) / abs(change)
    outside = np.nonzero(err > 0.02)[0]
    steps = int(outside[-1]) + 1 if outside.size else 0
    steps = max(0, steps - (ev.passes - 1))          # the connections' passes are not the plant's dynamics
    settle = steps * sc.step
    return settle, settle / 4.0                       # 2 % of a first-order lag: about 4 time constants


def slow_rate(algorithm: str, g: float) -> float:
    """The slowest rate of an agent's averaged dynamics near its NE, in units of gamma epsilon, with
    g = gain x curvature (its estimate is gain x F, F ~ curvature (u - u*)): for nesc the
    (z, u) pair with xi = g (u - u*), eigenvalues of [[-1, 1], [1, -1 - g]]; for the Frihauf
    schemes u' = -gamma epsilon g (u - u*)."""
    if g <= 0:
        return 0.0
    if algorithm == "nesc":
        return ((2 + g) - math.sqrt(4 + g * g)) / 2
    return g


def gain_for_rate(algorithm: str, rate: float) -> float:
    """The g that gives ``slow_rate`` = rate (nesc: rate < 1, g = L (2 - L) / (1 - L))."""
    if algorithm == "nesc":
        return rate * (2 - rate) / (1 - rate)
    return rate


def _scale_advice(sc: Scenario, adv: Advice, a: Agent, p: Probe, gamma: float, eps: float, w: float) -> None:
    """The predicted time to the NE (the averaged dynamics from u0, to the verdict's tolerance:
    analysis.tolerance of the agent's scale); where it does not fit the run before its analysis
    window, the gain (and, where gain alone cannot, gamma) that brings it to half of that time."""
    from .metrics import scales

    g = a.gain * p.curvature
    rate = slow_rate(a.algorithm, g) * gamma * eps
    tol = sc.tolerance * float(scales(sc)[sc.agent_names.index(a.name)])
    ratio = max(p.distance / tol, 1.0) if math.isfinite(p.distance) else math.e
    p.predicted = math.log(ratio) / rate if rate > 0 else math.inf
    room = sc.stop_time - sc.start_time - sc.analysis_window
    if not (p.curvature > 0) or p.predicted <= room:
        return
    want = math.log(ratio) / (room / 2)                  # the rate that arrives in half the room
    L = want / (gamma * eps)
    new_gamma = gamma
    if a.algorithm == "nesc" and L >= 0.5:               # gain alone cannot pass the rate of z: raise gamma too,
        L = 0.5                                          # as far as the filter may go (gamma <= 0.2 omega)
        new_gamma = min(want / (L * eps), 0.2 * w)
    new_gain = gain_for_rate(a.algorithm, L) / p.curvature
    then = math.log(ratio) / (slow_rate(a.algorithm, gain_for_rate(a.algorithm, L)) * new_gamma * eps)
    longer = ("" if then <= room * 1.01 else
              f"; even so the run is short: it needs stop_time >= {sc.start_time + sc.analysis_window + then:.4g} s")
    adv.warnings.append(f"agent '{a.name}': the plant's curvature dF/du = {p.curvature:.3g} is small against "
                        f"gain = {a.gain:g}: the averaged dynamics need ~{p.predicted:.3g} s to come within "
                        f"{100 * sc.tolerance:g} % of the NE, and the run has {room:.3g} s before its analysis window: use gain = "
                        f"{new_gain:.3g}" + (f" and gamma = {new_gamma:.3g}" if new_gamma != gamma else "")
                        + f" (predicted time to the NE then {then:.3g} s{longer})")
    _propose(adv, a, "gain", new_gain)
    if new_gamma != gamma:
        _propose(adv, a, "gamma", new_gamma)


def _bias_remedy(adv: "Advice", a: Agent, p: Probe, f: float, joint: bool = False) -> str:
    """What shrinks agent a's bias at the NE by the factor f (< 1), proposed, said in a phrase.
    Halving the dither's amplitude tells the bias's kind apart: a lag's uneven weighting does not
    depend on a (then kappa, as it falls with (omega tau)^2), a cost's shape does (a kink: ~a; the
    O(a^2) of a smooth cost: a^2; then a smaller a, at the power the halving showed)."""
    r = abs(p.half)
    if r == r and r < 0.7:
        power = min(max(math.log2(1.0 / max(r, 1e-12)), 1.0), 4.0)
        a_new = min(a.a * f ** (1.0 / power), adv.proposals.get(_field(a, "a") or "", math.inf))
        _propose(adv, a, "a", a_new)
        return (f"{a.name}: use a <= {a_new:.3g}" if joint else
                f"the dither's amplitude biases it (at a / 2 the estimate is {r:.2g} of it, ~a^{power:.2g}): "
                f"use a <= {a_new:.3g}")
    k_new = min(p.offset_kappa * math.sqrt(f), adv.proposals.get(_field(a, "kappa") or "", math.inf))
    _propose(adv, a, "kappa", k_new)
    return (f"{a.name}: use kappa <= {k_new:.3g} Hz" if joint else
            f"the plant's lag weighs the cost's parts unevenly (at a / 2 the estimate is {r:.2g} of it): use "
            f"kappa <= {k_new:.3g} Hz")


def _leak_ripple(gain: float, J0: float, eps: float, gamma: float, a: float, w: float) -> float:
    """The ripple of u at the dither frequency from the cost's size leaking through the filter (the
    leak rule above): 2 gain |J0| epsilon gamma^2 / (a omega^2)."""
    return gain * 2 * J0 * eps * gamma ** 2 / (a * w ** 2)


def with_probes(sc: Scenario, probes: list[Probe]) -> Advice:
    """The rules, with what the probes measured, at the NE they were measured at: a scenario
    without [nash] has it solved in tune's child, and every tolerance (1 % of max(|u*|, 1)) needs
    it here too (without it the tolerances were 1 % of 1: a force of 9 N judged against 0.01)."""
    from .metrics import scales

    ne = getattr(probes, "ne", None)
    if ne is not None and (sc.nash is None or any(v != v for v in sc.nash)):
        sc = dataclasses.replace(sc, nash=tuple(ne))
    adv = static(sc)
    adv.probes = probes
    by_name = {p.name: p for p in probes}
    scale = scales(sc)
    esc = [a for a in _esc(sc) if a.name in by_name]
    if getattr(probes, "flat", False):
        adv.warnings.append("the measured gradient does not change with u (dF/du = 0 at u0, " +
                            ", ".join(f"{p.name}: dJ/du = {p.slope:.3g}" for p in probes) + "): a cost linear in "
                            "the actions has no Nash equilibrium; the ESC would drive u on without end (is the "
                            "measured variable the cost?)")
    # first the dither frequencies (the plant's lag, the bias at the NE), then what depends on them
    kappa = {}
    for a in esc:
        p = by_name[a.name]
        k = adv.proposals.get(_field(a, "kappa") or "", a.kappa)
        w = 2 * math.pi * k
        if p.tau > 0 and w * p.tau > OMEGA_TAU:
            k_new = OMEGA_TAU / (2 * math.pi * p.tau)
            gain = 1 / math.sqrt(1 + (w * p.tau) ** 2)
            adv.warnings.append(f"agent '{a.name}': its measurement settles in {p.settle:.3g} s (time constant "
                                f"~{p.tau:.3g} s), slow against the dither (kappa = {k:g} Hz: omega tau = "
                                f"{w * p.tau:.2g}, the plant passes {gain:.2g} of the dither with a phase lag of "
                                f"{math.degrees(math.atan(w * p.tau)):.0f} degrees): use kappa <= {k_new:.3g} Hz"
                                + ("" if a.demod_phase else f", or demodulate with that lag: demod_phase = "
                                                            f"{math.atan(w * p.tau):.4g}"))
            _propose(adv, a, "kappa", k_new)
            k = k_new
        if p.offset == p.offset:
            tol = sc.tolerance * scale[sc.agent_names.index(a.name)]
            allowed = 0.5 * tol
            if abs(p.offset) > allowed:
                adv.warnings.append(f"agent '{a.name}': at the NE its dither (kappa = {p.offset_kappa:.3g} Hz, "
                                    f"a = {a.a:g}) estimates a gradient that does not vanish: alone it would settle "
                                    f"~{p.offset:.3g} off u* = {p.ne:.4g} (tolerance {tol:.3g}); "
                                    + _bias_remedy(adv, a, p, allowed / abs(p.offset)))
                k = min(k, adv.proposals.get(_field(a, "kappa") or "", k))
        kappa[a.name] = k
    joint = getattr(probes, "joint", {})
    if joint and len(sc.agents) > 1:         # (one agent alone: the rule above has said it)
        r = {n: abs(v) / scale[i] for i, (n, v) in enumerate(joint.items())}
        worst = max(r, key=r.get)
        if r[worst] > 0.5 * sc.tolerance:
            f = 0.5 * sc.tolerance / r[worst]
            # (the agents whose own bias counts: a tenth of the largest; the others move by the coupling)
            big = max((abs(by_name[a.name].offset) for a in esc if by_name[a.name].offset == by_name[a.name].offset),
                      default=0.0)
            biased = [a for a in esc if abs(by_name[a.name].offset) >= 0.1 * big > 0]
            own = [_bias_remedy(adv, a, by_name[a.name], f, joint=True) for a in biased]
            adv.warnings.append("the agents' dither biases together move the point the run settles at (the agents "
                                f"are coupled): ~{r[worst]:.3g} of its scale off the NE, agent '{worst}' "
                                f"{joint[worst]:+.3g} (" + ", ".join(f"{n} {v:+.3g}" for n, v in joint.items())
                                + f"), against the tolerance {sc.tolerance:g}" + (": " + "; ".join(own) if own else ""))
            for a in biased:
                kappa[a.name] = min(kappa[a.name], adv.proposals.get(_field(a, "kappa") or "", kappa[a.name]))
    moved = [a for a in esc if kappa[a.name] != a.kappa]
    if moved and len(esc) > 1:
        # frequencies lowered one agent at a time may come out too close (two rooms: 9.8e-5 and 9.4e-5 Hz)
        shown = [dataclasses.replace(a, kappa=kappa[a.name],
                                     gamma=adv.proposals.get(_field(a, "gamma") or "", a.gamma),
                                     epsilon=adv.proposals.get(_field(a, "epsilon") or "", a.epsilon)) for a in esc]
        if _frequency_relations(shown):
            spread = spread_frequencies(shown, top=min(kappa.values()))
            adv.warnings.append("the frequencies proposed above relate or lie close together: spread, at most the "
                                "lowest of them: " + ", ".join(f"{a.name} {k:.3g} Hz" for a, k in zip(esc, spread)))
            for a, k in zip(esc, spread):
                _propose(adv, a, "kappa", k)
                kappa[a.name] = k
    for a in esc:
        p = by_name[a.name]
        w = 2 * math.pi * kappa[a.name]
        gamma = adv.proposals.get(_field(a, "gamma") or "", a.gamma)
        eps = adv.proposals.get(_field(a, "epsilon") or "", a.epsilon)
        if a.washout == 0.0 and p.J0 > 0:
            ripple = _leak_ripple(a.gain, p.J0, eps, gamma, a.a, w)
            if ripple > RIPPLE * a.a:
                stall = a.a ** 2 * w ** 2 / (2 * a.gain * gamma ** 2 * eps)
                g_new = math.sqrt(RIPPLE * a.a ** 2 * w ** 2 / (2 * a.gain * eps * p.J0))
                adv.warnings.append(f"agent '{a.name}': the cost's size leaks through the filter: |J| up to "
                                    f"{p.J0:.4g} makes u ripple at the dither frequency by ~{ripple:.3g} against the "
                                    f"dither amplitude a = {a.a:g} (the run stalls where |J| ~ a^2 omega^2 / (2 "
                                    f"gamma^2 epsilon) = {stall:.4g}): use gamma <= {g_new:.3g}, or a washout filter "
                                    f"(washout = {kappa[a.name] / 5:.3g})")
                _propose(adv, a, "gamma", g_new)
        gamma = adv.proposals.get(_field(a, "gamma") or "", gamma)
        _scale_advice(sc, adv, a, p, gamma, eps, w)
        # the leak grows with the gain (F = gain (2/a) y cos): at a gain the scale rule raised, the
        # remedy is the washout, not a smaller gamma (which the scale rule has just spent)
        gain = adv.proposals.get(_field(a, "gain") or "", a.gain)
        gamma = adv.proposals.get(_field(a, "gamma") or "", gamma)
        ripple = _leak_ripple(gain, p.J0, eps, gamma, a.a, w)
        if a.washout == 0.0 and p.J0 > 0 and gain != a.gain and ripple > RIPPLE * a.a:
            adv.warnings.append(f"agent '{a.name}': at the proposed gain = {gain:.3g} the cost's size leaks "
                                f"through the filter: |J| up to {p.J0:.4g} makes u ripple by ~{ripple:.3g} against "
                                f"a = {a.a:g}: use a washout filter (washout = {kappa[a.name] / 5:.3g})")
            _propose(adv, a, "washout", kappa[a.name] / 5)
    _beat_advice(adv, esc, getattr(probes, "cross", {}), kappa,
                 {n: 0.5 * sc.tolerance * scale[i] for i, n in enumerate(sc.agent_names)})
    if adv.proposals:
        _run_length(sc, adv, esc, by_name, kappa)
    _noise_advice(sc, adv, probes, scale)
    return adv


NOISE_EXTREMES = 2.0     # a window's extreme period averages, in RMS wanders (fixed_demand_noise: 1.1-1.8)


def _noise_advice(sc: Scenario, adv: "Advice", probes: list, scale: np.ndarray) -> None:
    """The noise rule: the measurement noise's wander of each agent (noise_spread), with the
    settings proposed; its extremes over a window (~2 RMS) within the tolerance."""
    spread = noise_spread(sc, adv, getattr(probes, "jac", None))
    adv.noise = spread
    over = {n: v for i, (n, v) in enumerate(spread.items()) if NOISE_EXTREMES * v > sc.tolerance * scale[i]}
    if over:
        worst = max(over, key=lambda n: over[n] / scale[sc.agent_names.index(n)])
        i = sc.agent_names.index(worst)
        adv.warnings.append("the measurement noise makes the actions wander about their rest point (RMS: "
                            + ", ".join(f"{n} {v:.3g}" for n, v in spread.items()) + f"): agent '{worst}''s "
                            f"period averages would reach ~{NOISE_EXTREMES * over[worst]:.3g} off it in a window, "
                            f"against the tolerance {sc.tolerance * scale[i]:.3g}: the run may not stay in the band "
                            "(the noise enters as sigma gain / a: a larger a, or a smaller gamma, narrows it, for "
                            "bias or time)")


def _up(x: float) -> float:
    """x rounded up to 4 significant digits (as the proposals print: a window rounded down held
    2.9994 periods, not the 3 it was proposed for)."""
    q = 10.0 ** (math.floor(math.log10(abs(x))) - 3) if x else 1.0
    return math.ceil(x / q - 1e-9) * q


def _run_length(sc: Scenario, adv: "Advice", esc: list[Agent], by_name: dict, kappa: dict) -> None:
    """With every setting proposed (a later rule may have lowered a gamma the scale rule counted
    on, or a frequency below what the analysis window holds), the run it takes: the slowest
    agent's predicted time to the NE, then an analysis window of at least MIN_PERIODS periods of
    the slowest dither; proposed where the scenario's run is shorter."""
    from .metrics import scales
    from .summary import MIN_PERIODS

    scale = scales(sc)
    times, inside = {}, {}
    for a in esc:
        p = by_name[a.name]
        if not (p.curvature > 0) or not math.isfinite(p.distance):
            continue
        tol = sc.tolerance * float(scale[sc.agent_names.index(a.name)])
        rate = (slow_rate(a.algorithm, _now(adv, a, "gain") * p.curvature)
                * _now(adv, a, "gamma") * _now(adv, a, "epsilon"))
        if not rate > 0:
            return                              # (the scale rule has said why: no rate to reach it at)
        times[a.name] = math.log(max(p.distance / tol, 1.0)) / rate        # the scale rule's own prediction
        # (the run proposed: to half the tolerance, inside it by the window's start, not only at its
        # end: the rooms reached 1 % when tune predicted, 3 % into their window, and ended 0.0102)
        inside[a.name] = math.log(max(p.distance / (0.5 * tol), 1.0)) / rate
    slowest = min((k for k in kappa.values() if k > 0), default=0.0)
    window = max(sc.analysis_window, MIN_PERIODS / slowest) if slowest else sc.analysis_window
    if not times:
        return
    who = max(inside, key=inside.get)
    short = sc.start_time + window + max(times.values()) > sc.stop_time * 1.0001   # as the scale rule judges
    need = sc.start_time + window + inside[who]
    if window > sc.analysis_window * 1.0001 or short:
        adv.warnings.append(f"with the settings proposed, agent '{who}' is predicted to reach the NE in "
                            f"~{times[who]:.3g} s (half the tolerance in {inside[who]:.3g} s), and an analysis "
                            f"window must hold {MIN_PERIODS:g} periods of the slowest dither ({window:.3g} s): "
                            f"use run.stop_time >= {_up(need):.4g} and "
                            f"analysis.window = {_up(window):.4g}")
        adv.proposals["run.stop_time"] = max(_up(need), sc.stop_time)
        adv.proposals["analysis.window"] = _up(window)


def _beat_advice(adv: "Advice", esc: list[Agent], cross: dict, kappa: dict, half_tol: dict | None = None) -> None:
    """The beat rule, with the settings proposed so far: agent j's dither reaches agent i's
    measurement (a_j |dy_i/du_j|) and demodulates into i's estimate at the beat frequency
    D = 2 pi |kappa_i - kappa_j|, F = gain (2/a_i) y cos: a term of gain |dy_i/du_j| a_j / a_i
    there, which the filter and u's integration pass as epsilon gamma / D min(1, gamma / D) (the
    leak rule's formula at the beat). Slower than the dither, it moves the period averages the
    verdict judges (two heated rooms at gain 4800, 11 % apart: a beat of 9.5e4 s, u wandering by
    +-25 W). Rule: at most a tenth of a_i and half agent i's tolerance (``half_tol``, by name; at
    a tenth of a alone the rooms' period averages still moved by 1.5 %); proposed: the lower
    frequency lowered until the pair is that far apart."""
    by = {a.name: a for a in esc}

    for (ni, nj), S in cross.items():
        ai, aj = by.get(ni), by.get(nj)
        if ai is None or aj is None or not S:
            continue
        ki, kj = kappa[ni], kappa[nj]
        if ki == kj:
            continue                                 # the frequency rule's case
        gain, gamma, eps = _now(adv, ai, "gain"), _now(adv, ai, "gamma"), _now(adv, ai, "epsilon")
        amp_i, amp_j = _now(adv, ai, "a"), _now(adv, aj, "a")
        B = gain * S * amp_j / amp_i
        D = 2 * math.pi * abs(ki - kj)
        wander = B * eps * gamma / D * min(1.0, gamma / D)
        allowed = min(RIPPLE * amp_i, (half_tol or {}).get(ni, math.inf))
        if wander <= allowed:
            continue
        need = B * eps * gamma / allowed
        if need > gamma:
            need = gamma * math.sqrt(B * eps / allowed)
        dk = need / (2 * math.pi)
        hi, lo = (ai, aj) if ki > kj else (aj, ai)
        new = kappa[hi.name] - 1.1 * dk                # (a tenth to spare)
        text = (f"agents '{ni}' and '{nj}': {nj}'s dither reaches {ni}'s measurement (|dy/du| = {S:.3g} at the NE) "
                f"and demodulates into its estimate at their beat, |kappa_i - kappa_j| = {abs(ki - kj):.3g} Hz (period "
                f"{1 / abs(ki - kj):.3g} s): at gain = {gain:.3g}, gamma = {gamma:.3g} u_{ni} wanders by ~{wander:.3g} "
                f"against a = {amp_i:.3g}: the frequencies need to be >= {dk:.3g} Hz apart")
        if new > 0.05 * kappa[hi.name]:
            trial = [dataclasses.replace(a, kappa=new if a.name == lo.name else kappa[a.name]) for a in esc]
            if not _frequency_relations(trial):
                text += f": use kappa = {new:.3g} Hz for {lo.name}"
                _propose(adv, lo, "kappa", new)
                kappa[lo.name] = new
                w = 2 * math.pi * new
                if _now(adv, lo, "gamma") > 0.2 * w:
                    text += f" (and gamma <= {0.2 * w:.3g}, the filter rule at that frequency: slower)"
                    _propose(adv, lo, "gamma", 0.2 * w)
                if _now(adv, lo, "washout") > new / 5:     # the washout's corner stays a fifth of the dither's
                    _propose(adv, lo, "washout", new / 5)
            else:
                text += f" (the pair cannot be spread below {kappa[hi.name]:.3g} Hz without a harmonic relation)"
        else:
            text += f" (not possible below {kappa[hi.name]:.3g} Hz: a smaller gain or gamma for {ni}, and a longer run)"
        adv.warnings.append(text)
