"""Honest answers on plants of one's own: the NE solver on steady states and under
bounds, run supervised; a verdict on every run; tuning advice that names the
violated rule with numbers and proposes settings that work; vector agents;
agents' own actions as sources; the washout filter."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from nesc_cosim import fastpath, master, nash, recording, scenario, summary
from conftest import ROOT, SCENARIOS, build_own_plant

FIRM = """
[agents.f{i}]
algorithm = "nesc"
drives = "m.q_{i}"
measures = "m.profit_{i}"
kind = "payoff"
a = {a}
gamma = {gamma}
epsilon = 0.2
kappa = {kappa}
u0 = {u0}
{extra}
"""
KAPPAS = (0.71, 0.53, 0.37)


def cournot(tmp_path, c=(10.0, 16.0, 22.0), a=0.5, gamma=0.2, u0=1.0, extra="", stop=1500.0, name="c"):
    text = (f'title = "three-firm Cournot"\n[run]\nstep = 0.01\nstop_time = {stop}\n[fmus.m]\nfmu = "Cournot"\n'
            f"parameters = {{ alpha = 100.0, beta = 1.0, c_1 = {c[0]}, c_2 = {c[1]}, c_3 = {c[2]} }}\n")
    text += "".join(FIRM.format(i=i + 1, a=a, gamma=gamma, kappa=KAPPAS[i], u0=u0, extra=extra) for i in range(3))
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def q_star(c, alpha=100.0):
    return np.array([(alpha - 4 * ci + sum(c)) / 4 for ci in c])


# ---------------------------------------------------------------- the solver --

# (6 s and 9 s: the solver on a dynamic plant stays in make test, test_nash's started at its steady state)
@pytest.mark.parametrize("extra", [pytest.param("", marks=pytest.mark.slow), pytest.param('kind = "me"', marks=pytest.mark.slow)])
def test_solver_finds_the_steady_state_ne_of_a_lag_plant(tmp_path, extra):
    """u* = Pref + lambda / 2 for a generator whose output lags its set-point (tau = 2 s)."""
    text = (SCENARIOS / "lag_generator_me.toml").read_text()
    text = text.replace("tau = 0.2", "tau = 2.0").replace('kind = "me"', extra).replace("[nash]\ngen = 4.0", "")
    path = tmp_path / "lag.toml"
    path.write_text(text)
    sc = scenario.load(path)
    sol = nash.solve(sc)
    assert sol.u[0] == pytest.approx(3.0 + 2.0 / 2, abs=1e-6)
    assert 20.0 < sol.settle_time < 100.0        # ~ 30 time constants to settle to 1e-12
    assert "steady state after at most" in sol.describe(sc.agent_names)


def test_solver_gives_the_box_constrained_ne_with_bounds(tmp_path):
    c = (10.0, 16.0, 60.0)                      # firm 3's unconstrained optimum is negative
    free = scenario.load(cournot(tmp_path, c=c, u0=10.0, name="free"))
    np.testing.assert_allclose(nash.solve(free).u, q_star(c), atol=1e-6)
    assert q_star(c)[2] < 0
    bounded = scenario.load(cournot(tmp_path, c=c, u0=10.0, extra="u_min = 0.0", name="bounded"))
    sol = nash.solve(bounded)
    # firm 3 out of the market; the other two play the duopoly: q_i = (alpha - 3 c_i + c_1 + c_2) / 3
    np.testing.assert_allclose(sol.u, [(100 - 30 + 26) / 3, (100 - 48 + 26) / 3, 0.0], atol=1e-6)
    assert sol.bounded and "box-constrained NE" in sol.describe(bounded.agent_names)
    # the run keeps every applied action inside the bounds
    sc = scenario.load(cournot(tmp_path, c=c, u0=10.0, a=2.0, gamma=0.1, extra="u_min = 0.0", stop=200.0, name="b2"))
    _, trace = master.simulate(sc)
    applied = trace.column("applied")[:-1]         # the last row holds the final state only
    assert applied.min() >= 0.0 and trace.column("u").min() >= 0.0
    assert (applied[:, 0, 2] == 0.0).sum() > 100     # firm 3's dither is cut at the bound


def test_the_readme_ssp_command_solves_its_ne(cli):
    r = cli("nash", str(SCENARIOS / "fixed_demand_ssp.toml"), "--set", "system.parameter_set=high_demand.ssv")
    assert r.returncode == 0, r.stderr
    assert "regulator = 76.6667" in r.stdout and "\n" not in r.stdout.strip()


def test_an_fmu_that_aborts_while_solved_is_one_message_and_a_recording(cli, tmp_path):
    text = (ROOT / "tests" / "data" / "fault_injector.toml").read_text().replace("[nash]\nagent = 1.0", "")
    path = tmp_path / "abort.toml"
    path.write_text(text)
    out = tmp_path / "abort.rrd"
    sets = ["--set", "fmus.plant.parameters.mode=4.0", "--set", "fmus.plant.parameters.t_fault=0.0"]
    r = cli("run", str(path), "--out", str(out), "--no-progress", *sets)
    assert r.returncode == 1
    assert "Traceback" not in r.stderr
    line = [x for x in r.stderr.splitlines() if x.startswith("nesc-cosim: error:")]
    assert len(line) == 1
    assert ("FMU instance 'plant': the process was killed by signal SIGABRT in fmi2DoStep while the NE solver "
            "evaluated the plants") in line[0]
    rec = recording.read(out)
    assert "/summary" in rec and "/fault" in rec
    r = cli("nash", str(path), *sets)
    assert r.returncode == 1 and "while the NE solver evaluated the plants" in r.stderr


# ---------------------------------------------------------------- verdicts --

def test_verdicts_and_the_exit_code_that_gates_on_them(cli, tmp_path):
    out = str(tmp_path / "v.rrd")
    r = cli("run", str(SCENARIOS / "bilinear_frihauf.toml"), "--stop-time", "1000", "--no-progress", "--out", out,
            "--require-convergence")
    assert r.returncode == 3
    assert "verdict: not converged (period-averaged u within " in r.stdout
    assert "not converged" in r.stderr
    r = cli("run", str(SCENARIOS / "bilinear_nesc.toml"), "--no-progress", "--out", out, "--require-convergence")
    assert r.returncode == 0, r.stderr
    assert "verdict: converged (" in r.stdout
    # a plant with no root: no NE known, said as such
    path = tmp_path / "gain.toml"
    path.write_text('[run]\nstep = 0.01\nstop_time = 5.0\n[fmus.g]\nfmu = "Gain"\nparameters = { k = 2.0 }\n'
                    '[agents.a]\nalgorithm = "nesc"\ndrives = "g.x"\nmeasures = "g.y"\na = 0.1\ngamma = 0.1\n'
                    'kappa = 0.5\n')
    r = cli("run", str(path), "--no-progress", "--out", out)
    assert r.returncode == 0 and "verdict: no NE known" in r.stdout


@pytest.mark.slow   # (3.6 s) a study of the advice; test_tune_* and the verdict tests stay in make test
def test_a_badly_tuned_cournot_market_is_not_converged_and_the_advice_fixes_it(cli, tmp_path):
    """The README example's settings (a = 0.5, gamma = 0.2) on three firms with profits in the
    hundreds stall far from q* = (27, 21, 15): the run says so, tune names the leak, and the
    settings it proposes converge."""
    path = cournot(tmp_path)
    out = str(tmp_path / "c.rrd")
    r = cli("run", str(path), "--no-progress", "--out", out)
    assert r.returncode == 0
    assert "verdict: not converged" in r.stdout
    finals = [float(line.split()[1]) for line in r.stdout.splitlines() if re.match(r"f\d ", line)]
    assert max(finals) < 5.0                     # stalled near (3.8, 2.3, 1.2)
    r = cli("tune", str(path))
    assert r.returncode == 0, r.stderr
    assert "the cost's size leaks through the filter: |J| up to 729" in r.stdout
    assert "(the run stalls where |J| ~ a^2 omega^2 / (2 gamma^2 epsilon) = 311)" in r.stdout
    proposed = r.stdout.split("proposed (as --set arguments):")[1].split()
    assert proposed[0] == "--set" and all(p.startswith("agents.f") for p in proposed[1::2])
    r = cli("run", str(path), "--no-progress", "--out", out, "--require-convergence", *proposed)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "verdict: converged" in r.stdout


def test_the_washout_filter_removes_the_leak(tmp_path):
    """The README example's settings again, with a high-pass filter on each measured profit."""
    import dataclasses

    from nesc_cosim import summary

    path = cournot(tmp_path, extra="washout = 0.1")
    # judged at 5 %: the three firms' u swing by +-0.2-0.3 at the beats of their dithers (0.18 Hz and
    # below), which no average over one firm's own dither period removes (3.5 % of q3* = 15)
    sc = dataclasses.replace(scenario.load(path), nash=tuple(q_star((10.0, 16.0, 22.0))), tolerance=0.05)
    result, trace = master.simulate(sc)
    s = summary.summarize(sc, trace, result)
    assert s.verdict == "converged", s.verdict_reason
    assert max(abs(a.bias) / a.nash for a in s.agents) < 0.01      # the window means within 1 %
    plain = dataclasses.replace(scenario.load(cournot(tmp_path, name="plain")), nash=sc.nash, tolerance=0.05)
    r0, t0 = master.simulate(plain)
    assert summary.summarize(plain, t0, r0).verdict == "not converged"
    if fastpath.available():
        short = scenario.load(path, [("run.stop_time", 100.0)])
        (_, tp), (_, tc) = master.simulate(short, engine="plain"), master.simulate(short, engine="compiled")
        assert np.array_equal(tp.data[: tp.rows], tc.data[: tc.rows], equal_nan=True)


