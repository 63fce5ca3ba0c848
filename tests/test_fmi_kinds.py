"""Every kind of FMU a modelling tool exports runs from a scenario: FMI 2.0 and 3.0
co-simulation, model exchange of both (the master integrates the states), mixed
in one scenario; instances stepped in the order the connections need; algebraic
loops named; constant inputs; FMU logging and FMU-requested termination."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from nesc_cosim import fastpath, fmu_build, master, plant, scenario
from conftest import ROOT

LAG = """
title = "a generator with a first-order lag, P' = (u - P) / tau, and a given price"
[run]
step = 0.01
stop_time = {stop}
[fmus.gen]
fmu = "LagGenerator"
{extra}
parameters = {{ tau = 0.2, Pref = 3.0 }}
inputs = {{ lambda = 2.0 }}
[agents.gen]
algorithm = "nesc"
drives = "gen.u"
measures = "gen.J"
a = 0.5
gamma = 0.1
epsilon = 0.3
kappa = 0.5
u0 = 1.0
[nash]
gen = 4.0
"""


def lag_scenario(tmp_path, extra: str = "", stop: float = 400.0, name: str = "lag"):
    path = tmp_path / f"{name}.toml"
    path.write_text(LAG.format(extra=extra, stop=stop))
    return scenario.load(path)


@pytest.mark.parametrize("fmi", [2, 3])
def test_model_exchange_integrates_the_lag_exactly(fmi):
    """P' = (u - P) / tau from P(0) = 0 with u held at 1: P(t) = 1 - exp(-t / tau)."""
    path = fmu_build.build_fmu("LagGenerator", fmi_version=fmi)
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = plant.open_slave(path, f"lag{fmi}", kind="me", substeps=4)
    try:
        s.initialize(0.0, 10.0, [("tau", vr["tau"], "Real" if fmi == 2 else "Float64", 2.0)],
                     [("u", vr["u"], "Real" if fmi == 2 else "Float64", 1.0)])
        worst = 0.0
        for k in range(1000):
            s.step(k * 0.01, 0.01)
            P = s.get([vr["P"]])[0]
            worst = max(worst, abs(P - (1.0 - math.exp(-(k + 1) * 0.01 / 2.0))))
        assert worst < 1e-6
        assert worst < 1e-10   # RK4 at 4 sub-steps of 2.5 ms on a 2 s lag: far better than asked
    finally:
        s.free()


def test_every_new_fmu_validates_and_fmpy_simulates_it():
    for name in ("LagGenerator", "Cournot", "CournotPrice", "CournotFirm", "Producer", "Market"):
        for fmi in (2, 3):
            path = fmu_build.build_fmu(name, fmi_version=fmi)
            assert validate_fmu(str(path)) == [], (name, fmi)
            md = read_model_description(str(path))
            assert md.fmiVersion == ("3.0" if fmi == 3 else "2.0")
            kinds = ["CoSimulation", "ModelExchange"]
            for kind in kinds:
                r = simulate_fmu(str(path), fmi_type=kind, stop_time=1.0, output_interval=0.1)
                assert len(r) >= 10, (name, fmi, kind)
    r = simulate_fmu(str(fmu_build.build_fmu("LagGenerator", fmi_version=3)), fmi_type="ModelExchange",
                     start_values={"u": 1.0, "tau": 2.0}, stop_time=2.0, output_interval=0.01, output=["P"])
    assert r["P"][-1] == pytest.approx(1 - math.exp(-1.0), abs=1e-5)


def test_the_same_scenario_as_fmi2_cs_fmi3_cs_and_me_finds_the_same_ne(tmp_path):
    """u* = Pref + lambda / 2 = 4 for the lag generator, however the FMU is run."""
    finals = {}
    for label, extra in (("fmi2-cs", ""), ("fmi3-cs", "fmi_version = 3"), ("fmi2-me", 'kind = "me"'),
                         ("fmi3-me", 'fmi_version = 3\nkind = "me"')):
        sc = lag_scenario(tmp_path, extra, name=label.replace("-", "_"))
        assert sc.fmus[0].kind == label[-2:] and sc.fmus[0].fmi == int(label[3])
        result, trace = master.simulate(sc)
        assert result.status == "ok", result.message
        finals[label] = float(result.final["u"][0, 0])
        assert finals[label] == pytest.approx(4.0, abs=0.05), label
    # the co-simulation glue integrates with its own RK4 (1 ms sub-steps): the same NE, nearly the same path
    assert max(finals.values()) - min(finals.values()) < 1e-3
    assert finals["fmi2-me"] == finals["fmi3-me"]      # the same model, the same integration, bit for bit


