"""Nothing lost: real processes killed, a real file-size limit, concurrent writers,
signals; what a run computed survives up to the last flush, and every message is
one line with a non-zero exit."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from nesc_cosim import recording
from conftest import ROOT, SCENARIOS, run_cli

LONG = ["--set", "record.every=1", "--stop-time", "3000", "--engine", "plain"]   # 300 000 rows over ~ 8 s


def start(args: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "nesc_cosim", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


def wait_for(cond, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


def partials(out: Path) -> list[Path]:
    return sorted(out.parent.glob(out.name + ".*.partial"))


def rows_in(path: Path) -> int:
    n = 0
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path == "/u/player1":
            n += chunk.num_rows
    return n


def test_kill_9_of_the_process_group_leaves_a_readable_prefix(tmp_path):
    out = tmp_path / "run.rrd"
    p = start(["run", str(SCENARIOS / "bilinear_nesc.toml"), "--out", str(out), "--no-progress", *LONG])
    try:
        wait_for(lambda: partials(out) and partials(out)[0].stat().st_size > 200_000)
        time.sleep(0.5)
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    assert not out.exists()                       # the final name appears only when the file is whole
    (part,) = partials(out)
    with pytest.warns(Warning):                   # rerun warns that the footer is missing
        n = rows_in(part)
    assert n > 1000
    assert n < 300_000
    # the NE's reference lines were there before the end (a live viewer sees them from the start)
    with pytest.warns(Warning):
        ne = sum(c.num_rows for c in RrdReader(str(part)).stream() if c.entity_path == "/nash/player1")
    assert ne >= 2


@pytest.mark.slow   # (3.7 s) test_signals' TERM-143 stops a run by SIGTERM and reads its recording, in make test
def test_sigterm_keeps_the_recording_and_exits_143(tmp_path):
    out = tmp_path / "run.rrd"
    p = start(["run", str(SCENARIOS / "bilinear_nesc.toml"), "--out", str(out), "--no-progress", *LONG])
    wait_for(lambda: partials(out) and partials(out)[0].stat().st_size > 100_000)
    p.send_signal(signal.SIGTERM)                 # the parent only, as `kill PID` does
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    assert "stopped by signal SIGTERM; recorded up to t = " in err
    rec = recording.read(out)                     # whole, with its footer and summary
    t, _ = rec["/u/player1"]
    assert 10 < t.max() < 3000
    assert "/summary" in rec


def test_the_child_dies_with_its_parent(tmp_path):
    out = tmp_path / "run.rrd"
    p = start(["run", str(SCENARIOS / "bilinear_nesc.toml"), "--out", str(out), "--no-progress", *LONG])
    wait_for(lambda: partials(out))

    def children() -> list[int]:
        r = subprocess.run(["ps", "-o", "pid=", "--ppid", str(p.pid)], capture_output=True, text=True)
        return [int(x) for x in r.stdout.split()]

    wait_for(lambda: children())
    kids = children()
    os.kill(p.pid, signal.SIGKILL)                # the parent alone
    p.wait()

    def alive(pid: int) -> bool:
        try:
            with open(f"/proc/{pid}/stat") as fh:
                return fh.read().split()[2] != "Z"
        except FileNotFoundError:
            return False

    wait_for(lambda: not any(alive(k) for k in kids), timeout=10)


def test_a_full_disk_gives_one_message_a_summary_and_a_valid_file(tmp_path):
    out = tmp_path / "run.rrd"

    def limit():                                  # as if the disk held 400 kB
        resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, 400_000))

    r = subprocess.run([sys.executable, "-m", "nesc_cosim", "run", str(SCENARIOS / "bilinear_nesc.toml"), "--out",
                        str(out), "--no-progress", "--set", "record.every=1", "--stop-time", "300"],
                       cwd=ROOT, capture_output=True, text=True, preexec_fn=limit, timeout=300)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    lines = [x for x in r.stderr.splitlines() if x.startswith("nesc-cosim: error:")]
    assert len(lines) == 1 and "the recording" in lines[0] and "is incomplete: the disk is full" in lines[0]
    assert "verdict:" in r.stdout                 # the summary is still printed
    assert out.stat().st_size <= 400_000
    rec = RrdReader(str(out))
    rec.store()                                   # a complete file: footer and manifest (raises otherwise)
    n = rows_in(out)
    assert 100 < n < 30_000


@pytest.mark.slow
def test_a_disk_filled_by_another_process_leaves_a_readable_file(tmp_path):
    """A small tmpfs (in a private mount namespace) that another process fills while the run
    writes: rerun's file sink fails mid-message, and the file at --out used to yield no rows at
    all. It is cut back to its last whole message now: readable, and the row count the message
    gives is the one read back. One line on stderr (not rerun's own three)."""
    script = tmp_path / "fill.sh"
    small = tmp_path / "small"
    small.mkdir()
    out = f"{small}/run.rrd"
    script.write_text(f"""
set -e
mount -t tmpfs -o size=80m tmpfs {small}
cd {ROOT}
PYTHONFAULTHANDLER=1 timeout -s ABRT 240 {sys.executable} -m nesc_cosim run {SCENARIOS / 'bilinear_nesc.toml'} \
    --no-progress --out {out} --set record.every=1 --stop-time 3000 --engine plain > {tmp_path}/stdout 2> {tmp_path}/stderr &
pid=$!
for i in $(seq 300); do ls {small}/run.rrd.*.partial >/dev/null 2>&1 && break; sleep 0.05; done
sleep 1.5
dd if=/dev/zero of={small}/filler bs=64k 2>/dev/null || true
wait $pid || echo "exit $?" > {tmp_path}/rc
{sys.executable} -W ignore -c "from pathlib import Path; from nesc_cosim import recording; \
print(recording.rows_readable(Path('{out}'), '/u/player1'))" > {tmp_path}/readable
""")
    try:
        r = subprocess.run(["unshare", "--mount", "--propagation", "private", "bash", str(script)],
                           capture_output=True, text=True, timeout=300)
    except subprocess.TimeoutExpired:     # (seen once in CI, not reproduced: say where it stood)
        said = {n: (tmp_path / n).read_text()[-2000:] if (tmp_path / n).exists() else "(none)"
                for n in ("stdout", "stderr", "rc")}
        pytest.fail(f"the run on the filled tmpfs did not end within 300 s: {said}")
    if r.returncode != 0 and ("Operation not permitted" in r.stderr or "mount" in r.stderr):
        pytest.skip(f"no private tmpfs here ({r.stderr.strip()[:80]})")
    # (it hung past 300 s twice under the full suite's load, never alone: a run still going after
    # 240 s is sent SIGABRT, and its threads' stacks, dumped by faulthandler, are the message)
    assert (tmp_path / "rc").read_text().strip() == "exit 1", (tmp_path / "stderr").read_text()[-6000:]
    err = [x for x in (tmp_path / "stderr").read_text().splitlines() if x.strip()]
    assert len(err) == 1 and "is incomplete: the disk is full" in err[0], err
    said = int(err[0].split("stopped after ")[1].split()[0])
    readable = int((tmp_path / "readable").read_text())
    assert said == readable > 1000


@pytest.mark.slow
def test_a_sweep_on_a_full_disk_is_one_line_and_resumes(tmp_path):
    """A sweep whose chunks or outputs no longer fit (a 3 MB tmpfs, nearly full): one line naming
    the file that could not be written and where the results are kept, exit 1, no traceback;
    no half-written chunk or marker; with room again, the same command resumes."""
    small = tmp_path / "small"
    small.mkdir()
    sweep_cmd = (f"{sys.executable} -m nesc_cosim sweep {SCENARIOS / 'fixed_demand_noise.toml'} --runs 4 "
                 f"--stop-time 300 --window 100 --chunk 1 --out {small}/sw --no-progress")
    script = tmp_path / "full.sh"
    script.write_text(f"""
mount -t tmpfs -o size=3m tmpfs {small} || exit 97
cd {ROOT}
dd if=/dev/zero of={small}/filler bs=64k count=46 2>/dev/null
{sweep_cmd} > {tmp_path}/out1 2> {tmp_path}/err1; echo $? > {tmp_path}/rc1
ls {small}/sw/chunks > {tmp_path}/chunks1
rm {small}/filler
{sweep_cmd} > {tmp_path}/out2 2> {tmp_path}/err2; echo $? > {tmp_path}/rc2
""")
    r = subprocess.run(["unshare", "--mount", "--propagation", "private", "bash", str(script)], capture_output=True,
                       text=True, timeout=300)
    if r.returncode == 97 or "Operation not permitted" in r.stderr:
        pytest.skip(f"no private tmpfs here ({r.stderr.strip()[:80]})")
    err = [x for x in (tmp_path / "err1").read_text().splitlines() if x.strip()]
    assert (tmp_path / "rc1").read_text().strip() == "1"
    assert len(err) == 1 and "(No space left on device)" in err[0] and "run the same command again" in err[0], err
    kept = (tmp_path / "chunks1").read_text().split()
    assert all(name.endswith(".npz") for name in kept) and 0 < len(kept) < 12, kept
    assert (tmp_path / "rc2").read_text().strip() == "0", (tmp_path / "err2").read_text()
    assert f"({len(kept)} resumed)" in (tmp_path / "out2").read_text()


def test_concurrent_writers_give_complete_files(tmp_path):
    out = tmp_path / "same.rrd"
    procs = [start(["run", str(SCENARIOS / "quadratic_nesc.toml"), "--out", str(out), "--no-progress",
                    "--stop-time", "200", "--set", f"run.seed={k}"]) for k in range(4)]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    RrdReader(str(out)).store()                   # whole, whichever finished last
    assert not partials(out)
    rec = recording.read(out)
    t, u = rec["/u/player1"]
    assert t.max() == pytest.approx(200.0) and np.isfinite(u).all()


@pytest.mark.parametrize("what", ["folder", "precious", "under a file"])
def test_a_bad_out_is_refused_before_the_run(cli, tmp_path, what):
    if what == "folder":
        out = tmp_path
    elif what == "precious":
        out = tmp_path / "precious.txt"
        out.write_text("do not lose me")
    else:                                          # its folder cannot be made: a file is in the way
        (tmp_path / "afile").write_text("x")
        out = tmp_path / "afile" / "run.rrd"
    t0 = time.monotonic()
    r = cli("run", str(SCENARIOS / "fixed_demand.toml"), "--out", str(out), "--no-progress")
    assert r.returncode == 2, r.stderr
    assert time.monotonic() - t0 < 30                # refused before the run, not after it
    assert len(r.stderr.strip().splitlines()) == 1 and f"--out {out}" in r.stderr
    if what == "precious":
        assert out.read_text() == "do not lose me"


@pytest.mark.parametrize("sets,field,words", [
    (["--set", "run.stop_time=1e300"], "run.stop_time", "is more than a run may take"),
    (["--set", "run.stop_time=1e300", "--set", "run.step=1e-300"], "run.stop_time", "inf steps"),
    (["--set", "record.every=1", "--stop-time", "3e7"], "record", "set record.every or record.max_rows"),
    (["--set", "fmus.market.build.N=1000000"], "fmus.market.build.N", "must be at most 10000"),
    (["--set", "analysis.window=0.001"], "analysis.window", "must cover at least two steps"),
    (["--set", "agents.producer1.u0=1e300"], "agents.producer1.u0", "beyond 1e+15"),
    (["--set", "agents.producer1.kappa=60"], "agents.producer1.kappa", "at or above the Nyquist rate"),
])
def test_bad_numbers_are_one_line_and_exit_2(cli, sets, field, words):
    for extra in ([], ["--no-progress", "--out", "/tmp/never.rrd"]):
        cmd = "run" if extra else "check"
        r = cli(cmd, str(SCENARIOS / "fixed_demand.toml"), *sets, *extra)
        assert r.returncode == 2, (cmd, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
        assert f"fixed_demand.toml: {field}: " in r.stderr and words in r.stderr


@pytest.mark.parametrize("gamma", ["1e6", "300"])
def test_a_diverging_controller_is_named_not_blamed_on_the_fmu(cli, tmp_path, gamma):
    """gamma = 300 runs away more slowly: its actions pass 1e38 while rows are recorded, which rerun
    draws in float32 (numpy's 'overflow encountered in cast' reached the user, twice)."""
    for engine in ("plain", "compiled"):
        r = cli("run", str(SCENARIOS / "quadratic_nesc.toml"), "--set", f"agents.player1.gamma={gamma}",
                "--no-progress", "--out", str(tmp_path / "d.rrd"), "--engine", engine)
        assert r.returncode == 1
        assert "agent 'player1': its controller diverged" in r.stderr
        assert "Warning" not in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_an_unwritable_cache_is_one_line(cli, tmp_path):
    (tmp_path / "afile").write_text("x")
    r = cli("check", str(SCENARIOS / "fixed_demand.toml"), env={"NESC_COSIM_CACHE": str(tmp_path / "afile" / "c")})
    assert r.returncode == 2 and "the FMU cache" in r.stderr and "is not writable" in r.stderr
    assert "Traceback" not in r.stderr


def test_an_ssp_cannot_point_at_fmus_outside_it(tmp_path, cli):
    import shutil

    from nesc_cosim import fmu_build

    ssd = (SCENARIOS / "ssp" / "fixed_demand" / "SystemStructure.ssd").read_text()
    folder = tmp_path / "sys"
    shutil.copytree(SCENARIOS / "ssp" / "fixed_demand", folder)
    outside = fmu_build.build_fmu("Producer")
    (folder / "SystemStructure.ssd").write_text(ssd.replace('source="resources/Producer.fmu"', f'source="{outside}"'))
    text = (SCENARIOS / "fixed_demand_ssp.toml").read_text().replace('ssp = "ssp/fixed_demand"', f'ssp = "{folder}"')
    text = text.replace('"resources/Producer.fmu" = "Producer", ', "")
    scen = tmp_path / "s.toml"
    scen.write_text(text)
    r = cli("check", str(scen))
    assert r.returncode == 2 and "lies outside the system" in r.stderr and "system.allow_outside" in r.stderr
    r = cli("check", str(scen), "--set", "system.allow_outside=true")
    assert r.returncode == 0, r.stderr
    # nor at parameter sets outside it (they were read from anywhere)
    ssv = tmp_path / "elsewhere.ssv"
    shutil.copy(folder / "paper.ssv", ssv)
    (folder / "resources").mkdir(exist_ok=True)
    shutil.copy(outside, folder / "resources" / "Producer.fmu")
    (folder / "SystemStructure.ssd").write_text(ssd.replace('source="paper.ssv"', f'source="{ssv}"'))
    r = cli("check", str(scen), "--set", "system.allow_outside=false")
    assert r.returncode == 2 and "the parameter set" in r.stderr and "lies outside the system" in r.stderr, r.stderr
    r = cli("check", str(scen), "--set", "system.allow_outside=true")
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("how", ["no binary for this platform", "a member outside the FMU"])
def test_an_fmu_that_cannot_run_here_is_refused_by_check(cli, tmp_path, how):
    import zipfile

    from nesc_cosim import fmu_build

    src = fmu_build.build_fmu("QuadraticGame")
    dst = tmp_path / "bad.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            name = item.filename
            if how.startswith("no binary") and name.startswith("binaries/"):
                name = name.replace("linux64", "win64").replace(".so", ".dll")
            zout.writestr(name, zin.read(item.filename))
        if how.startswith("a member"):
            zout.writestr("/etc/evil.txt", "x")
    text = (SCENARIOS / "quadratic_nesc.toml").read_text().replace('fmu = "QuadraticGame"', f'fmu = "{dst}"')
    scen = tmp_path / "s.toml"
    scen.write_text(text)
    r = cli("check", str(scen))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "fmus.game.fmu" in r.stderr
    assert ("has no binary for this platform (binaries/linux64/QuadraticGame.so; it has: win64)" in r.stderr
            if how.startswith("no binary") else "holds a file outside the FMU (/etc/evil.txt)" in r.stderr)


def test_a_recording_at_out_is_replaced_and_said_so(cli, tmp_path):
    out = tmp_path / "r.rrd"
    for k in range(2):
        r = cli("run", str(SCENARIOS / "quadratic_nesc.toml"), "--stop-time", "10", "--no-progress", "--out", str(out))
        assert r.returncode == 0, r.stderr
    assert f"recording: {out} (replaced the earlier recording there)" in r.stdout


@pytest.mark.slow   # (3.9 s) killed processes' folders reclaimed stays in make test
def test_runs_and_sweeps_leave_no_extracted_fmus_behind(tmp_path):
    """Each process that extracts an FMU removes it; forked workers and the supervised child end
    without atexit, so they remove theirs themselves (8 000 directories had piled up in /tmp)."""
    import os

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    r = run_cli("run", str(SCENARIOS / "fixed_demand.toml"), "--stop-time", "100", "--no-progress", "--out",
                str(tmp_path / "r.rrd"), env=env)
    assert r.returncode == 0, r.stderr
    r = run_cli("sweep", str(SCENARIOS / "fixed_demand_noise.toml"), "--runs", "2", "--stop-time", "30", "--window",
                "10", "--chunk", "1", "--out", str(tmp_path / "sw"), "--no-progress", env=env)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in tmp.iterdir() if p.name.startswith("nesc-fmu-")) == []


def test_fmu_folders_of_killed_processes_are_reclaimed(tmp_path):
    """A process killed with SIGKILL cannot remove what it extracted: the FMU folder's lock is free
    then, and the next start (or the supervising parent, once it reaped the child) removes it; a
    live process's folder is kept. Real processes, real kills."""
    import os

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    hold = ("import os, sys, time; from nesc_cosim import plant, fmu_build; "
            f"plant.library(fmu_build.build_fmu('QuadraticGame')); print('ready', flush=True); "
            "sys.stdin.readline(); os.kill(os.getpid(), 9)")
    live = subprocess.Popen([sys.executable, "-c", hold], env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True, cwd=ROOT)
    doomed = subprocess.Popen([sys.executable, "-c", hold], env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True, cwd=ROOT)
    assert live.stdout.readline() == "ready\n" and doomed.stdout.readline() == "ready\n"
    folders = lambda: sorted(p.name for p in tmp.iterdir() if p.name.startswith("nesc-fmu-"))  # noqa: E731
    assert len(folders()) == 2
    doomed.communicate("go\n")
    assert doomed.returncode == -signal.SIGKILL and len(folders()) == 2     # left behind by the kill
    # a run whose supervised child aborts in its FMU (FaultInjector mode 4): the parent reaps it and
    # removes the child's folder and the one of the process killed above, not the live one's
    r = run_cli("run", str(ROOT / "tests" / "data" / "fault_injector.toml"), "--set",
                "fmus.plant.parameters.mode=4", "--no-progress", "--out", str(tmp_path / "f.rrd"), env=env)
    assert r.returncode == 1 and "SIGABRT" in r.stderr, r.stderr
    assert len(folders()) == 1
    live.communicate("go\n")
    from nesc_cosim import plant

    assert plant.reclaim_orphans(str(tmp)) == 1 and folders() == []


def test_a_planted_symlink_is_not_written_through(tmp_path):
    """The partial file's name was <out>.<pid>.partial, known in advance: a symlink planted at it
    (for every pid) made the run overwrite the file it points to. The name is random now, made
    with O_EXCL | O_NOFOLLOW: the victim is untouched, the run writes its own file."""
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "run.rrd"
    pid_next = int(open("/proc/sys/kernel/ns_last_pid").read()) if os.path.exists("/proc/sys/kernel/ns_last_pid") else 0
    for pid in range(pid_next, pid_next + 200):          # the pids the run could get
        os.symlink(victim, tmp_path / f"run.rrd.{pid}.partial")
    r = run_cli("run", str(SCENARIOS / "quadratic_nesc.toml"), "--no-progress", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert victim.read_text() == "precious"
    assert recording.read(out)["/u/player1"][0].max() > 900


@pytest.mark.slow
def test_sizes_are_bounded_before_anything_is_allocated(cli, tmp_path):
    """Sizes a spec or the command line sets are refused in one line, exit 2, before any member,
    scenario or bin is made (a sweep of 1e9 runs was killed by the kernel for its memory, a bench
    problem of N = 1e6 wrote a 371 MB scenario, a deep TOML file gave a RecursionError); a bin
    width too fine for the samples is widened, and said, after the sweep."""
    cases = [
        (["sweep", str(SCENARIOS / "fixed_demand_noise.toml"), "--runs", "1000000000"], "sweep.runs",
         "is more than a sweep may take (1,000,000 members)"),
        (["bench", str(SCENARIOS / "bench" / "matrix.toml"), "--seeds", "1000000000"], "bench.seeds",
         "a cell runs 1 to 10000 seeds"),
    ]
    big = tmp_path / "bigN.toml"
    big.write_text('[bench]\nseeds = 1\nalgorithms = ["nesc"]\n[problems.market]\nN = 1000000\n')
    cases.append((["bench", str(big)], "problems.market.N", "a whole number from 1 to 10000"))
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    cases.append((["check", str(deep)], "", "nested too deeply"))
    for args, field, words in cases:
        t0 = time.monotonic()
        r = cli(*args, "--no-progress", "--out", str(tmp_path / "out")) if args[0] != "check" else cli(*args)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
        assert field in r.stderr and words in r.stderr, r.stderr
        assert time.monotonic() - t0 < 20
    text = (SCENARIOS / "fixed_demand_noise.toml").read_text().replace("bin_width = 0.05", "bin_width = 1e-9")
    fine = tmp_path / "fine.toml"
    fine.write_text(text)
    r = cli("sweep", str(fine), "--runs", "2", "--stop-time", "300", "--no-progress", "--out", str(tmp_path / "bw"))
    assert r.returncode == 0, r.stderr
    assert "bin_width = 1e-09 would make more than 10000 bins" in r.stderr


def test_a_zip_bomb_is_refused_before_extraction(cli, tmp_path):
    """An FMU with a member that inflates a thousandfold (20 MB of zeros in 20 kB) is refused by
    check and run in one line naming the member and the limit, nothing extracted; the total
    limit is configurable (NESC_COSIM_MAX_UNPACKED); an SSP alike."""
    import zipfile

    from nesc_cosim import fmu_build

    good = fmu_build.build_fmu("QuadraticGame")
    bomb = tmp_path / "bomb.fmu"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item.filename))
        dst.writestr("resources/zeros.bin", bytes(20 << 20))
    text = (SCENARIOS / "quadratic_nesc.toml").read_text()
    scn = tmp_path / "bomb.toml"
    scn.write_text(text.replace('fmu = "QuadraticGame"', f'fmu = "{bomb}"'))
    # a temporary folder of its own: the parallel suite's other runs extract FMUs into /tmp meanwhile
    own = tmp_path / "tmp"
    own.mkdir()
    for cmd in (["check", str(scn)], ["run", str(scn), "--no-progress", "--out", str(tmp_path / "b.rrd")]):
        r = cli(*cmd, env={"TMPDIR": str(own)})
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
        assert "member resources/zeros.bin unpacks to 20.97 MB" in r.stderr and "NESC_COSIM_MAX_RATIO" in r.stderr
    assert not list(own.glob("nesc-fmu-*"))
    r = cli("check", str(SCENARIOS / "quadratic_nesc.toml"), env={"NESC_COSIM_MAX_UNPACKED": "1000"})
    assert r.returncode == 2 and "more than 1e-06 GB (NESC_COSIM_MAX_UNPACKED, bytes)" in r.stderr, r.stderr
    from nesc_cosim import ssp

    zeros = tmp_path / "zeros.bin"
    zeros.write_bytes(bytes(20 << 20))
    ssp.pack(SCENARIOS / "ssp" / "fixed_demand", tmp_path / "bomb.ssp", {"resources/zeros.bin": zeros})
    s2 = tmp_path / "bomb_ssp.toml"
    s2.write_text((SCENARIOS / "fixed_demand_ssp.toml").read_text().replace('ssp = "ssp/fixed_demand"',
                                                                            f'ssp = "{tmp_path / "bomb.ssp"}"'))
    r = cli("check", str(s2))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "member resources/zeros.bin unpacks to 20.97 MB" in r.stderr