def test_tune_warns_when_the_dither_is_fast_for_the_plant(cli, tmp_path):
    text = (SCENARIOS / "lag_generator_me.toml").read_text().replace("tau = 0.2", "tau = 2.0")
    text = text.replace("kappa = 0.5", "kappa = 1.0").replace('kind = "me"', "")
    path = tmp_path / "lag.toml"
    path.write_text(text)
    r = cli("tune", str(path))
    assert r.returncode == 0, r.stderr
    assert "slow against the dither (kappa = 1 Hz: omega tau = 12" in r.stdout
    assert "--set agents.gen.kappa=0.02" in r.stdout
    lag = float(r.stdout.split("demod_phase = ")[1].split()[0].rstrip(")"))    # or keep kappa, demodulate lagged
    assert 1.45 < lag < 1.5          # atan(omega tau) of the measured tau (~1.9 s against the FMU's 2 s)


def test_check_warns_about_the_papers_near_equal_frequencies(cli):
    r = cli("check", str(SCENARIOS / "fixed_demand.toml"))
    assert r.returncode == 0
    assert "kappa 0.1778 and 0.1824 Hz are 2.5 % apart: their beat period 217 s" in r.stdout
    r = cli("check", str(SCENARIOS / "fixed_demand.toml"), "--set", "agents.producer2.kappa=0.3556")
    assert "is twice 0.1778 Hz" in r.stdout and "0.3556 = 0.1778 + 0.1824 Hz" in r.stdout


