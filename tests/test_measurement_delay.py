"""A measurement delay per agent (agents.NAME.delay): the controller is fed the measurement taken
delay seconds before, the first one until then; both engines alike. What it does to extremum
seeking is the classic phase-lag result: the demodulated gradient is scaled by cos(omega D), so a
quarter-period delay stalls the search and a demodulation phase of omega D restores it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nesc_cosim import api, scenario
from conftest import SCENARIOS, run_cli


@pytest.mark.parametrize("engine", ["plain", "compiled"])
def test_the_fed_measurement_is_the_output_delay_seconds_before(engine):
    d = 37                                                     # steps of h = 0.01 s
    res = api.run(scenario.load(SCENARIOS / "quadratic_nesc.toml", [
        ("run.stop_time", 3.0), ("agents.player1.delay", d * 0.01), ("record.every", 1),
        ("record.variables", ["game.J1", "game.J2"]), ("record.path", "")]), engine=engine)
    J1, J2 = res.variables["game.J1"], res.variables["game.J2"]
    m1, m2 = res.measured["player1"], res.measured["player2"]
    assert np.array_equal(m1[d:], J1[:-d]) and np.all(m1[:d] == J1[0])    # y(t - D); y(t0) before t0 + D
    assert np.array_equal(m2, J2)                                           # the other agent's is not delayed
    assert not np.array_equal(m1, J1)


def test_a_delay_off_the_step_grid_is_one_line(tmp_path):
    src = (SCENARIOS / "quadratic_nesc.toml").read_text().replace('path = "runs/quadratic_nesc.rrd"', 'path = ""')
    f = tmp_path / "q.toml"
    f.write_text(src.replace("u0 = -2.0", "u0 = -2.0\ndelay = 0.015"))
    r = run_cli("check", str(f))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "agents.player1.delay" in r.stderr and "not a whole number of communication steps" in r.stderr \
        and "0.02 s" in r.stderr, r.stderr


def _final_error(sets) -> float:
    res = api.run(scenario.load(SCENARIOS / "quadratic_nesc.toml", [("record.path", ""), ("run.stop_time", 400.0)]
                                + sets), engine="compiled")
    return max(abs(res.u["player1"][-1] - 1.0), abs(res.u["player2"][-1] - 0.0))


def test_a_quarter_period_delay_stalls_the_search_and_the_demodulation_phase_restores_it():
    """NESC on the quadratic game, both agents' measurements delayed by a quarter of their own
    dither periods (omega D = pi/2: the averaged gradient estimate is F cos(omega D) = 0, plus what
    the dither's second-order terms leave): after 400 s the actions are still far from u* = (1, 0),
    where without the delay, and with the delay and demod_phase = omega D, they are within 0.05
    (measured: 0.039 free, 2.98 stalled (they start 3 away), 0.038 restored; a half-period delay
    diverges)."""
    k1, k2 = 0.61, 0.83
    quarter = [("agents.player1.delay", round(0.25 / k1, 2)), ("agents.player2.delay", round(0.25 / k2, 2))]
    phase = [("agents.player1.demod_phase", 2 * math.pi * k1 * round(0.25 / k1, 2)),
             ("agents.player2.demod_phase", 2 * math.pi * k2 * round(0.25 / k2, 2))]
    free, stalled, restored = _final_error([]), _final_error(quarter), _final_error(quarter + phase)
    assert free < 0.05 and restored < 0.05, (free, restored)
    assert stalled > 0.5, stalled
