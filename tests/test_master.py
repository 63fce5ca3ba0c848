"""The master and the controllers: ensembles, discretisation, ordering, and
the alignment of each measurement with the dither that produced it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nesc_cosim import controllers, master, scenario
from nesc_cosim.scenario import Agent
from conftest import SCENARIOS


def test_ensemble_members_equal_separate_runs():
    """K = 8 members with their own seeds and parameters, against 8 runs of K = 1."""
    base = [("run.stop_time", 60.0), ("noise.sigma", 100.0)]
    members = [scenario.load(SCENARIOS / "fixed_demand.toml",
                             base + [("run.seed", 100 + k), ("agents.producer1.gamma", 0.02 + 0.001 * k),
                                     ("fmus.producer2.parameters.U", 47.0 + k)])
               for k in range(8)]
    res_k, tr_k = master.simulate(members)
    assert res_k.status == "ok"
    for k, m in enumerate(members):
        res_1, tr_1 = master.simulate(m)
        assert tr_1.rows == tr_k.rows
        np.testing.assert_allclose(tr_k.data[: tr_k.rows, k], tr_1.data[: tr_1.rows, 0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(res_k.final["u"][k], res_1.final["u"][0], rtol=1e-12, atol=1e-12)
    # the members really differ (seeds, parameters)
    assert not np.allclose(tr_k.data[: tr_k.rows, 0], tr_k.data[: tr_k.rows, 1])


def test_every_row_holds_the_values_at_its_own_time():
    """Row k (t_k = k h) holds the state and the applied action at t_k, and the measurement the
    FMU output as it is at t_k: read at the end of the step from t_{k-1}, i.e. the cost of the
    action applied over that step. The first row holds the outputs after initialisation (u = 0
    applied with the dither at its peak: here J is set from the start values), the last row the
    state at the stop time and what it applies there; no row is NaN."""
    sc = scenario.load(SCENARIOS / "bilinear_nesc.toml", [("run.stop_time", 20.0), ("record.every", 1)])
    result, trace = master.simulate(sc)
    applied = trace.column("applied")[:, 0, :]
    measured = trace.column("measured")[:, 0, :]
    t = trace.t[: trace.rows]
    u = trace.column("u")[:, 0, :]
    assert trace.rows == sc.n_steps + 1 and not np.isnan(trace.data[: trace.rows]).any()
    np.testing.assert_array_equal(t, sc.start_time + np.arange(sc.n_steps + 1) * sc.step)
    np.testing.assert_allclose(applied[:, 0], u[:, 0] + 0.1 * np.cos(2 * np.pi * 0.61 * t), rtol=0, atol=1e-12)
    j1 = (applied[:, 0] - 2.0) * (applied[:, 1] + 3.0)
    np.testing.assert_allclose(measured[1:, 0], j1[:-1], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(measured[1:, 1], -j1[:-1], rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(u[-1], result.final["u"][0])


def _agent(algorithm: str, gamma=0.3, epsilon=0.4) -> Agent:
    return Agent(name="a", algorithm=algorithm, kind="gradient" if algorithm == "gradient" else "cost", drives=(),
                 measures=None, a=0.1, gamma=gamma, epsilon=epsilon, kappa=1.0, gain=1.0, u0=0.0, z0=0.0, xi0=0.0,
                 noise_sigma=0.0)


@pytest.mark.parametrize("algorithm", ["nesc", "frihauf", "frihauf-filtered", "gradient"])
def test_exact_discretisation_matches_the_ode_under_a_held_input(algorithm):
    agent = _agent(algorithm)
    A, b = controllers.continuous(agent)
    h, F = 0.7, 2.5
    x0 = np.array([0.3, -1.2, 0.8])
    sol = solve_ivp(lambda t, x: A @ x + b * F, (0, h), x0, rtol=1e-12, atol=1e-14, method="DOP853")
    T = controllers.transition(agent, h, "exact")
    np.testing.assert_allclose(T[:, :3] @ x0 + T[:, 3] * F, sol.y[:, -1], rtol=1e-10, atol=1e-12)
    T4 = controllers.transition(agent, h, "rk4")
    np.testing.assert_allclose(T4[:, :3] @ x0 + T4[:, 3] * F, sol.y[:, -1], rtol=1e-4, atol=1e-4)


def test_nesc_matrices_follow_the_paper():
    g, e = 0.3, 0.4
    A, b = controllers.continuous(_agent("nesc", g, e))
    z, u, xi, F = 0.5, -0.2, 1.1, 0.7
    dz, du, dxi = A @ [z, u, xi] + b * F
    assert dz == pytest.approx(g * e * (-z + u))
    assert du == pytest.approx(g * e * (-u + z - xi))
    assert dxi == pytest.approx(g * (-xi + F))


def test_rk4_option_cross_checks_the_exact_run():
    exact = scenario.load(SCENARIOS / "fixed_demand.toml", [("run.stop_time", 200.0)])
    rk4 = scenario.load(SCENARIOS / "fixed_demand.toml", [("run.stop_time", 200.0), ("run.integrator", "rk4")])
    (r1, _t1), (r2, _t2) = master.simulate(exact), master.simulate(rk4)
    np.testing.assert_allclose(r1.final["u"], r2.final["u"], rtol=1e-7)
    assert not np.array_equal(r1.final["u"], r2.final["u"])


def _relay(tmp_path, scheme: str):
    """The bilinear game with player 1's action passed through a Gain FMU (k = 1)."""
    text = (SCENARIOS / "bilinear_nesc.toml").read_text()
    text = text.replace('drives = "game.u1"', 'drives = "relay.x"')
    text = text.replace("[fmus.game]", '[fmus.relay]\nfmu = "Gain"\nparameters = { k = 1.0 }\n\n[fmus.game]')
    text += '\n[[connections]]\nfrom = "relay.y"\nto = "game.u1"\n'
    text = text.replace('stop_time = 4000.0', f'stop_time = 100.0\nscheme = "{scheme}"')
    path = tmp_path / f"relay_{scheme}.toml"
    path.write_text(text)
    return scenario.load(path)