# ---------------------------------------------------------------- agents --

VECTOR = """
title = "one agent, two actions, one cost"
[run]
step = 0.01
stop_time = {stop}
[fmus.bowl]
fmu = "Bowl"
[agents.me]
algorithm = "nesc"
measures = "bowl.J"
a = 0.2
gamma = 0.5
epsilon = 0.2
actions = [ {{ drives = "bowl.x", kappa = 0.71 }}, {{ drives = "bowl.y", kappa = 0.43, u0 = 0.5 }} ]
[nash]
me = [1.0, -2.0]
"""


def test_a_two_dimensional_agent_reaches_its_optimum_on_both_engines(tmp_path):
    path = tmp_path / "vec.toml"
    path.write_text(VECTOR.format(stop=400.0))
    sc = scenario.load(path)
    assert sc.agent_names == ["me.1", "me.2"] and sc.nash == (1.0, -2.0)
    assert [a.u0 for a in sc.agents] == [0.0, 0.5]
    result, trace = master.simulate(sc)
    np.testing.assert_allclose(result.final["u"][0], [1.0, -2.0], atol=0.02)
    sol = nash.solve(sc)
    np.testing.assert_allclose(sol.u, [1.0, -2.0], atol=1e-6)
    if fastpath.available():
        short = scenario.load(path, [("run.stop_time", 50.0), ("noise.sigma", 0.5)])
        (_, tp), (_, tc) = master.simulate(short, engine="plain"), master.simulate(short, engine="compiled")
        assert np.array_equal(tp.data[: tp.rows], tc.data[: tc.rows], equal_nan=True)
        # one measurement, one noise sample: both actions see the same noisy cost
        assert np.array_equal(tp.column("measured")[:, 0, 0], tp.column("measured")[:, 0, 1], equal_nan=True)