MIXED = """
title = "a split Cournot market of mixed FMU kinds"
[run]
step = 0.01
stop_time = {stop}
{scheme}
[fmus.firm1]
fmu = "CournotFirm"
{k1}
parameters = {{ c = 10.0 }}
[fmus.firm2]
fmu = "CournotFirm"
{k2}
parameters = {{ c = 16.0 }}
[fmus.firm3]
fmu = "CournotFirm"
{k3}
parameters = {{ c = 22.0 }}
[fmus.market]
fmu = "CournotPrice"
{km}
parameters = {{ alpha = 100.0, beta = 1.0 }}
[[connections]]
from = "market.price"
to = "firm1.price"
[[connections]]
from = "market.price"
to = "firm2.price"
[[connections]]
from = "market.price"
to = "firm3.price"
{agents}
"""
ONE = """
title = "the Cournot market in one FMU"
[run]
step = 0.01
stop_time = {stop}
[fmus.market]
fmu = "Cournot"
parameters = {{ alpha = 100.0, beta = 1.0, c_1 = 10.0, c_2 = 16.0, c_3 = 22.0 }}
{agents}
"""
AGENT = """
[agents.firm{i}]
algorithm = "nesc"
drives = [{drives}]
measures = "{measures}"
kind = "payoff"
a = 2.0
gamma = 0.1
epsilon = 0.2
kappa = {kappa}
u0 = 10.0
"""
KAPPAS = (0.71, 0.53, 0.37)


def split_cournot(tmp_path, stop=100.0, scheme="", kinds=("", "", "", ""), name="split"):
    agents = "".join(AGENT.format(i=i, drives=f'"firm{i}.q", "market.q_{i}"', measures=f"firm{i}.profit",
                                  kappa=KAPPAS[i - 1]) for i in (1, 2, 3))
    path = tmp_path / f"{name}.toml"
    path.write_text(MIXED.format(stop=stop, scheme=scheme, k1=kinds[0], k2=kinds[1], k3=kinds[2], km=kinds[3],
                                 agents=agents))
    return scenario.load(path)


def one_cournot(tmp_path, stop=100.0):
    agents = "".join(AGENT.format(i=i, drives=f'"market.q_{i}"', measures=f"market.profit_{i}",
                                  kappa=KAPPAS[i - 1]) for i in (1, 2, 3))
    path = tmp_path / "one.toml"
    path.write_text(ONE.format(stop=stop, agents=agents))
    return scenario.load(path)


def test_ordering_makes_the_split_market_equal_the_one_fmu_market(tmp_path):
    one = one_cournot(tmp_path)
    split = split_cournot(tmp_path)
    assert [split.fmus[i].name for i in split.order] == ["market", "firm1", "firm2", "firm3"]
    assert not any(c.delayed for c in split.connections)
    r1, t1 = master.simulate(one)
    r2, t2 = master.simulate(split)
    assert r1.status == r2.status == "ok"
    assert np.array_equal(t1.data[: t1.rows], t2.data[: t2.rows], equal_nan=True)   # bit for bit
    # Jacobi delays the price by one step: a different (biased) trajectory
    jac = split_cournot(tmp_path, scheme='scheme = "jacobi"', name="jacobi")
    rj, tj = master.simulate(jac)
    assert not np.array_equal(tj.data[: tj.rows], t1.data[: t1.rows], equal_nan=True)


def test_a_scenario_mixing_fmi2_cs_fmi3_cs_and_me_runs_bit_identically_on_both_engines(tmp_path):
    kinds = ("", "fmi_version = 3", 'kind = "me"', 'fmi_version = 3\nkind = "me"')
    sc = split_cournot(tmp_path, stop=50.0, kinds=kinds, name="mixed")
    assert [(f.fmi, f.kind) for f in sc.fmus] == [(2, "cs"), (3, "cs"), (2, "me"), (3, "me")]
    rp, tp = master.simulate(sc, engine="plain")
    assert rp.status == "ok", rp.message
    # the same market as the one-FMU plant: static plants give the same numbers in every kind
    r1, t1 = master.simulate(one_cournot(tmp_path, stop=50.0))
    assert np.array_equal(tp.data[: tp.rows], t1.data[: t1.rows], equal_nan=True)
    if fastpath.available():
        rc, tc = master.simulate(sc, engine="compiled")
        assert np.array_equal(tc.data[: tc.rows], tp.data[: tp.rows], equal_nan=True)


