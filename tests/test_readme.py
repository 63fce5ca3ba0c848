"""Every command shown in README.md is run here (with short settings where the
real run is long), so that the README cannot drift from the code."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from nesc_cosim import recording
from conftest import ROOT

BIN = Path(sys.executable).parent

# README command -> the command this test runs ("" = the same); make run / make test are .ci/run's
COMMANDS = {
    "make run": None,
    "make test": None,
    "nesc-cosim run scenarios/fixed_demand.toml": "",
    "nesc-cosim run scenarios/bilinear_nesc.toml": "",
    "nesc-cosim run scenarios/bilinear_frihauf.toml --stop-time 1000": "",
    "nesc-cosim run scenarios/fixed_demand.toml --set noise.sigma=500 --out runs/noisy.rrd": "",
    "nesc-cosim check scenarios/quadratic_frihauf.toml": "",
    "nesc-cosim nash scenarios/fixed_demand.toml": "",
    "nesc-cosim figures --out docs/figures": "nesc-cosim figures --out figs --quick --no-progress",
    "rerun runs/fixed_demand.rrd": None,   # the native viewer needs a screen: see test_native_viewer
    "rerun --web-viewer --bind 127.0.0.1 runs/fixed_demand.rrd": None,   # see test_web_viewer
    "rerun rrd verify runs/fixed_demand.rrd": "",
    "nesc-cosim fmus build Cournot --library examples/plants --into examples/cournot/plants": "",
    "nesc-cosim nash examples/cournot/cournot.toml": "",
    "nesc-cosim run examples/cournot/cournot.toml": "",
    "nesc-cosim run scenarios/fixed_demand_ssp.toml --set system.parameter_set=high_demand.ssv": "",
    "nesc-cosim sweep scenarios/fixed_demand_noise.toml":
        "nesc-cosim sweep scenarios/fixed_demand_noise.toml --runs 2 --stop-time 300 --window 100",
    "nesc-cosim sweep scenarios/fixed_demand.toml --runs 50 --grid noise.sigma=100,500 --workers 2":
        "nesc-cosim sweep scenarios/fixed_demand.toml --runs 3 --grid noise.sigma=100,500 --workers 2 --stop-time 300",
    "dask scheduler --host 127.0.0.1 --port 8786 --dashboard-address 127.0.0.1:0 &": None,   # see test_dask_commands
    "dask worker tcp://127.0.0.1:8786 --nworkers 2 --nthreads 1 --host 127.0.0.1 --dashboard-address 127.0.0.1:0 &": None,
    "nesc-cosim sweep scenarios/fixed_demand_noise.toml --scheduler tcp://127.0.0.1:8786": None,
    "python -m benchmarks --quick": "python -m benchmarks --quick --only single",   # the rest: minutes
    "nesc-cosim run scenarios/fixed_demand.toml --spawn": None,      # a viewer needs a screen: tests/test_live.py
    "nesc-cosim run scenarios/fixed_demand.toml --connect 127.0.0.1:9876": None,   # tests/test_live.py
    "nesc-cosim run scenarios/fixed_demand.toml --serve 9877": "",
    "nesc-cosim bench scenarios/bench/matrix.toml": "nesc-cosim bench scenarios/bench/matrix.toml --seeds 1",
    "nesc-cosim bench scenarios/bench/tuned.toml": None,   # 922 cells: tests/test_bench.py runs a small tuned bench
    "nesc-cosim fmus info LagGenerator --fmi 3": "",
    "python examples/python/api_example.py": "",
    "nesc-cosim export runs/fixed_demand.rrd --to runs/fixed_demand.parquet": "",
    "nesc-cosim export runs/fixed_demand.rrd --to runs/fixed_demand.mat": "",
    "nesc-cosim run examples/cournot/oligopoly_untuned.toml": "",
    "nesc-cosim tune examples/cournot/oligopoly_untuned.toml": "",
    "nesc-cosim run scenarios/lag_generator_me.toml": "",
    "nesc-cosim run scenarios/cournot_split.toml": "",
    "nesc-cosim run scenarios/cournot_split.toml --set run.scheme=jacobi": "",
}


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    cmds = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if line and not line.startswith("#"):
                cmds.append(line)
    return cmds


def argv(cmd: str) -> list[str]:
    parts = shlex.split(cmd.rstrip(" &"))
    exe = {"nesc-cosim": [sys.executable, "-m", "nesc_cosim"], "python": [sys.executable],
           "rerun": [str(BIN / "rerun")], "dask": [str(BIN / "dask")]}
    return exe[parts[0]] + parts[1:] if parts[0] in exe else parts


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A folder laid out like the repository root, for commands that write runs/ and sweeps/."""
    d = tmp_path_factory.mktemp("readme")
    for sub in ("scenarios", "examples"):
        shutil.copytree(ROOT / sub, d / sub, ignore=shutil.ignore_patterns("*.fmu"))
    return d


def ensure(workdir: Path, path: str, cmd: str) -> None:
    """Make ``path`` with ``cmd`` unless an earlier test already did (tests may run alone)."""
    if not (workdir / path).exists():
        subprocess.run(argv(cmd), cwd=workdir, check=True, capture_output=True)


MARKET_RRD = ("runs/fixed_demand.rrd", "nesc-cosim run scenarios/fixed_demand.toml --no-progress")


def test_every_readme_command_is_covered():
    cmds = readme_commands()
    missing = [c for c in cmds if c not in COMMANDS]
    assert not missing, f"README commands that no test runs: {missing}"
    stale = [c for c in COMMANDS if c not in cmds]
    assert not stale, f"commands tested here that the README no longer shows: {stale}"