def test_vector_syntax_is_not_fan_out(tmp_path, cli):
    bad = tmp_path / "bad.toml"
    bad.write_text(VECTOR.format(stop=10.0).replace('measures = "bowl.J"', 'measures = "bowl.J"\nkappa = 0.3'))
    r = cli("check", str(bad))
    assert r.returncode == 2 and "agents.me.kappa: goes into each entry of actions = [...]" in r.stderr


def test_the_regulator_reading_nominal_supply_removes_the_price_offset():
    """Measured over 2000-3000 s: dithered reading -0.015 below 130/3, nominal reading within 0.002."""
    means = {}
    for name in ("fixed_demand.toml", "fixed_demand_nominal.toml"):
        sc = scenario.load(SCENARIOS / name, [("run.stop_time", 3000.0)])
        _, trace = master.simulate(sc)
        t = trace.t[: trace.rows]
        lam = trace.column("u")[:, 0, 3]
        means[name] = float(lam[t >= 2000.0].mean()) - 130 / 3
    assert means["fixed_demand.toml"] < -0.01
    assert abs(means["fixed_demand_nominal.toml"]) < 0.002
    sc = scenario.load(SCENARIOS / "fixed_demand_nominal.toml")
    assert [str(c.src) for c in sc.connections] == [f"agents.producer{i}.u" for i in (1, 2, 3)]
    if fastpath.available():
        short = scenario.load(SCENARIOS / "fixed_demand_nominal.toml", [("run.stop_time", 100.0)])
        (_, tp), (_, tc) = master.simulate(short, engine="plain"), master.simulate(short, engine="compiled")
        assert np.array_equal(tp.data[: tp.rows], tc.data[: tc.rows], equal_nan=True)


@pytest.mark.slow
def test_tune_proposes_the_gain_a_plant_with_tiny_gradients_needs(cli, tmp_path):
    """The stiff mass-damper's cost moves by 2e-7 per newton: at gain 1 NESC would need ~3e10 s.
    tune measures the curvature, predicts the time to the NE, and proposes a gain (and a gamma,
    within the dither rule) with which the run converges."""
    path = tmp_path / "stiff.toml"
    path.write_text('title = "stiff"\n[run]\nstep = 0.01\nstop_time = 600.0\n[fmus.md]\nfmu = "MassDamper"\n'
                    'kind = "me"\n[agents.force]\nalgorithm = "nesc"\ndrives = "md.u"\nmeasures = "md.J"\na = 0.5\n'
                    "gamma = 0.1\nepsilon = 0.2\nkappa = 0.124\n")
    r = cli("tune", str(path))
    assert r.returncode == 0, r.stderr
    assert "the plant's curvature dF/du = 2.2e-08 is small against gain = 1" in r.stdout
    assert "predicted time to the NE" in r.stdout
    proposed = r.stdout.split("proposed (as --set arguments):")[1].split()
    assert "agents.force.gain" in " ".join(proposed)
    r = cli("run", str(path), "--no-progress", "--out", str(tmp_path / "s.rrd"), "--require-convergence", *proposed)
    assert r.returncode == 0, r.stdout + r.stderr
    r0 = cli("run", str(path), "--no-progress", "--out", str(tmp_path / "s0.rrd"))
    assert "verdict: not converged" in r0.stdout


@pytest.mark.slow
def test_bounds_without_bias_the_firm_at_its_bound_leaves_the_others_unbiased(tmp_path):
    """The bench's three-firm Cournot market, firm 3 at its bound q = 0 at the NE: a dither clipped
    at the bound applied an average of a / pi there and biased the others (firm 1's window mean
    1.0 % below q1* = 3.5). Near a bound the dither now shrinks to the room left (at least 5 % of
    a), its demodulation gain growing with it: every firm within 0.5 % of the box-constrained NE,
    and both engines agree to the bit."""
    from nesc_cosim import problems

    raw = problems.scenario_dict("cournot", "nesc", {})
    path = tmp_path / "cournot.toml"
    path.write_text(scenario._dump_toml(raw))
    sc = scenario.load(path)
    (rp, tp), (rc, tc) = master.simulate(sc, engine="plain"), master.simulate(sc, engine="compiled")
    assert np.array_equal(tp.data[: tp.rows], tc.data[: tc.rows])
    s = summary.summarize(sc, tc, rc)
    for a in s.agents:
        assert abs(a.bias) / max(abs(a.nash), 1.0) < 0.005, (a.name, a.bias)
    applied = tc.column("applied")[:, 0, :]
    assert applied.min() >= 0.0                               # inside the box, always
    assert applied[-5000:, 2].mean() < 1.1 * 0.05 * 0.2 / np.pi   # firm 3: about a_min / pi (a / pi before)