@pytest.mark.skipif(not fastpath.available(), reason="no compiled engine")
@pytest.mark.parametrize("extra", ['kind = "me"', pytest.param('fmi_version = 3\nkind = "me"', marks=pytest.mark.slow),
                                   "fmi_version = 3", 'kind = "me"\nsubsteps = 7'])   # (FMI 3 ME: 2.5 s, in make test-slow)
def test_both_engines_are_bit_identical_on_dynamic_plants(tmp_path, extra):
    sc = lag_scenario(tmp_path, extra, stop=60.0)
    (rp, tp), (rc, tc) = master.simulate(sc, engine="plain"), master.simulate(sc, engine="compiled")
    assert rp.status == rc.status == "ok"
    assert np.array_equal(tc.data[: tc.rows], tp.data[: tp.rows], equal_nan=True)


def test_an_output_without_feedthrough_is_read_from_the_start_of_the_step(tmp_path):
    """The lag's P is a state: a connection from it is delayed, not ordered."""
    text = LAG.format(extra="", stop=10.0) + """
[fmus.relay]
fmu = "Gain"
parameters = { k = 1.0 }
[[connections]]
from = "gen.P"
to = "relay.x"
"""
    path = tmp_path / "relay.toml"
    path.write_text(text)
    sc = scenario.load(path)
    assert [c.delayed for c in sc.connections] == [True]
    result, _ = master.simulate(sc)
    assert result.status == "ok", result.message


def test_an_algebraic_loop_is_named_by_check(tmp_path, cli):
    text = LAG.format(extra="", stop=10.0).replace("inputs = { lambda = 2.0 }", "") + """
[fmus.a]
fmu = "Gain"
[fmus.b]
fmu = "Gain"
[[connections]]
from = "a.y"
to = "b.x"
[[connections]]
from = "b.y"
to = "a.x"
[[connections]]
from = "a.y"
to = "gen.lambda"
"""
    path = tmp_path / "loop.toml"
    path.write_text(text)
    r = cli("check", str(path))
    assert r.returncode == 2
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in r.stderr
    assert f"{path}: connections: algebraic loop between a, b: a.y -> b.x; b.y -> a.x" in line
    assert 'run.scheme = "jacobi"' in line
    # under Gauss-Seidel as well: it would run with a hidden one-step delay on one of its links
    r = cli("check", str(path), "--set", 'run.scheme="gauss-seidel"')
    assert r.returncode == 2 and "algebraic loop between a, b" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    # Jacobi delays every connection: the loop is no longer algebraic
    r = cli("check", str(path), "--set", 'run.scheme="jacobi"')
    assert r.returncode == 0, r.stderr


def test_constant_inputs_are_held_and_claimed(tmp_path, cli):
    sc = lag_scenario(tmp_path)
    assert [i[0] for i in sc.fmus[0].inputs] == ["lambda"]
    bad = tmp_path / "bad.toml"
    bad.write_text(LAG.format(extra="", stop=10.0).replace("inputs = { lambda = 2.0 }",
                                                           "inputs = { lambda = 2.0, u = 1.0 }"))
    r = cli("check", str(bad))
    assert r.returncode == 2
    assert "input 'gen.u' is already driven by the constant inputs of [fmus.gen]" in r.stderr
    bad.write_text(LAG.format(extra="", stop=10.0).replace("inputs = { lambda = 2.0 }", "inputs = { J = 2.0 }"))
    r = cli("check", str(bad))
    assert r.returncode == 2 and "fmus.gen.inputs.J: 'J' of plant 'LagGenerator' is an output, not an input" in r.stderr


FAULT = ROOT / "tests" / "data" / "fault_injector.toml"


