"""Model exchange integrated by SUNDIALS' CVODE (the build fmpy ships), on plants written by
others: the Modelica Reference-FMUs built from their source (a bouncing ball with state
events, the stiff Van der Pol oscillator, a stair of time events), and the project's stiff
mass-damper in the loop of NESC."""

from __future__ import annotations

import ctypes
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from nesc_cosim import master, nash, plant, scenario, summary

sys.path.insert(0, str(Path(__file__).resolve().parent / "reference_fmus"))
import build as reference  # noqa: E402 - the vendored Reference-FMUs' build

G = 9.81


@pytest.fixture(scope="session")
def ref():
    return reference.cached


def _vr(fmu: Path) -> dict[str, int]:
    return {v.name: v.valueReference for v in read_model_description(str(fmu)).modelVariables}


def _bounce_times(t, h, v) -> np.ndarray:
    """Each bounce's time, from the first sample after it: between bounces h = v tau + g tau^2 / 2
    with tau the time since the bounce (free fall), solved for tau."""
    up = np.nonzero((np.diff(v) > 1e-9) & (v[1:] != 0.0))[0] + 1
    return np.array([t[i] - (-v[i] + np.sqrt(v[i] ** 2 + 2 * G * h[i])) / G for i in up])


def _run(fmu: Path, outputs: list[str], h: float, n: int, **kw) -> tuple[np.ndarray, plant.Slave]:
    vr = _vr(fmu)
    s = plant.open_slave(fmu, f"{fmu.stem}-cv", kind="me", integrator="cvode", **kw)
    s.initialize(0.0, None, [])
    rows = []
    for k in range(n):
        s.step(k * h, h)
        rows.append([(k + 1) * h] + s.get([vr[o] for o in outputs]))
    return np.array(rows), s


@pytest.mark.parametrize("fmi", [2, 3])
def test_bounce_times_match_fmpys_cvode_run(ref, fmi):
    """BouncingBall as model exchange: its state events located by CVODE's root finding, handled
    by the FMU's event iteration. Over its 10 bounces the bounce times are within 1e-6 s of
    fmpy's own CVode run at the same tolerance (and of the analytic ones: RK4 was 21 ms off)."""
    fmu = ref("BouncingBall", fmi)
    rows, s = _run(fmu, ["h", "v"], 0.01, 300, tolerance=1e-8)
    events = int(s.st.events)
    s.free()
    ours = _bounce_times(rows[:, 0], rows[:, 1], rows[:, 2])
    res = simulate_fmu(str(fmu), fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-8,
                       output_interval=0.01, stop_time=3.0, output=["h", "v"])
    theirs = _bounce_times(res["time"], res["h"], res["v"])
    assert len(ours) == len(theirs) == 10 and events >= 10
    assert np.abs(ours - theirs).max() < 1e-6
    v1, e = np.sqrt(2 * G), 0.7
    analytic = np.sqrt(2 / G) + np.concatenate([[0.0], np.cumsum(2 * v1 * e ** np.arange(1, 10) / G)])
    assert np.abs(ours - analytic).max() < 1e-6


@pytest.mark.parametrize("fmi", [2, 3])
def test_time_events_are_hit_exactly(ref, fmi):
    """Stair counts the seconds by time events, its update testing that the time is the event's
    (isClose): at a communication step of 0.3 s CVODE stops at each whole second, so the counter
    is k + 1 on [k, k + 1); a step that ended past the event would not count it."""
    fmu = ref("Stair", fmi)
    s = plant.open_slave(fmu, f"stair{fmi}", kind="me", integrator="cvode")
    s.initialize(0.0, None, [])
    vr = _vr(fmu)["counter"]
    lib = s.lib
    if fmi == 2:
        get = lib.bind("fmi2GetInteger", [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p])
    else:
        get = lib.bind("fmi3GetInt32", [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p,
                                        ctypes.c_size_t])
    counts, times = [], []
    for k in range(25):
        s.step(k * 0.3, 0.3)
        out = (ctypes.c_int32 * 1)()
        args = (s.c, (ctypes.c_uint * 1)(vr), 1, out) + ((1,) if fmi == 3 else ())
        assert get(*args) == 0
        counts.append(out[0])
        times.append(k * 0.3 + 0.3)           # the step's end as the master computes it
    s.free()
    assert counts == [int(np.floor(t)) + 1 for t in times]