ROOMS_TOML = """model_identifier = "Rooms"
description = "two heated rooms sharing a wall"
substep = "0.05 * C / (k + 2 * c)"
variables = [
  { name = "C", causality = "parameter", start = 2e4, unit = "J/K" },
  { name = "k", causality = "parameter", start = 100.0, unit = "W/K" },
  { name = "c", causality = "parameter", start = 50.0, unit = "W/K" },
  { name = "Ta", causality = "parameter", start = 5.0, unit = "degC" },
  { name = "w", causality = "parameter", start = 1e-4 },
  { name = "u1", causality = "input", start = 0.0, unit = "W" },
  { name = "u2", causality = "input", start = 0.0, unit = "W" },
  { name = "T1", causality = "output", state = true, derivative = "der_T1", depends = ["T1"], unit = "degC" },
  { name = "T2", causality = "output", state = true, derivative = "der_T2", depends = ["T2"], unit = "degC" },
  { name = "der_T1", causality = "local" },
  { name = "der_T2", causality = "local" },
  { name = "J1", causality = "output", depends = ["T1", "u1"] },
  { name = "J2", causality = "output", depends = ["T2", "u2"] },
]
"""
ROOMS_C = """#include "model.h"
void model_derivatives(Model *m) {
    V(der_T1) = (V(u1) - V(k) * (V(T1) - V(Ta)) - V(c) * (V(T1) - V(T2))) / V(C);
    V(der_T2) = (V(u2) - V(k) * (V(T2) - V(Ta)) - V(c) * (V(T2) - V(T1))) / V(C);
}
void model_outputs(Model *m) {
    double e1 = V(T1) - 21.0, e2 = V(T2) - 19.0;
    V(J1) = e1 * e1 + V(w) * V(u1) * V(u1);
    V(J2) = e2 * e2 + V(w) * V(u2) * V(u2);
}
"""


