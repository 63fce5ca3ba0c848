"""``python -m benchmarks [--quick] [--only single,startup,study,growth,kinds,memory,matrix,tuned,stepping]``

Speed as ratios against baselines and a limit measured in the same run (never a timed test).
Every figure is the median, min and max of >= 3 repeats, with process CPU beside wall.
1. single: one run of scenarios/fixed_demand.toml per engine, against the limit (a hand-written
   C loop over the same FMUs making the same FMI calls with the same controller arithmetic:
   benchmarks/limit_loop.c, built here, bit-identical trajectories) and against the fairest
   alternatives: a batched fmpy loop, the plain fmpy loop a user writes first, libcosim
   (libcosimpy) with the same controllers;
2. startup: a whole ``nesc-cosim run`` of the fixed-demand market (process start to exit,
   recording written) against the bare import floor ``python -c 'import numpy, fmpy, rerun'``,
   and ``--help`` and ``check``;
3. study: the paper's noise study (3 sigma x 200 runs x 300 000 steps) on local processes, its
   cost per member-step against the limit with the same noise, and a sweep's fixed cost (a sweep
   whose members do almost nothing); a vectorised numpy implementation without FMUs beside;
4. growth: the cost per agent-step in N (producers, 3 ... 1000) and K (members, 1 ... 1000, with
   noise), each beside the limit;
5. kinds: FMI 3.0 co-simulation against FMI 2.0, and model exchange against its C limit
   (benchmarks/me_loop.c);
6. memory and streaming: peak RSS of a run 100x longer than another, and the cost of streaming
   rows to a recording (and live to a rerun receiver beside it);
7. matrix: the shipped benchmark matrix on 2 local workers against 1;
8. tuned: the shipped tuned spec (scenarios/bench/tuned.toml: the gain search, the own
   parameters' round and the horizon round) from scratch on 2 local workers against 1, once each
   (about 10 and 20 minutes here; --quick: 1 seed per cell). Not in the default list: ask for it.
9. stepping: a run stepped from Python in 30 pieces (nesc_cosim.session) against one unbroken run
   of the same engine in the same process, and the plain engine stepped the same way.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
REPEATS = 3
PAIRED = 5      # repeats of the rows set against the limit: each repeat runs the limit and ours back to back


def paired_ratio(ours: "Sample", limit: "Sample") -> float:
    """The median over repeats of ours / limit, each pair measured back to back: a burst of load
    on this noisy VM (seconds long) hits both of a pair, where it would skew one median alone."""
    return statistics.median(o / li for o, li in zip(ours.wall, limit.wall))

from nesc_cosim.summary import format_table as table


class Sample:
    """Repeated measurements of one figure: walls and process CPUs (s)."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def add(self, wall: float, cpu: float | None = None) -> None:
        self.wall.append(wall)
        self.cpu.append(wall if cpu is None else cpu)

    @property
    def med(self) -> float:
        return statistics.median(self.wall)

    def cells(self, per: float = 1.0, scale: float = 1.0, fmt: str = "{:,.1f}") -> list[str]:
        """median, min, max of wall (each times scale / per), and the median CPU the same way."""
        f = lambda v: fmt.format(v * scale / per)   # noqa: E731
        return [f(self.med), f(min(self.wall)), f(max(self.wall)), f(statistics.median(self.cpu))]


def timed(fn):
    """(wall, process CPU, result) of fn() in this process."""
    c0, t0 = time.process_time(), time.perf_counter()
    res = fn()
    return time.perf_counter() - t0, time.process_time() - c0, res


def _ours(members, engine: str = "compiled"):
    """A function giving (wall, CPU, result) of stepping the members (the ensemble is built and
    closed outside the timing, as the limit's set-up is; so is the one-off build of the step loop
    for a new structure, which is cached on disk: see the start-up table)."""
    from nesc_cosim import fastpath, master

    def go():
        ens = master.Ensemble(members, engine=engine)
        try:
            if engine == "compiled":
                fastpath.specialized(ens)
            w, c, res = timed(ens.run)
        finally:
            ens.close()
        assert res.status == "ok", res.message
        return w, c, res

    return go


def ens_costs(sc):
    """The members' costs at the NE, as Ensemble.ne_costs takes them (the plant settled there)."""
    import numpy as np

    from nesc_cosim import nash

    return np.array([nash.costs_at(sc, sc.nash)])