def test_a_stiff_van_der_pol_matches_fmpys_cvode(ref):
    """Van der Pol at mu = 1000 (relaxation oscillation, stiffness ratio ~1e3): BDF with a dense
    Newton solve at a communication step of 0.01 s; x0 over 3 s agrees with fmpy's CVode run."""
    fmu = ref("VanDerPol", 2)
    vr = _vr(fmu)
    s = plant.open_slave(fmu, "vdp", kind="me", integrator="cvode", tolerance=1e-8)
    s.set([vr["mu"]], [1000.0])   # a parameter of fixed variability: before initialization
    s.initialize(0.0, None, [])
    rows = []
    for k in range(300):
        s.step(k * 0.01, 0.01)
        rows.append(s.get([vr["x0"]])[0])
    s.free()
    res = simulate_fmu(str(fmu), fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-8,
                       output_interval=0.01, stop_time=3.0, start_values={"mu": 1000.0}, output=["x0"])
    assert np.abs(np.array(rows) - res["x0"][1:301]).max() < 1e-5
    # on the slow manifold x0' = -x0 / (mu (x0^2 - 1)): t = mu ((4 - x^2) / 2 - ln(2 / x)) from x0 = 2
    from scipy.optimize import brentq

    slow = brentq(lambda x: 1000.0 * ((4 - x * x) / 2 - np.log(2 / x)) - 3.0, 1.5, 2.0)
    assert rows[-1] == pytest.approx(slow, abs=1e-5)


STIFF = """
title = "stiff mass-damper, model exchange by CVODE"
[run]
step = 0.01
stop_time = {stop}
[fmus.md]
fmu = "MassDamper"
fmi_version = {fmi}
kind = "me"
integrator = "cvode"
tolerance = 1e-8
parameters = {{ c = 2000.0 }}
[agents.force]
algorithm = "nesc"
drives = "md.u"
measures = "md.J"
a = 0.5
gamma = 0.1558
gain = 6.829e7
epsilon = 0.2
kappa = 0.124
"""


@pytest.mark.slow
@pytest.mark.parametrize("fmi", [2, 3])
def test_nesc_on_a_stiff_plant_integrated_by_cvode(tmp_path, fmi):
    """The mass-damper made stiff (damping 2000 1/s: eigenvalues -2000 and -5 1/s) at h = 0.01 s:
    RK4 in 4 sub-steps blows up within 0.1 s (and the FMU, not the controller, is named); CVODE
    integrates it, the NE solver finds u* = x_ref k / (1 + w k^2), NESC converges to it, and both
    engines give the same numbers to the bit."""
    path = tmp_path / "stiff.toml"
    path.write_text(STIFF.format(fmi=fmi, stop=900.0))
    sol = nash.solve(scenario.load(path))
    assert sol.u[0] == pytest.approx(1e-3 * 1e4 / (1 + 1e-9 * 1e8), rel=1e-8)
    sc = dataclasses.replace(scenario.load(path), nash=(float(sol.u[0]),))
    (rp, tp), (rc, tc) = master.simulate(sc, engine="plain"), master.simulate(sc, engine="compiled")
    assert np.array_equal(tp.data[: tp.rows], tc.data[: tc.rows])
    s = summary.summarize(sc, tc, rc)
    assert "converged" in s.verdict and "not converged" not in s.verdict
    rk4 = tmp_path / "rk4.toml"
    rk4.write_text(STIFF.format(fmi=fmi, stop=1.0).replace('integrator = "cvode"\ntolerance = 1e-8\n', "")
                   .replace("gain = 6.829e7\n", ""))
    r, _ = master.simulate(scenario.load(rk4), engine="compiled")
    msg = r.message
    assert "FMU instance 'md': the model-exchange step (RK4, 4 sub-steps) gave an output that grew" in msg
    assert 'integrator = "cvode"' in msg


def test_a_cvode_failure_is_one_line_naming_cvode_and_the_time(tmp_path):
    """A tolerance CVODE cannot meet with its step budget fails the run in one line that names
    the instance, CVode, its flag in words and the time."""
    path = tmp_path / "tight.toml"
    path.write_text(STIFF.format(fmi=2, stop=1.0).replace("tolerance = 1e-8", "tolerance = 1e-300"))
    for engine in ("plain", "compiled"):
        r, _ = master.simulate(scenario.load(path), engine=engine)
        assert r.status == "failed" and "\n" not in r.message
        assert r.message.startswith("FMU instance 'md': CVode (model exchange, CVODE tolerance 1e-300; CV_"), r.message
        assert ") failed at t = 0 s" in r.message, r.message


def test_cvode_fields_are_checked(tmp_path):
    base = STIFF.format(fmi=2, stop=1.0)
    cases = [(base.replace('kind = "me"\n', 'kind = "cs"\n'), "integrator", "applies to model exchange only"),
             (base.replace("tolerance = 1e-8", "tolerance = 2.0"), "tolerance", "a relative tolerance is below 1"),
             (base.replace('integrator = "cvode"\n', 'integrator = "cvode"\nsubsteps = 8\n'), "substeps",
              "CVODE chooses its own steps"),
             (base.replace('"cvode"', '"ida"'), "integrator", "rk4"),
             (base.replace('integrator = "cvode"\n', ""), "tolerance", "applies to CVODE only")]
    for text, field, words in cases:
        path = tmp_path / "bad.toml"
        path.write_text(text)
        with pytest.raises(scenario.ScenarioError) as e:
            scenario.load(path)
        assert field in str(e.value) and words in str(e.value), str(e.value)