def test_tune_measures_the_bias_a_lagged_plant_gives_at_the_ne(tmp_path):
    """Two heated rooms (C = 2e4 J/K, tau 100-200 s), J_i = (T_i - Tref_i)^2 + w u_i^2: the lag
    passes the dither's effect on T, not on w u^2, so the estimate at the NE is 2 e_i Re G_ii(j omega)
    + 2 w u_i*, not 0, at the frequency the time-scale rule allows (omega tau = 0.3): runs settled
    100-150 W off the NE of 697 W. The probe's estimate matches that formula of the linear plant;
    tune warns, and its lowered frequencies are spread apart (one agent at a time they came out 4 %
    apart). A plant whose cost sees u only through its lag (the lag generator) gets no such warning."""
    from nesc_cosim import advice

    fmu = build_own_plant(tmp_path, "Rooms", ROOMS_TOML, ROOMS_C, cache=tmp_path / "cache")
    C, k, c, Ta, w = 2e4, 100.0, 50.0, 5.0, 1e-4
    A = np.array([[k + c, -c], [-c, k + c]])
    Ainv = np.linalg.inv(A)
    # the NE: 2 (T_i - Tref_i) Ainv_ii + 2 w u_i = 0, T = Ainv (u + k Ta)
    M = 2 * np.diag(np.diag(Ainv)) @ Ainv + 2 * w * np.eye(2)
    ne = np.linalg.solve(M, 2 * np.diag(Ainv) * (np.array([21.0, 19.0]) - Ainv @ np.full(2, k * Ta)))
    agents = "".join(f"""
[agents.heater{i}]
algorithm = "nesc"
drives = "house.u{i}"
measures = "house.J{i}"
a = 100.0
gamma = 0.0001
epsilon = 0.2
kappa = {kap}
u0 = 2000.0
""" for i, kap in ((1, 0.002), (2, 0.0031)))
    path = tmp_path / "rooms.toml"
    path.write_text(f'title = "rooms"\n[run]\nstep = 1.0\nstop_time = 20000.0\n[fmus.house]\nfmu = "{fmu}"\n'
                    f"{agents}[nash]\nheater1 = {float(ne[0])!r}\nheater2 = {float(ne[1])!r}\n")
    sc = scenario.load(path)
    probes = advice.probe(sc)
    T = Ainv @ (ne + k * Ta)
    for j, p in enumerate(probes):
        om = 2 * np.pi * p.offset_kappa
        G = np.linalg.inv(A + 1j * om * C * np.eye(2))[j, j]
        estimate = 2 * (T[j] - (21.0, 19.0)[j]) * G.real + 2 * w * ne[j]
        assert p.curvature == pytest.approx(2 * Ainv[j, j] ** 2 + 2 * w, rel=1e-4)
        # (the formula is continuous-time; the probe steps as the engines do, at h = 1 s 2.2 % off it,
        # at h = 0.1 s within 0.2 %: -117.0 W against -116.9 W)
        # the run settles where the averaged estimate vanishes: one Newton step on it, its own slope
        # 2 Ainv_jj Re G_jj + 2 w (the lagged part as the dither sees it), not the static curvature
        slope = 2 * Ainv[j, j] * G.real + 2 * w
        assert p.row[j] == pytest.approx(slope, rel=0.03)
        assert p.offset == pytest.approx(-estimate / slope, rel=0.03), (j, p.offset, -estimate / slope)
        assert p.offset < -0.05 * ne[j]                  # tens of watts: far outside the 1 % band
    adv = advice.with_probes(sc, probes)
    text = adv.text()
    assert text.count("estimates a gradient that does not vanish") == 2, text
    k1, k2 = adv.proposals["agents.heater1.kappa"], adv.proposals["agents.heater2.kappa"]
    assert k1 < probes[0].offset_kappa and k2 < probes[1].offset_kappa
    # lowered one agent at a time (the joint rule may lower them further), they must still satisfy
    # the frequency rules (they once came out 4 % apart); spread where they would not
    tuned = scenario.load(path, [(k_, v) for k_, v in adv.proposals.items()])
    assert abs(k1 - k2) > 0.05 * max(k1, k2) and not advice._frequency_relations(tuned.agents), text
    # the scale rule raises the gain; the leak grows with it (F carries the gain), so a washout is proposed
    for i in (1, 2):
        assert adv.proposals[f"agents.heater{i}.gain"] > 100
        assert adv.proposals[f"agents.heater{i}.washout"] == pytest.approx(adv.proposals[f"agents.heater{i}.kappa"] / 5)
    # the beat rule: each heater's dither reaches the other room through the wall, |dJ_i/du_j| =
    # |2 e_i Ainv_ij| at the NE, and at the raised gain the frequencies lowered to 9.3e-5 and
    # 8.3e-5 Hz beat every 9.5e4 s (a 7e5 s run wandered by +-25 W): spread further, then none left
    e = T - np.array([21.0, 19.0])
    for (i, j), S in probes.cross.items():
        i, j = int(i[-1]) - 1, int(j[-1]) - 1
        assert S == pytest.approx(abs(2 * e[i] * Ainv[i, j]), rel=1e-3), (i, j, S, e, probes.cross)
    assert "demodulates into its estimate at their beat" in text
    final = {a.name: adv.proposals[f"agents.{a.name}.kappa"] for a in tuned.agents}
    again = advice.Advice(proposals=dict(adv.proposals))
    advice._beat_advice(again, tuned.agents, probes.cross, final)
    assert not again.warnings, again.warnings
    # so much slower a dither (and its gamma, by the filter rule) needs a longer run: said, proposed
    assert "with the settings proposed" in text
    assert adv.proposals["analysis.window"] == pytest.approx(3 / min(final.values()), rel=1e-3)
    assert adv.proposals["run.stop_time"] > 20000.0 + adv.proposals["analysis.window"]
    lag = scenario.load(SCENARIOS / "lag_generator_me.toml")
    assert "does not vanish" not in advice.with_probes(lag, advice.probe(lag)).text()


