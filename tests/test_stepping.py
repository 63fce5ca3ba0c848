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


def test_a_run_stepped_in_pieces_equals_an_unbroken_run():
    path = SCENARIOS / "fixed_demand_noise.toml"      # measurement noise: its stream must not restart
    sets = {"run.stop_time": 120.0, "record.every": 7}
    whole = nesc_cosim.run(path, **sets)
    with nesc_cosim.Simulation(path, **sets) as sim:
        assert sim.time == 0.0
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
