"""Swapping the plant is editing the scenario: an FMU nesc-cosim has never seen,
with variable names of its own (a Cournot duopoly whose outputs are profits, a
payoff to maximise), runs when a scenario names it by path."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from nesc_cosim import master, scenario
from conftest import ROOT, build_own_plant

COURNOT_TOML = """
model_identifier = "Cournot"
description = "Cournot duopoly: price alpha - beta (q_a + q_b), unit cost c"
variables = [
  { name = "alpha", causality = "parameter", start = 10.0 },
  { name = "beta", causality = "parameter", start = 1.0 },
  { name = "c", causality = "parameter", start = 1.0 },
  { name = "q_a", causality = "input", start = 0.0 },
  { name = "q_b", causality = "input", start = 0.0 },
  { name = "profit_a", causality = "output" },
  { name = "profit_b", causality = "output" },
]
"""
COURNOT_C = """#include "model.h"
void model_outputs(Model *m) {
    double price = V(alpha) - V(beta) * (V(q_a) + V(q_b));
    V(profit_a) = V(q_a) * (price - V(c));
    V(profit_b) = V(q_b) * (price - V(c));
}
"""

SCENARIO = """
title = "Cournot duopoly from a foreign FMU"
[run]
step = 0.01
stop_time = 400.0
[fmus.duopoly]
fmu = "plants/Cournot.fmu"
parameters = { alpha = 12.0, beta = 1.0, c = 3.0 }
[agents.firm_a]
algorithm = "nesc"
drives = "duopoly.q_a"
measures = "duopoly.profit_a"
kind = "payoff"
a = 0.5
gamma = 0.2
epsilon = 0.2
kappa = 0.71
u0 = 1.0
[agents.firm_b]
algorithm = "nesc"
drives = "duopoly.q_b"
measures = "duopoly.profit_b"
kind = "payoff"
a = 0.5
gamma = 0.2
epsilon = 0.2
kappa = 0.53
u0 = 1.0
"""


def test_foreign_fmu_runs_from_a_scenario(tmp_path):
    built = build_own_plant(tmp_path, "Cournot", COURNOT_TOML, COURNOT_C)
    (tmp_path / "plants").mkdir()
    shutil.copy(built, tmp_path / "plants" / "Cournot.fmu")
    (tmp_path / "cournot.toml").write_text(SCENARIO)
    sc = scenario.load(tmp_path / "cournot.toml")
    assert sc.fmus[0].path == tmp_path / "plants" / "Cournot.fmu"
    result, trace = master.simulate(sc)
    assert result.status == "ok", result.message
    q_star = (12.0 - 3.0) / (3 * 1.0)    # symmetric Cournot equilibrium (alpha - c) / (3 beta)
    np.testing.assert_allclose(result.final["u"][0], [q_star, q_star], atol=0.03)


PY_PRODUCER = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class PyProducer(Fmi2Slave):
    """A producer as another tool exports it: J = u (u - 2 U) - lambda u, in Python."""

    author = "nesc-cosim tests"
    description = "the library's Producer, written in Python and exported by pythonfmu"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.U = 40.0
        self.u = 0.0
        self.lam = 0.0
        self.J = 0.0
        self.register_variable(Real("U", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("lam", causality=Fmi2Causality.input))
        self.register_variable(Real("J", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.J = self.u * (self.u - 2.0 * self.U) - self.lam * self.u
        return True
'''


@pytest.mark.parametrize("engine", ["plain", "compiled"])
def test_another_tools_export_runs_bit_for_bit_as_our_plant(tmp_path, engine):
    """pythonfmu's export (its own C wrapper embedding Python, its model description, variable
    names of its own: lam, no units) as producer 1 of the paper's market: the trajectories equal
    those with the library's C Producer bit for bit (the same arithmetic in Python's doubles), on
    both engines, so the master adds nothing of its own to a plant it has never seen."""
    import subprocess
    import sys

    (tmp_path / "PyProducer.py").write_text(PY_PRODUCER)
    r = subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", "PyProducer.py"], cwd=tmp_path,
                       capture_output=True, text=True)
    assert r.returncode == 0 and (tmp_path / "PyProducer.fmu").is_file(), r.stderr
    text = (ROOT / "scenarios" / "fixed_demand.toml").read_text()
    ours = tmp_path / "ours.toml"
    ours.write_text(text)
    theirs = tmp_path / "theirs.toml"
    theirs.write_text(text.replace('[fmus.producer1]\nfmu = "Producer"', '[fmus.producer1]\nfmu = "PyProducer.fmu"', 1)
                      .replace('"producer1.lambda"', '"producer1.lam"'))
    runs = []
    for path in (ours, theirs):
        sc = scenario.load(path, [("run.stop_time", 30.0)])
        result, trace = master.simulate(sc, engine=engine)
        assert result.status == "ok", result.message
        runs.append((result, trace))
    (r1, t1), (r2, t2) = runs
    assert t1.rows == t2.rows > 50
    for name in ("u", "z", "xi"):
        np.testing.assert_array_equal(t1.column(name)[: t1.rows], t2.column(name)[: t2.rows])
    np.testing.assert_array_equal(r1.metrics["cost_integral"], r2.metrics["cost_integral"])