def test_tune_says_a_linear_cost_has_no_ne_to_seek(tmp_path):
    """The Reference-FMUs' Feedthrough (output = input) measured as a cost: dJ/du = 1 whatever u.
    tune said "no warnings" (curvature 0, predicted time inf); now it says there is no NE. The
    bilinear game has a zero diagonal too (its NE comes from the coupling): no such warning."""
    import sys

    from nesc_cosim import advice

    sys.path.insert(0, str(ROOT / "tests" / "reference_fmus"))
    import build as reference

    path = tmp_path / "ft.toml"
    path.write_text(f'[run]\nstep = 0.01\nstop_time = 100.0\n[fmus.ft]\nfmu = "{reference.cached("Feedthrough", 2)}"\n'
                    '[agents.a]\nalgorithm = "nesc"\ndrives = "ft.Float64_continuous_input"\n'
                    'measures = "ft.Float64_continuous_output"\na = 0.1\ngamma = 0.1\nepsilon = 0.2\nkappa = 0.5\n')
    sc = scenario.load(path)
    text = advice.with_probes(sc, advice.probe(sc)).text()
    assert "has no Nash equilibrium" in text and "dJ/du = 1" in text, text
    bil = scenario.load(SCENARIOS / "bilinear_nesc.toml")
    probes = advice.probe(bil)
    assert all(p.curvature == pytest.approx(0.0, abs=1e-6) for p in probes) and not probes.flat


def test_tune_predicts_the_noise_wander_of_the_papers_noisy_market():
    """The paper's noise study (Figure 4's market, sigma on the producers' measured costs): tune's
    noise rule (the controllers' exact one-step maps closed through the plant's Jacobian, the
    noise white per step, the discrete Lyapunov equation) predicts the price's RMS wander, which
    no producer's own measurement shows: against 4 runs of 20000 s (their spread about the window
    mean, the dither's ripple taken out) within 15 % (the runs scatter by as much: 0.105-0.143);
    in proportion to sigma. At sigma = 1000 its window extremes reach the band: said."""
    from nesc_cosim import advice, api

    path = SCENARIOS / "fixed_demand_noise.toml"
    sc = scenario.load(path, [("noise.sigma", 500.0)])
    probes = advice.probe(sc)
    pred = advice.noise_spread(sc, advice.Advice(), probes.jac)
    seen = []
    for seed in (1, 2, 3, 4):
        r = api.run(path, engine="compiled", **{"noise.sigma": 500.0, "run.stop_time": 20000.0,
                                                "analysis.window": 17000.0, "run.seed": seed})
        reg = {a["name"]: a for a in r.summary_data["agents"]}["regulator"]
        seen.append(reg["spread"] ** 2 - reg["ripple_rms"] ** 2)
    assert pred["regulator"] == pytest.approx(float(np.sqrt(np.mean(seen))), rel=0.15), (pred, seen)
    loud = scenario.load(path, [("noise.sigma", 1000.0)])
    adv = advice.with_probes(loud, advice.probe(loud))
    assert adv.noise["regulator"] == pytest.approx(2 * pred["regulator"], rel=1e-6)
    assert "the measurement noise makes the actions wander" in adv.text()
    assert "measurement noise" not in advice.with_probes(sc, probes).text()


def test_tunes_predicted_time_to_the_ne_is_to_the_scenarios_tolerance():
    """The scale rule predicts the averaged dynamics' time to come within the verdict's band
    (analysis.tolerance of the agent's scale), not within a fixed 1 %: from a distance d at rate r,
    ln(d / (tol scale)) / r, so a 5 % band is reached ln(5) / r sooner."""
    from nesc_cosim import advice

    got = {}
    for tol in (0.01, 0.05):
        sc = scenario.load(SCENARIOS / "quadratic_nesc.toml", [("analysis.tolerance", tol)])
        a = sc.agents[0]
        p = advice.Probe(name=a.name, J0=0.0, slope=0.0, settle=0.0, tau=0.0, curvature=2.0, distance=3.0)
        advice._scale_advice(sc, advice.Advice(), a, p, a.gamma, a.epsilon, 2 * math.pi * a.kappa)
        rate = advice.slow_rate(a.algorithm, a.gain * 2.0) * a.gamma * a.epsilon
        scale = max(1.0, abs(sc.nash[0]))
        assert p.predicted == pytest.approx(math.log(3.0 / (tol * scale)) / rate, rel=1e-12)
        got[tol] = p.predicted
    assert got[0.01] - got[0.05] == pytest.approx(math.log(5.0) / rate, rel=1e-9)