def single(quick: bool) -> str:
    import numpy as np

    from nesc_cosim import scenario

    from . import baseline_fmpy, limit

    T = 3000.0 if quick else 30000.0
    sc = scenario.load(SCENARIOS / "fixed_demand.toml", [("run.stop_time", T), ("record.every", 10 ** 9)])
    sc_rec = scenario.load(SCENARIOS / "fixed_demand.toml", [("run.stop_time", T)])   # default decimation
    base_T = 30.0 if quick else 300.0
    plain_sc = scenario.load(SCENARIOS / "fixed_demand.toml", [("run.stop_time", base_T * 10), ("record.every", 10 ** 9)])
    rows: dict[str, tuple[Sample, int]] = {}
    same = True
    for rep in range(PAIRED):    # interleaved, so that the machine's load hits every row alike
        got: list = []
        dt, u, _z = limit.market([sc], got)
        rows.setdefault("limit: hand-written C loop, same FMI calls and arithmetic", (Sample(), sc.n_steps))[0].add(dt)
        w, c, res = _ours([sc])()
        rows.setdefault("nesc-cosim compiled engine (no trace rows)", (Sample(), sc.n_steps))[0].add(w, c)
        got[0].step(sc.n_steps, u)      # the final state's update, as Ensemble.run makes it
        lim_metrics = got[0].finish(sc.n_steps, ens_costs(sc))    # (the regrets: the NE's costs as the run takes them)
        same = same and bool(np.array_equal(u, res.final["u"])) and all(
            np.array_equal(v, res.metrics[k], equal_nan=True) for k, v in lim_metrics.items())
        w, c, _ = _ours([sc_rec])()
        rows.setdefault("nesc-cosim compiled engine (default decimation, 10^4 rows)", (Sample(), sc.n_steps))[0].add(w, c)
        if rep >= REPEATS:       # the slow rows: REPEATS are enough
            continue
        w, c, _ = _ours([plain_sc], "plain")()
        rows.setdefault("nesc-cosim plain engine (numpy + ctypes)", (Sample(), plain_sc.n_steps))[0].add(w, c)
        for name, fn in (("fmpy loop, batched per FMU (baseline)", baseline_fmpy.run_batched),
                         ("fmpy loop, one variable per call", baseline_fmpy.run),
                         ("libcosim (libcosimpy), batched per FMU", baseline_fmpy.run_libcosim)):
            try:
                dt, steps, _ = fn(sc, stop_time=base_T)
                rows.setdefault(name, (Sample(), steps))[0].add(dt, None)
            except ImportError as exc:
                rows.setdefault(name + f" (not installed: {exc})", (Sample(), 1))[0].add(float("nan"))
    lim = rows["limit: hand-written C loop, same FMI calls and arithmetic"]
    lim_ns = lim[0].med / lim[1]
    base = rows["fmpy loop, batched per FMU (baseline)"]
    base_ns = base[0].med / base[1]
    out = [("implementation", "steps", "ns/step (median)", "min", "max", "CPU ns/step", "x limit",
            "x faster than baseline")]
    for name, (smp, steps) in rows.items():
        med = smp.med / steps
        ratio = paired_ratio(smp, lim[0]) if len(smp.wall) == PAIRED and steps == lim[1] else med / lim_ns
        out.append((name, f"{steps:,}", *smp.cells(per=steps, scale=1e9), f"{ratio:.2f}", f"{base_ns / med:,.1f}"))
    return (f"1. one run of fixed_demand.toml (4 FMUs, 4 agents), {PAIRED} repeats interleaved ({REPEATS} of the "
            f"slow rows); x limit: the median of the repeats' ratios, each pair back to back "
            f"(target: the compiled engine <= 1.15x the limit); trajectories of limit and engine bit-identical: "
            f"{'yes' if same else 'NO'}\n" + table(out))


