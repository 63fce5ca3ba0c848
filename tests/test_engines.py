"""The compiled engine (nesc_cosim/_stepper.c) against the plain numpy path:
the same trajectories on the paper's scenarios, and the same faults."""

from __future__ import annotations

import numpy as np
import pytest

from nesc_cosim import fastpath, master, scenario
from conftest import ROOT, SCENARIOS

pytestmark = pytest.mark.skipif(not fastpath.available(), reason=f"no compiled engine: {fastpath.why_not()}")


def both(sc, **kw):
    return master.simulate(sc, engine="plain", **kw), master.simulate(sc, engine="compiled", **kw)


@pytest.mark.parametrize("name,sets", [
    ("fixed_demand.toml", []),
    ("bilinear_nesc.toml", []),
    ("bilinear_frihauf.toml", []),
    ("bilinear_frihauf_filtered.toml", []),
    ("quadratic_nesc.toml", [("run.integrator", "rk4")]),
    ("fixed_demand.toml", [("run.stop_time", 300.0), ("noise.sigma", 500.0), ("run.scheme", "gauss-seidel")]),
    # the nonlinear laws (controllers.NonlinearStep / _stepper.c nonlinear_step), with noise, a washout
    # and bounds on the way
    ("quadratic_nesc.toml", [("agents.player1.algorithm", "newton"), ("agents.player2.algorithm", "fixed-time")]),
    ("bilinear_nesc.toml", [("agents.player1.algorithm", "tikhonov"), ("agents.player2.algorithm", "tikhonov"),
                            ("agents.player2.reg", 0.05), ("run.stop_time", 500.0)]),
    ("fixed_demand.toml", [("run.stop_time", 300.0), ("noise.sigma", 500.0),
                           ("agents.producer1.algorithm", "newton"), ("agents.producer1.washout", 0.002),
                           ("agents.producer2.algorithm", "fixed-time"), ("agents.producer2.u_max", 80.0),
                           ("agents.producer3.algorithm", "tikhonov"), ("agents.producer3.reg_time", 30.0)]),
    # measurement delays (each its own), with noise and a washout behind them
    ("fixed_demand.toml", [("noise.sigma", 500.0), ("agents.producer1.delay", 0.5),
                           ("agents.producer2.delay", 0.01), ("agents.producer2.washout", 0.002),
                           ("agents.regulator.delay", 1.0)]),
])
def test_compiled_trajectories_equal_the_plain_path(name, sets):
    # 10 000 steps (the plain engine takes ~0.1 ms a step): bit-identity does not need the scenarios'
    # whole horizons; test_a_whole_paper_run_is_bit_identical runs one in full (slow)
    sets = [s for s in sets if s[0] != "run.stop_time"] + [("run.stop_time", 100.0)]
    sc = scenario.load(SCENARIOS / name, sets)
    (rp, tp), (rc, tc) = both(sc)
    assert rp.status == rc.status == "ok"
    assert tp.rows == tc.rows
    np.testing.assert_allclose(tc.data[: tc.rows], tp.data[: tp.rows], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rc.final["u"], rp.final["u"], rtol=1e-12, atol=1e-12)
    # in fact bit for bit: both paths do the same roundings in the same order
    assert np.array_equal(tc.data[: tc.rows], tp.data[: tp.rows], equal_nan=True)
    assert np.array_equal(rc.metrics["regret"], rp.metrics["regret"], equal_nan=True)


@pytest.mark.slow
def test_a_whole_paper_run_is_bit_identical():
    """The bilinear NESC run of Figures 1-2 over its whole 4000 s (400 000 steps) on both engines."""
    sc = scenario.load(SCENARIOS / "bilinear_nesc.toml")
    (rp, tp), (rc, tc) = both(sc)
    assert rp.status == rc.status == "ok" and tp.rows == tc.rows
    assert np.array_equal(tc.data[: tc.rows], tp.data[: tp.rows], equal_nan=True)