def test_gauss_seidel_passes_outputs_on_within_the_step(tmp_path):
    direct = scenario.load(SCENARIOS / "bilinear_nesc.toml", [("run.stop_time", 100.0)])
    r0, t0 = master.simulate(direct)
    rgs, tgs = master.simulate(_relay(tmp_path, "gauss-seidel"))
    rj, tj = master.simulate(_relay(tmp_path, "jacobi"))
    np.testing.assert_allclose(rgs.final["u"], r0.final["u"], rtol=1e-12, atol=1e-12)
    # Jacobi: the relay's output reaches the game one step late, so the run differs, a little
    assert not np.allclose(rj.final["u"], r0.final["u"], rtol=1e-9, atol=0)
    np.testing.assert_allclose(rj.final["u"], r0.final["u"], atol=0.05)


def test_controller_exponential_agrees_with_scipy():
    """controllers.expm4 (numpy, no BLAS) against scipy.linalg.expm on every shipped agent's
    [[A, b], [0, 0]] h, and on random matrices of norms from 1e-6 to 30."""
    from scipy.linalg import expm

    from nesc_cosim import controllers

    for f in sorted(SCENARIOS.glob("*.toml")):
        sc = scenario.load(f)
        for a in sc.agents:
            A, b = controllers.continuous(a)
            M = np.zeros((4, 4))
            M[:3, :3], M[:3, 3] = A, b
            np.testing.assert_allclose(controllers.transition(a, sc.step), expm(M * sc.step)[:3], rtol=1e-14,
                                       atol=1e-17)
    rng = np.random.default_rng(0)
    for scale in (1e-6, 1e-3, 0.1, 1.0, 30.0):
        M = rng.standard_normal((20, 4, 4)) * scale
        R = np.array([expm(m) for m in M])
        assert np.abs(controllers.expm4(M) - R).max() <= 1e-11 * np.abs(R).max()
    # the batch of an ensemble equals each agent's own
    members = [scenario.load(SCENARIOS / "fixed_demand.toml", [("agents.producer1.gamma", 0.01 * (k + 1))])
               for k in range(3)]
    T = controllers.transitions(members, 0.01)
    for k, m in enumerate(members):
        for i, a in enumerate(m.agents):
            assert np.array_equal(T[k, i], controllers.transition(a, 0.01))