def _cli_wall(args: list[str]) -> tuple[float, float]:
    """(wall, CPU of the process and its children) of a fresh process."""
    import resource

    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(args, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert proc.returncode == 0, (args, proc.stderr[-2000:])
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def _spec_build() -> Sample:
    """gcc building the step loop specialised to fixed_demand's structure, made new each time
    (what the first run of a new structure pays once; runs after it load the cached library)."""
    import resource
    import uuid

    from nesc_cosim import fastpath, master, scenario

    ens = master.Ensemble([scenario.load(SCENARIOS / "fixed_demand.toml")], engine="compiled")
    try:
        header = fastpath.spec_header(ens)
    finally:
        ens.close()
    smp = Sample()
    for _ in range(REPEATS):
        fresh = header + f"/* {uuid.uuid4()} */\n"
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        w, c, lib = timed(lambda: fastpath._build(fresh))
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        smp.add(w, c + (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime))   # gcc's CPU too
        lib.unlink()
        lib.with_suffix(".lock").unlink(missing_ok=True)
    return smp


def startup(quick: bool) -> str:
    py = sys.executable
    cli = [py, "-m", "nesc_cosim"]
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        cases = {"floor: python -c 'import numpy, fmpy, rerun'": [py, "-c", "import numpy, fmpy, rerun"],
                 "floor: python -c 'import numpy'": [py, "-c", "import numpy"],
                 "nesc-cosim run fixed_demand.toml (3000 s, recording written)":
                     cli + ["run", str(SCENARIOS / "fixed_demand.toml"), "--no-progress", "--out", f"{tmp}/fd.rrd"],
                 "nesc-cosim check fixed_demand.toml": cli + ["check", str(SCENARIOS / "fixed_demand.toml")],
                 "nesc-cosim --help": cli + ["--help"]}
        _cli_wall(cases["nesc-cosim run fixed_demand.toml (3000 s, recording written)"])   # warm the caches
        for _ in range(REPEATS + 2):
            for name, args in cases.items():
                rows.setdefault(name, Sample()).add(*_cli_wall(args))
    floor = rows["floor: python -c 'import numpy, fmpy, rerun'"].med
    out = [("command", "wall s (median)", "min", "max", "CPU s", "minus the import floor")]
    for name, smp in rows.items():
        out.append((name, *smp.cells(fmt="{:.3f}"), f"{smp.med - floor:+.3f}"))
    out.append(("once per new ensemble structure: its step loop compiled (then cached)",
                *_spec_build().cells(fmt="{:.3f}"), ""))
    return (f"2. start-up and a whole single run, {REPEATS + 2} repeats interleaved (targets: the run <= the floor "
            "+ 0.15 s; --help <= 0.1 s; check <= 0.4 s)\n" + table(out))


def study(quick: bool) -> str:
    import resource

    import numpy as np

    from nesc_cosim import scenario, sweep

    from . import limit, numpy_reference

    runs = 20 if quick else 200
    cores = os.cpu_count() or 1
    walls = Sample()
    res = None
    for rep in range(REPEATS if quick else 1):
        with tempfile.TemporaryDirectory() as tmp:
            spec = sweep.spec_from(SCENARIOS / "fixed_demand_noise.toml", runs=runs)
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            c0, t0 = time.process_time(), time.perf_counter()
            res = sweep.run(spec, Path(tmp), sweep.LocalExecutor(cores), progress=False)
            wall = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = time.process_time() - c0 + (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
            walls.add(wall, cpu)
    members = 3 * runs
    steps = spec.n_members and scenario.load(SCENARIOS / "fixed_demand_noise.toml").n_steps
    # the limit with the same noise, on one chunk of 25 members (the sweep's ensembles), and ours on it
    chunk = sweep.member_scenarios(spec, tuple(range(25)))
    chunk = [scenario.load(SCENARIOS / "fixed_demand_noise.toml", [("run.stop_time", 300.0 if quick else 3000.0),
                                                                   ("record.every", 10 ** 9), ("run.seed", m.seed),
                                                                   ("noise.sigma", 250.0)]) for m in chunk]
    lim, ours = Sample(), Sample()
    same = True
    for _ in range(PAIRED):
        dt, u, _ = limit.market(chunk)
        lim.add(dt)
        w, c, r = _ours(chunk)()
        ours.add(w, c)
        same = same and bool(np.array_equal(u, r.final["u"]))
    ms = len(chunk) * chunk[0].n_steps
    # the fixed cost: a sweep whose 6 members run 200 steps each
    fixed = Sample()
    for _ in range(REPEATS):
        with tempfile.TemporaryDirectory() as tmp:
            tiny = sweep.spec_from(SCENARIOS / "fixed_demand_noise.toml", runs=2, sets=[("run.stop_time", 2.0)],
                                   window=1.0)
            w, c, _ = timed(lambda: sweep.run(tiny, Path(tmp), sweep.LocalExecutor(cores), progress=False))
            fixed.add(w, c)
    ref, samples = numpy_reference.study(runs=runs)
    rows = [("", "runs", "wall s (median)", "min", "max", "CPU s", "ns per member-step (CPU)"),
            (f"nesc-cosim sweep, {cores} local workers", members, *walls.cells(fmt="{:.2f}"),
             f"{statistics.median(walls.cpu) / (members * steps) * 1e9:.0f}"),
            ("vectorised numpy, no FMUs (reference, 1 core)", members, f"{ref:.2f}", "", "", f"{ref:.2f}",
             f"{ref / (members * steps) * 1e9:.0f}"),
            ("a sweep's fixed cost (6 members x 200 steps)", 6, *fixed.cells(fmt="{:.2f}"), "")]
    rows2 = [("one chunk: 25 members, noise sigma 250", "member-steps", "ns per member-step (median)", "min", "max",
              "CPU", "x limit"),
             ("limit: hand-written C loop, same noise stream", f"{ms:,}", *lim.cells(per=ms, scale=1e9), "1.00"),
             ("nesc-cosim compiled engine", f"{ms:,}", *ours.cells(per=ms, scale=1e9),
              f"{paired_ratio(ours, lim):.2f}")]
    means = ", ".join(f"{p.mean:.4f}" for p in res.points)
    return (f"3. the noise study, 3 sigma x {runs} runs x {steps:,} steps (targets: <= 15 s wall on 2 cores at 200 "
            f"runs; <= 1.15x the limit per member-step; fixed cost <= 1 s); limit and engine bit-identical: "
            f"{'yes' if same else 'NO'}\n" + table(rows) + "\n\n" + table(rows2)
            + f"\nmean lambda per sigma: {means} (numpy reference: "
            + ", ".join(f"{samples[:, g * runs:(g + 1) * runs].mean():.4f}" for g in range(3)) + ")")


def market_raw(N: int, K: int, steps: int, sigma: float = 0.0) -> dict:
    raw = {"title": f"market N={N}", "run": {"step": 0.01, "stop_time": steps * 0.01, "seed": 1},
           "record": {"every": steps},  # no trace rows in the loop: the cost of the step itself
           "fmus": {"market": {"fmu": "Market", "build": {"N": N}, "parameters": {"U_d": 100.0 * N}}},
           "agents": {}}
    for i in range(1, N + 1):
        raw["fmus"][f"producer{i}"] = {"fmu": "Producer", "parameters": {"U": 50.0 + 5.0 * i}}
        raw["agents"][f"producer{i}"] = {"algorithm": "nesc", "drives": [f"producer{i}.u", f"market.u_{i}"],
                                         "measures": f"producer{i}.J", "a": 20.0, "gamma": 0.02,
                                         "epsilon": 1 / 3, "kappa": 0.1 + 0.0013 * i}
    # the regulator's gradient sum u - U_d grows with N: its gain shrinks with N (stable at N = 1000)
    raw["agents"]["regulator"] = {"algorithm": "gradient", "kind": "gradient", "gamma": 0.02 * min(1.0, 3.0 / N),
                                  "epsilon": 1 / 3,
                                  "drives": [f"producer{i}.lambda" for i in range(1, N + 1)] + ["market.lambda"],
                                  "measures": "market.grad"}
    if sigma:
        raw["noise"] = {"sigma": sigma, "agents": [f"producer{i}" for i in range(1, N + 1)]}
    return raw


def growth(quick: bool) -> str:
    from nesc_cosim import scenario

    from . import limit

    cells = [(N, 1, 0.0) for N in ((3, 10, 30, 100) if quick else (3, 10, 30, 100, 300, 1000))]
    cells += [(3, K, 250.0) for K in ((1, 10, 100) if quick else (1, 10, 100, 1000))]
    budget = 1e6 if quick else 1e7          # agent-steps per measurement
    rows = [("N producers", "K members", "noise", "steps", "ns per agent-step (median)", "min", "max", "CPU",
             "limit ns per agent-step", "x limit")]
    for N, K, sigma in cells:
        steps = max(1000, int(budget / (K * (N + 1))))
        raw = market_raw(N, K, steps, sigma)
        members = [scenario.from_dict(scenario.apply_sets(raw, [("run.seed", 1 + k)], Path("growth.toml")),
                                      Path("growth.toml")) for k in range(K)]
        ours, lim = Sample(), Sample()
        for _ in range(PAIRED):
            lim.add(limit.market(members)[0])
            w, c, _ = _ours(members)()
            ours.add(w, c)
        per = steps * K * (N + 1)
        rows.append((N, K, "sigma 250" if sigma else "none", steps, *ours.cells(per=per, scale=1e9),
                     f"{lim.med / per * 1e9:.1f}", f"{paired_ratio(ours, lim):.2f}"))
    return (f"4. growth: cost per agent-step, N + 1 agents and N + 1 FMUs per member, beside the limit, {PAIRED} "
            "repeats (x limit: the median of the repeats' ratios; target: flat in N and K, <= 1.15x the limit)\n"
            + table(rows))


LAG_ME = {"title": "lag generator, model exchange", "run": {"step": 0.01, "stop_time": 1000.0},
          "record": {"every": 100000},
          "fmus": {"gen": {"fmu": "LagGenerator", "kind": "me", "substeps": 4,
                           "parameters": {"tau": 0.2, "Pref": 3.0}, "inputs": {"lambda": 2.0}}},
          "agents": {"gen": {"algorithm": "nesc", "drives": "gen.u", "measures": "gen.J", "a": 0.5, "gamma": 0.1,
                             "epsilon": 0.3, "kappa": 0.5, "u0": 1.0}}}


def _me_limit(steps: int, nsub: int) -> float:
    """Seconds of benchmarks/me_loop.c over the same FMU (FMI 2.0 model exchange)."""
    import ctypes
    import subprocess
    import zipfile

    from fmpy import read_model_description

    from nesc_cosim import fmu_build

    fmu = fmu_build.build_fmu("LagGenerator")
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    with tempfile.TemporaryDirectory() as tmp:
        lib = Path(tmp) / "me_loop.so"
        subprocess.run(["gcc", "-O2", "-fPIC", "-shared", "-ffp-contract=off", "-o", str(lib),
                        str(Path(__file__).with_name("me_loop.c")), "-ldl"], check=True)
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(tmp)
        so = Path(tmp) / "binaries" / "linux64" / "LagGenerator.so"
        f = ctypes.CDLL(str(lib)).me_loop
        f.restype = ctypes.c_double
        f.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint, ctypes.c_double,
                      ctypes.c_uint, ctypes.c_long, ctypes.c_long, ctypes.c_double, ctypes.POINTER(ctypes.c_double)]
        out = ctypes.c_double()
        dt = f(str(so).encode(), md.guid.encode(), Path(tmp, "resources").as_uri().encode(), vr["u"], 4.0, vr["J"],
               steps, nsub, 0.01, ctypes.byref(out))
        if dt < 0:
            raise RuntimeError(f"me_loop failed ({dt})")
        return dt


def kinds(quick: bool) -> str:
    from nesc_cosim import master, scenario

    repeats = 3
    stop = 300.0 if quick else 3000.0

    def market(fmi: int):
        sets = [("run.stop_time", stop), ("record.every", 10**9)]
        sets += [(f"fmus.{f}.fmi_version", fmi) for f in ("producer1", "producer2", "producer3", "market")]
        return scenario.load(SCENARIOS / "fixed_demand.toml", sets)

    def rate(sc) -> float:
        ens = master.Ensemble([sc], engine="compiled")
        t0 = time.perf_counter()
        res = ens.run()
        dt = time.perf_counter() - t0
        ens.close()
        assert res.status == "ok", res.message
        return sc.n_steps / dt

    sc2, sc3 = market(2), market(3)
    r2, r3 = [], []
    for _ in range(repeats):   # interleaved, so that load on the machine hits both alike
        r2.append(rate(sc2))
        r3.append(rate(sc3))
    r2.sort()
    r3.sort()
    m2, m3 = r2[repeats // 2], r3[repeats // 2]
    rows = [("plant", "steps", "steps/s (median of 3)", "min", "max", "ratio"),
            ("fixed_demand, FMI 2.0 CS", sc2.n_steps, f"{m2:,.0f}", f"{r2[0]:,.0f}", f"{r2[-1]:,.0f}", "1.00"),
            ("fixed_demand, FMI 3.0 CS", sc3.n_steps, f"{m3:,.0f}", f"{r3[0]:,.0f}", f"{r3[-1]:,.0f}",
             f"{m3 / m2:.2f}")]
    # model exchange: cost per right-hand-side evaluation (4 per RK4 sub-step)
    raw = dict(LAG_ME, run={"step": 0.01, "stop_time": 100.0 if quick else 1000.0})
    sc = scenario.from_dict(raw, Path("lag_me.toml"))
    nsub = sc.fmus[0].substeps
    evals = sc.n_steps * nsub * 4
    ours, limit = [], []
    for _ in range(repeats):
        ours.append(sc.n_steps / rate(sc))
        limit.append(_me_limit(sc.n_steps, nsub))
    ours.sort()
    limit.sort()

    def ns(x: float) -> str:
        return f"{x / evals * 1e9:.1f}"

    o, li = ours[repeats // 2], limit[repeats // 2]
    rows2 = [("model exchange, LagGenerator (RK4, 4 sub-steps)", "RHS evaluations", "ns per evaluation (median)",
              "min", "max", "ratio to the limit"),
             ("nesc-cosim (compiled engine, one NESC agent)", evals, ns(o), ns(ours[0]), ns(ours[-1]),
              f"{o / li:.2f}"),
             ("hand-written C loop, same FMI calls (the limit)", evals, ns(li), ns(limit[0]), ns(limit[-1]), "1.00")]
    return ("5. FMU kinds: FMI 3.0 co-simulation against FMI 2.0 (target: within 20 %), and model exchange "
            "against the C limit\n" + table(rows) + "\n\n" + table(rows2))


def _timing_executor(workers: int):
    """A LocalExecutor that also adds up the wall during which its workers had chunks (from each
    run() call to its last result): the rest of a bench's wall is the parent's alone (preparing
    the cells before the first chunk, the tables and the figure after the last)."""
    from nesc_cosim import sweep

    class Timing(sweep.LocalExecutor):
        busy = 0.0

        def run(self, fn, tasks):
            t0 = time.perf_counter()
            try:
                yield from super().run(fn, tasks)
            finally:
                self.busy += time.perf_counter() - t0

    return Timing(workers)


def matrix(quick: bool) -> str:
    """The shipped benchmark matrix (scenarios/bench/matrix.toml) on 2 local workers and on 1,
    each from scratch (no stored results), interleaved."""
    from nesc_cosim import bench

    seeds = 1 if quick else None
    walls = {1: Sample(), 2: Sample()}
    busy: dict[int, list[float]] = {1: [], 2: []}
    cells = members = 0
    for _ in range(REPEATS):
        for workers in (2, 1):
            with tempfile.TemporaryDirectory() as tmp:
                spec = bench.load(SCENARIOS / "bench" / "matrix.toml", out=tmp, seeds=seeds)
                ex = _timing_executor(workers)
                w, c, res = timed(lambda: bench.run(spec, ex, progress=False))
                walls[workers].add(w, c)
                busy[workers].append(ex.busy)
                cells, members = len(res.cells), sum(r.members for r in res.cells)
    rows = [("local workers", "cells", "members", "wall s (median)", "min", "max", "CPU s (this process)",
             "parent alone s", "speed-up over 1 worker", "of the workers' part")]
    alone = {k: statistics.median(w - b for w, b in zip(walls[k].wall, busy[k])) for k in (1, 2)}
    for workers in (1, 2):
        rows.append((workers, cells, members, *walls[workers].cells(fmt="{:.2f}"), f"{alone[workers]:.2f}",
                     f"{walls[1].med / walls[workers].med:.2f}",
                     f"{statistics.median(busy[1]) / statistics.median(busy[workers]):.2f}"))
    return (f"7. the benchmark matrix (scenarios/bench/matrix.toml{', 1 seed' if quick else ''}), from scratch "
            "(target: 2 workers >= 1.8x faster than 1; 'parent alone' is the wall before the first chunk and after "
            "the last, the figure drawn: no worker runs then, so it bounds a small matrix's speed-up)\n"
            + table(rows))


def tuned(quick: bool) -> str:
    """The shipped tuned bench from scratch on 2 local workers and on 1: the wall of the whole
    command (every round)."""
    from nesc_cosim import bench, sweep

    seeds = 1 if quick else None
    rows = [("local workers", "cells", "members", "wall s", "CPU s (this process)", "speed-up over 1 worker")]
    walls = {}
    for workers in (2, 1):
        with tempfile.TemporaryDirectory() as tmp:
            spec = bench.load(SCENARIOS / "bench" / "tuned.toml", out=tmp, seeds=seeds)
            w, c, res = timed(lambda: bench.run(spec, sweep.LocalExecutor(workers), progress=False))
            walls[workers] = w
            cells, members = res.totals()
            rows.append([workers, cells, members, f"{w:.1f}", f"{c:.1f}", ""])
    rows[1][5], rows[2][5] = f"{walls[1] / walls[2]:.2f}", "1.00"
    return (f"8. the tuned bench (scenarios/bench/tuned.toml{', 1 seed' if quick else ''}), from scratch, once each "
            "(target: 2 workers >= 1.8x faster than 1)\n" + table(rows))


def _peak_rss(args: list[str]) -> float:
    """MB: the peak resident set of the largest process of a CLI run (measured in a fresh process)."""
    import json
    import subprocess
    import sys

    code = ("import json, resource, subprocess, sys; r = subprocess.run(sys.argv[1:], capture_output=True); "
            "print(json.dumps([r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss]))")
    out = subprocess.run([sys.executable, "-c", code, sys.executable, "-m", "nesc_cosim", *args], capture_output=True,
                         text=True, check=True)
    rc, kb = json.loads(out.stdout.strip().splitlines()[-1])
    assert rc == 0, args
    return kb / 1024


def memory(quick: bool) -> str:
    from nesc_cosim import recording, scenario, summary, supervise

    base_T = 300.0 if quick else 3000.0
    rows = [("run (quadratic_nesc, recording every 10 steps)", "steps", "peak RSS MB", "ratio")]
    with tempfile.TemporaryDirectory() as tmp:
        rss = {}
        for T in (base_T, 10 * base_T, 100 * base_T):     # 10x and 100x alike: what stays in memory is bounded
            args = ["run", str(SCENARIOS / "quadratic_nesc.toml"), "--stop-time", str(T), "--set", "record.every=10",
                    "--no-progress", "--out", str(Path(tmp) / f"r{int(T)}.rrd")]
            rss[T] = _peak_rss(args)
        r0 = rss[base_T]
        for T, mb in rss.items():
            rows.append((f"{T:g} s", int(T / 0.01), f"{mb:.1f}", f"{mb / r0:.2f}"))
        # streaming: the same supervised run, its rows written to a recording or dropped
        rows2 = []
        # a live stream beside the file: to a real rerun gRPC receiver (rerun --save) on loopback
        import signal

        port = recording.free_port()
        receiver = subprocess.Popen([str(Path(sys.executable).with_name("rerun")), "--save", f"{tmp}/live.rrd",
                                     "--port", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                    start_new_session=True)
        time.sleep(2.0)
        try:
            for every in (None, 10):
                sets = [("run.stop_time", 3000.0 if quick else 30000.0)] + ([("record.every", every)] if every else [])
                sc = scenario.load(SCENARIOS / "fixed_demand.toml", sets)
                modes = ("dropped", "streamed", "streamed + live")
                rates = {m: [] for m in modes}
                for _ in range(5):   # runs of a quarter second: the medians of 5
                    for mode in modes:
                        state = {}

                        def on_start(sc_ne, note, state=state, mode=mode):
                            if mode != "dropped":
                                live = recording.Live("connect", f"127.0.0.1:{port}") if "live" in mode else None
                                state["w"] = recording.Writer(Path(tmp) / "s.rrd", sc_ne, live=live)
                                state["sc"] = sc_ne

                        def on_rows(t, data, rec, state=state):
                            if "w" in state:
                                state["w"].add(t, data, rec)

                        t0 = time.perf_counter()
                        res, _, _ = supervise.run(sc, progress=False, on_start=on_start, on_rows=on_rows)
                        if "w" in state:
                            state["w"].finish(summary.summarize(state["sc"], None, res))
                        rates[mode].append(sc.n_steps / (time.perf_counter() - t0))
                med = {k: statistics.median(v) for k, v in rates.items()}
                # ratios: the median over repeats of each pair's (the modes of a repeat run back to back)
                ratio = {k: statistics.median(r / d for r, d in zip(v, rates["dropped"])) for k, v in rates.items()}
                label = ("default decimation (record.max_rows = 10000)" if every is None
                         else f"a row every {every} steps")
                rows2.append((label, f"{(sc.n_steps - 1) // sc.record.every + 2:,}", f"{med['dropped']:,.0f}",
                              f"{med['streamed']:,.0f}", f"{ratio['streamed']:.2f}",
                              f"{med['streamed + live']:,.0f}", f"{ratio['streamed + live']:.2f}"))
        finally:
            os.killpg(receiver.pid, signal.SIGTERM)
            receiver.wait()
    rows2.insert(0, ("supervised run of fixed_demand", "rows", "steps/s dropped (median of 5)",
                     "steps/s to the file", "ratio", "steps/s to the file and live", "ratio"))
    return ("6. memory and streaming (targets: peak RSS of the 100x longer run within 1.2x; streaming to the file "
            ">= 0.9x; streaming live as well >= 0.8x)\n" + table(rows) + "\n\n" + table(rows2))


def stepping(quick: bool) -> str:
    """A co-simulation stepped from Python (nesc_cosim.session, in pieces) against one unbroken
    run of the same engine in the same process, and the plain engine stepped the same way: what
    pausing the C loop between slices costs, and what the plain engine would."""
    import numpy as np

    import nesc_cosim
    from nesc_cosim import master, scenario

    stop, pieces = (600.0, 30) if quick else (3000.0, 30)
    path = SCENARIOS / "fixed_demand_noise.toml"
    sc = scenario.load(path, [("run.stop_time", stop)])

    def unbroken():
        ens = master.Ensemble([sc], engine="compiled")
        trace = master.Trace.of(sc)
        try:
            w, c, res = timed(lambda: ens.run(trace))
        finally:
            ens.close()
        return w, c, trace

    def stepped(engine: str, until: float, n: int):
        run = sc if until == stop else scenario.load(path, [("run.stop_time", until)])

        def go():
            s = nesc_cosim.session(run, engine=engine)
            try:
                def walk():
                    for k in range(1, n + 1):
                        s.step_until(until * k / n)
                    return s.finish()
                return timed(walk)
            finally:
                s.close()
        return go

    plain_stop = stop / 30          # the plain engine, over a thirtieth of the run
    rows_, same = {}, True
    for _ in range(REPEATS + 2 if quick else PAIRED):
        w, c, trace = unbroken()
        rows_.setdefault("one unbroken run (compiled engine)", Sample()).add(w, c)
        w, c, res = stepped("compiled", stop, pieces)()
        rows_.setdefault(f"session, stepped in {pieces} pieces (compiled)", Sample()).add(w, c)
        same &= bool(np.array_equal(res.u["regulator"], trace.data[: trace.rows, 0, -1, 0]))
        w, c, _ = stepped("plain", plain_stop, 10)()
        rows_.setdefault(f"session, plain engine, {plain_stop:g} s in 10 pieces", Sample()).add(w, c)
    steps = {k: round((plain_stop if "plain" in k else stop) / sc.step) for k in rows_}
    base = rows_["one unbroken run (compiled engine)"]
    out = [("how", "steps", "us per step (median)", "min", "max", "CPU", "x the unbroken run per step")]
    for name, smp in rows_.items():
        ratio = (smp.med / steps[name]) / (base.med / steps["one unbroken run (compiled engine)"])
        out.append((name, str(steps[name]), *smp.cells(per=steps[name], scale=1e6, fmt="{:.3f}"), f"{ratio:.2f}"))
    return (f"9. stepping from Python: fixed_demand_noise, {stop:g} s (target: stepped in pieces ~1x the unbroken run; "
            f"the same trajectory: {'yes' if same else 'NO'})\n" + table(out))


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="smaller sizes (about a minute)")
    p.add_argument("--only", default="single,startup,study,growth,kinds,memory,matrix,stepping")
    args = p.parse_args()
    import numpy

    print(f"machine: {os.cpu_count()} cores; Python {sys.version.split()[0]}, numpy {numpy.__version__}; "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')} in this process "
          "(the CLI's processes start with 1 unless it is set)\n", flush=True)
    sections = {"single": single, "startup": startup, "study": study, "growth": growth, "kinds": kinds,
                "memory": memory, "matrix": matrix, "tuned": tuned, "stepping": stepping}
    for name in args.only.split(","):
        print(sections[name](args.quick), flush=True)
        print(flush=True)


if __name__ == "__main__":
    main()
