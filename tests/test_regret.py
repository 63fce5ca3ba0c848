"""Each agent's regret over a run (metrics: the cost integral, every step, noise-free, against the
cost at the NE from the plant settled there): checked against the costs' formulas evaluated on the
applied actions, on a static game, a dynamic plant (the same NE cost once it settles), a payoff and
a full-information agent, whose cost the bench names for it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nesc_cosim import api, master, nash, problems, scenario
from conftest import SCENARIOS, run_cli


def _quadratic_costs(u1, u2):
    """QuadraticGame as the scenario sets it: J1 = u1^2/2 + u1 (u2 - 1), J2 = u2^2/2 + u2 (1 - u1)."""
    return 0.5 * u1 ** 2 + u1 * (-1.0 + u2), 0.5 * u2 ** 2 + u2 * (1.0 - u1)


@pytest.mark.parametrize("engine", ["plain", "compiled"])
def test_the_regret_is_the_integral_of_the_cost_over_its_ne_value(engine):
    T = 20.0
    sc = scenario.load(SCENARIOS / "quadratic_nesc.toml", [("run.stop_time", T), ("record.every", 1),
                                                            ("record.path", ""), ("noise.sigma", 0.3)])
    res = api.run(sc, engine=engine)
    a1, a2 = res.applied["player1"][:-1], res.applied["player2"][:-1]   # the action held over each step
    J1, J2 = _quadratic_costs(a1, a2)
    star = _quadratic_costs(1.0, 0.0)                                  # u* = (1, 0): (-0.5, 0)
    expect = [0.01 * J1.sum() - T * star[0], 0.01 * J2.sum() - T * star[1]]
    got = [a.regret for a in res.summary.agents]
    np.testing.assert_allclose(got, expect, rtol=1e-9)    # the noise on the measurement is not counted
    assert got[0] > 0 and got[1] > 0                       # started 3 away, both pay for the search
    assert res.summary.as_dict()["agents"][0]["regret"] == pytest.approx(expect[0], rel=1e-9)


def test_both_engines_sum_the_same_costs():
    sc = scenario.load(SCENARIOS / "fixed_demand.toml", [("run.stop_time", 50.0), ("noise.sigma", 200.0)])
    (rp, _), (rc, _) = master.simulate(sc, engine="plain"), master.simulate(sc, engine="compiled")
    assert np.array_equal(rp.metrics["cost_integral"], rc.metrics["cost_integral"], equal_nan=True)
    assert np.array_equal(rp.metrics["regret"], rc.metrics["regret"], equal_nan=True)
    # the producers measure costs; the regulator a gradient (no cost, no regret)
    assert np.isfinite(rp.metrics["regret"][0, :3]).all() and math.isnan(rp.metrics["regret"][0, 3])


def test_a_dynamic_plant_settles_to_its_ne_cost():
    """The market with first-order generators (tau = 2 s, P' = (u - P) / tau): at the NE, once P has
    settled to u*, each producer's cost is its formula's, (P - Pref)^2 - lambda P; the static
    producers' is u (u - 2U) - lambda u (the same up to the constant U^2, which no regret sees)."""
    raw = problems.scenario_dict("lag-market", "nesc", {"lag": 2.0})
    sc = scenario.from_dict(raw, Path("scenarios/bench.toml"))
    u, lam = np.array(sc.nash[:3]), sc.nash[3]
    pref = np.array([raw["fmus"][f"producer{i + 1}"]["parameters"]["Pref"] for i in range(3)])
    np.testing.assert_allclose(nash.costs_at(sc, sc.nash)[:3], (u - pref) ** 2 - lam * u, rtol=1e-9)
    raw = problems.scenario_dict("market", "nesc", {})
    sc = scenario.from_dict(raw, Path("scenarios/bench.toml"))
    costs = nash.costs_at(sc, sc.nash)
    np.testing.assert_allclose(costs[:3], u * (u - 2 * pref) - lam * u, rtol=1e-12)
    assert math.isnan(costs[3])        # the regulator has no cost


def test_a_payoff_agent_and_a_full_information_agent_have_regrets():
    for algorithm in ("nesc", "pseudogradient"):
        raw = problems.scenario_dict("cournot", algorithm, {})
        raw["run"]["stop_time"] = 30.0
        sc = scenario.from_dict(raw, Path("scenarios/bench.toml"))
        a = sc.agents[0]
        assert a.cost is not None and a.cost.name == "profit_1" and a.cost_sign == -1.0   # a payoff
        r, _ = master.simulate(sc)
        star = nash.costs_at(sc, sc.nash)
        # P_i(u*) T - integral of P_i: what the firm gave up by searching
        np.testing.assert_allclose(r.metrics["regret"][0], star * 30.0 - r.metrics["cost_integral"][0], rtol=1e-12)
        assert np.all(np.isfinite(r.metrics["regret"][0]))


def test_run_prints_the_regret_and_a_cost_field_is_checked(tmp_path):
    r = run_cli("run", str(SCENARIOS / "quadratic_nesc.toml"), "--set", "run.stop_time=50", "--no-progress",
                "--out", str(tmp_path / "q.rrd"))
    assert r.returncode in (0, 1), r.stderr
    assert "regret" in r.stdout and "regret: the integral of each agent's cost" in r.stdout
    src = (SCENARIOS / "quadratic_nesc.toml").read_text()
    f = tmp_path / "bad.toml"
    f.write_text(src.replace('measures = "game.J1"', 'measures = "game.J1"\ncost = "game.J1"\npayoff = "game.J2"'))
    r = run_cli("check", str(f))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "agents.player1.payoff" in r.stderr and "not both" in r.stderr, r.stderr
    f.write_text(src.replace('measures = "game.J1"', 'measures = "game.J1"\ncost = "game.J9"'))
    r = run_cli("check", str(f))
    assert r.returncode == 2 and "agents.player1.cost" in r.stderr and "J9" in r.stderr, r.stderr
