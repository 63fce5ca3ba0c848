"""Swapping the plant is editing the scenario: an FMU nesc-cosim has never seen,
with variable names of its own (a Cournot duopoly whose outputs are profits, a
payoff to maximise), runs when a scenario names it by path."""

from __future__ import annotations

import shutil

import numpy as np

from nesc_cosim import fmu_build, master, scenario
from conftest import ROOT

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


def test_foreign_fmu_runs_from_a_scenario(tmp_path, monkeypatch):
    lib = tmp_path / "elsewhere"
    (lib / "Cournot").mkdir(parents=True)
    shutil.copytree(ROOT / "fmus" / "common", lib / "common")
    (lib / "Cournot" / "model.toml").write_text(COURNOT_TOML)
    (lib / "Cournot" / "model.c").write_text(COURNOT_C)
    monkeypatch.setenv("NESC_COSIM_FMUS", str(lib))
    built = fmu_build.build_fmu("Cournot")
    monkeypatch.delenv("NESC_COSIM_FMUS")
    (tmp_path / "plants").mkdir()
    shutil.copy(built, tmp_path / "plants" / "Cournot.fmu")
    (tmp_path / "cournot.toml").write_text(SCENARIO)
    sc = scenario.load(tmp_path / "cournot.toml")
    assert sc.fmus[0].path == tmp_path / "plants" / "Cournot.fmu"
    result, trace = master.simulate(sc)
    assert result.status == "ok", result.message
    q_star = (12.0 - 3.0) / (3 * 1.0)    # symmetric Cournot equilibrium (alpha - c) / (3 beta)
    np.testing.assert_allclose(result.final["u"][0], [q_star, q_star], atol=0.03)
