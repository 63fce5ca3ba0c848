"""The baseline of target 1: a plain fmpy high-level loop over the same FMUs,
with the same controllers written as straightforward Python (one agent at a
time, Python floats), as a user would first write it."""

from __future__ import annotations

import math
import shutil
import time

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from nesc_cosim import controllers


def run(sc, stop_time: float | None = None) -> tuple[float, int, list[float]]:
    """Steps ``sc`` (a loaded Scenario) to ``stop_time``; returns (seconds, steps, final u)."""
    h = sc.step
    n_steps = int(round(((stop_time or sc.stop_time) - sc.start_time) / h))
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