def test_compiled_ensemble_with_samples_equals_plain():
    members = [scenario.load(SCENARIOS / "fixed_demand.toml", [("run.stop_time", 100.0), ("noise.sigma", 100.0),
                                                                ("run.seed", 7 + k)]) for k in range(5)]
    sp, sc_ = master.Samples(members[0], 5, 1.0, 50.0), master.Samples(members[0], 5, 1.0, 50.0)
    (rp, tp) = master.simulate(members, engine="plain", samples=sp)
    (rc, tc) = master.simulate(members, engine="compiled", samples=sc_)
    assert np.array_equal(sp.u, sc_.u) and not np.isnan(sp.u).any()
    # the period averages sampled with them (a bench cell's dense error curve) are the same bits, and
    # the last is the metrics' own final period average
    assert np.array_equal(sp.avg, sc_.avg) and not np.isnan(sp.avg).any()
    assert np.array_equal(sp.avg[-1], rp.metrics["avg_final"])
    assert np.array_equal(tp.data[: tp.rows], tc.data[: tc.rows], equal_nan=True)


def test_noise_is_the_generators_own_stream_and_nothing_is_drawn_for_sigma_zero():
    """The compiled engine draws in C from each member's numpy Generator: after the run each
    Generator stands where a fresh one stands after standard_normal(steps x noisy agents) (the
    regulator, sigma = 0, draws nothing), and a measurement's noise is sigma times those numbers."""
    sets = [("run.stop_time", 50.0), ("noise.sigma", 100.0), ("record.every", 1)]
    members = [scenario.load(SCENARIOS / "fixed_demand.toml", sets + [("run.seed", 3 + k)]) for k in range(2)]
    sigmas = [[a.noise_sigma for a in m.agents] for m in members]
    assert all(s[-1] == 0.0 and all(v == 100.0 for v in s[:-1]) for s in sigmas)   # 3 producers, a regulator
    ens = master.Ensemble(members, engine="compiled")
    res = ens.run(master.Trace(members[0].n_steps + 1, 2, 4))
    ens.close()
    assert res.status == "ok"
    N = members[0].n_steps
    for k, m in enumerate(members):
        ref = np.random.default_rng(m.seed)
        ref.standard_normal((N, 3))
        assert ens.rngs[k].bit_generator.state == ref.bit_generator.state
    # the same members on the plain engine: bit-identical rows
    (_, tp) = master.simulate(members, engine="plain")
    (_, tc) = master.simulate(members, engine="compiled")
    assert np.array_equal(tp.data[: tp.rows], tc.data[: tc.rows], equal_nan=True)
    # at step 0 the noise is all that differs from a noise-free run: sigma times the first draws
    quiet = [scenario.load(SCENARIOS / "fixed_demand.toml", [("run.stop_time", 50.0), ("record.every", 1),
                                                             ("run.seed", 3 + k)]) for k in range(2)]
    (_, tq) = master.simulate(quiet, engine="compiled")
    for k, m in enumerate(members):
        first = np.random.default_rng(m.seed).standard_normal(3)
        np.testing.assert_allclose(tc.data[1, k, :3, 4] - tq.data[1, k, :3, 4], 100.0 * first, rtol=1e-9, atol=1e-6)
        assert tc.data[0, k, 3, 4] == tq.data[0, k, 3, 4]


FAULT = ROOT / "tests" / "data" / "fault_injector.toml"


@pytest.mark.parametrize("mode", [1, 2, 3, 5, 6])
def test_faults_are_the_same_on_both_engines(mode):
    sc = scenario.load(FAULT, [("fmus.plant.parameters.mode", float(mode))])
    (rp, tp), (rc, tc) = both(sc)
    assert (rp.status, rp.message, rp.steps) == (rc.status, rc.message, rc.steps)
    assert tp.rows == tc.rows
    assert np.array_equal(tp.data[: tp.rows], tc.data[: tc.rows], equal_nan=True)
    assert rp.status == ("ok" if mode == 5 else "failed")