@pytest.mark.parametrize("fmi", [2, 3])
def test_an_fmu_that_asks_to_terminate_ends_the_run_without_retries(cli, tmp_path, fmi):
    out = tmp_path / "t.rrd"
    sets = ["--set", "fmus.plant.parameters.mode=7.0", "--set", "fmus.plant.logging=true"]
    if fmi == 3:
        sets += ["--set", "fmus.plant.fmi_version=3"]
    r = cli("run", str(FAULT), "--out", str(out), "--no-progress", *sets)
    assert r.returncode == 1, r.stderr
    fn = "fmi3DoStep" if fmi == 3 else "fmi2DoStep"
    assert f"FMU instance 'plant': {fn} terminated the simulation (the FMU asked to end it) at t = 5 s" in r.stderr
    assert "Discard 4 times" not in r.stderr
    # logging = true: the FMU's own message reached stderr as it was sent
    assert "[plant] [Discard] logStatusDiscard: injected request to terminate at t = 5" in r.stderr
    assert out.is_file()


def test_fmus_info_describes_a_foreign_fmu_in_scenario_words(cli):
    path = fmu_build.build_fmu("LagGenerator", fmi_version=3)
    r = cli("fmus", "info", str(path))
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "FMI 3.0" in out and "co-simulation" in out and "model exchange" in out
    assert "continuous states: 1" in out
    for line in ("drives (inputs)", "measures / connects (outputs)", "parameters"):
        assert line in out
    assert "u " in out and "lambda" in out and "P " in out and "tau" in out
    r = cli("fmus", "info", "/no/such.fmu")
    assert r.returncode == 2 and "no such FMU file" in r.stderr


def test_fmus_validate_names_what_keeps_an_fmu_from_running(cli, tmp_path):
    """fmus validate: fmpy's validation of the model description plus this tool's own checks,
    nothing of the FMU run; exit 0 when valid, 1 with a line per problem, 2 for no file."""
    import zipfile

    from nesc_cosim import fmu_build

    good = fmu_build.build_fmu("MassDamper")
    r = cli("fmus", "validate", str(good))
    assert r.returncode == 0 and "valid" in r.stdout, r.stdout + r.stderr
    stripped = tmp_path / "nobinary.fmu"                      # the same FMU without its binaries
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(stripped, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item.filename))
    r = cli("fmus", "validate", str(stripped))
    assert r.returncode == 1 and "has no binary for this platform" in r.stdout and "Traceback" not in r.stderr
    junk = tmp_path / "junk.fmu"
    junk.write_text("not an archive")
    r = cli("fmus", "validate", str(junk))
    assert r.returncode == 1 and "not a readable FMU" in r.stdout
    r = cli("fmus", "validate", str(tmp_path / "none.fmu"))
    assert r.returncode == 2 and "no such FMU file" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("fmi,kind,integrator", [(2, "cs", "rk4"), (3, "cs", "rk4"), (2, "me", "rk4"),
                                                 (3, "me", "rk4"), (2, "me", "cvode"), (3, "me", "cvode")])
def test_fmu_state_round_trip(fmi, kind, integrator):
    """FMU state (fmi2GetFMUstate / fmi3GetFMUState, which the library plants offer): an instance
    restored to a saved state and driven by the same inputs gives the same outputs to the bit,
    for every standard, kind and integrator (model exchange restores the master's copy of the
    states too, and restarts CVODE). The NE solver starts its differences from such a state."""
    from nesc_cosim import fmu_build

    path = fmu_build.build_fmu("MassDamper", fmi_version=fmi)
    vr = {v.name: v.valueReference for v in read_model_description(str(path)).modelVariables}
    s = plant.open_slave(path, f"md-state-{fmi}{kind}{integrator}", kind=kind, integrator=integrator)
    assert s.can_save()
    s.initialize(0.0, None, [])

    def drive(k0: int, n: int) -> list:
        out = []
        for k in range(k0, k0 + n):
            s.set([vr["u"]], [5.0 + np.sin(0.3 * k)], k * 0.01)
            s.step(k * 0.01, 0.01)
            out.append(s.get([vr["x"], vr["v"], vr["J"]]))
        return out

    drive(0, 50)
    snap = s.save(0.5)
    first = drive(50, 80)
    s.restore(snap, 0.5)
    again = drive(50, 80)
    s.release(snap)
    s.free()
    assert first == again and abs(first[-1][0]) > 1e-5