def test_make_targets_are_what_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test\n" in ci and "make test-slow\n" in ci and "make run" in ci
    mk = (ROOT / "Makefile").read_text()
    assert "\t$(BIN)/nesc-cosim run scenarios/fixed_demand.toml\n" in mk
    assert '\t$(BIN)/python -m pytest -m "not slow"\n' in mk and "\t$(BIN)/python -m pytest -m slow\n" in mk


# the README commands that take longest (tens of seconds each on 2 cores): run by make test-slow
SLOW = {"python -m benchmarks --quick", "nesc-cosim bench scenarios/bench/matrix.toml",
        "nesc-cosim figures --out docs/figures", "nesc-cosim run scenarios/bilinear_nesc.toml"}


@pytest.mark.parametrize("cmd", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW else c
                                 for c, v in COMMANDS.items() if v is not None])
def test_readme_command_runs(cmd, workdir):
    short = COMMANDS[cmd] or cmd
    cwd = ROOT if short.startswith("python -m benchmarks") else workdir
    if "rrd verify" in short or "export runs/fixed_demand.rrd" in short:
        ensure(workdir, *MARKET_RRD)
    if "examples/cournot/cournot.toml" in short:
        ensure(workdir, "examples/cournot/plants/Cournot.fmu",
               "nesc-cosim fmus build Cournot --library examples/plants --into examples/cournot/plants")
    r = subprocess.run(argv(short), cwd=cwd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (short, r.stdout[-2000:], r.stderr[-2000:])
    if short.startswith("nesc-cosim run"):
        assert "recording:" in r.stdout
        out = r.stdout.split("recording: ")[1].split()[0]
        rec = recording.read(workdir / out)
        assert any(k.startswith("/u/") for k in rec) and "/summary" in rec
    if "cournot.toml" in short and "run" in short:
        assert "NE error" in r.stdout
    if "oligopoly_untuned" in short:
        assert ("verdict: not converged" in r.stdout) if " run " in short else ("leaks through the filter" in r.stdout)
    if short.startswith("python -m benchmarks"):
        assert "1. one run" in r.stdout and "x limit" in r.stdout and "bit-identical: yes" in r.stdout


@pytest.mark.xdist_group("fixed-ports")   # 9090, 9876 and 8786: one process at a time
def test_web_viewer(workdir):
    ensure(workdir, *MARKET_RRD)
    # its own process group: the `rerun` script starts the viewer binary as a child, and both must go
    proc = subprocess.Popen(argv("rerun --web-viewer --bind 127.0.0.1 runs/fixed_demand.rrd"), cwd=workdir,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "BROWSER": "true"}, start_new_session=True)
    try:
        deadline, status = time.monotonic() + 60, None
        while time.monotonic() < deadline and status is None:
            try:
                status = urllib.request.urlopen("http://127.0.0.1:9090/", timeout=2).status
            except OSError:
                time.sleep(0.3)
        assert status == 200
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


@pytest.mark.slow
@pytest.mark.xdist_group("fixed-ports")   # 9090, 9876 and 8786: one process at a time
def test_native_viewer(workdir):
    """The native viewer opens the recording on a screen (a virtual one, Xvfb, where there is no other)."""
    ensure(workdir, *MARKET_RRD)
    cmd = argv("rerun runs/fixed_demand.rrd") + ["--port", "auto"]   # a viewer of its own, never another's
    env = dict(os.environ)
    if not os.environ.get("DISPLAY"):
        if not shutil.which("xvfb-run"):
            pytest.skip("no screen and no xvfb-run for the native viewer (the web viewer is tested; .ci/run "
                        "installs xvfb and mesa-vulkan-drivers)")
        cmd = ["xvfb-run", "-a", "-s", "-screen 0 1280x800x24"] + cmd
        env["WGPU_BACKEND"] = "vulkan"   # Mesa's software Vulkan renders what its software GL cannot
    proc = subprocess.Popen(cmd, cwd=workdir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env=env)
    try:
        time.sleep(8)
        alive = proc.poll() is None
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        out = proc.communicate()[0]
    assert alive, out[-3000:]
    assert "Loading" in out and "fixed_demand.rrd" in out and "panicked" not in out


@pytest.mark.slow
@pytest.mark.xdist_group("fixed-ports")   # 9090, 9876 and 8786: one process at a time
def test_dask_commands(workdir):
    sched = subprocess.Popen(argv("dask scheduler --host 127.0.0.1 --port 8786 --dashboard-address 127.0.0.1:0 &"), cwd=workdir,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    worker = None
    try:
        time.sleep(2)
        worker = subprocess.Popen(argv("dask worker tcp://127.0.0.1:8786 --nworkers 2 --nthreads 1 --host 127.0.0.1 --dashboard-address 127.0.0.1:0 &"), cwd=workdir,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        time.sleep(3)
        short = ("nesc-cosim sweep scenarios/fixed_demand_noise.toml --scheduler tcp://127.0.0.1:8786"
                 " --runs 2 --stop-time 300 --window 100 --out sweeps/on_dask")
        r = subprocess.run(argv(short), cwd=workdir, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
        assert "on Dask scheduler tcp://127.0.0.1:8786" in r.stdout
        assert (workdir / "sweeps" / "on_dask" / "members.csv").is_file()
    finally:
        for p in (worker, sched):
            if p is not None:
                os.killpg(p.pid, signal.SIGTERM)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
