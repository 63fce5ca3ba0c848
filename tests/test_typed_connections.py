"""Integer and Boolean variables in connections and in the recording, on FMUs written by others
(the Modelica Reference-FMUs Stair and Feedthrough, built from their source), FMI 2 and 3, both
engines alike; a connection across kinds is refused by name."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from nesc_cosim import master, recording, scenario
from conftest import run_cli

sys.path.insert(0, str(Path(__file__).resolve().parent / "reference_fmus"))
import build as reference  # noqa: E402 - the vendored Reference-FMUs' build

TEXT = """
title = "typed connections"
[run]
step = 0.1
stop_time = {stop}
[record]
every = 1
variables = ["ft.Int32_output", "ft.Boolean_output", "stair.counter", "src.Boolean_output"]
[fmus.stair]
fmu = "{stair}"
kind = "{kind}"
[fmus.src]
fmu = "{ft}"
inputs = {{ Boolean_input = true }}
[fmus.ft]
fmu = "{ft}"
[fmus.game]
fmu = "QuadraticGame"
parameters = {{ q1 = 1.0, q2 = 1.0, c1 = -1.0, c2 = 1.0, b12 = 0.0, b21 = 0.0 }}
[[connections]]
from = "stair.counter"
to = "ft.Int32_input"
[[connections]]
from = "src.Boolean_output"
to = "ft.Boolean_input"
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


@pytest.fixture(scope="module")
def fmus():
    return {fmi: (reference.cached("Stair", fmi), reference.cached("Feedthrough", fmi)) for fmi in (2, 3)}


@pytest.mark.parametrize("fmi,kind", [(2, "cs"), (3, "cs"), (2, "me"), (3, "me")])
def test_integer_and_boolean_connections_carry_their_values(tmp_path, fmus, fmi, kind):
    """Stair's Integer counter (it counts the seconds) feeds Feedthrough's Int32 input, and a
    Boolean held true passes from one Feedthrough to another: the recorded Int32_output is the
    counter of the same step (its output feeds through, the ordered scheme steps Stair first),
    the Boolean arrives as 1, and both engines record the same numbers. FMI 2 numbers value
    references per type (Feedthrough's Int32_input shares none here, but Stair's Real time and
    Integer counter are 0 and 1): the Integer ones travel under synthetic references."""
    stair, ft = fmus[fmi]
    path = tmp_path / "typed.toml"
    path.write_text(TEXT.format(stop=3.5, stair=stair, ft=ft, kind=kind))
    sc = scenario.load(path)
    assert [f.typed for f in sc.fmus if f.name == "ft"][0]         # Integer/Boolean exchanged there
    traces = {}
    for engine in ("plain", "compiled"):
        r, tr = master.simulate(sc, engine=engine)
        assert r.status == "ok", r.message
        traces[engine] = tr
    tp, tc = traces["plain"], traces["compiled"]
    assert np.array_equal(tp.vars[: tp.rows], tc.vars[: tc.rows])
    names = [str(v) for v in sc.record.variables]
    V = tc.vars[: tc.rows, 0]
    counter, through = V[:, names.index("stair.counter")], V[:, names.index("ft.Int32_output")]
    assert np.array_equal(through[1:], counter[1:])
    assert counter[-1] == 4.0 and set(np.unique(counter)) == {1.0, 2.0, 3.0, 4.0}
    assert np.all(V[1:, names.index("ft.Boolean_output")] == 1.0)


def test_typed_values_reach_the_recording_file(tmp_path, fmus):
    stair, ft = fmus[2]
    path = tmp_path / "typed.toml"
    path.write_text(TEXT.format(stop=2.5, stair=stair, ft=ft, kind="cs"))
    out = tmp_path / "typed.rrd"
    r = run_cli("run", str(path), "--no-progress", "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    rec = recording.read(out)
    key = next(k for k in rec if k.endswith("Int32_output"))
    t, v = rec[key]
    assert v[-1] == 3.0 and np.all(np.diff(v) >= 0) and np.all(v == np.round(v))


def test_a_connection_across_kinds_is_refused(tmp_path, fmus):
    stair, ft = fmus[3]
    path = tmp_path / "bad.toml"
    path.write_text(TEXT.format(stop=1.0, stair=stair, ft=ft, kind="cs").replace(
        'to = "ft.Boolean_input"', 'to = "ft.Float64_continuous_input"'))
    with pytest.raises(scenario.ScenarioError) as e:
        scenario.load(path)
    assert "connections[1].to" in str(e.value) and "connects src.Boolean_output (Boolean) to " \
        "ft.Float64_continuous_input (Float64)" in str(e.value)
    path.write_text(TEXT.format(stop=1.0, stair=stair, ft=ft, kind="cs").replace(
        'to = "ft.Boolean_input"', 'to = "ft.String_input"'))
    with pytest.raises(scenario.ScenarioError) as e:
        scenario.load(path)
    assert "is of type String; Real, Integer and Boolean variables" in str(e.value)