def test_ensemble_member_failures_are_the_same_on_both_engines():
    """Members 1 and 3 fail (Error, NaN); the others run on, on both engines alike."""
    modes = [0.0, 1.0, 0.0, 3.0, 0.0]
    members = [scenario.load(FAULT, [("fmus.plant.parameters.mode", m), ("fmus.plant.parameters.t_fault", 3.0 + k)])
               for k, m in enumerate(modes)]
    (rp, tp) = master.simulate(members, engine="plain", strict=False)
    (rc, tc) = master.simulate(members, engine="compiled", strict=False)
    assert rp.failed == rc.failed
    assert [f is not None for f in rp.failed] == [False, True, False, True, False]
    assert "plant[1]" in rp.failed[1] and "t = 4 s" in rp.failed[1]
    assert "plant[3]" in rp.failed[3] and "= nan" in rp.failed[3] and "t = 6 s" in rp.failed[3]
    assert np.array_equal(tp.data[: tp.rows], tc.data[: tc.rows], equal_nan=True)
    assert rp.status == rc.status == "ok"


def test_without_a_compiler_the_plain_path_runs_with_one_warning(tmp_path):
    import subprocess
    import sys

    env = {**__import__("os").environ, "CC": "no-such-compiler", "NESC_COSIM_CACHE": str(tmp_path / "cache")}
    # the FMUs need a compiler too: build them first, with the real one, into the same fresh cache
    subprocess.run([sys.executable, "-m", "nesc_cosim", "fmus", "build", "BilinearGame"], check=True,
                   env={**env, "CC": "gcc"}, capture_output=True)
    r = subprocess.run([sys.executable, "-m", "nesc_cosim", "run", str(SCENARIOS / "bilinear_nesc.toml"),
                        "--stop-time", "50", "--no-progress", "--out", str(tmp_path / "b.rrd")],
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    warnings = [line for line in r.stderr.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "compiled engine unavailable" in warnings[0] and "plain Python path" in warnings[0]


def test_no_blas_thread_spins_after_an_ensemble_build():
    """scipy's expm used to build the controllers, and OpenBLAS worker threads then spun ~0.1 s of
    CPU after every build (process CPU well above wall); the exponentials are plain numpy now
    (controllers.expm4, no BLAS), whatever OPENBLAS_NUM_THREADS says: nothing runs after a build."""
    import resource
    import time

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    sc = scenario.load(SCENARIOS / "fixed_demand.toml", [("run.stop_time", 10.0)])
    master.Ensemble([sc]).close()
    spent = []
    for _ in range(3):
        ens = master.Ensemble([sc] * 50)
        ens.close()
        c1 = cpu()
        time.sleep(0.3)
        spent.append(cpu() - c1)
    assert min(spent) < 0.03, spent


def test_the_loop_built_for_a_structure_equals_the_generic_one(monkeypatch):
    """fastpath.specialized compiles the step loop with the ensemble's structure as constants;
    its trajectories are the generic loop's, bit for bit (noise, bounds and washout included)."""
    from nesc_cosim import fastpath

    sets = [("run.stop_time", 100.0), ("noise.sigma", 300.0), ("record.every", 3),
            ("agents.producer1.u_min", 0.0), ("agents.producer2.washout", 0.02)]
    members = [scenario.load(SCENARIOS / "fixed_demand.toml", sets + [("run.seed", 11 + k)]) for k in range(3)]
    ens = master.Ensemble(members, engine="compiled")
    try:
        lib = fastpath.specialized(ens)
        header = fastpath.spec_header(ens)
    finally:
        ens.close()
    assert lib is not None and "#define SPEC_N 4" in header and "#define SPEC_BOUNDED 1" in header
    (_, ts) = master.simulate(members, engine="compiled")
    monkeypatch.setenv("NESC_COSIM_SPECIALIZE", "0")
    other = master.Ensemble(members[:1], engine="compiled")
    try:
        assert fastpath.specialized(other) is None
    finally:
        other.close()
    (_, tg) = master.simulate(members, engine="compiled")
    assert ts.rows == tg.rows and np.array_equal(ts.data[: ts.rows], tg.data[: tg.rows], equal_nan=True)
