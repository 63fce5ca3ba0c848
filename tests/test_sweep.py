"""Sweeps: identical results on local processes and on a real Dask cluster,
histograms that numpy agrees with, failures kept per member, worker deaths
survived, and resumption."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from nesc_cosim import sweep
from conftest import ROOT, SCENARIOS

NOISE = SCENARIOS / "fixed_demand_noise.toml"


# short runs that start at the NE, so that the window (the last 100 s of 300 s) sees the noise only
NEAR_NE = [("run.stop_time", 300.0), ("agents.producer1.u0", 193.667), ("agents.producer2.u0", 68.667),
           ("agents.producer3.u0", 87.667), ("agents.regulator.u0", 43.333)]


def small_spec(out, **kw):
    args = dict(sets=NEAR_NE, runs=8, grid=[("noise.sigma", (250.0, 1000.0))], chunk=3, window=100.0)
    args.update(kw)
    return sweep.spec_from(NOISE, out=str(out), **args)


@pytest.fixture(scope="module")
def local_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "local"
    spec = small_spec(out)
    return spec, sweep.run(spec, out, sweep.LocalExecutor(2), progress=False)


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None)
    yield cluster
    cluster.close()


def test_small_noise_sweep_locally(local_result):
    spec, res = local_result
    assert [p.members for p in res.points] == [8, 8]
    assert [p.failed for p in res.points] == [0, 0]
    lines = (res.out / "members.csv").read_text().splitlines()
    assert len(lines) == 1 + 16
    assert lines[0].startswith("index,noise.sigma,seed,status,verdict,time_to_ne,censored,final_producer1,mean_producer1,"
                               "std_producer1,ripple_producer1,bias_producer1")
    # every member judged against the scenario's NE, and counted per grid point: at sigma = 250 all
    # stay within 1 %; at 1000 the price's period average (std ~0.24 against a band of 0.43) may leave it
    rows = [line.split(",") for line in lines[1:]]
    assert all(r[4] == "converged" for r in rows[:8])
    assert res.points[0].verdicts == {"converged": 8} and sum(res.points[1].verdicts.values()) == 8
    assert res.points[1].verdicts.get("converged", 0) >= 5
    # a converged member has a time to the NE before the window's start (200 s); a censored one has none
    assert all(float(r[5]) <= 200.0 and r[6] == "0" for r in rows if r[4] == "converged")
    assert all((r[5] == "" and r[6] == "1") or float(r[5]) > 200.0 for r in rows if r[4] == "not converged")
    assert "converged  not converged  no NE known" in res.table()
    assert (res.out / "histograms.png").stat().st_size > 10_000
    # std(lambda) grows with sigma, about in proportion
    low, high = res.points
    assert high.std > 2.5 * low.std
    for p in res.points:
        assert abs(p.mean - 130 / 3) < 0.3           # 8 runs: the spread of a mean is ~0.07 at sigma 1000


def test_histogram_matches_numpy_on_the_stored_samples(local_result):
    spec, res = local_result
    samples = {}
    for f in sorted((res.out / "chunks").glob("*.npz")):
        with np.load(f) as z:
            for i, s in zip(z["index"], z["samples"]):
                samples[int(i)] = s[:, 3]               # the regulator's lambda
    assert sorted(samples) == list(range(16))
    saved = np.load(res.out / "histograms.npz")
    for g, p in enumerate(res.points):
        x = np.concatenate([samples[i] for i in range(g * 8, (g + 1) * 8)])
        assert x.size == 8 * 100                       # the last 100 s, every 1 s
        edges = saved[f"edges_{g}"]
        assert np.allclose(np.diff(edges), 0.05)
        counts, _ = np.histogram(x, edges)
        assert np.array_equal(counts, saved[f"counts_{g}"])
        assert counts.sum() == x.size
        assert p.mean == pytest.approx(x.mean(), rel=1e-12) and p.std == pytest.approx(x.std(), rel=1e-12)


def test_dask_cluster_gives_identical_summary(local_result, dask_cluster, tmp_path):
    spec, res = local_result
    out = tmp_path / "dask"
    ex = sweep.DaskExecutor(dask_cluster.scheduler_address)
    try:
        sweep.run(small_spec(out), out, ex, progress=False)
    finally:
        ex.close()
    assert (out / "members.csv").read_bytes() == (res.out / "members.csv").read_bytes()
    assert (out / "histograms.csv").read_bytes() == (res.out / "histograms.csv").read_bytes()
    # and from Python, nesc_cosim.sweep(..., scheduler=): the same members table
    import nesc_cosim

    table = nesc_cosim.sweep(NOISE, out=tmp_path / "api", scheduler=dask_cluster.scheduler_address, runs=8,
                             grid={"noise.sigma": [250.0, 1000.0]}, chunk=3, window=100.0, **dict(NEAR_NE))
    assert (tmp_path / "api" / "members.csv").read_bytes() == (res.out / "members.csv").read_bytes()
    assert len(table) == 16 and table.result.resumed == 0


@pytest.mark.slow
def test_cli_sweep_with_grid_and_workers(cli, tmp_path, local_result):
    spec, res = local_result
    r = cli("sweep", str(NOISE), "--runs", "8", "--grid", "noise.sigma=250.0,1000.0", "--chunk", "3",
            *[a for k, v in NEAR_NE for a in ("--set", f"{k}={v}")], "--window", "100",
            "--workers", "1", "--out", str(tmp_path / "cli"), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "noise.sigma = 250" in r.stdout and "mean regulator" in r.stdout
    # one worker or two, the same numbers
    assert (tmp_path / "cli" / "members.csv").read_bytes() == (res.out / "members.csv").read_bytes()


@pytest.mark.slow
def test_interrupted_sweep_resumes(local_result, tmp_path):
    spec, res = local_result
    out = tmp_path / "resume"
    sweep.run(small_spec(out), out, sweep.LocalExecutor(2), progress=False)
    chunk_files = sorted((out / "chunks").glob("*.npz"))
    for f in chunk_files[2:]:
        f.unlink()                                     # as if stopped after two chunks
    again = sweep.run(small_spec(out), out, sweep.LocalExecutor(2), progress=False)
    assert again.resumed == 6                          # two chunks of 3 members were kept
    assert (out / "members.csv").read_bytes() == (res.out / "members.csv").read_bytes()


def test_other_sweep_in_the_same_folder_is_refused(local_result, tmp_path):
    out = tmp_path / "x"
    sweep.run(small_spec(out, runs=2), out, sweep.LocalExecutor(2), progress=False)
    with pytest.raises(sweep.scn.ScenarioError, match="holds a different sweep"):
        sweep.run(small_spec(out, runs=3), out, sweep.LocalExecutor(2), progress=False)


FAULT = ROOT / "tests" / "data" / "fault_injector.toml"


def test_failing_members_are_recorded_while_others_go_on(tmp_path):
    """Grid over the fault mode: 0 runs, 1 (Error) fails, 4 (abort) kills its worker."""
    spec = sweep.spec_from(FAULT, runs=3, chunk=3, grid=[("fmus.plant.parameters.mode", (0.0, 1.0, 4.0))],
                           quantity="agent", out=str(tmp_path))
    res = sweep.run(spec, tmp_path, sweep.LocalExecutor(2), progress=False)
    assert [p.failed for p in res.points] == [0, 3, 3]
    rows = (tmp_path / "members.csv").read_text().splitlines()[1:]
    status = [r.split(",")[3] for r in rows]
    assert status == ["ok"] * 3 + ["failed"] * 6
    assert all("fmi2DoStep returned Error at t = 5 s" in r for r in rows[3:6])
    # the breadcrumb outlives the worker: instance, member, function and time, as run reports them
    assert [r.split(",", 13)[13] for r in rows[6:9]] == [
        f"FMU instance 'plant' (member {i}): the worker process died (signal SIGABRT) in fmi2DoStep at t = 5 s"
        for i in (6, 7, 8)]


@pytest.mark.slow
def test_killed_dask_worker_still_gives_a_complete_summary(dask_cluster, tmp_path):
    from distributed import Client

    out = tmp_path / "killed"
    # 60 one-member chunks of 3000 s: a few seconds of work, so a worker dies mid-sweep
    spec = small_spec(out, chunk=1, runs=30, sets=NEAR_NE + [("run.stop_time", 3000.0)])
    client = Client(dask_cluster.scheduler_address)
    pids = client.run(os.getpid)
    box = {}

    def target():
        ex = sweep.DaskExecutor(dask_cluster.scheduler_address)
        try:
            box["res"] = sweep.run(spec, out, ex, progress=False)
        except BaseException as exc:  # noqa: BLE001
            box["err"] = exc
        finally:
            ex.close()

    th = threading.Thread(target=target)
    th.start()
    deadline = time.monotonic() + 120
    while len(list((out / "chunks").glob("*.npz"))) < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    os.kill(sorted(pids.values())[0], signal.SIGKILL)
    killed_mid_sweep = th.is_alive()
    done_at_kill = len(list((out / "chunks").glob("*.npz")))
    th.join(timeout=300)
    client.close()
    assert killed_mid_sweep and done_at_kill < 60
    assert "err" not in box, box.get("err")
    res = box["res"]
    assert [p.failed for p in res.points] == [0, 0]
    assert sum(p.members for p in res.points) == 60
    # the chunk the dead worker held ran again elsewhere: the same numbers as a local run
    ref = tmp_path / "ref"
    sweep.run(small_spec(ref, chunk=1, runs=30, sets=NEAR_NE + [("run.stop_time", 3000.0)]), ref,
              sweep.LocalExecutor(2), progress=False)
    assert (out / "members.csv").read_bytes() == (ref / "members.csv").read_bytes()


def test_member_recordings_when_asked(tmp_path):
    out = tmp_path / "rec"
    spec = small_spec(out, runs=2, grid=[("noise.sigma", (250.0,))], record_members=True)
    sweep.run(spec, out, sweep.LocalExecutor(2), progress=False)
    files = sorted((out / "members").glob("member_*.rrd"))
    assert [f.name for f in files] == ["member_00000.rrd", "member_00001.rrd"]
    from nesc_cosim import recording

    rec = recording.read(files[1])
    t, lam = rec["/u/regulator"]
    assert t.max() == pytest.approx(300.0)
    # the recording's last lambda is the member's final lambda in members.csv
    row = (out / "members.csv").read_text().splitlines()[2].split(",")
    header = (out / "members.csv").read_text().splitlines()[0].split(",")
    assert float(row[header.index("final_regulator")]) == lam[-1]
    assert "noise" in rec["/scenario"] and "sigma = 250.0" in rec["/scenario"]


@pytest.mark.slow
def test_unreachable_scheduler_is_one_clear_message(cli, tmp_path):
    r = cli("sweep", str(NOISE), "--runs", "1", "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "x"),
            "--no-progress")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "cannot reach the Dask scheduler tcp://127.0.0.1:9" in r.stderr


# ---------------------------------------------------------------- nothing lost --

def _port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_a_killed_scheduler_then_a_resume_gives_the_uninterrupted_sweep(cli, tmp_path):
    """Infrastructure failures are never stored as member results: the members the dead
    scheduler did not finish are 'not run', and a resume completes the sweep bit for bit."""
    import subprocess
    import sys

    args = ["sweep", str(NOISE), "--runs", "20", "--chunk", "1", "--stop-time", "3000", "--no-progress"]
    ref = cli(*args, "--out", str(tmp_path / "ref"), "--workers", "2")
    assert ref.returncode == 0, ref.stderr
    port = _port()
    bin_ = os.path.dirname(sys.executable)
    sched = subprocess.Popen([f"{bin_}/dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--dashboard-address", "127.0.0.1:0"], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
    worker = subprocess.Popen([f"{bin_}/dask", "worker", f"tcp://127.0.0.1:{port}", "--nworkers", "1",
                               "--nthreads", "1", "--dashboard-address", "127.0.0.1:0"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    out = tmp_path / "dask"
    try:
        time.sleep(4)
        p = subprocess.Popen([sys.executable, "-m", "nesc_cosim", *args, "--out", str(out), "--scheduler",
                              f"tcp://127.0.0.1:{port}"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
        deadline = time.monotonic() + 120
        while len(list((out / "chunks").glob("*.npz"))) < 5:
            assert time.monotonic() < deadline and p.poll() is None
            time.sleep(0.2)
        os.killpg(sched.pid, signal.SIGKILL)
        _, err = p.communicate(timeout=180)
    finally:
        for proc in (sched, worker):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert p.returncode == 1, err
    assert "members not run" in err and "run the same command again to resume" in err
    assert "Traceback" not in err
    stored = sweep._load_done(out / "chunks")
    assert stored and all(str(d["status"]) == "ok" for d in stored.values())   # no infrastructure 'failures'
    again = cli(*args, "--out", str(out), "--workers", "2")
    assert again.returncode == 0, again.stderr
    assert (out / "members.csv").read_bytes() == (tmp_path / "ref" / "members.csv").read_bytes()


@pytest.mark.slow
def test_a_changed_fmu_reruns_its_members_and_a_damaged_chunk_reruns(tmp_path, monkeypatch):
    import shutil

    lib = tmp_path / "lib"
    shutil.copytree(ROOT / "fmus", lib)
    monkeypatch.setenv("NESC_COSIM_FMUS", str(lib))
    scen = tmp_path / "bilinear.toml"
    scen.write_text((SCENARIOS / "bilinear_nesc.toml").read_text())
    spec = sweep.spec_from(scen, runs=2, chunk=1, sets=[("run.stop_time", 100.0)], window=50.0, out=str(tmp_path))
    out = tmp_path / "out"
    first = sweep.run(spec, out, sweep.LocalExecutor(2), progress=False)
    before = (out / "members.csv").read_bytes()
    assert sweep.run(spec, out, sweep.LocalExecutor(2), progress=False).resumed == 2
    # a damaged chunk file is detected and run again, to the same result
    victim = sorted((out / "chunks").glob("*.npz"))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    again = sweep.run(spec, out, sweep.LocalExecutor(2), progress=False)
    assert again.resumed == 1 and (out / "members.csv").read_bytes() == before
    # the plant's equations change: every member that ran it runs again
    model = lib / "BilinearGame" / "model.c"
    model.write_text(model.read_text().replace("V(J1) =", "V(J1) = 1.5 *"))
    changed = sweep.run(spec, out, sweep.LocalExecutor(2), progress=False)
    assert changed.resumed == 0
    assert (out / "members.csv").read_bytes() != before
    assert first.points[0].members == changed.points[0].members == 2


@pytest.mark.slow
def test_retry_failed_runs_fmu_faults_again(tmp_path):
    spec = sweep.spec_from(FAULT, runs=2, chunk=2, grid=[("fmus.plant.parameters.mode", (0.0, 1.0))],
                           quantity="agent", out=str(tmp_path))
    sweep.run(spec, tmp_path, sweep.LocalExecutor(2), progress=False)
    assert sweep.run(spec, tmp_path, sweep.LocalExecutor(2), progress=False).resumed == 4
    again = sweep.run(spec, tmp_path, sweep.LocalExecutor(2), progress=False, retry_failed=True)
    assert again.resumed == 2                         # the failed chunk ran again (and failed again: same FMU)
    assert [p.failed for p in again.points] == [0, 2]


def test_a_bad_window_is_one_line(cli, tmp_path):
    r = cli("sweep", str(NOISE), "--window", "-1", "--out", str(tmp_path / "w"))
    assert r.returncode == 2 and "sweep.window: must lie between" in r.stderr and "Traceback" not in r.stderr


def test_summary_recording_names_each_histogram_by_its_grid_point(local_result):
    """summary.rrd (drawn by a helper process) holds one bar chart per grid point, under an entity
    named by the point (the viewer's legend reads it), with the counts of histograms.csv."""
    from rerun.chunk import RrdReader

    from nesc_cosim import recording

    spec, res = local_result
    bars = {}
    for chunk in RrdReader(str(res.out / "summary.rrd")).stream():
        rb = chunk.to_record_batch()
        if "BarChart:values" in rb.schema.names:
            tensor = rb.column("BarChart:values")[0].as_py()[0]      # {shape, names, buffer}
            bars[chunk.entity_path] = np.array(tensor["buffer"])
    labels = [p.label for p in res.points]
    assert sorted(bars) == sorted(f"/histogram/{recording_escape(lab)}" for lab in labels)
    for p in res.points:
        got = bars[f"/histogram/{recording_escape(p.label)}"]
        assert np.array_equal(got, p.counts) and got.sum() == p.members * len(p.samples[0])
    names = {name for _, name, _ in recording.views(res.out / "summary.rrd")}
    assert {f"{spec.label}: {lab}" for lab in labels} <= names


def recording_escape(label: str) -> str:
    import rerun as rr

    return rr.escape_entity_path_part(label)


def test_set_overrides_the_sweep_table(tmp_path):
    """--set sweep.FIELD and sweep.grid.PATH override [sweep] as --set does the scenario (they
    were silently ignored); a misspelt field is refused with the nearest name."""
    noise = SCENARIOS / "fixed_demand_noise.toml"
    spec = sweep.spec_from(noise, sets=[("sweep.runs", 2), ("sweep.grid.noise.sigma", [100.0, 200.0]),
                                        ("sweep.seed", 7)], out=str(tmp_path))
    assert (spec.runs, spec.seed, tuple(spec.grid)) == (2, 7, (("noise.sigma", (100.0, 200.0)),))
    assert spec.n_members == 4
    with pytest.raises(sweep.scn.ScenarioError, match="sweep.rnus: unknown field .did you mean 'runs'"):
        sweep.spec_from(noise, sets=[("sweep.rnus", 2)], out=str(tmp_path))


def test_seeds_draw_initial_actions_frequencies_and_phases(tmp_path):
    """[sweep.draw]: each member's seed draws its u0 from the stated box, its dither frequencies
    (unrelated: none equal, twice or the sum of others) and phases; the same seed draws the same,
    the noise keeps its own stream, and the first applied action is u0 + a cos(phase)."""
    from nesc_cosim import master

    sets = [("sweep.draw.u0_spread", 0.5), ("sweep.draw.kappa_spread", 0.1), ("sweep.draw.phase", True),
            ("run.stop_time", 20.0)]
    spec = sweep.spec_from(SCENARIOS / "fixed_demand_noise.toml", runs=6, sets=sets, window=10.0, out=str(tmp_path))
    members = sweep.member_scenarios(spec, tuple(range(6)))
    again = sweep.member_scenarios(spec, tuple(range(6)))
    base = sweep.scn.load(SCENARIOS / "fixed_demand_noise.toml")
    for m, m2 in zip(members, again):
        assert [(a.u0, a.kappa, a.phase) for a in m.agents] == [(a.u0, a.kappa, a.phase) for a in m2.agents]
        esc = [(a, b) for a, b in zip(m.agents, base.agents) if a.kind != "gradient"]
        for a, b in zip(m.agents, base.agents):
            ne = abs(base.nash[base.agent_names.index(b.name)])
            assert abs(a.u0 - b.u0) <= 0.5 * max(1.0, abs(b.u0), ne) and a.z0 == a.u0
        assert all(abs(a.kappa / b.kappa - 1) <= 0.1 and 0 <= a.phase < 2 * np.pi for a, b in esc)
        assert not sweep._related([a.kappa for a, _ in esc])
    assert len({m.agents[0].u0 for m in members}) == 6 and len({m.agents[0].phase for m in members}) == 6
    r, trace = master.simulate(members[:3], engine="plain")
    r2, trace2 = master.simulate(members[:3], engine="compiled")
    assert np.array_equal(trace.data[: trace.rows], trace2.data[: trace2.rows])   # engines alike, phases too
    applied = trace.column("applied")[0]
    for k, m in enumerate(members[:3]):
        for j, a in enumerate(m.agents):
            assert applied[k, j] == pytest.approx(a.u0 + a.a * np.cos(a.phase), abs=1e-12)


@pytest.mark.parametrize("module,counts", [("plan.py", True), ("master.py", True), ("views.py", False)])
def test_stored_results_are_keyed_on_the_code_that_computes_them(tmp_path, module, counts):
    """A sweep's chunks are reused only while the code that computes a member's numbers is the
    same: a change to the plan (split off the master, once left out of the key) or the master
    changes the engine digest; one to how a recording looks does not."""
    import shutil
    import subprocess
    import sys

    src = Path(sweep.__file__).parent
    digests = []
    for name, edit in (("a", False), ("b", True)):
        pkg = tmp_path / name / "nesc_cosim"
        shutil.copytree(src, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
        if edit:
            with open(pkg / module, "a") as f:
                f.write("\n# an edit\n")
        r = subprocess.run([sys.executable, "-c", "from nesc_cosim import sweep; print(sweep._engine_digest().hex())"],
                           capture_output=True, text=True, cwd=tmp_path / name,
                           env={**os.environ, "PYTHONPATH": str(tmp_path / name)})
        assert r.returncode == 0, r.stderr
        digests.append(r.stdout.strip())
    assert (digests[0] != digests[1]) == counts


def test_nesc_cosim_sweep_returns_the_members_table(local_result, tmp_path):
    """nesc_cosim.sweep(...) from Python: the CLI's sweep, its members table back (typed columns,
    to_arrow), the same numbers as the module's own run of the same sweep; called again, it resumes."""
    import nesc_cosim

    spec, res = local_result
    out = tmp_path / "api"
    kw = dict(out=out, runs=8, grid={"noise.sigma": [250.0, 1000.0]}, chunk=3, window=100.0, workers=2)
    table = nesc_cosim.sweep(NOISE, **kw, **dict(NEAR_NE))
    assert callable(nesc_cosim.sweep) and nesc_cosim.sweep.spec_from is sweep.spec_from
    assert (out / "members.csv").read_bytes() == (res.out / "members.csv").read_bytes()
    assert len(table) == 16 and table.result.resumed == 0
    assert table["index"].tolist() == list(range(16)) and table["noise.sigma"].tolist() == [250.0] * 8 + [1000.0] * 8
    import csv

    with open(res.out / "members.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert table["verdict"].tolist() == [r["verdict"] for r in rows]
    assert np.array_equal(table["final_regulator"], [float(r["final_regulator"]) for r in rows])
    assert table["censored"].dtype == np.int64 and table["time_to_ne"].dtype == float
    assert [p.members for p in table.points] == [8, 8]
    assert table.to_arrow().num_rows == 16
    again = nesc_cosim.sweep(NOISE, **kw, **dict(NEAR_NE))
    assert again.result.resumed == 16 and np.array_equal(again["mean_regulator"], table["mean_regulator"])
    with pytest.raises(nesc_cosim.scenario.ScenarioError, match="holds a different sweep"):
        nesc_cosim.sweep(NOISE, **{**kw, "runs": 3}, **dict(NEAR_NE))


def test_export_of_a_sweep_summary_writes_its_tables(local_result, cli, tmp_path):
    """summary.rrd keeps the per grid point table and the histograms (CSV text documents no view
    shows): export writes them (it wrote a CSV with only a header), and refuses .mat in one line."""
    import pyarrow.parquet as pq

    spec, res = local_result
    r = cli("export", str(res.out / "summary.rrd"), "--to", str(tmp_path / "s.csv"))
    assert r.returncode == 0 and "beside it s.histograms.csv" in r.stdout, r.stdout + r.stderr
    lines = (tmp_path / "s.csv").read_text().splitlines()
    assert lines[0] == ("grid point,noise.sigma,members,failed,converged,not converged,no NE known,cannot judge,"
                        "mean regulator,std regulator,bins")
    cells = [line.split(",") for line in lines[1:]]
    assert [c[1] for c in cells] == ["250.0", "1000.0"]
    for c, p in zip(cells, res.points):
        assert float(c[8]) == p.mean and float(c[9]) == p.std and int(c[4]) == p.verdicts.get("converged", 0)
    assert (tmp_path / "s.histograms.csv").read_bytes() == (res.out / "histograms.csv").read_bytes()
    r = cli("export", str(res.out / "summary.rrd"), "--to", str(tmp_path / "s.parquet"))
    assert r.returncode == 0
    assert pq.read_table(tmp_path / "s.histograms.parquet").column("count").to_pylist() == [
        int(line.rsplit(",", 1)[1]) for line in (res.out / "histograms.csv").read_text().splitlines()[1:]]
    r = cli("export", str(res.out / "summary.rrd"), "--to", str(tmp_path / "s.mat"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and ".csv or .parquet" in r.stderr


def test_run_many_says_when_each_sweeps_last_member_is_stored(tmp_path):
    """on_stored(i) comes once per sweep with members to run, after the last of its members is
    stored (a bench judges the cell there while the workers run the others); a sweep resumed whole
    gets none."""
    jobs = [(small_spec(tmp_path / f"s{i}", runs=r, window=10.0, sets=NEAR_NE[:1] + [("run.stop_time", 30.0)]),
             tmp_path / f"s{i}")
            for i, r in enumerate((2, 5))]
    seen = []

    def stored(i):
        spec, out = jobs[i]
        done = sweep._load_done(Path(out) / "chunks")
        seen.append((i, sorted(done) == list(range(spec.n_members))))

    sweep.run_many(jobs, sweep.LocalExecutor(2), progress=False, on_stored=stored)
    assert sorted(seen) == [(0, True), (1, True)]
    seen.clear()
    assert sweep.run_many(jobs, sweep.LocalExecutor(2), progress=False, on_stored=stored) == 4 + 10
    assert seen == []
