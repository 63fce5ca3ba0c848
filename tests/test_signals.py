"""Signals and watchdogs with real processes: a run started from a shell script that ignores
SIGINT (as bash does for background jobs) still stops on SIGTERM and SIGHUP; a process group's
SIGTERM (as CI runners send it) names the signal and the true time; an FMU call that never
returns is killed after a bounded grace, or by run.call_timeout; no zombie, no /dev/shm segment
is left behind."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nesc_cosim import recording
from conftest import ROOT, SCENARIOS

FAULTS = ROOT / "tests" / "data" / "fault_injector.toml"
LONG = ["--set", "run.stop_time=3000000"]      # minutes of compiled stepping: it must be stopped


def _script(tmp_path: Path, args: list[str], sig: str, group: bool = False, env: str = "") -> str:
    """A bash script that ignores SIGINT, starts the CLI in the background, waits until it is
    recording, signals it (or its process group), and prints the exit status and the wait."""
    out = tmp_path / "run.rrd"
    cli = " ".join([sys.executable, "-m", "nesc_cosim", *args, "--no-progress", "--out", str(out)])
    target = "-- -$pid" if group else "$pid"
    text = f"""
trap '' INT
cd {ROOT}
{env} {"setsid" if group else ""} {cli} > {tmp_path}/stdout 2> {tmp_path}/stderr &
pid=$!
for i in $(seq 200); do ls {out}.*.partial >/dev/null 2>&1 && break; sleep 0.05; done
sleep 1
kill -{sig} {target}
t0=$(date +%s%N)
wait $pid
rc=$?
echo "$rc $(( ($(date +%s%N) - t0) / 1000000 ))"
"""
    path = tmp_path / "go.sh"
    path.write_text(text)
    return str(path)


class _Adopting:
    """This process made the subreaper of its descendants (Linux PR_SET_CHILD_SUBREAPER) for the
    block: a process the run leaves behind (a child the CLI did not reap, a helper it started) is
    reparented here instead of to PID 1, and ``left()`` lists those, zombie or alive. Counting the
    machine's zombies instead failed in CI now and then: another test's orphan, exited and not yet
    reaped by this host's PID 1 (which reaps every few seconds), counted as ours."""

    PR_SET_CHILD_SUBREAPER = 36

    def __enter__(self):
        self.prctl = ctypes.CDLL(None, use_errno=True).prctl
        assert self.prctl(self.PR_SET_CHILD_SUBREAPER, 1) == 0, os.strerror(ctypes.get_errno())
        self.before = self._children()
        return self

    def __exit__(self, *exc):
        self.prctl(self.PR_SET_CHILD_SUBREAPER, 0)
        for pid, stat, _ in self._children():        # reap what was adopted: no zombie outlives the test
            if stat.startswith("Z"):
                try:
                    os.waitpid(pid, os.WNOHANG)
                except ChildProcessError:
                    pass
        return False

    @staticmethod
    def _children() -> set[tuple[int, str, str]]:
        out = subprocess.run(["ps", "-o", "pid=,stat=,args=", "--ppid", str(os.getpid())], capture_output=True,
                             text=True).stdout
        rows = {(int(pid), stat, args) for pid, stat, args in (line.split(None, 2) for line in out.splitlines())}
        return {r for r in rows if r[2] != "ps -o pid=,stat=,args= --ppid " + str(os.getpid())}

    def left(self) -> list[str]:
        """The processes reparented here since the block began, as "pid stat args"."""
        old = {pid for pid, _, _ in self.before}
        return [f"{pid} {stat} {args}" for pid, stat, args in sorted(self._children()) if pid not in old]


@pytest.mark.parametrize("sig,code", [("TERM", 143), pytest.param("HUP", 129, marks=pytest.mark.slow)])   # (3 s each)
def test_a_script_that_ignores_sigint_can_still_stop_a_run(tmp_path, sig, code):
    """bash gives background jobs SIGINT ignored, and the child inherited it: the parent's
    forwarded signal was lost and the run went on to its end with exit 0. The child sets its own
    handlers now: the run stops within seconds, the recording is whole up to that time."""
    with _Adopting() as adopted:
        r = subprocess.run(["bash", _script(tmp_path, ["run", str(SCENARIOS / "fixed_demand.toml"), *LONG], sig)],
                           capture_output=True, text=True, timeout=120)
        time.sleep(0.3)
        left = adopted.left()
    rc, waited = r.stdout.split()
    err = (tmp_path / "stderr").read_text()
    assert int(rc) == code, err
    assert int(waited) < 5000
    assert f"stopped by signal SIG{sig}; recorded up to t = " in err
    assert f"(interrupted by SIG{sig} at t = " in (tmp_path / "stdout").read_text()
    rec = recording.read(tmp_path / "run.rrd")
    t, _ = rec["/u/producer1"]
    assert 100 < t.max() < 3e6
    assert left == []       # the child reaped, no resource tracker or other helper left behind


