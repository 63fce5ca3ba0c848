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
  plant's settling; the offset it implies is -estimate / curvature. Rule: at most half the
  convergence tolerance (1 % of max(|u*|, 1)). Proposed: kappa scaled by sqrt(the allowed offset
  over the offset) (a lag's weighting error falls as (omega tau)^2; an amplitude bias does not:
  then a smaller a).
- **Small epsilon and gamma** (the paper's singular-perturbation argument: u and z slower
  than the filter xi, the filter slower than the dither): gamma <= 0.2 omega and epsilon <=
  0.5 (measured here: with the paper's epsilon = 1 the bilinear game does not converge).
"""

from __future__ import annotations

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
    predicted: float = math.nan # the averaged dynamics' time to come within 1 % of u*, s
    offset: float = math.nan    # the NE offset the dither's estimate at u* implies (-estimate / curvature)
    offset_kappa: float = math.nan   # the dither frequency it was measured at, Hz
    ne: float = math.nan        # u*_i it was measured at


@dataclass
class Advice:
    warnings: list[str] = field(default_factory=list)
    proposals: dict[str, float] = field(default_factory=dict)     # field path -> value
    probes: list[Probe] = field(default_factory=list)

    def text(self) -> str:
        lines = []
        if self.probes:
            from .summary import format_table

            rows = [("agent", "J (largest of u0, u*)", "dJ/du at u0", "curvature", "settling time s",
                     "time constant s", "predicted time to the NE s")]
            rows += [(p.name, f"{p.J0:.4g}", f"{p.slope:.4g}", f"{p.curvature:.4g}", f"{p.settle:.3g}",
                      f"{p.tau:.3g}", f"{p.predicted:.4g}") for p in self.probes]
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
        yne = ev.measure(np.array(sc.nash)) if sc.nash is not None and not any(np.isnan(sc.nash)) else y0
        out = []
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
            if tau > 0 and a.kappa > 0 and curv > 0 and sc.nash is not None and not any(np.isnan(sc.nash)):
                # at the frequency the time-scale rule leaves (the kappa it proposes, if it does)
                k = min(a.kappa, OMEGA_TAU / (2 * math.pi * tau))
                pr.offset, pr.offset_kappa = -_estimate_at_ne(ev, np.array(sc.nash, float), j, a, k, settle) / curv, k
                pr.ne = float(sc.nash[j])
            out.append(pr)
        return out
    finally:
        ev.close()


def _estimate_at_ne(ev, ne: np.ndarray, j: int, a: Agent, kappa: float, settle: float) -> float:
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
    acc = 0.0
    for k in range(n):
        theta = w * (ev.t - sc.start_time) + a.phase
        u[j] = ne[j] + a.a * math.cos(theta)
        for r in sc.agents[j].drives:
            ev._set(r, float(u[j]))
        ev._step_all(u)
        if k >= skip:
            acc += ev._get(sc.agents[j].measures) * math.cos(theta - a.demod_phase)
    g = (2.0 / a.a) * acc / (n - skip)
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
    """The predicted time to the NE (the averaged dynamics from u0, to 1 % of max(|u*|, 1)); where
    it does not fit the run before its analysis window, the gain (and, where gain alone cannot,
    gamma) that brings it to half of that time."""
    g = a.gain * p.curvature
    rate = slow_rate(a.algorithm, g) * gamma * eps
    ne = sc.nash[sc.agent_names.index(a.name)] if sc.nash is not None else math.nan
    tol = 0.01 * max(1.0, abs(ne) if ne == ne else 1.0)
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
                        f"gain = {a.gain:g}: the averaged dynamics need ~{p.predicted:.3g} s to come within 1 % of "
                        f"the NE, and the run has {room:.3g} s before its analysis window: use gain = "
                        f"{new_gain:.3g}" + (f" and gamma = {new_gamma:.3g}" if new_gamma != gamma else "")
                        + f" (predicted time to the NE then {then:.3g} s{longer})")
    _propose(adv, a, "gain", new_gain)
    if new_gamma != gamma:
        _propose(adv, a, "gamma", new_gamma)


def _leak_ripple(gain: float, J0: float, eps: float, gamma: float, a: float, w: float) -> float:
    """The ripple of u at the dither frequency from the cost's size leaking through the filter (the
    leak rule above): 2 gain |J0| epsilon gamma^2 / (a omega^2)."""
    return gain * 2 * J0 * eps * gamma ** 2 / (a * w ** 2)


def with_probes(sc: Scenario, probes: list[Probe]) -> Advice:
    import dataclasses

    adv = static(sc)
    adv.probes = probes
    by_name = {p.name: p for p in probes}
    esc = [a for a in _esc(sc) if a.name in by_name]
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
            tol = 0.01 * max(1.0, abs(p.ne))
            if abs(p.offset) > 0.5 * tol:
                k_new = p.offset_kappa * math.sqrt(0.5 * tol / abs(p.offset))
                adv.warnings.append(f"agent '{a.name}': at the NE its dither (kappa = {p.offset_kappa:.3g} Hz) "
                                    f"estimates a gradient that does not vanish: the run would settle "
                                    f"~{p.offset:.3g} off u* = {p.ne:.4g} (tolerance {tol:.3g}); the "
                                    "plant's lag weighs the cost's parts unevenly (or, if a smaller kappa does not "
                                    f"shrink it, the dither's amplitude biases it): use kappa <= {k_new:.3g} Hz, "
                                    "or a smaller a")
                _propose(adv, a, "kappa", k_new)
                k = min(k, k_new)
        kappa[a.name] = k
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
    return adv
