"""The paper's numbers, from the shipped scenarios run through the real FMUs."""

from __future__ import annotations

import numpy as np
import pytest

from nesc_cosim import master, scenario
from nesc_cosim.summary import ne_error
from conftest import SCENARIOS

NE_BILINEAR = np.array([2.0, -3.0])


def run(name: str, sets=None):
    sc = scenario.load(SCENARIOS / name, sets)
    result, trace = master.simulate(sc)
    assert result.status == "ok", result.message
    return sc, result, trace


def test_bilinear_nesc_reaches_the_nash_equilibrium():
    sc, result, trace = run("bilinear_nesc.toml")
    final = result.final["u"][0]
    assert np.linalg.norm(final - NE_BILINEAR) < 0.05


@pytest.mark.parametrize("name", ["bilinear_frihauf.toml", "bilinear_frihauf_filtered.toml"])
def test_bilinear_frihauf_variants_do_not_converge(name):
    sc, result, trace = run(name)
    t = trace.t[: trace.rows]
    u = trace.column("u")[:, 0, :]
    last = t >= sc.stop_time - 500.0
    assert last.sum() > 1000  # every 0.3 s over the last 500 s
    dist = np.linalg.norm(u[last] - NE_BILINEAR, axis=1)
    assert dist.min() > 0.5


def test_bilinear_nesc_with_the_printed_epsilon_does_not_converge():
    """Our finding: with epsilon = 1 as printed, NESC stays far from the NE."""
    sc, result, trace = run("bilinear_nesc.toml", [("agents.player1.epsilon", 1.0), ("agents.player2.epsilon", 1.0)])
    u = trace.column("u")[:, 0, :]
    t = trace.t[: trace.rows]
    assert np.linalg.norm(u[t >= 2500.0] - NE_BILINEAR, axis=1).min() > 1.0


def test_fixed_demand_window_means_match_the_nash_equilibrium():
    sc, result, trace = run("fixed_demand.toml")
    U, Ud, N = np.array([172.0, 47.0, 66.0]), 350.0, 3
    lam = 2 * (Ud - U.sum()) / N          # from u_i = U_i + lambda / 2 and sum u_i = U_d
    ne = np.r_[U + lam / 2, lam]
    assert lam == pytest.approx(130 / 3)
    assert ne[:3] == pytest.approx([193.667, 68.667, 87.667], abs=1e-3)
    t = trace.t[: trace.rows]
    u = trace.column("u")[:, 0, :]
    window = t >= sc.stop_time - 250.0
    mean = u[window].mean(axis=0)
    assert np.all(np.abs(mean - ne) <= 1e-3 * np.abs(ne)), (mean, ne)


@pytest.mark.parametrize("name", ["quadratic_nesc.toml", "quadratic_frihauf.toml"])
def test_quadratic_control_case_converges_for_both(name):
    sc, result, trace = run(name)
    # NE of J_i = 0.5 q_i u_i^2 + u_i (c_i + b_ij u_j): solve [[q1, b12], [b21, q2]] u = -c
    ne = np.linalg.solve([[1.0, 1.0], [-1.0, 1.0]], [1.0, -1.0])
    assert ne == pytest.approx([1.0, 0.0])
    assert np.linalg.norm(result.final["u"][0] - ne) < 0.01
    assert ne_error(sc, result.final["u"][0]) < 0.01


def test_fixed_demand_with_ten_producers():
    """N = 10 from the same FMUs (the Market built for N = 10), only the scenario differs."""
    sc, result, trace = run("fixed_demand_n10.toml")
    U = np.array([172.0, 47.0, 66.0, 120.0, 95.0, 30.0, 150.0, 80.0, 60.0, 110.0])
    lam = 2 * (1100.0 - U.sum()) / 10
    ne = np.r_[U + lam / 2, lam]
    t = trace.t[: trace.rows]
    mean = trace.column("u")[t >= sc.stop_time - 250.0, 0, :].mean(axis=0)
    assert np.all(np.abs(mean - ne) <= 1e-3 * np.abs(ne)), (mean, ne)