def test_a_group_sigterm_names_the_signal_and_the_true_time(tmp_path):
    """The whole group gets SIGTERM (the parent and the child at once, and the parent forwards one
    more): the first interrupts the child, the others change nothing; the message names the
    signal and the time the run reached, not 'while loading the FMUs'."""
    with _Adopting() as adopted:
        r = subprocess.run(["bash", _script(tmp_path, ["run", str(SCENARIOS / "fixed_demand.toml"), *LONG], "TERM",
                                            group=True)], capture_output=True, text=True, timeout=120)
        time.sleep(0.3)
        left = adopted.left()
    assert left == []                # nothing of the group outlives it
    rc, _ = r.stdout.split()
    out = (tmp_path / "stdout").read_text()
    assert int(rc) == 143
    assert "while loading the FMUs" not in out and "(interrupted by SIGTERM at t = " in out
    t_msg = float(out.split("(interrupted by SIGTERM at t = ")[1].split()[0])
    t, _ = recording.read(tmp_path / "run.rrd")["/u/producer1"]
    assert t_msg > 100 and t.max() == pytest.approx(t_msg, abs=t_msg * 0.01 + 1)


def test_a_hung_fmu_call_is_killed_after_the_grace(tmp_path):
    """FaultInjector mode 9 never returns from fmi2DoStep at t = 5 s: SIGTERM cannot interrupt a
    C call, so the child is killed GRACE seconds after it (NESC_COSIM_GRACE = 2 here), the
    parent keeps the rows up to the hang and exits 143."""
    args = ["run", str(FAULTS), "--set", "fmus.plant.parameters.mode=9"]
    with _Adopting() as adopted:
        r = subprocess.run(["bash", _script(tmp_path, args, "TERM", env="NESC_COSIM_GRACE=2")], capture_output=True,
                           text=True, timeout=120)
        time.sleep(0.3)
        left = adopted.left()
    assert left == []                # the killed child reaped, no FMU process left running
    rc, waited = r.stdout.split()
    out, err = (tmp_path / "stdout").read_text(), (tmp_path / "stderr").read_text()
    assert int(rc) == 143, err
    assert 1500 < int(waited) < 6000
    assert "did not stop within 2 s and was killed at t = 5 s" in out
    t, _ = recording.read(tmp_path / "run.rrd")["/u/agent"]
    assert t.max() == pytest.approx(5.0, abs=0.011)


def test_call_timeout_names_the_hung_call(tmp_path):
    """run.call_timeout: an FMU call that has not returned after it is reported by instance,
    function and time, exit 1, the recording kept up to there; a sweep's member alike."""
    out = tmp_path / "hang.rrd"
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "nesc_cosim", "run", str(FAULTS), "--no-progress", "--out", str(out),
                        "--set", "fmus.plant.parameters.mode=9", "--set", "run.call_timeout=1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr
    assert time.monotonic() - t0 < 30
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in r.stderr
    assert ("FMU instance 'plant' hung in fmi2DoStep at t = 5 s: no return within run.call_timeout = 1 s, so its "
            "process was killed") in err[0]
    t, _ = recording.read(out)["/u/agent"]
    assert t.max() == pytest.approx(5.0, abs=0.011)


def test_no_shared_memory_segment_is_left(tmp_path):
    """The shared ring is an anonymous mapping inherited by the child: nothing in /dev/shm, even
    when the whole group is killed with SIGKILL mid-run."""
    before = set(os.listdir("/dev/shm")) if os.path.isdir("/dev/shm") else set()
    p = subprocess.Popen([sys.executable, "-m", "nesc_cosim", "run", str(SCENARIOS / "fixed_demand.toml"),
                          "--no-progress", "--out", str(tmp_path / "k.rrd"), *LONG], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob("k.rrd.*.partial")):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(0.5)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    after = set(os.listdir("/dev/shm")) if os.path.isdir("/dev/shm") else set()
    assert not {n for n in after - before if n.startswith("psm_")}


@pytest.mark.slow   # (4 s) a hung call in a run stays in make test, and failing sweep members (test_sweep)
def test_a_hung_member_fails_and_the_sweep_goes_on(tmp_path, cli):
    """A sweep over FaultInjector modes 0 and 9 with run.call_timeout = 1 s: the hung chunk's
    process is ended by its watchdog, its members run again one by one, each hung one marked
    failed with the instance, the member, the function and the time; the others finish."""
    import csv

    text = FAULTS.read_text().replace("stop_time = 20.0", "stop_time = 20.0\ncall_timeout = 1.0")
    text += '\n[sweep]\nruns = 2\ngrid = { "fmus.plant.parameters.mode" = [0.0, 9.0] }\n'
    path = tmp_path / "hang_sweep.toml"
    path.write_text(text)
    r = cli("sweep", str(path), "--no-progress", "--out", str(tmp_path / "hs"))
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr    # members failed: exit 1
    rows = list(csv.DictReader((tmp_path / "hs" / "members.csv").open()))
    assert [row["status"] for row in rows] == ["ok", "ok", "failed", "failed"]
    for row in rows[2:]:
        assert row["message"] == (f"FMU instance 'plant' (member {row['index']}) hung in fmi2DoStep at t = 5 s: no "
                                  "return within run.call_timeout = 1 s, so its process was ended")
