"""Faults of real FMUs made for the purpose (FaultInjector): one clear message
naming the instance, the FMI function and the time; a non-zero exit; and the
recording up to the failure readable."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from nesc_cosim import recording
from conftest import ROOT

SCN = ROOT / "tests" / "data" / "fault_injector.toml"


def run_fault(cli, tmp_path, mode: int, *extra: str):
    out = tmp_path / f"mode{mode}.rrd"
    r = cli("run", str(SCN), "--out", str(out), "--no-progress", "--set", f"fmus.plant.parameters.mode={mode}.0",
            *extra)
    return r, out


def assert_recorded_until(out, t_end: float):
    rec = recording.read(out)
    t, u = rec["/u/agent"]
    assert len(t) > 100
    assert t.max() == pytest.approx(t_end, abs=0.011)
    assert np.all(np.isfinite(u))
    assert "/fault" in rec
    return rec


@pytest.mark.parametrize("mode,function,detail", [
    (1, "fmi2DoStep", "returned Error"),
    (2, "fmi2DoStep", "returned Discard 4 times in a row"),
    (3, "fmi2DoStep", "gave a non-finite output plant.J = nan"),
    (6, "fmi2DoStep", "gave a non-finite output plant.J = inf"),
])
def test_fault_is_reported_and_recording_kept(cli, tmp_path, mode, function, detail):
    r, out = run_fault(cli, tmp_path, mode)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1, r.stderr
    assert f"FMU instance 'plant': {function} {detail}" in err[0]
    assert "t = 5 s" in err[0]
    if mode in (3, 6):      # the FMU's own numbers ran away: the remedy for a co-simulation FMU
        assert 'run it as model exchange (kind = "me", integrator = "cvode") if it offers it, or with a smaller run.step' in err[0]
    assert str(SCN) in err[0]
    assert_recorded_until(out, 4.99)


def test_error_message_carries_the_fmu_log(cli, tmp_path):
    r, out = run_fault(cli, tmp_path, 1)
    assert "injected error at t = 5" in r.stderr


def test_transient_discard_is_retried_and_the_run_completes(cli, tmp_path):
    r, out = run_fault(cli, tmp_path, 5)
    assert r.returncode == 0, r.stderr
    rec = recording.read(out)
    assert rec["/u/agent"][0].max() == pytest.approx(20.0)


def test_discard_retries_are_bounded_by_the_scenario(cli, tmp_path):
    r, out = run_fault(cli, tmp_path, 2, "--set", "run.max_discard_retries=0")
    assert r.returncode == 1
    assert "returned Discard 1 times in a row (max_discard_retries = 0)" in r.stderr


def test_fmu_that_aborts_the_process(cli, tmp_path):
    r, out = run_fault(cli, tmp_path, 4)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert "FMU instance 'plant': the simulation process was killed by signal SIGABRT in fmi2DoStep at t = 5 s" \
        in r.stderr
    assert_recorded_until(out, 4.99)


def test_ctrl_c_stops_cleanly_and_keeps_the_recording(tmp_path):
    out = tmp_path / "interrupted.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "nesc_cosim", "run", str(ROOT / "scenarios" / "fixed_demand.toml"),
                             "--out", str(out), "--no-progress", "--stop-time", "1000000"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    time.sleep(2.5)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C does: the whole process group
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert "interrupted by the user at t =" in stderr
    rec = recording.read(out)
    t, u = rec["/u/producer1"]
    assert 0 < t.max() < 1e6


@pytest.mark.parametrize("engine", ["plain", "compiled"])
def test_an_fmu_whose_own_integrator_diverges_is_blamed_not_the_controller(cli, tmp_path, engine):
    """Mode 8: from t = 5 s the FMU's cost grows a hundredfold a step whatever the action (an
    explicit-Euler co-simulation export at too long a step). The agent's controller diverges
    too once it demodulates costs of 1e13; the message names the FMU's output that grew first,
    with its growth and time, and the remedy for a co-simulation FMU."""
    r, out = run_fault(cli, tmp_path, 8, "--engine", engine)
    assert r.returncode == 1, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert ("FMU instance 'plant': fmi2DoStep gave an output that grew without bound: plant.J went from "
            "|plant.J| <= 1 after initialisation to 1e+10 at t = 5.06 s while the agents' actions stayed in their range, "
            "then plant.J = inf") in err[0]
    assert 'run it as model exchange (kind = "me", integrator = "cvode") if it offers it, or with a smaller run.step' in err[0]
    assert "controller diverged" not in err[0]
    rec = recording.read(out)
    assert "/fault" in rec


@pytest.mark.slow
def test_a_controller_that_drives_a_quadratic_cost_away_is_blamed(cli, tmp_path):
    """The other side of the growth rule, found by trying it: a lag generator with a gamma far too
    large for its slow dither. Its cost (quadratic in the action) passes 1e9 times its start when
    the action has grown ~4e5-fold: the controller is named, not the FMU."""
    path = tmp_path / "lag.toml"
    path.write_text('[run]\nstep = 0.01\nstop_time = 900.0\n[fmus.g]\nfmu = "LagGenerator"\nkind = "me"\n'
                    "parameters = { tau = 5.0, Pref = 3.0, P0 = 4.0 }\ninputs = { lambda = 2.0 }\n[agents.g]\n"
                    'algorithm = "nesc"\ndrives = "g.u"\nmeasures = "g.J"\na = 0.3\ngamma = 0.1\nepsilon = 0.2\n'
                    "kappa = 0.02\nu0 = 4.0\n[nash]\ng = 4.0\n")
    for engine in ("plain", "compiled"):
        r = cli("run", str(path), "--no-progress", "--out", str(tmp_path / "l.rrd"), "--engine", engine,
                "--stop-time", "120")
        assert r.returncode == 1, r.stdout + r.stderr
        assert "agent 'g': its controller diverged" in r.stderr and "grew without bound" not in r.stderr


@pytest.mark.slow   # (3 s) two other blame tests stay in make test
def test_a_slow_rise_behind_a_diverging_controller_is_the_controllers(tmp_path):
    """The growth rule's other half: NESC at 8x its gain on the market (a bench cell of the tuned
    search, seed 3) drives producer1.J past 1e9 over many seconds with the actions within their
    range; a rise that slow is the controller's (an FMU's own blow-up is sudden: mode 8 above)."""
    from nesc_cosim import bench, sweep

    f = tmp_path / "g8.toml"
    f.write_text('[bench]\nseeds = 5\nseed = 2021\ndraw = { u0_spread = 0.5, kappa_spread = 0.05, phase = true }\n'
                 'algorithms = ["nesc"]\ngains = [8.0]\n\n[problems.market]\nN = 3\n')
    res = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False)
    assert res.cells[0].verdicts.get("diverged") == 1 and not res.cells[0].verdicts.get("failed"), \
        res.cells[0].verdicts


def test_a_cost_that_explodes_as_the_actions_run_away_is_the_controllers(tmp_path):
    """The growth rule's third half, found on the 9-point tuning grid (114 of 9220 members blamed on
    an FMU, the tuned spec's exit 1): the exponential game's exp(u) passes 1e9 times its start, or
    inf at once, within a second or a step, while the actions run from ~10 to 1e5 and more. The
    actions moved (beyond 4 dither amplitudes + a tenth of their scale of where they were before
    the output passed its first bound): the controller's, on both engines (the bench's compiled
    one here, the plain one below); FaultInjector mode 8 above, the actions still, stays the FMU's."""
    from nesc_cosim import bench, sweep

    f = tmp_path / "g16.toml"
    f.write_text('[bench]\nseeds = 10\nseed = 2021\ndraw = { u0_spread = 0.5, kappa_spread = 0.05, phase = true }\n'
                 'algorithms = ["frihauf-filtered", "tikhonov"]\ngains = [16.0]\n\n[problems.exp-game]\nN = 2\n')
    res = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False)
    for c in res.cells:
        assert not c.verdicts.get("failed") and c.verdicts.get("diverged", 0) >= 9, (c.cell.algorithm, c.verdicts)


