"""The plant library: real FMUs, built by gcc, loaded and stepped by fmpy (and
by libcosim where it is installed), checked against the formulas."""

from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from nesc_cosim import fmu_build
from conftest import ROOT, build_own_plant

PLANTS = ["BilinearGame", "Producer", "Market", "QuadraticGame", "Gain", "FaultInjector", "LagGenerator", "Cournot",
          "CournotPrice", "CournotFirm"]


def test_library_lists_every_plant():
    assert set(PLANTS) <= set(fmu_build.list_models())


@pytest.mark.parametrize("name,build", [(p, None) for p in PLANTS] + [("Market", {"N": 100})])
def test_built_fmu_validates_and_simulates(name, build):
    path = fmu_build.build_fmu(name, build)
    assert validate_fmu(str(path)) == []
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    md = read_model_description(str(path))
    assert f"binaries/linux64/{md.coSimulation.modelIdentifier}.so" in names
    assert {"sources/fmi2_glue.c", "sources/model.c", "sources/vars.h", "sources/model.h"} <= names
    result = simulate_fmu(str(path), stop_time=0.5, output_interval=0.1)
    assert len(result) >= 5


class Stepper:
    """Step an FMU with fmpy's FMU2Slave: set inputs, doStep, read outputs."""

    def __init__(self, name, build=None, params=None):
        self.path = fmu_build.build_fmu(name, build)
        self.md = read_model_description(str(self.path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        from fmpy import extract

        self.dir = extract(str(self.path))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="test")
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        for k, v in (params or {}).items():
            self.fmu.setReal([self.vr[k]], [v])
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def step(self, inputs: dict, outputs: list[str]):
        self.fmu.setReal([self.vr[k] for k in inputs], list(inputs.values()))
        self.fmu.doStep(self.t, 0.01)
        self.t += 0.01
        return self.fmu.getReal([self.vr[k] for k in outputs])

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


RNG = np.random.default_rng(12345)


def test_bilinear_game_formula():
    s = Stepper("BilinearGame", params={"u1_star": 2.0, "u2_star": -3.0})
    for u1, u2 in RNG.uniform(-50, 50, (200, 2)):
        j1, j2 = s.step({"u1": u1, "u2": u2}, ["J1", "J2"])
        expected = (u1 - 2.0) * (u2 + 3.0)
        assert abs(j1 - expected) <= 1e-12 * max(1, abs(expected))
        assert j2 == -j1
    s.close()


def test_producer_formula():
    s = Stepper("Producer", params={"U": 172.0})
    for u, lam in RNG.uniform(-500, 500, (200, 2)):
        (j,) = s.step({"u": u, "lambda": lam}, ["J"])
        expected = u * (u - 2 * 172.0) - lam * u
        assert abs(j - expected) <= 1e-12 * max(1, abs(expected))
    s.close()


@pytest.mark.parametrize("n", [3, 100])
def test_market_formula(n):
    s = Stepper("Market", {"N": n}, params={"U_d": 350.0})
    names = [f"u_{i}" for i in range(1, n + 1)]
    for _ in range(100):
        u = RNG.uniform(-300, 300, n)
        lam = RNG.uniform(-100, 100)
        grad, jreg = s.step({**dict(zip(names, u)), "lambda": lam}, ["grad", "J_reg"])
        expected = u.sum() - 350.0
        assert abs(grad - expected) <= 1e-12 * max(1, np.abs(u).sum())
        assert abs(jreg - lam * grad) <= 1e-12 * max(1, abs(lam * grad))
    s.close()


def test_quadratic_game_formula():
    p = {"q1": 1.5, "q2": 0.7, "c1": -1.0, "c2": 2.0, "b12": 0.3, "b21": -0.9}
    s = Stepper("QuadraticGame", params=p)
    for u1, u2 in RNG.uniform(-20, 20, (200, 2)):
        j1, j2 = s.step({"u1": u1, "u2": u2}, ["J1", "J2"])
        e1 = 0.5 * p["q1"] * u1 ** 2 + u1 * (p["c1"] + p["b12"] * u2)
        e2 = 0.5 * p["q2"] * u2 ** 2 + u2 * (p["c2"] + p["b21"] * u1)
        assert abs(j1 - e1) <= 1e-12 * max(1, abs(e1))
        assert abs(j2 - e2) <= 1e-12 * max(1, abs(e2))
    s.close()


def test_market_inputs_follow_the_build_parameter():
    md = read_model_description(str(fmu_build.build_fmu("Market", {"N": 10})))
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    assert inputs == [f"u_{i}" for i in range(1, 11)] + ["lambda"]


@pytest.mark.parametrize("tau", [0.02, 0.3, 1.0, 50.0])
def test_lag_generator_step_follows_the_exact_lag(tau):
    """The co-simulation step's RK4 sub-step comes from the plant (substep = 0.05 tau in
    model.toml; one RK4 step per 10 ms step at tau = 1 s, where the glue's default took ten):
    P after each step against the exact first-order response to a held set-point: within 3e-8 of
    the set-points' range (10 kW) at h/tau = 0.05, within 1e-10 from tau = 1 s (one RK4 step)."""
    s = Stepper("LagGenerator", params={"tau": tau, "Pref": 3.0, "P0": 1.0})
    p, worst = 1.0, 0.0
    for u in RNG.uniform(-5, 5, 300):
        (got,) = s.step({"u": u, "lambda": 0.0}, ["P"])
        p = u + (p - u) * np.exp(-0.01 / tau)
        worst = max(worst, abs(got - p))
    s.close()
    assert worst <= (3e-7 if tau < 1.0 else 1e-10), worst


def test_substep_names_only_parameters(tmp_path, monkeypatch):
    lib = tmp_path / "fmus"
    shutil.copytree(ROOT / "fmus", lib)
    toml = lib / "LagGenerator" / "model.toml"
    toml.write_text(toml.read_text().replace('substep = "0.05 * tau"', 'substep = "0.05 * taau"'))
    monkeypatch.setenv("NESC_COSIM_FMUS", str(lib))
    monkeypatch.setenv("NESC_COSIM_CACHE", str(tmp_path / "cache"))
    with pytest.raises(fmu_build.BuildError, match=r"model.toml: substep: 'taau' is not a parameter of the plant "
                                                   r"\(its parameters: tau, Pref, P0\)"):
        fmu_build.build_fmu("LagGenerator")


def test_a_plant_of_ones_own_may_name_any_unit(tmp_path):
    """Units the builder knows get their SI base units; any other is declared by its name alone
    (FMI: a Unit's BaseUnit is optional). A room plant's J/K and W/K once refused the build, with
    "add it to fmu_build.UNITS" (a file of the installed package)."""
    room_toml = """model_identifier = "Room"
description = "a heated room"
variables = [
  { name = "C", causality = "parameter", start = 2e4, unit = "J/K" },
  { name = "k", causality = "parameter", start = 100.0, unit = "W/K" },
  { name = "q", causality = "parameter", start = 1.0, unit = "furlong/fortnight" },
  { name = "u", causality = "input", start = 0.0, unit = "W" },
  { name = "T", causality = "output", state = true, derivative = "der_T", depends = ["T"], unit = "K" },
  { name = "der_T", causality = "local" },
]
"""
    room_c = ('#include "model.h"\n'
              "void model_derivatives(Model *m) { V(der_T) = (V(u) - V(k) * V(T)) / V(C); }\n"
              "void model_outputs(Model *m) { (void)m; }\n")
    for fmi in (2, 3):
        path = build_own_plant(tmp_path, "Room", room_toml, room_c, fmi_version=fmi, cache=tmp_path / "cache")
        md = read_model_description(str(path))
        units = {u.name: u.baseUnit for u in md.unitDefinitions}
        assert set(units) == {"J/K", "W/K", "furlong/fortnight", "W", "K"}
        assert units["furlong/fortnight"] is None
        assert (units["J/K"].kg, units["J/K"].m, units["J/K"].s, units["J/K"].K) == (1, 2, -2, -1)
        assert {v.name: v.unit for v in md.modelVariables}["q"] == "furlong/fortnight"
        assert validate_fmu(str(path)) == []


def test_rebuild_skipped_when_sources_unchanged(tmp_path, monkeypatch):
    monkeypatch.setenv("NESC_COSIM_CACHE", str(tmp_path / "cache"))
    p1 = fmu_build.build_fmu("Gain")
    stamp = p1.stat().st_mtime_ns
    p2 = fmu_build.build_fmu("Gain")
    assert p1 == p2 and p2.stat().st_mtime_ns == stamp
    # another build parameter is another FMU; a changed source is another key
    assert fmu_build.build_fmu("Market", {"N": 4}) != fmu_build.build_fmu("Market", {"N": 5})


def test_changed_source_gives_new_fmu(tmp_path, monkeypatch):
    lib = tmp_path / "fmus"
    shutil.copytree(ROOT / "fmus", lib)
    monkeypatch.setenv("NESC_COSIM_FMUS", str(lib))
    monkeypatch.setenv("NESC_COSIM_CACHE", str(tmp_path / "cache"))
    before = fmu_build.build_fmu("Gain")
    (lib / "Gain" / "model.c").write_text((lib / "Gain" / "model.c").read_text().replace("V(k) * V(x)", "2.0 * V(k) * V(x)"))
    after = fmu_build.build_fmu("Gain")
    assert before != after and before.is_file() and after.is_file()


def _build_in_process(cache: str, q) -> None:
    os.environ["NESC_COSIM_CACHE"] = cache
    try:
        q.put(str(fmu_build.build_fmu("Market", {"N": 7})))
    except Exception as exc:  # noqa: BLE001
        q.put(f"error: {exc}")


def test_concurrent_builds_do_not_corrupt_the_cache(tmp_path):
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    procs = [ctx.Process(target=_build_in_process, args=(str(tmp_path), q)) for _ in range(4)]
    for p in procs:
        p.start()
    paths = {q.get(timeout=120) for _ in procs}
    for p in procs:
        p.join()
    assert len(paths) == 1
    (path,) = paths
    assert not path.startswith("error"), path
    assert validate_fmu(path) == []
    assert not list(tmp_path.glob("*.part"))


def test_compile_error_names_the_model(tmp_path, monkeypatch):
    lib = tmp_path / "fmus"
    shutil.copytree(ROOT / "fmus", lib)
    (lib / "Gain" / "model.c").write_text("#include \"model.h\"\nvoid model_outputs(Model *m) { V(y) = oops; }\n")
    monkeypatch.setenv("NESC_COSIM_FMUS", str(lib))
    monkeypatch.setenv("NESC_COSIM_CACHE", str(tmp_path / "cache"))
    with pytest.raises(fmu_build.BuildError, match=r"(?s)cannot build FMU 'Gain': the compiler failed.*oops") as info:
        fmu_build.build_fmu("Gain")
    assert str(lib / "Gain" / "model.c") in str(info.value)


def test_missing_compiler_is_one_clear_message(tmp_path, monkeypatch):
    monkeypatch.setenv("NESC_COSIM_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", "no-such-cc-here")
    with pytest.raises(fmu_build.BuildError, match="cannot build FMU 'Gain': no C compiler: 'no-such-cc-here'"):
        fmu_build.build_fmu("Gain")


def test_cli_builds_and_lists(cli):
    r = cli("fmus", "build", "Market", "--build", "N=10")
    assert r.returncode == 0, r.stderr
    assert "Market_N10" in r.stdout
    r = cli("fmus", "list")
    assert r.returncode == 0 and "Producer" in r.stdout and "lambda" in r.stdout
    r = cli("fmus", "build", "NoSuchPlant")
    assert r.returncode == 2 and "unknown plant 'NoSuchPlant'" in r.stderr and "Traceback" not in r.stderr


def test_second_importer_libcosim_gives_the_same_outputs():
    """Open the bilinear game in libcosim (an independent FMI importer) and compare."""
    try:
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimManipulator import CosimManipulator
        from libcosimpy.CosimObserver import CosimObserver
        from libcosimpy.CosimSlave import CosimLocalSlave
    except ImportError as exc:  # pragma: no cover - the test extra installs it
        pytest.skip(f"libcosimpy (the second FMI importer) is not installed: {exc}")
    path = fmu_build.build_fmu("BilinearGame")
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    execution = CosimExecution.from_step_size(step_size=int(0.01 * 1e9))  # nanoseconds, never 0.01
    slave = CosimLocalSlave(fmu_path=str(path), instance_name="game")
    idx = execution.add_local_slave(local_slave=slave)
    manipulator = CosimManipulator.create_override()
    observer = CosimObserver.create_last_value()
    execution.add_manipulator(manipulator=manipulator)
    execution.add_observer(observer=observer)
    s = Stepper("BilinearGame")
    for u1, u2 in RNG.uniform(-10, 10, (20, 2)):
        manipulator.slave_real_values(idx, [vr["u1"], vr["u2"]], [u1, u2])
        assert execution.step()
        j1, j2 = observer.last_real_values(idx, [vr["J1"], vr["J2"]])
        e1, e2 = s.step({"u1": u1, "u2": u2}, ["J1", "J2"])
        assert j1 == pytest.approx((u1 - 2) * (u2 + 3), rel=1e-12, abs=1e-12)
        assert (j1, j2) == (e1, e2)
    s.close()


def test_fmpy_command_line_simulates_each_fmu(tmp_path):
    import subprocess
    import sys

    for name in PLANTS:
        path = fmu_build.build_fmu(name)
        out = tmp_path / f"{name}.csv"
        r = subprocess.run([sys.executable, "-m", "fmpy.cli", "simulate", str(path), "--stop-time", "1",
                            "--output-file", str(out)], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, (name, r.stderr)
        assert len(out.read_text().splitlines()) > 2


def test_values_set_reach_the_fmu_while_another_thread_allocates():
    """plant.Slave.set passed the address of a temporary ctypes array, which could be freed (and
    reused) before the FMU read it: with a thread allocating beside it (a Dask worker's event loop),
    13 of 20 000 sets delivered another allocation's value; a Dask worker's regret once saw a producer
    stepped at u = lambda = 0. Each step's inputs must be the ones set: J = u (u - 2U) - lambda u."""
    import ctypes
    import threading

    from fmpy import read_model_description

    from nesc_cosim import fmu_build, plant

    path = fmu_build.build_fmu("Producer")
    vr = {v.name: v.valueReference for v in read_model_description(str(path)).modelVariables}
    s = plant.open_slave(path, "producer#threads", kind="cs")
    s.initialize(0.0, None, [])
    stop = threading.Event()

    def churn():
        while not stop.is_set():
            [(ctypes.c_double * 1)(1e301) for _ in range(50)]

    th = threading.Thread(target=churn)
    th.start()
    bad = 0
    try:
        U = s.get([vr["U"]])[0]
        for k in range(20000):
            u, lam = 100.0 + k % 7, 40.0 + k % 5
            s.set([vr["u"]], [u], 0.0)
            s.set([vr["lambda"]], [lam], 0.0)
            s.step(k * 0.01, 0.01)
            J = s.get([vr["J"]])[0]
            bad += abs(J - (u * (u - 2 * U) - lam * u)) > 1e-9 * max(1.0, abs(J))
    finally:
        stop.set()
        th.join()
        s.free()
    assert bad == 0, f"{bad} of 20000 steps ran on inputs other than those set"
