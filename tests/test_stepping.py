"""nesc_cosim.Simulation: a co-simulation stepped from Python (OMSimulator's stepUntil, get and
set mid-run). A run stepped in pieces equals an unbroken run to the bit, noise included; get
reads what the next row records; set reaches a real FMU written by others (the Reference-FMUs'
Feedthrough); what cannot be set is refused by name."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import nesc_cosim
from conftest import SCENARIOS

sys.path.insert(0, str(Path(__file__).resolve().parent / "reference_fmus"))
import build as reference  # noqa: E402 - the vendored Reference-FMUs' build


@pytest.mark.parametrize("engine", ["plain", "compiled"])
def test_a_run_stepped_in_pieces_equals_an_unbroken_run(engine):
    path = SCENARIOS / "fixed_demand_noise.toml"      # measurement noise: its stream must not restart
    sets = {"run.stop_time": 120.0, "record.every": 7}
    whole = nesc_cosim.run(path, **sets)
    with nesc_cosim.Simulation(path, engine=engine, **sets) as sim:
        assert sim.time == 0.0 and sim.engine == engine
        assert sim.step_until(40.0) == pytest.approx(40.0)
        sim.step(37)
        assert sim.time == pytest.approx(40.37)
        sim.step_until(100.123)
        assert sim.time == pytest.approx(100.13)
        res = sim.finish()
        assert sim.done and sim.time == pytest.approx(120.0)
    assert res.status == whole.status == "ok"
    assert np.array_equal(res.t, whole.t)
    for a in whole.agents:
        for f in ("u", "z", "xi", "applied", "measured"):
            assert np.array_equal(getattr(res, f)[a], getattr(whole, f)[a]), (f, a)
    assert res.summary_data["verdict"] == whole.summary_data["verdict"]


def test_get_and_agent_read_what_the_next_row_records():
    with nesc_cosim.Simulation(SCENARIOS / "fixed_demand.toml", **{"run.stop_time": 20.0,
                                                                    "record.every": 1}) as sim:
        sim.step_until(12.0)
        J, state = sim.get("producer1.J"), sim.agent("producer1")
        sim.step()
        rows = sim.rows()
        assert rows["time"][-1] == pytest.approx(12.0)
        assert rows["measured.producer1"][-1] == J          # the cost the FMU gave at t = 12 s
        assert rows["u.producer1"][-1] == state["u"] and rows["xi.producer1"][-1] == state["xi"]
        assert sim.get("market.grad") == pytest.approx(sum(sim.get(f"producer{i}.u") for i in (1, 2, 3)) - 350.0)


GAME = """
title = "a bystander to set"
[run]
step = 0.1
stop_time = 5.0
[fmus.ft]
fmu = "{ft}"
[fmus.game]
fmu = "QuadraticGame"
[agents.p1]
algorithm = "nesc"
drives = "game.u1"
measures = "game.J1"
a = 0.1
gamma = 0.1
epsilon = 0.2
kappa = 0.61
[agents.p2]
algorithm = "nesc"
drives = "game.u2"
measures = "game.J2"
a = 0.1
gamma = 0.1
epsilon = 0.2
kappa = 0.83
"""


@pytest.mark.parametrize("fmi", [2, 3])
def test_set_reaches_the_fmu_and_refusals_name_the_reason(tmp_path, fmi):
    ft = reference.cached("Feedthrough", fmi)
    path = tmp_path / "game.toml"
    path.write_text(GAME.format(ft=ft))
    with nesc_cosim.Simulation(path) as sim:
        sim.step_until(1.0)
        sim.set("ft.Float64_continuous_input", 2.5)
        sim.step()
        assert sim.get("ft.Float64_continuous_output") == 2.5
        with pytest.raises(nesc_cosim.SimulationError, match="driven by the scenario"):
            sim.set("game.u1", 1.0)
        with pytest.raises(nesc_cosim.SimulationError, match="only inputs and tunable parameters"):
            sim.set("game.q1", 1.0)
        with pytest.raises(nesc_cosim.SimulationError, match="did you mean 'Float64_continuous_input'"):
            sim.get("ft.Float64_continuos_input")
        with pytest.raises(nesc_cosim.SimulationError, match="no agent 'p3'"):
            sim.agent("p3")
        res = sim.finish()
        assert res.status == "ok" and res.t[-1] == pytest.approx(5.0)
        # the verdict says what it is against: the NE of the plant as it started, not as it was set
        assert ("judged against the NE at the start: ft.Float64_continuous_input was set to 2.5 at t = 1 s"
                in res.verdict_reason), res.verdict_reason
        with pytest.raises(nesc_cosim.SimulationError, match="the run has ended"):
            sim.step()


def test_modules_are_attributes_and_optional_libraries_say_how_to_get_them():
    assert nesc_cosim.sweep.spec_from is not None and nesc_cosim.bench.load is not None
    with pytest.raises(AttributeError):
        nesc_cosim.nosuch
    import importlib.util

    for table in (nesc_cosim.MembersTable({"x": np.zeros(2)}), nesc_cosim.RunResult(t=np.zeros(2), agents=[])):
        for lib in ("pandas", "polars"):
            if importlib.util.find_spec(lib) is None:      # the test extras have neither
                hint = rf"to_{lib}\(\) needs {lib}.*pip install {lib} \(or nesc-cosim\[{lib}\]\)"
                with pytest.raises(ImportError, match=hint):
                    getattr(table, f"to_{lib}")()
            else:
                assert len(getattr(table, f"to_{lib}")()) == 2
        assert table.to_arrow().num_rows == 2


def _same_rows(a, b, rows=slice(None)):
    return all(np.array_equal(getattr(a, f)[x][rows], getattr(b, f)[x][rows])
               for x in b.agents for f in ("u", "z", "xi", "applied", "measured"))


@pytest.mark.parametrize("engine", ["plain", "compiled"])
def test_a_controller_parameter_set_before_the_first_step_is_a_run_with_it(engine):
    """session().set('agents.NAME.gamma'): the controllers' constants recomputed in place. Set
    before the first step, the run is that of the scenario with the new values, to the bit (the
    dither amplitude too: its state copy and its demodulation gain), noise included."""
    path = SCENARIOS / "fixed_demand_noise.toml"
    sets = {"run.stop_time": 60.0, "record.every": 5}
    changed = nesc_cosim.run(path, **sets, **{"agents.producer1.gamma": 0.004, "agents.producer2.a": 3.0,
                                              "agents.regulator.epsilon": 0.5})
    with nesc_cosim.session(path, engine=engine, **sets) as s:
        s.set("agents.producer1.gamma", 0.004)
        s.set("agents.producer2.a", 3.0)
        s.set("agents.regulator.epsilon", 0.5)
        assert s.get("agents.producer2.a") == 3.0 and s.scenario.agents[1].a == 3.0
        res = s.finish()
    assert _same_rows(res, changed)
    assert "agents.producer1.gamma was set to 0.004 at t = 0 s and 2 more while it ran" in res.verdict_reason


def test_a_controller_parameter_set_mid_run_changes_the_run_from_then_on():
    path = SCENARIOS / "fixed_demand.toml"
    sets = {"run.stop_time": 400.0, "record.every": 100}
    whole = nesc_cosim.run(path, **sets)
    with nesc_cosim.session(path, **sets) as s:
        s.step_until(200.0)
        before = s.get("agents.producer1.gamma")
        s.set("agents.producer1.gamma", 2 * before)
        assert s.get("agents.producer1.gamma") == 2 * before
        assert s.get("agents.producer1.u") == s.agent("producer1")["u"]
        with pytest.raises(nesc_cosim.SimulationError, match="averaging periods"):
            s.set("agents.producer1.kappa", 0.5)
        with pytest.raises(nesc_cosim.SimulationError, match="did you mean 'gamma'"):
            s.set("agents.producer1.gama", 1.0)
        with pytest.raises(nesc_cosim.SimulationError, match="no agent 'producer4'.*did you mean 'producer3'"):
            s.set("agents.producer4.gamma", 1.0)
        with pytest.raises(nesc_cosim.SimulationError, match="agents.producer1.a: must be positive"):
            s.set("agents.producer1.a", -1.0)
        with pytest.raises(nesc_cosim.SimulationError, match="changes which parts of the controllers run"):
            s.set("agents.producer1.washout", 0.01)
        res = s.finish()
    k = int(np.searchsorted(res.t, 200.0))           # the row at 200 s holds the state before the change
    assert _same_rows(res, whole, slice(0, k + 1))
    assert not np.array_equal(res.u["producer1"][k + 1:], whole.u["producer1"][k + 1:])
    assert "agents.producer1.gamma was set to" in res.verdict_reason


@pytest.mark.parametrize("engine", ["plain", "compiled"])
def test_the_step_after_a_set_is_the_papers_law_with_the_new_gain(engine):
    """One communication step after gamma and epsilon were set: NESC's law (the paper's "single agent dynamics": z' =
    g e (u - z), u' = g e (z - u - xi), xi' = g (F - xi), F held over the step) with the new values,
    integrated here by scipy's expm, from the state before the step."""
    from scipy.linalg import expm

    path = SCENARIOS / "fixed_demand.toml"
    with nesc_cosim.session(path, engine=engine, **{"run.stop_time": 100.0}) as s:
        s.step_until(50.0)
        g, e = 2.5 * s.get("agents.producer2.gamma"), 0.5 * s.get("agents.producer2.epsilon")
        s.set("agents.producer2.gamma", g)
        s.set("agents.producer2.epsilon", e)
        x0 = s.agent("producer2")
        s.step()
        x1 = s.agent("producer2")
        h = s.scenario.step
    M = np.zeros((4, 4))
    M[:3, :3] = [[-g * e, g * e, 0.0], [g * e, -g * e, -g * e], [0.0, 0.0, -g]]
    M[2, 3] = g
    want = expm(M * h)[:3] @ np.array([x0["z"], x0["u"], x0["xi"], x1["F"]])
    assert np.allclose([x1["z"], x1["u"], x1["xi"]], want, rtol=1e-12, atol=1e-12 * abs(want).max())
    g0 = g / 2.5                                      # the old law would not give it
    M[:3, :3] = [[-g0 * 2 * e, g0 * 2 * e, 0.0], [g0 * 2 * e, -g0 * 2 * e, -g0 * 2 * e], [0.0, 0.0, -g0]]
    M[2, 3] = g0
    old = expm(M * h)[:3] @ np.array([x0["z"], x0["u"], x0["xi"], x1["F"]])
    assert not np.allclose([x1["z"], x1["u"], x1["xi"]], old, rtol=1e-9)
