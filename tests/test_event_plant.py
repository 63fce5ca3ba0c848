"""A plant with state events in the loop: the paper's market with two generators whose fuel
tariff has a second tier above Pt, switched at the state event P = Pt (tests/event_plant: written
against the Modelica Reference-FMUs' framework, as another tool would export it, FMI 2 and 3, CS
and ME; the third producer is the library's LagGenerator). The NE has a formula (the upper tier's
branch), and the dither of amplitude a crosses Pt every period, so the ESC's point is not the NE
but the zero of the dither-averaged gradient, which a quadrature gives: both are checked, on both
engines, as co-simulation (the FMU's own Euler steps and event handling) and as model exchange
(our integrator finding the events). An importer that missed the events would leave the tier at
its start (0: P0 = 0 < Pt) and land at the lower tier's NE, 7 kW off."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from nesc_cosim import api, nash, scenario

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "reference_fmus"))
import build as reference

PREF, PT, BETA, KAPPA = (172.0, 47.0, 66.0), (185.0, 60.0, None), 1.0, (0.15, 0.204, 0.1185)
UD, A, TAU = 350.0, 20.0, 0.25


def _scenario(tmp_path: Path, fmi: int, kind: str, stop: float = 3000.0, u0: bool = False) -> Path:
    """The market on our FMU; [nash] from the formula (the solver's test solves it anew), the
    agents started at 0, or with ``u0`` at the NE (the dithers cross Pt from the start)."""
    ne = _equilibrium(False)
    fmu = reference.cached("TierGenerator", fmi, root=HERE / "event_plant")
    text = f'title = "tiered market, FMI {fmi} {kind}"\n[run]\nstep = 0.01\nstop_time = {stop}\n' \
           '[analysis]\nwindow = 250.0\n[record]\nvariables = ["producer1.tier", "producer2.tier"]\n' \
           f'[fmus.market]\nfmu = "Market"\nbuild = {{ N = 3 }}\nparameters = {{ U_d = {UD} }}\n'
    for i in range(3):
        if PT[i] is None:
            text += f'[fmus.producer{i + 1}]\nfmu = "LagGenerator"\nkind = "{kind}"\n' \
                    f'parameters = {{ Pref = {PREF[i]}, tau = {TAU} }}\n'
        else:
            text += f'[fmus.producer{i + 1}]\nfmu = "{fmu}"\nkind = "{kind}"\n' \
                    f'parameters = {{ Pref = {PREF[i]}, Pt = {PT[i]}, beta = {BETA}, tau = {TAU} }}\n'
    for i in range(3):
        text += f'[agents.producer{i + 1}]\nalgorithm = "nesc"\ndrives = "producer{i + 1}.u"\n' \
                f'measures = "producer{i + 1}.J"\na = {A}\ngamma = 0.02\nepsilon = 0.3333333333333333\n' \
                f'kappa = {KAPPA[i]}\n' + (f"u0 = {float(ne[i])!r}\n" if u0 else '') + \
                f'[[connections]]\nfrom = "producer{i + 1}.P"\nto = "market.u_{i + 1}"\n'
    text += '[agents.regulator]\nalgorithm = "gradient"\nkind = "gradient"\ngamma = 0.02\n' \
            'epsilon = 0.3333333333333333\nmeasures = "market.grad"\n' \
            'drives = ["producer1.lambda", "producer2.lambda", "producer3.lambda", "market.lambda"]\n' + \
            (f"u0 = {float(ne[3])!r}\n" if u0 else '') + "[nash]\n" + \
            "".join(f"{a} = {float(v)!r}\n" for a, v in zip(["producer1", "producer2", "producer3", "regulator"], ne))
    path = tmp_path / f"tier_{fmi}_{kind}.toml"
    path.write_text(text)
    return path


def _best_reply(lam: float, i: int, b: float = 0.0) -> float:
    """Producer i's set-point where the gradient, averaged over a dither of amplitude b at P with
    the weight cos^2 that demodulation gives it, is zero: 2 (u - Pref) - lambda
    + 4 beta <(u + b sin - Pt)+ cos^2> = 0 (b = 0: the plain first-order condition)."""
    if PT[i] is None:
        return PREF[i] + lam / 2.0
    psi = np.linspace(0.0, 2.0 * np.pi, 4096, endpoint=False)
    s, c2 = np.sin(psi), np.cos(psi) ** 2
    def g(u: float) -> float:
        return 2.0 * (u - PREF[i]) - lam + 4.0 * BETA * np.mean(np.maximum(u + b * s - PT[i], 0.0) * c2)

    return brentq(g, -1e3, 1e3)


def _equilibrium(dithered: bool) -> np.ndarray:
    """(u1, u2, u3, lambda) with sum u = U_d: the NE, or the point the dithered ESC settles at
    (the dither reaches P through the lag, attenuated to a / |1 + j 2 pi kappa tau|)."""
    b = [A / abs(1.0 + 2j * np.pi * k * TAU) if dithered else 0.0 for k in KAPPA]
    lam = brentq(lambda l: sum(_best_reply(l, i, b[i]) for i in range(3)) - UD, 0.0, 500.0)
    return np.array([_best_reply(lam, i, b[i]) for i in range(3)] + [lam])


def test_the_ne_formula():
    # above both thresholds: u_i = (Pref + beta Pt + lambda / 2) / (1 + beta), and sum u = U_d
    u = _equilibrium(False)
    lam = (UD - (172.0 + 185.0) / 2 - (47.0 + 60.0) / 2 - 66.0) / (0.25 + 0.25 + 0.5)
    np.testing.assert_allclose(u, [178.5 + lam / 4, 53.5 + lam / 4, 66.0 + lam / 2, lam], rtol=1e-12)
    assert u[0] > PT[0] and u[1] > PT[1]


@pytest.mark.parametrize("fmi,kind", [(2, "cs"), pytest.param(3, "me", marks=pytest.mark.slow)])
def test_the_solver_finds_the_ne_through_the_tier_switch(tmp_path, fmi, kind):
    """From P0 = 0 (the lower tier) each evaluation settles across the state event."""
    sol = nash.solve(scenario.load(_scenario(tmp_path, fmi, kind)))
    np.testing.assert_allclose(sol.u, _equilibrium(False), rtol=1e-9)
    assert sol.monotone


@pytest.mark.parametrize("fmi,kind,integrator", [(2, "me", "rk4"), (3, "cs", None),
                                                  pytest.param(3, "me", "cvode", marks=pytest.mark.slow)])
def test_esc_settles_at_the_dither_averaged_point(tmp_path, fmi, kind, integrator):
    """RK4 finds the events at the ends of its sub-steps, CVODE by root finding, the FMU's own
    co-simulation at the ends of its Euler steps: the same point."""
    sets = [(f"fmus.producer{i}.integrator", integrator) for i in (1, 2, 3)] if integrator else []
    sc = scenario.load(_scenario(tmp_path, fmi, kind), sets)
    c = api.run(sc, engine="compiled")
    # the window's period-averaged u against the quadrature's point: within 5 % of the way by
    # which that point differs from the NE (0.4-1.7: the kink's O(a) bias, which the lower
    # tier's plain quadratic cost would not have)
    mean = np.array([a["mean"] for a in c.summary_data["agents"]])
    target, ne = _equilibrium(True), _equilibrium(False)
    assert np.all(np.abs(mean - target) < 0.05 * np.abs(target - ne)), (mean, target, ne)
    assert np.all(np.abs(target - ne) > 0.3)
    # the tier switches every dither period in the window: the events were found (2 per period)
    t = c.t
    for i in (1, 2):
        tier = c.variables[f"producer{i}.tier"][t > t[-1] - 250.0]
        flips = np.count_nonzero(np.diff(tier))
        assert set(np.unique(tier)) == {0.0, 1.0} and flips >= 1.5 * 250.0 * KAPPA[i - 1], flips


@pytest.mark.parametrize("fmi,kind", [(2, "me"), (3, "cs")])
def test_both_engines_step_through_the_events_alike(tmp_path, fmi, kind):
    sc = scenario.load(_scenario(tmp_path, fmi, kind, stop=30.0, u0=True))
    p, c = (api.run(sc, engine=e) for e in ("plain", "compiled"))
    for a in sc.agent_names:
        assert np.array_equal(p.u[a], c.u[a]) and np.array_equal(p.measured[a], c.measured[a])
    tier = c.variables["producer1.tier"]
    assert np.array_equal(p.variables["producer1.tier"], tier) and np.count_nonzero(np.diff(tier)) >= 4


def test_tune_predicts_where_the_coupled_agents_settle_and_its_advice_converges(tmp_path):
    """tune's bias probe on the kink: the estimate at u* halves far more than a lag's would when the
    dither's amplitude is halved (a kink's bias), so it proposes a smaller a, not a lower kappa;
    and the agents are coupled through the price: the producers' own offsets (0.9 kW each, producer
    1's within its tolerance) move the price by 1.6 (3 % of it, over the tolerance) and producer 3
    by 0.8, whose own is 0: tune's joint solve gives every agent's point within 5 % of the
    quadrature's. With its
    proposals the run converges (it did not: 0.031 of the scale off, against 0.01)."""
    from nesc_cosim import advice

    path = _scenario(tmp_path, 2, "cs")
    sc = scenario.load(path)
    probes = advice.probe(sc)
    target, ne = _equilibrium(True), _equilibrium(False)
    joint = np.array([probes.joint[a] for a in sc.agent_names])
    assert np.all(np.abs(joint - (target - ne)) < 0.05 * np.abs(target - ne)), (joint, target - ne)
    for p in probes[:2]:                              # the tiered producers: an amplitude bias
        assert p.half < 0.2
    adv = advice.with_probes(sc, probes)
    assert "together move the point the run settles at" in adv.text()
    # a scenario without [nash] has its NE solved in tune's child; the advice is the same (its
    # tolerances were 1 % of 1 here, not of u*: a force of 9 N judged against 0.01)
    import dataclasses

    assert advice.with_probes(dataclasses.replace(sc, nash=None), probes).text() == adv.text()
    assert set(adv.proposals) == {"agents.producer1.a", "agents.producer2.a"}, adv.proposals
    before = api.run(sc, engine="compiled")
    after = api.run(scenario.load(path, list(adv.proposals.items())), engine="compiled")
    assert before.verdict == "not converged" and after.verdict == "converged", after.verdict_reason
