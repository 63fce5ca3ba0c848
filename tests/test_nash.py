"""The full-information NE solver against the analytic equilibria."""

from __future__ import annotations

import numpy as np
import pytest

from nesc_cosim import nash, scenario
from conftest import SCENARIOS


def market_ne(U, Ud):
    lam = 2 * (Ud - sum(U)) / len(U)      # u_i = U_i + lambda / 2, sum u_i = U_d
    return np.r_[np.array(U) + lam / 2, lam]


@pytest.mark.parametrize("name,expected", [
    ("bilinear_nesc.toml", [2.0, -3.0]),
    ("quadratic_nesc.toml", list(np.linalg.solve([[1.0, 1.0], [-1.0, 1.0]], [1.0, -1.0]))),
    ("fixed_demand.toml", list(market_ne([172.0, 47.0, 66.0], 350.0))),
])
def test_solver_finds_the_analytic_nash_equilibrium(name, expected):
    sc = scenario.load(SCENARIOS / name)
    sol = nash.solve(sc)
    np.testing.assert_allclose(sol.u, expected, atol=1e-6, rtol=0)
    assert sol.monotone


def test_solver_on_a_market_of_ten(tmp_path):
    from benchmarks.__main__ import market_raw

    raw = market_raw(10, 1, 100)
    sc = scenario.from_dict(raw, tmp_path / "m10.toml")
    sol = nash.solve(sc)
    U = [50.0 + 5.0 * i for i in range(1, 11)]
    np.testing.assert_allclose(sol.u, market_ne(U, 1000.0), atol=1e-6, rtol=0)
    assert sol.monotone


def test_solver_says_when_the_pseudogradient_is_not_monotone():
    # producer 1 maximises its cost as if it were a payoff: F_1 = -(2 u_1 - 2 U_1 - lambda)
    sc = scenario.load(SCENARIOS / "fixed_demand.toml", [("agents.producer1.kind", "payoff")])
    sol = nash.solve(sc)
    assert not sol.monotone and sol.min_sym_eig < -1
    assert "NOT monotone at the solution" in sol.describe(sc.agent_names)


def test_solver_says_when_the_root_solve_fails(tmp_path):
    # a Gain plant as a cost: J = k u has the constant gradient k, no root
    path = tmp_path / "gain.toml"
    path.write_text('[run]\nstep = 0.01\nstop_time = 1.0\n[fmus.g]\nfmu = "Gain"\nparameters = { k = 2.0 }\n'
                    '[agents.a]\nalgorithm = "nesc"\ndrives = "g.x"\nmeasures = "g.y"\na = 0.1\ngamma = 0.1\n'
                    'kappa = 0.5\n')
    with pytest.raises(nash.NashError, match="did not converge"):
        nash.solve(scenario.load(path))


def test_run_without_a_known_ne_reports_the_solved_one(cli, tmp_path):
    text = (SCENARIOS / "quadratic_nesc.toml").read_text()
    text = text[: text.index("[nash]")]
    (tmp_path / "q.toml").write_text(text)
    r = cli("run", str(tmp_path / "q.toml"), "--stop-time", "1000", "--no-progress", "--out", str(tmp_path / "q.rrd"))
    assert r.returncode == 0, r.stderr
    assert "NE solved from the FMUs: player1 = 1, player2 = " in r.stdout
    assert "NE error" in r.stdout
    r = cli("nash", str(SCENARIOS / "fixed_demand.toml"))
    assert r.returncode == 0 and "regulator = 43.3333" in r.stdout and "differs from the solution by at most" in r.stdout
    # with the progress bar (into a pipe: a line per change, at most every 30 s): the solve is said,
    # and the bar's clock starts with the run; before, a 60 s solve showed "0/20000 sim s
    # [01:00<10:37:57]" redrawn every 0.1 s
    (tmp_path / "md.toml").write_text(STIFF.format(kind="cs"))     # its solve takes a second or two
    r = cli("run", str(tmp_path / "md.toml"), "--stop-time", "100", "--out", str(tmp_path / "md.rrd"))
    assert r.returncode in (0, 3), r.stderr       # (not converged in 100 s: exit 3)
    lines = r.stderr.replace("\r", "\n").split("\n")
    assert sum("solving the NE from the FMUs" in x for x in lines) == 1, r.stderr
    assert sum("sim s [" in x for x in lines) <= 4, r.stderr


