"""Baselines over the same FMUs, with the same controllers written as straightforward Python
(one agent at a time, Python floats): ``run`` is the plain fmpy loop a user writes first (one
setReal per driven variable); ``run_batched`` is the fairest fmpy loop (per FMU one setReal
with all its inputs and one getReal with all its measured outputs); ``run_libcosim`` is the
batched loop on libcosim (libcosimpy), the co-simulation master of the Open Simulation Platform."""

from __future__ import annotations

import math
import shutil
import time

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from nesc_cosim import controllers


def _steps(sc, stop_time: float | None) -> int:
    return int(round(((stop_time or sc.stop_time) - sc.start_time) / sc.step))


def _open(sc) -> tuple[dict, list]:
    """fmpy FMU2Slave instances of the scenario's FMUs, initialised with its parameters."""
    slaves, dirs = {}, []
    for f in sc.fmus:
        md = read_model_description(str(f.path))
        d = extract(str(f.path))
        dirs.append(d)
        s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=f.name)
        s.instantiate()
        s.setupExperiment(startTime=sc.start_time)
        for name, vr, vtype, value in f.parameters:
            s.setReal([vr], [value])
        s.enterInitializationMode()
        s.exitInitializationMode()
        slaves[f.name] = s
    return slaves, dirs


def run(sc, stop_time: float | None = None) -> tuple[float, int, list[float]]:
    """Steps ``sc`` (a loaded Scenario) to ``stop_time``; returns (seconds, steps, final u)."""
    h = sc.step
    n_steps = _steps(sc, stop_time)
    slaves, dirs = _open(sc)
    agents = []
    for a in sc.agents:
        T = controllers.transition(a, h, sc.integrator)
        agents.append({"a": a.a, "w": controllers.omega(a), "c": controllers.demodulation_gain(a),
                       "T": [list(row) for row in T], "x": [a.z0, a.u0, a.xi0],
                       "drives": [(slaves[r.instance], r.vr) for r in a.drives],
                       "measures": (slaves[a.measures.instance], a.measures.vr)})
    t0 = time.perf_counter()
    for k in range(n_steps):
        t = sc.start_time + k * h
        for ag in agents:
            ag["mu"] = math.cos(ag["w"] * t)
            applied = ag["x"][1] + ag["a"] * ag["mu"]
            for slave, vr in ag["drives"]:
                slave.setReal([vr], [applied])
        for s in slaves.values():
            s.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        for ag in agents:
            slave, vr = ag["measures"]
            y = slave.getReal([vr])[0]
            F = ag["c"] * y * ag["mu"]
            z, u, xi = ag["x"]
            T = ag["T"]
            ag["x"] = [T[i][0] * z + T[i][1] * u + T[i][2] * xi + T[i][3] * F for i in range(3)]
    elapsed = time.perf_counter() - t0
    for s in slaves.values():
        s.terminate()
        s.freeInstance()
    for d in dirs:
        shutil.rmtree(d, ignore_errors=True)
    return elapsed, n_steps, [ag["x"][1] for ag in agents]


def _controllers(sc, h):
    return [{"a": a.a, "w": controllers.omega(a), "c": controllers.demodulation_gain(a),
             "T": [list(row) for row in controllers.transition(a, h, sc.integrator)], "x": [a.z0, a.u0, a.xi0]}
            for a in sc.agents]


def _wiring(sc):
    """Per FMU instance name: [(vr, agent index)] of its driven inputs, and [(vr, agent index)] of
    the measured outputs."""
    ins = {f.name: [] for f in sc.fmus}
    outs = {f.name: [] for f in sc.fmus}
    for j, a in enumerate(sc.agents):
        for r in a.drives:
            ins[r.instance].append((r.vr, j))
        outs[a.measures.instance].append((a.measures.vr, j))
    return ins, outs


def _plan(sc, handles: dict) -> list[tuple]:
    """Per FMU: (its handle, the value references it is driven on and the agents that drive them,
    the value references measured on it and the agents that measure them)."""
    ins, outs = _wiring(sc)
    return [(handles[f.name], [vr for vr, _ in ins[f.name]], [j for _, j in ins[f.name]],
             [vr for vr, _ in outs[f.name]], [j for _, j in outs[f.name]]) for f in sc.fmus]


def _update(ags, y, mus):
    for ag, yj, mu in zip(ags, y, mus):
        F = ag["c"] * yj * mu
        z, u, xi = ag["x"]
        T = ag["T"]
        ag["x"] = [T[i][0] * z + T[i][1] * u + T[i][2] * xi + T[i][3] * F for i in range(3)]


def run_batched(sc, stop_time: float | None = None) -> tuple[float, int, list[float]]:
    h = sc.step
    n_steps = _steps(sc, stop_time)
    slaves, dirs = _open(sc)
    plan = _plan(sc, slaves)
    ags = _controllers(sc, h)
    n = len(ags)
    y = [0.0] * n
    t0 = time.perf_counter()
    for k in range(n_steps):
        t = sc.start_time + k * h
        mus = [math.cos(ag["w"] * t) for ag in ags]
        applied = [ag["x"][1] + ag["a"] * mu for ag, mu in zip(ags, mus)]
        for s, vin, src, _, _ in plan:
            if vin:
                s.setReal(vin, [applied[j] for j in src])
        for s, _, _, _, _ in plan:
            s.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        for s, _, _, vout, dst in plan:
            if vout:
                for j, v in zip(dst, s.getReal(vout)):
                    y[j] = v
        _update(ags, y, mus)
    elapsed = time.perf_counter() - t0
    for s in slaves.values():
        s.terminate()
        s.freeInstance()
    for d in dirs:
        shutil.rmtree(d, ignore_errors=True)
    return elapsed, n_steps, [ag["x"][1] for ag in ags]


def run_libcosim(sc, stop_time: float | None = None) -> tuple[float, int, list[float]]:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    h = sc.step
    n_steps = _steps(sc, stop_time)
    execution = CosimExecution.from_step_size(step_size=int(round(h * 1e9)))   # nanoseconds
    manipulator = CosimManipulator.create_override()
    observer = CosimObserver.create_last_value()
    execution.add_manipulator(manipulator=manipulator)
    execution.add_observer(observer=observer)
    idx = {}
    for f in sc.fmus:
        idx[f.name] = execution.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(f.path),
                                                                           instance_name=f.name))
        for name, vr, vtype, value in f.parameters:
            execution.real_initial_value(slave_index=idx[f.name], variable_reference=vr, value=value)
    plan = _plan(sc, idx)
    ags = _controllers(sc, h)
    n = len(ags)
    y = [0.0] * n
    t0 = time.perf_counter()
    for k in range(n_steps):
        t = sc.start_time + k * h
        mus = [math.cos(ag["w"] * t) for ag in ags]
        applied = [ag["x"][1] + ag["a"] * mu for ag, mu in zip(ags, mus)]
        for i, vin, src, _, _ in plan:
            if vin:
                manipulator.slave_real_values(i, vin, [applied[j] for j in src])
        if not execution.step():
            raise RuntimeError(f"libcosim's step failed at t = {t:g} s")
        for i, _, _, vout, dst in plan:
            if vout:
                for j, v in zip(dst, observer.last_real_values(i, vout)):
                    y[j] = v
        _update(ags, y, mus)
    elapsed = time.perf_counter() - t0
    return elapsed, n_steps, [ag["x"][1] for ag in ags]