def test_the_plain_engine_blames_a_runaway_controller_too(cli, tmp_path):
    """Member 0 of that tikhonov cell (its draws written out), run alone on each engine: the
    same one line, the controller named."""
    import dataclasses

    from nesc_cosim import bench, sweep

    f = tmp_path / "g16.toml"
    f.write_text('[bench]\nseeds = 10\nseed = 2021\ndraw = { u0_spread = 0.5, kappa_spread = 0.05, phase = true }\n'
                 'algorithms = ["tikhonov"]\ngains = [16.0]\n\n[problems.exp-game]\nN = 2\n')
    spec = bench.load(f, out=tmp_path / "out")
    sw = dataclasses.replace(bench._sweep_of(spec, bench.cells(spec)[0]), record_members=True)
    path = tmp_path / "member0.toml"
    path.write_text(sweep.member_scenarios(sw, (0,))[0].text.replace("stop_time = 1500.0", "stop_time = 5.0"))
    msgs = []
    for engine in ("plain", "compiled"):
        r = cli("run", str(path), "--no-progress", "--engine", engine, "--out", str(tmp_path / f"{engine}.rrd"))
        err = r.stderr.strip().splitlines()
        assert r.returncode == 1 and len(err) == 1 and "Traceback" not in r.stderr, r.stdout + r.stderr
        assert "its controller diverged" in err[0] and "FMU instance" not in err[0], err[0]
        msgs.append(err[0].replace(f"{engine}.rrd", ""))
    assert msgs[0] == msgs[1]


def test_an_integrator_failing_on_a_diverged_controllers_input_names_the_controller(cli, tmp_path):
    """Found trying newton as a new user would: on a lag generator run as model exchange with CVODE,
    started away from its NE, the Riccati filter diverges and CVODE then fails on an input of
    3e141. The FMU call's failure is the controller's fault when its u had left its range first."""
    f = tmp_path / "lag_newton.toml"
    f.write_text('[run]\nstep = 0.01\nstop_time = 20.0\n[fmus.gen]\nfmu = "LagGenerator"\nkind = "me"\n'
                 'integrator = "cvode"\nparameters = { tau = 2.0, Pref = 4.0, P0 = 4.0 }\n[agents.g]\n'
                 'algorithm = "newton"\ndrives = ["gen.u"]\nmeasures = "gen.J"\na = 0.2\ngamma = 0.05\n'
                 'epsilon = 0.2\nkappa = 0.05\nu0 = 1.0\nwashout = 0.01\n[nash]\ng = 4.0\n')
    for engine in ("plain", "compiled"):
        r = cli("run", str(f), "--no-progress", "--engine", engine, "--out", str(tmp_path / f"{engine}.rrd"))
        err = r.stderr.strip().splitlines()
        assert r.returncode == 1 and len(err) == 1, r.stderr
        assert "agent 'g': its controller diverged (u = " in err[0] and "so gen's CVode" in err[0], err[0]
        assert "Traceback" not in r.stderr and recording.read(tmp_path / f"{engine}.rrd")["/u/g"][0].max() > 4.0