@pytest.mark.slow
def test_solver_restarts_where_a_kink_of_the_plant_stalls_it():
    """Generators with first-order lag, started at u = 0: a generator's output cannot go below zero,
    so the Jacobian there is singular and hybr stalls (|F| = 399 before restarts were added); a
    restart from one step of the natural map finds the NE of the market's formula."""
    from pathlib import Path

    from nesc_cosim import problems

    raw = problems.scenario_dict("lag-market", "nesc", {"lag": 0.2})
    raw.pop("nash")
    sc = scenario.from_dict(raw, Path("lag-market.toml"))
    assert all(a.u0 == 0.0 for a in sc.agents)
    sol = nash.solve(sc)
    assert np.allclose(sol.u, problems._market_ne(3), rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("kind", ["cs", pytest.param("me", marks=pytest.mark.slow)])    # (ME: 6 s)
def test_a_dynamic_plant_started_at_its_steady_state_is_solved(tmp_path, kind):
    """A generator with a 2 s lag, started at rest at u0 = P(0) = 0: at u0 it looks static, so the
    solver probes a step in each action to learn that it has dynamics (and takes its differences
    accordingly). Model exchange is stepped by the compiled RK4 (the plain Python one took about a
    minute here and stopped at |F| = 8e-5)."""
    text = (SCENARIOS / "lag_generator_me.toml").read_text().replace("tau = 0.2", "tau = 2.0")
    text = text.replace('kind = "me"', f'kind = "{kind}"').replace("u0 = 1.0", "u0 = 0.0")
    text = text.replace("[nash]\ngen = 4.0", "")
    path = tmp_path / f"rest_{kind}.toml"
    path.write_text(text)
    sc = scenario.load(path)
    sol = nash.solve(sc)
    assert sol.u[0] == pytest.approx(4.0, abs=1e-8) and sol.residual <= 1e-8
    assert 20.0 < sol.settle_time < 100.0


STIFF = """title = "stiff mass-damper"
[run]
step = 0.01
stop_time = 600.0
[fmus.md]
fmu = "MassDamper"
kind = "{kind}"
[agents.force]
algorithm = "nesc"
drives = "md.u"
measures = "md.J"
a = 0.5
gamma = 0.1
epsilon = 0.2
kappa = 0.3
"""


@pytest.mark.parametrize("kind", ["me", "cs"])
def test_a_stiff_ringing_plant_with_tiny_gradients_is_solved(tmp_path, kind):
    """MassDamper (k = 1e4 N/m, 100 rad/s, decaying at 2.5 1/s): its cost moves by 2e-7 per newton
    at u = 0, which an absolute test of |F| took for a solution; the NE is u* = x_ref k / (1 + w k^2)
    = 10 / 1.1. Settling is judged on every output (the position still rings while the cost at
    the optimum barely moves)."""
    path = tmp_path / f"stiff_{kind}.toml"
    path.write_text(STIFF.format(kind=kind))
    sc = scenario.load(path)
    sol = nash.solve(sc)
    assert sol.u[0] == pytest.approx(1e-3 * 1e4 / (1 + 1e-9 * 1e8), rel=1e-8)
    assert sol.residual <= 1e-8 * 2e-7 and 5.0 < sol.settle_time < 60.0


@pytest.mark.parametrize("kind", ["me", "cs"])
def test_the_stiff_plant_started_at_rest_at_its_steady_state_is_solved(tmp_path, kind):
    """The same plant at rest at x = u0 / k (u0 = 5 N): the probe's push shows a velocity of only
    5e-5 m/s, and the ulps of the position, fed back through the spring, keep v at 4e-17 and the
    cost jittering by 3e-16 of itself for ever. Judged against the velocity's declared nominal and
    with a rounding floor, it settles; before, 'did not settle within 600 s at u = [5.005]'."""
    path = tmp_path / f"rest_{kind}.toml"
    path.write_text(STIFF.format(kind=kind).replace('kind = "', 'parameters = { x0 = 5e-4 }\nkind = "')
                    .replace('measures = "md.J"', 'measures = "md.J"\nu0 = 5.0'))
    sc = scenario.load(path)
    assert {p[0]: p[3] for p in sc.fmus[0].parameters}["x0"] == 5e-4 and sc.agents[0].u0 == 5.0
    sol = nash.solve(sc)
    assert sol.u[0] == pytest.approx(1e-3 * 1e4 / (1 + 1e-9 * 1e8), rel=1e-8)
    assert sol.residual <= 1e-8 * 2e-7 and 5.0 < sol.settle_time < 60.0


SLOW_LAG = """title = "a slow lag"
[run]
step = 0.1
stop_time = 20000.0
[fmus.gen]
fmu = "LagGenerator"
kind = "{kind}"
parameters = {{ tau = 200.0, Pref = 100.0 }}
inputs = {{ lambda = 10.0 }}
[agents.gen]
algorithm = "nesc"
drives = "gen.u"
measures = "gen.J"
a = 1.0
gamma = 0.01
epsilon = 0.2
kappa = 0.001
u0 = 50.0
"""


@pytest.mark.parametrize("kind", ["me", "cs"])
def test_a_slow_plant_is_settled_to_the_tolerance_not_to_its_quantised_steps(tmp_path, kind):
    """A lag of 200 s at h = 0.1 s (2000 steps): near the rounding floor its cost's change per step
    is quantised, equal window after window, then one quantum less, which the largest-change
    estimate alone took for a fast decay: settled at u = 50 with 5e-11 of J still to come (7e-11
    at the first fix). Settled, 5000 s more change nothing; the cost is (u - Pref)^2 - lambda u = 2000
    up to where the integrator's state stops (model exchange's RK4 adds dt/tau (u - P) < half an ulp
    of P once u - P < 3e-11: J 1.6e-12 off)."""
    path = tmp_path / f"slow_{kind}.toml"
    path.write_text(SLOW_LAG.format(kind=kind))
    sc = scenario.load(path)
    ev = nash.SteadyStateEvaluator(sc)
    try:
        u = np.array([50.0])
        y = ev.measure(u)[0]
        assert 2000.0 < ev.settle_time < 10000.0
        for _ in range(50000):
            ev._step_all(u)
        later = ev.measure(u)[0]
        assert abs(later - y) <= 1e-13 * 2000.0, (y, later)
        assert abs(y - 2000.0) <= 1e-11 * 2000.0
    finally:
        ev.close()


@pytest.mark.parametrize("kind", ["cs", "me"])
def test_the_settle_loop_in_c_gives_the_python_loops_solution_to_the_bit(tmp_path, kind, monkeypatch):
    """nash.SteadyStateEvaluator steps in C (_slaves.c nesc_settle) where the compiled library is
    built: the same calls and operations in the same order as its Python loop, so the solution, its
    residual, the evaluations, the settling time and the costs there are the same bits (the stiff
    mass-damper: a ringing decay judged window by window; as co-simulation and model exchange)."""
    (tmp_path / "md.toml").write_text(STIFF.format(kind=kind))
    sc = scenario.load(tmp_path / "md.toml")

    def solved():
        sol = nash.solve(sc)
        return (sol.u.tobytes(), sol.residual, sol.evaluations, sol.settle_time,
                nash.costs_at(sc, sol.u).tobytes())

    fast = solved()
    monkeypatch.setattr(nash, "_settle_ctx", lambda ev: None)     # the Python loop
    assert solved() == fast
    assert fast[2] > 10 and fast[3] > 1.0        # a dynamic plant: many evaluations, a real settling time
