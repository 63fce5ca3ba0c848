"""Monte Carlo sweeps: many members of one scenario, over seeds and a grid of
scenario values, run as lockstep ensembles in chunks on local processes or on a
Dask cluster.

Determinism: member i of a sweep gets the seed derived from (sweep seed, i),
and chunks are cut from the member list the same way whatever runs them, so a
sweep's results are identical, to the bit, on any executor and any number of
workers. Chunks are written to ``<out>/chunks`` as they finish: an interrupted
sweep keeps what it had and resumes. A chunk whose worker dies is run again
once; if it dies again its members run one by one, and a member that still
kills its worker is reported as failed, never lost.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import io
import itertools
import json
import math
import mmap
import os
import sys
import time as _time
import tomllib
import types
from pathlib import Path
from typing import Any, Iterator, NamedTuple

import numpy as np

from . import scenario as scn
from .files import write_text, write_whole
from .master import HEADER, PHASE_INIT, crumb_call

FORMAT = 1


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    scenario: str                 # the scenario file (workers read its text from ``text``)
    text: str
    sets: tuple                   # overrides for every member: ((field, value), ...)
    runs: int                     # members per grid point
    seed: int
    grid: tuple                   # ((field, (v1, v2, ...)), ...)
    chunk: int                    # members per lockstep ensemble
    quantity: str                 # the agent whose samples are histogrammed
    label: str                    # how figures name it
    sample_every: float
    window: float
    bin_width: float
    record_members: bool = False
    out: str = ""                 # where member recordings go (record_members)
    nash: tuple = ()              # per grid point: the NE the members are judged against in the run (or None)
    draw: tuple = ()              # ((what, value), ...): what each member's seed draws besides its noise

    def key(self) -> str:
        d = dataclasses.asdict(self)
        d.pop("out")
        d.pop("record_members")
        d.pop("nash")             # derived from the scenario and its FMUs; part of each chunk's content key
        d["scenario"] = str(Path(self.scenario).resolve())   # the file, however the command named it
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]

    @property
    def points(self) -> list[dict[str, Any]]:
        keys = [k for k, _ in self.grid]
        return [dict(zip(keys, combo)) for combo in itertools.product(*[v for _, v in self.grid])] or [{}]

    @property
    def n_members(self) -> int:
        return len(self.points) * self.runs


def member_seed(sweep_seed: int, index: int) -> int:
    """The seed of member ``index``: from the sweep's seed and the index only."""
    return int(np.random.SeedSequence([sweep_seed, index]).generate_state(1, np.uint64)[0] >> 1)


def point_label(point: dict[str, Any]) -> str:
    return ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}" for k, v in point.items()) or "all"


def chunks(spec: SweepSpec) -> list[tuple[int, tuple[int, ...]]]:
    """(chunk id, member indices): a chunk never mixes grid points."""
    out, cid = [], 0
    for g in range(len(spec.points)):
        idx = list(range(g * spec.runs, (g + 1) * spec.runs))
        for i in range(0, len(idx), spec.chunk):
            out.append((cid, tuple(idx[i: i + spec.chunk])))
            cid += 1
    return out


# ------------------------------------------------------------------ spec --

MAX_MEMBERS = 1_000_000   # members of one sweep
MAX_BINS = 10_000         # bins of one histogram: a narrower bin_width is widened to this, and said


def spec_from(file: str | Path, *, sets: list | None = None, runs: int | None = None, seed: int | None = None,
              grid: list | None = None, chunk: int | None = None, quantity: str | None = None,
              window: float | None = None, record_members: bool = False, out: str = "") -> SweepSpec:
    """The sweep of a scenario: its ``[sweep]`` table, overridden by the arguments."""
    path, raw = scn.read_raw(file)
    sets = list(sets or [])
    # --set sweep.FIELD=... overrides the [sweep] table as --set does the rest (sweep.grid.PATH=[...]:
    # one grid axis, its field path kept whole)
    mine = [(k, v) for k, v in sets if k.startswith("sweep.")]
    axes = [(k, v) for k, v in mine if k.startswith("sweep.grid.")]
    raw = scn.apply_sets(raw, [kv for kv in mine if kv not in axes], path)
    table = dict(raw.get("sweep", {}))
    if axes:
        table["grid"] = {**table.get("grid", {}), **{k[len("sweep.grid."):]: v for k, v in axes}}
    base = scn.load(path, sets)        # checks the scenario as every member will see it
    t = scn._Table(path, "sweep", table)
    d = t.read(scn.D.SWEEP, finish=False)      # the declared fields (nesc_cosim/declaration.py)
    # the [sweep] table's values, each overridden by the command line's
    runs = _pick(runs, d["runs"])
    seed = _pick(seed, d["seed"])
    chunk = _pick(chunk, d["chunk"])
    quantity = _pick(quantity, d["quantity"] or base.agents[-1].name)
    label = d["label"] or quantity
    for name, value in (("runs", runs), ("chunk", chunk), ("seed", seed)):
        if value < (0 if name == "seed" else 1):
            raise scn.ScenarioError(path, f"sweep.{name}", f"must be {'>= 0' if name == 'seed' else '>= 1'}, got {value}")
    sample_every = d["sample_every"]
    window = _pick(window, d["window"] if d["window"] is not None else base.analysis_window)
    length = base.stop_time - base.start_time
    if not (isinstance(window, (int, float)) and math.isfinite(window) and sample_every <= window <= length + 1e-9):
        raise scn.ScenarioError(path, "sweep.window", f"must lie between sample_every ({sample_every:g} s) and the "
                                                      f"run's length ({length:g} s), got {window!r}")
    bin_width = d["bin_width"]
    draw = _read_draw(t.table("draw", {}))
    grid_t = t.table("grid", {})
    grid_items: list[tuple[str, tuple]] = []
    for k in list(grid_t.data):
        v = grid_t.raw(k)
        if not isinstance(v, list) or not v:
            raise grid_t.err(k, "must be a non-empty list of values")
        grid_items.append((k, tuple(v)))
    t.done()
    if grid is not None:
        grid_items = list(grid)
    points = math.prod(len(v) for _, v in grid_items)
    if runs > MAX_MEMBERS or points * runs > MAX_MEMBERS:   # before anything is allocated for them
        raise scn.ScenarioError(path, "sweep.runs", f"{runs} runs x {points} grid point(s) is more than a sweep may "
                                                    f"take ({MAX_MEMBERS:,} members)")
    if quantity not in base.agent_names:
        raise scn.ScenarioError(path, "sweep.quantity", f"no agent '{quantity}' (agents: {', '.join(base.agent_names)})")
    raw_no_sweep = {k: v for k, v in raw.items() if k != "sweep"}
    for k, values in grid_items:       # every grid value must make a valid scenario
        for v in values:
            scn.from_dict(scn.apply_sets(raw_no_sweep, sets + [(k, v)], path), path)
    try:
        scn_samples_ok = round(sample_every / base.step)
        if scn_samples_ok < 1 or abs(scn_samples_ok * base.step - sample_every) > 1e-9 * sample_every:
            raise ValueError
    except ValueError:
        raise scn.ScenarioError(path, "sweep.sample_every", f"must be a whole number of steps of {base.step}") from None
    spec = SweepSpec(scenario=str(path), text=path.read_text(), sets=tuple(sets), runs=runs, seed=seed,
                     grid=tuple(grid_items), chunk=chunk, quantity=quantity, label=label, sample_every=sample_every,
                     window=window, bin_width=bin_width, record_members=record_members, out=out, draw=draw)
    if draw:                  # a member's draw must make a valid scenario too (the first's, as a check)
        member_scenarios(spec, (0,))
    if base.nash is None:     # the members measure their distance to the NE as they run: it is solved first
        spec = dataclasses.replace(spec, nash=tuple(_solve_point(spec, g) for g in range(len(spec.points))))
    return spec


def _solve_point(spec: SweepSpec, g: int):
    """The NE of grid point g's plants, from the full-information solver (a supervised child), or None."""
    from . import supervise

    sc = member_scenarios(spec, (g * spec.runs,))[0]
    if sc.nash is not None:
        return tuple(sc.nash)
    sol, _, _ = supervise.solve(sc)
    return tuple(float(v) for v in sol.u) if sol is not None else None


DRAWS = {"u0_spread": "number", "kappa_spread": "number", "phase": "boolean"}


def _read_draw(t) -> tuple:
    """[sweep.draw]: u0_spread (>= 0), kappa_spread (in [0, 0.3]), phase (true/false)."""
    out = []
    for key in list(t.data):
        if key not in DRAWS:
            raise t.err(key, f"unknown draw (known: {', '.join(DRAWS)})")
        v = t.raw(key)
        if DRAWS[key] == "boolean":
            if not isinstance(v, bool):
                raise t.err(key, f"must be true or false, got {v!r}")
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= (0.3 if key == "kappa_spread"
                                                                                       else 1e6):
            raise t.err(key, "must be a number " + ("in [0, 0.3] (a relative spread of the frequencies)"
                                                    if key == "kappa_spread" else ">= 0"))
        if v:
            out.append((key, float(v) if DRAWS[key] == "number" else True))
    return tuple(sorted(out))


def _related(kappas: list[float]) -> bool:
    """Whether two dither frequencies coincide, one is twice another, or one is the sum of two
    others (within check's closeness, advice._close): the relations that mix the agents' gradient
    estimates."""
    from .advice import _close as close

    n = len(kappas)
    for i in range(n):
        for j in range(n):
            if i != j and (close(kappas[i], kappas[j]) or close(kappas[i], 2 * kappas[j])):
                return True
            for k in range(j + 1, n):
                if len({i, j, k}) == 3 and close(kappas[i], kappas[j] + kappas[k]):
                    return True
    return False


def draw_member(raw: dict, draw: tuple, seed: int, path: str | Path = "") -> dict:
    """A member's scenario (as a dict) with what its seed draws: the initial actions from a box
    about each u0, the dither frequencies about each kappa (redrawn until unrelated), the dither
    phases; from a stream of its own (the noise keeps run.seed's)."""
    d = dict(draw)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x6472617721]))   # "draw!"
    actions = []      # (action table, a gradient is measured, its NE value): a scalar agent's own table,
    nash = raw.get("nash", {}) if isinstance(raw.get("nash"), dict) else {}   # or each of its actions = [...]
    for name, a in raw.get("agents", {}).items():
        entries = a.get("actions") if isinstance(a.get("actions"), list) else [a]
        gradient = a.get("kind") == "gradient" or a.get("algorithm") in scn.GRADIENT_ONLY
        ne = nash.get(name)
        nes = ne if isinstance(ne, list) else [ne] * len(entries)
        actions += [(e, gradient, v if isinstance(v, (int, float)) else 0.0) for e, v in zip(entries, nes)]
    if "u0_spread" in d:
        w = d["u0_spread"]
        for e, _, ne in actions:
            u0 = float(e.get("u0", 0.0))
            e["u0"] = u0 + float(rng.uniform(-w, w)) * max(1.0, abs(u0), abs(ne))
            lo, hi = e.get("u_min", -math.inf), e.get("u_max", math.inf)
            e["u0"] = min(max(e["u0"], lo), hi)
            e.pop("z0", None)                     # z0 defaults to u0: it moves with it
    esc = [e for e, gradient, _ in actions if not gradient and "kappa" in e]
    if "kappa_spread" in d and esc:
        s, base = d["kappa_spread"], [float(e["kappa"]) for e in esc]
        for _ in range(1000):
            new = [k * (1.0 + float(rng.uniform(-s, s))) for k in base]
            if not _related(new):
                break
        else:
            raise scn.ScenarioError(path, "sweep.draw.kappa_spread", f"{s:g}: no unrelated frequencies in 1000 draws")
        for e, k in zip(esc, new):
            e["kappa"] = round(k, 9)
    if d.get("phase"):
        for e in esc:
            e["phase"] = float(rng.uniform(0.0, 2.0 * math.pi))
    return raw


def _pick(given, from_table):
    return from_table if given is None else given


def member_scenarios(spec: SweepSpec, indices: tuple[int, ...]) -> list[scn.Scenario]:
    raw = {k: v for k, v in tomllib.loads(spec.text).items() if k != "sweep"}
    path = Path(spec.scenario)
    points = spec.points
    out = []
    with scn.shared_fmus():
        for i in indices:
            point = points[i // spec.runs]
            sets = list(spec.sets) + list(point.items()) + [("run.seed", member_seed(spec.seed, i))]
            if not spec.record_members:
                sets.append(("record.every", 10 ** 12))   # no trace beyond the first and last rows
            member_raw = scn.apply_sets(raw, sets, path)
            if spec.draw:
                member_raw = draw_member(member_raw, spec.draw, member_seed(spec.seed, i), path)
            # the scenario as run is written out only where a recording shows it
            text = scn._dump_toml(member_raw) if spec.record_members else ""
            m = scn.from_dict(member_raw, path, text=text)
            ne = spec.nash[i // spec.runs] if spec.nash else None
            if m.nash is None and ne is not None:
                m = dataclasses.replace(m, nash=ne)
            out.append(m)
    return out


# ------------------------------------------------------------------ work --

def run_task(spec: SweepSpec, cid: int, indices: tuple[int, ...]) -> dict[str, Any]:
    """Run members ``indices`` as one lockstep ensemble; the unit of work of an executor."""
    from .master import Ensemble, Samples, Trace

    members = member_scenarios(spec, indices)
    K, n = len(members), len(members[0].agents)
    samples = Samples(members[0], K, spec.sample_every, spec.window)
    status = ["ok"] * K
    message = [""] * K
    final = np.full((K, n), np.nan)
    metrics: dict = {}
    shared = _HEADER[0] if _HEADER else None   # a local worker's breadcrumb, seen by its parent
    if shared is not None:
        shared[:] = 0
        shared[2] = PHASE_INIT
    try:
        ens = Ensemble(members, strict=False)
    except Exception as exc:  # noqa: BLE001 - the whole chunk fails with the reason
        status, message = ["failed"] * K, [str(exc)] * K
        trace = None
    else:
        try:
            trace = Trace.of(members[0], K)
            if shared is not None:
                trace.header = shared
                trace.reset()
                shared[2] = -1
            _PROGRESS[:] = [trace, members, indices]   # what a local worker's watchdog watches
            res = ens.run(trace, samples)
        finally:
            ens.close()
        final = res.final["u"]
        metrics = {f"m_{k}": v for k, v in res.metrics.items()}
        for k in range(K):
            if res.failed[k] is not None:
                status[k], message[k] = "failed", res.failed[k]
            elif res.status != "ok":
                status[k], message[k] = res.status, res.message
    u = samples.u.transpose(1, 0, 2)                # (K, samples, agents)
    bad = np.array([s != "ok" for s in status])
    u[bad] = np.nan
    avg = samples.avg.transpose(1, 0, 2)            # the period averages at the same times
    avg[bad] = np.nan
    final[bad] = np.nan
    if spec.record_members and trace is not None:
        _record_members(spec, members, indices, trace, res)
    return {"cid": cid, "index": np.array(indices), "seed": np.array([m.seed for m in members], dtype=np.int64),
            "status": np.array(status), "message": np.array(message), "final": final, "samples": u,
            "avg_samples": avg,
            "t": samples.t, **metrics}


def member_metrics(d: dict) -> dict | None:
    """A stored member's full-rate metrics (metrics.Metrics.finish, one member), or None."""
    mm = {k[2:]: v for k, v in d.items() if k.startswith("m_")}
    return mm or None


def _record_members(spec, members, indices, trace, res) -> None:
    from . import recording
    from .master import Result, Trace
    from .summary import summarize

    folder = Path(spec.out) / "members"
    for k, (m, i) in enumerate(zip(members, indices)):
        one = Trace(trace.shape[0], 1, trace.shape[2], R=trace.vars.shape[2])
        one.header[:] = trace.header
        one.t[:] = trace.t
        one.data[:, 0] = trace.data[:, k]
        one.vars[:, 0] = trace.vars[:, k]
        r = Result(res.status if res.failed[k] is None else "failed", res.failed[k] or res.message, res.steps,
                   res.time, {key: v[k: k + 1] for key, v in res.final.items()},
                   metrics={key: v[k: k + 1] for key, v in res.metrics.items()})
        recording.write(folder / f"member_{i:05d}.rrd", m, one, summarize(m, one, r))


class WorkerDied(Exception):
    """The process running a task ended without a result; ``header`` is its last breadcrumb
    (step, FMU call) where the executor could keep one (local processes)."""

    def __init__(self, message: str, header=None):
        super().__init__(message)
        self.header = header


class MemberHung(Exception):
    """An FMU call of a chunk made no progress for run.call_timeout: its process was ended."""


class InfrastructureError(Exception):
    """The executor could not run a task (a lost scheduler or worker connection, a cancelled
    future, a timeout): never a member's result; the task is tried again, or left to a resume."""


class SweepIncomplete(Exception):
    """Some members were not run because the infrastructure was gone; a resume runs them."""


_DIGESTS: dict[tuple, bytes] = {}


def _file_digest(path: Path) -> bytes:
    st = Path(path).stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _DIGESTS:
        _DIGESTS[key] = hashlib.sha256(Path(path).read_bytes()).digest()
    return _DIGESTS[key]


@functools.lru_cache(maxsize=1)
def _engine_digest() -> bytes:
    """The code that computes a member's numbers: the master and its plan (the constant arrays it
    steps with; it was left out when it was split off the master), its compiled loop and slaves
    and how they are built (fastpath: flags, the per-structure loop), the controllers, the
    scenario reader, the metrics and the summary, the NE's costs (nash.costs_at, the regrets'); and
    the noise stream's version."""
    from . import master

    here = Path(__file__).parent
    h = hashlib.sha256(f"noise-stream-{master.NOISE_STREAM}".encode())
    for name in ("master.py", "plan.py", "_stepper.c", "_slaves.c", "fastpath.py", "plant.py", "controllers.py",
                 "scenario.py", "summary.py", "metrics.py", "nash.py"):    # (nash: the NE's costs of the regrets)
        h.update((here / name).read_bytes())
    return h.digest()


def content_key(spec: "SweepSpec", idx: tuple[int, ...], first_of=None) -> str:
    """What produced a chunk's results besides the spec: the scenario file's text, the content of
    every FMU its members run (a library plant's FMU is keyed on its sources) and the engine's code
    and noise stream. A stored chunk whose key differs is run again. ``first_of(spec)``: member 0's
    scenario, where the caller has it."""
    h = hashlib.sha256(Path(spec.scenario).read_bytes())
    h.update(_engine_digest())
    first = first_of(spec) if first_of is not None and idx[0] == 0 else member_scenarios(spec, idx[:1])[0]
    h.update(repr(first.nash).encode())         # the NE the members measured their distance to
    for f in first.fmus:
        h.update(_file_digest(f.path))
    return h.hexdigest()[:16]


def _infrastructure(exc: BaseException) -> bool:
    """A failure of the machinery, not of the member: lost connections, cancellations, timeouts."""
    import asyncio
    import concurrent.futures

    if isinstance(exc, (concurrent.futures.CancelledError, asyncio.CancelledError, TimeoutError, OSError,
                        ConnectionError, EOFError)):
        return True
    name = type(exc).__name__
    return name in ("FutureCancelledError", "CommClosedError", "CancelledError", "TimeoutError") or \
        "connection" in str(exc).lower() and "lost" in str(exc).lower()


# ------------------------------------------------------------ executors --

_PROGRESS: list = []   # in a worker process: [trace, members, indices] of the chunk running
_HEADER: list = []     # in a local worker: the trace header its parent can read after a crash


def _place(header, sc, indices) -> tuple[str, str]:
    """Where a chunk is, from its breadcrumb (comps: per FMU, per member): ("FMU instance 'x'
    (member i) ... in fn", "t = ...") or, outside any call, ("", the phase)."""
    K = len(indices)
    crumb, t = int(header[2]), sc.start_time + int(header[1]) * sc.step
    if crumb == PHASE_INIT:
        return "", "while loading the FMUs"
    if crumb < 0:
        return "", f"at t = {t:g} s, outside any FMI call"
    f, k, fn = crumb_call(sc, crumb, K)
    name = f.name if K == 1 else f"{f.name}[{k}]"
    return f"FMU instance '{name}' (member {indices[k]})", f"{fn} at t = {t:g} s"


def _hung_message(trace, members, indices) -> str:
    """Which member's FMU call hung, from the chunk's breadcrumb."""
    sc = members[0]
    who, where = _place(trace.header, sc, indices)
    if not who:
        return f"the chunk's FMUs hung {where} (no progress within run.call_timeout = {sc.call_timeout:g} s)"
    return (f"{who} hung in {where}: no return within run.call_timeout = {sc.call_timeout:g} s, so its "
            "process was ended")


def died_message(spec: "SweepSpec", idx: tuple[int, ...], exc: WorkerDied) -> str:
    """A member's failure when its process died: the instance, the FMI function and the time, as
    ``run`` reports them, where the breadcrumb survived."""
    if exc.header is None:
        return str(exc)
    who, where = _place(exc.header, member_scenarios(spec, idx[:1])[0], idx)
    return f"{who}: {exc} in {where}" if who else f"{exc} {where}"


def _watchdog(conn, done) -> None:
    """A local worker's thread: once the chunk runs, its breadcrumb must move within
    run.call_timeout; where one FMU call holds it still, the reason goes to the parent and the
    process ends (a call in C cannot be interrupted from here)."""
    import threading

    def watch() -> None:
        while not _PROGRESS and not done.is_set():
            _time.sleep(0.05)
        if done.is_set() or not _PROGRESS:
            return
        trace, members, indices = _PROGRESS
        limit = members[0].call_timeout
        if not limit:
            return
        key, since = None, _time.monotonic()
        while not done.wait(min(0.1, limit / 4)):
            now = _time.monotonic()
            k = (int(trace.header[1]), int(trace.header[2]))
            if k != key:
                key, since = k, now
            elif k[1] != -1 and now - since > limit:
                conn.send(("hung", _hung_message(trace, members, indices)))
                os._exit(3)

    threading.Thread(target=watch, daemon=True).start()


def _serve(inbox, conn, fn, parent: int, header) -> None:
    """A local worker: tasks from ``inbox``, one at a time, until it closes; each result (or the
    error) to ``conn``."""
    import faulthandler
    import threading

    from .supervise import _die_with_parent

    faulthandler.disable()  # a crashing FMU is reported by the parent, not dumped here
    _die_with_parent(parent)  # a killed sweep leaves no chunk running
    _HEADER[:] = [np.frombuffer(header, np.int64, HEADER)]
    try:
        while True:
            try:
                args = inbox.recv()
            except EOFError:
                return
            if args is None:              # no more tasks
                return
            done = threading.Event()
            _PROGRESS.clear()
            _watchdog(conn, done)
            try:
                value = fn(*args)
                done.set()
                conn.send(("ok", value))
            except BaseException as exc:  # noqa: BLE001 - the parent reports it
                done.set()
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
                if not isinstance(exc, Exception):
                    return                # (an interrupt ends the worker too)
    finally:
        from . import plant

        plant.release_own()   # the FMUs this worker extracted (the process ends without atexit)


class _Worker(NamedTuple):
    """A local worker process and its ends: ``inbox`` (tasks to it), ``results`` (from it)."""
    process: Any
    inbox: Any
    results: Any
    header: mmap.mmap            # its breadcrumb, shared: it outlives the process


class LocalExecutor:
    """Tasks in forked worker processes, ``workers`` of them, each running one task at a time: a
    task that takes its process down is known exactly, and a new process takes that one's place.
    A worker serves the tasks of one ``run`` call (as a Dask worker serves many): a fork per task
    cost ~25 ms each (the fork and the new process's cold start), 1137 times in the tuned bench."""

    name = "local processes"

    def __init__(self, workers: int | None = None):
        self.workers = max(1, workers or os.cpu_count() or 1)

    def run(self, fn, tasks: list[tuple]) -> Iterator[tuple[tuple, Any]]:
        import multiprocessing as mp
        from multiprocessing.connection import wait

        ctx = mp.get_context("fork")
        todo = list(tasks)
        idle: list[_Worker] = []             # workers waiting for a task
        running: dict[Any, tuple] = {}       # a busy worker's result end -> (worker, its task)

        def spawn() -> _Worker:
            take, give = ctx.Pipe(duplex=False)
            recv, send = ctx.Pipe(duplex=False)
            header = mmap.mmap(-1, HEADER * 8)   # shared with the fork: its breadcrumb outlives it
            p = ctx.Process(target=_serve, args=(take, send, fn, os.getpid(), header), daemon=True)
            p.start()
            take.close()
            send.close()
            return _Worker(p, give, recv, header)

        def retire(w: _Worker) -> None:
            w.inbox.close()
            w.results.close()

        def dispatch() -> None:
            while todo and len(running) < self.workers:
                w = idle.pop() if idle else spawn()
                try:
                    w.inbox.send(todo[0])
                except OSError:              # it died idle: another takes the task
                    w.process.join()
                    retire(w)
                    continue
                running[w.results] = (w, todo.pop(0))

        try:
            while todo or running:
                dispatch()
                for conn in wait(list(running)):
                    w, task = running.pop(conn)
                    p, header = w.process, w.header
                    try:
                        kind, value = conn.recv()
                    except EOFError:
                        p.join()
                        retire(w)
                        code = p.exitcode
                        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
                        try:
                            import signal

                            how = f"signal {signal.Signals(-code).name}" if code < 0 else how
                        except (ValueError, TypeError):
                            pass
                        from . import plant

                        plant.reclaim_orphans()    # the FMU folders it could not remove
                        yield task, WorkerDied(f"the worker process died ({how})",
                                               np.frombuffer(header, np.int64, HEADER).copy())
                        continue
                    if kind == "hung":             # its watchdog ended the process
                        p.join()
                        retire(w)
                    else:
                        idle.append(w)
                    dispatch()          # its next task runs while the caller stores this one's result
                    yield task, (value if kind == "ok" else MemberHung(value) if kind == "hung"
                                 else RuntimeError(value))
        finally:
            for w, _ in running.values():
                w.process.kill()
            for w in idle:                   # no more tasks: each ends, removing its FMU folders
                try:
                    w.inbox.send(None)
                except OSError:
                    pass
            for w in idle:
                w.process.join(timeout=10.0)
                retire(w)
            for w, _ in running.values():
                w.process.join()
                retire(w)


class DaskExecutor:
    """Tasks on a Dask distributed cluster. Dask reschedules the tasks of a
    worker that dies; after its allowed failures a task raises KilledWorker."""

    def __init__(self, address: str):
        from distributed import Client

        self.address = address
        self.client = Client(address, timeout="10s")
        self.name = f"Dask scheduler {address}"

    def run(self, fn, tasks: list[tuple]) -> Iterator[tuple[tuple, Any]]:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        futures = {}
        try:
            for task in tasks:
                fut = self.client.submit(fn, *task, pure=False, key=f"nesc-{task[0].key()}-{task[1]}-{task[2][0]}-"
                                                                      f"{len(task[2])}-{_time.time_ns()}")
                futures[fut] = task
        except Exception as exc:  # noqa: BLE001 - the client is gone (scheduler lost): nothing more runs
            for task in tasks[len(futures):]:
                yield task, InfrastructureError(f"{type(exc).__name__}: {exc}")
        left = dict(futures)
        try:
            for fut in as_completed(futures):
                task = left.pop(fut)
                try:
                    yield task, fut.result()
                except KilledWorker as exc:
                    yield task, WorkerDied(f"the Dask workers running it died ({exc})")
                except Exception as exc:  # noqa: BLE001
                    if _infrastructure(exc):
                        yield task, InfrastructureError(f"{type(exc).__name__}: {exc}")
                    else:
                        yield task, RuntimeError(f"{type(exc).__name__}: {exc}")
        except Exception as exc:  # noqa: BLE001 - the client itself gave up: every task left is not run
            for task in left.values():
                yield task, InfrastructureError(f"{type(exc).__name__}: {exc}")

    def close(self) -> None:
        self.client.close()


# ------------------------------------------------------------------ run --

def _save(path: Path, data: dict) -> None:
    def write(tmp: Path) -> None:         # (a file object: np.savez would append .npz to a name)
        with open(tmp, "wb") as fh:
            np.savez(fh, **data)

    write_whole(path, write)              # a full disk leaves no half chunk to be read as one


_CHUNKS: dict[bytes, dict] = {}     # a chunk file's arrays by the digest of its bytes
_CHUNK_BYTES = [0]
CHUNK_CACHE_BYTES = 1 << 30          # at most this much kept (the oldest read goes first)


def chunk_digest(f: Path) -> tuple[bytes, bytes]:
    """A chunk file's bytes and their digest: what identifies a stored result (its path, inode
    and times do not: a file rewritten within the clock's tick can reuse all three)."""
    data = Path(f).read_bytes()
    return data, hashlib.sha1(data).digest()


def _read_chunk(f: Path) -> dict:
    """A chunk file's arrays (read-only), parsed once per process per content: a tuned bench
    aggregates every stored cell again after each of its rounds, and each round's preparation
    reads them again (8 parses of each file, 67 s of a resumed tuned bench's 161 s; reading the
    bytes and their digest is a small part of that)."""
    import io

    data, key = chunk_digest(f)
    d = _CHUNKS.pop(key, None)
    if d is None:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        for v in d.values():
            v.setflags(write=False)          # shared by every reader: nobody writes into it
        _CHUNK_BYTES[0] += sum(v.nbytes for v in d.values())
        while _CHUNKS and _CHUNK_BYTES[0] > CHUNK_CACHE_BYTES:
            old = _CHUNKS.pop(next(iter(_CHUNKS)))
            _CHUNK_BYTES[0] -= sum(v.nbytes for v in old.values())
    _CHUNKS[key] = d                         # (re)inserted last: the most recently read
    return d


def _load_done(folder: Path, valid=None) -> dict[int, dict]:
    """The stored members. A damaged chunk file (truncated, unreadable) and one whose content key
    ``valid(cid, content)`` rejects are removed, so that their members run again."""
    import zipfile

    done: dict[int, dict] = {}
    for f in sorted(folder.glob("*.npz")):
        try:
            d = _read_chunk(f)
            idx = [int(i) for i in d["index"]]
            ok = valid is None or valid(int(d["cid"]), str(d["content"]) if "content" in d else "", d)
        except (zipfile.BadZipFile, OSError, ValueError, KeyError, EOFError):
            ok = False
            idx = []
        if not ok:
            f.unlink(missing_ok=True)
            continue
        for j, i in enumerate(idx):
            done[i] = {k: (v[j] if k not in ("t", "cid", "content") else v) for k, v in d.items()}
    return done


def matches(spec: SweepSpec, out: Path) -> bool:
    """Whether ``out`` holds (some of) this very sweep's results."""
    old = _read_meta(Path(out) / "sweep.json")
    return old is not None and old.get("key") == spec.key()


def _read_meta(meta: Path) -> dict | None:
    """A folder's sweep.json, or None where there is none (or only a damaged one: its chunks still
    say by their content keys what they hold)."""
    try:
        old = json.loads(meta.read_text())
    except (OSError, ValueError):
        return None
    return old if isinstance(old, dict) else None


def _prepare(spec: SweepSpec, out: Path, fresh: bool, retry_failed: bool, first_of=None):
    """The folder of one sweep, checked and marked; returns (chunk folder, tasks still to run,
    members already done, content keys, chunk lengths)."""
    chunk_dir = out / "chunks"
    meta = out / "sweep.json"
    old = None if fresh else _read_meta(meta)
    if old is not None:
        if old.get("key") != spec.key():
            raise scn.ScenarioError(spec.scenario, None, f"{out} holds a different sweep (another scenario, grid, "
                                                         "runs or seed); use another --out or --fresh")
    if fresh and chunk_dir.is_dir():
        for f in chunk_dir.glob("*.npz"):
            f.unlink()
    chunk_dir.mkdir(parents=True, exist_ok=True)
    # written whole: a full disk leaves the old marker or none, never half of one
    write_text(meta, json.dumps({"key": spec.key(), "format": FORMAT, "scenario": spec.scenario,
                                 "grid": [[k, list(v)] for k, v in spec.grid], "runs": spec.runs,
                                 "seed": spec.seed, "chunk": spec.chunk}, indent=1))
    all_chunks = chunks(spec)
    chunk_len = {cid: len(idx) for cid, idx in all_chunks}
    keys = {cid: content_key(spec, idx, first_of) for cid, idx in all_chunks}

    def valid(cid: int, content: str, d: dict) -> bool:
        if keys.get(cid) != content:
            return False                  # made by another scenario text or FMU: run again
        return not (retry_failed and any(str(x) == "failed" for x in d["status"]))

    done = _load_done(chunk_dir, valid)
    tasks = [(spec, cid, idx) for cid, idx in all_chunks if not all(i in done for i in idx)]
    return chunk_dir, tasks, len(done), keys, chunk_len


def run_many(jobs: list[tuple[SweepSpec, Path]], executor, *, progress: bool = True, fresh: bool = False,
             retry_failed: bool = False, desc: str = "", on_tail=None, on_stored=None) -> int:
    """The chunks of several sweeps through one executor (so that all workers stay busy across
    them), each stored in its own folder as it finishes. ``on_stored(i)`` is called once the i-th
    job's last member is stored, while the workers run the others (a bench judges its cell there
    rather than after the last chunk). Returns the members resumed."""
    per: dict[int, tuple] = {}
    tasks: list[tuple] = []
    resumed = total = 0
    cost: dict[int, float] = {}
    firsts: dict[int, scn.Scenario] = {}

    def first_of(spec: SweepSpec) -> scn.Scenario:
        """Member 0's scenario, built once per sweep here (its content key, the chunks' order and the
        FMUs loaded before forking each needed it: a tuned bench's parent built each cell's 4 times)."""
        if id(spec) not in firsts:
            firsts[id(spec)] = member_scenarios(spec, (0,))[0]
        return firsts[id(spec)]

    with scn.shared_fmus():   # every chunk's content key and member looks the same few FMUs up: once each
        prepared = [(spec, _prepare(spec, Path(out), fresh, retry_failed, first_of)) for spec, out in jobs]
    waiting: dict[int, list] = {}       # a job with members to run -> [members not stored yet, its index]
    for j, (spec, (chunk_dir, t, r, keys, chunk_len)) in enumerate(prepared):
        per[id(spec)] = (chunk_dir, keys, chunk_len)
        if t:
            waiting[id(spec)] = [sum(len(task[2]) for task in t), j]
        tasks += t
        resumed += r
        total += spec.n_members
        if len(jobs) > 1 and t:
            base = first_of(spec)
            cost[id(spec)] = base.n_steps * (len(base.agents) + len(base.fmus))
    if cost:   # the longest chunks first: no worker is left waiting on one long last chunk
        tasks.sort(key=lambda task: -cost[id(task[0])] * len(task[2]))
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        bar = tqdm(total=total, initial=resumed, unit="member", desc=desc or f"sweep {Path(jobs[0][0].scenario).stem}",
                   mininterval=0.5 if sys.stderr.isatty() else 30.0)
    attempts: dict[tuple, int] = {}
    not_run: dict[tuple, str] = {}
    if isinstance(executor, LocalExecutor) and tasks:
        from . import fastpath, master, nash, plant  # noqa: F401 - loaded once here, inherited by every forked chunk

        fastpath.available()
        with scn.shared_fmus():
            fmus = {(f.path, f.kind): None for spec in {id(t[0]): t[0] for t in tasks}.values()
                    for f in first_of(spec).fmus}
        for path, kind in fmus:          # each FMU extracted and loaded once, here
            plant.library(path, kind)
        # (the step loop built for the structure is compiled by the first chunk that needs it,
        # under a lock; the others wait for it and then load it from the cache)
    workers = getattr(executor, "workers", 2)
    finished = 0

    def tail() -> None:                  # fewer chunks left than workers: a core is (about to be) idle
        if on_tail is not None and len(tasks) - finished <= workers:
            on_tail()

    if on_tail is not None and len(tasks) <= 2 * workers:
        on_tail()                        # a short sweep: its helpers import from the start
    tail()
    try:
        while tasks:
            retry: list[tuple] = []
            for task, value in executor.run(run_task, tasks):
                finished += 1
                tail()
                spec, cid, idx = task
                chunk_dir, keys, chunk_len = per[id(spec)]
                akey = (id(spec), cid, idx)
                if isinstance(value, InfrastructureError):
                    n = attempts.get(akey + ("infra",), 0) + 1
                    attempts[akey + ("infra",)] = n
                    if n <= 2:
                        retry.append(task)                       # the machinery failed, not the member
                    else:
                        not_run[akey] = str(value)
                    continue
                if isinstance(value, Exception):
                    n = attempts.get(akey, 0) + 1
                    attempts[akey] = n
                    if isinstance(value, WorkerDied) and n == 1:
                        retry.append(task)                       # run the chunk again, once
                    elif isinstance(value, (WorkerDied, MemberHung)) and len(idx) > 1:
                        retry.extend((spec, cid, (i,)) for i in idx)   # then member by member
                    else:
                        why = died_message(spec, idx, value) if isinstance(value, WorkerDied) else str(value)
                        value = _failed_result(spec, cid, idx, why)
                if not isinstance(value, Exception):
                    whole = len(idx) == chunk_len[cid]
                    name = f"c{cid:05d}" + ("" if whole else f"_m{idx[0]:05d}")
                    _save(chunk_dir / f"{name}.npz", {**value, "content": np.array(keys[cid])})
                    if bar is not None:
                        bar.update(len(idx))
                    left = waiting[id(spec)]
                    left[0] -= len(idx)
                    if left[0] == 0 and on_stored is not None:
                        on_stored(left[1])
            tasks, finished = retry, 0
    finally:
        if bar is not None:
            bar.close()
        if on_tail is not None:
            on_tail()
    if not_run:
        members = sum(len(k[2]) for k in not_run)
        first = next(iter(not_run.values()))
        where = ", ".join(sorted({str(per[k[0]][0]) for k in not_run}))
        raise SweepIncomplete(f"{members} members not run (the executor failed: {first}); the results so far are "
                              f"kept in {where}: run the same command again to resume")
    return resumed


def run(spec: SweepSpec, out: Path, executor, *, progress: bool = True, fresh: bool = False,
        retry_failed: bool = False) -> "SweepResult":
    out = Path(out)
    t_start = _time.monotonic()
    from .sweep_outputs import Renderer

    # the drawing helpers import matplotlib and rerun in processes of their own, started when a
    # core falls idle at the sweep's tail (at once for a small sweep)
    renderer = Renderer(start=False)
    try:
        resumed = run_many([(spec, out)], executor, progress=progress, fresh=fresh, retry_failed=retry_failed,
                           on_tail=renderer.start)
        result = aggregate(spec, out, renderer)
    finally:
        renderer.close()
    result.wall = _time.monotonic() - t_start
    result.resumed = resumed
    return result


def _failed_result(spec: SweepSpec, cid: int, idx: tuple[int, ...], message: str) -> dict:
    base = scn.load(spec.scenario, list(spec.sets))
    n = len(base.agents)
    from .master import Samples

    s = Samples(base, 1, spec.sample_every, spec.window)
    K = len(idx)
    return {"cid": cid, "index": np.array(idx), "seed": np.array([member_seed(spec.seed, i) for i in idx]),
            "status": np.array(["failed"] * K), "message": np.array([message] * K),
            "final": np.full((K, n), np.nan), "samples": np.full((K, s.count, n), np.nan),
            "avg_samples": np.full((K, s.count, n), np.nan), "t": s.t}


# ------------------------------------------------------------ aggregate --

@dataclasses.dataclass
class PointSummary:
    label: str
    point: dict
    members: int
    failed: int
    verdicts: dict              # verdict -> members
    mean: float
    std: float
    counts: np.ndarray
    edges: np.ndarray
    samples: np.ndarray          # (members ok, samples) of the quantity


@dataclasses.dataclass
class SweepResult:
    spec: SweepSpec
    out: Path
    points: list[PointSummary]
    wall: float = 0.0
    resumed: int = 0

    def rows(self) -> list[list[str]]:
        """The table's rows (header first) as a CSV holds them: the grid's fields a column each,
        numbers in their round-trip form (the summary recording keeps them: ``export`` writes them)."""
        from .summary import CANNOT_JUDGE, CONVERGED, NO_NE, NOT_CONVERGED

        q, keys = self.spec.quantity, [k for k, _ in self.spec.grid]
        judged = [CONVERGED, NOT_CONVERGED, NO_NE, CANNOT_JUDGE]
        out = [["grid point", *keys, "members", "failed", *judged, f"mean {q}", f"std {q}", "bins"]]
        for p in self.points:
            out.append([p.label, *[str(p.point[k]) for k in keys], str(p.members), str(p.failed),
                        *[str(p.verdicts.get(j, 0)) for j in judged], _num(p.mean), _num(p.std), str(len(p.counts))])
        return out

    def histogram_rows(self) -> list[list[str]]:
        """histograms.csv's rows: a bin each (grid point, its fields, bin_lo, bin_hi, count)."""
        keys = [k for k, _ in self.spec.grid]
        out = [["grid_point", *keys, "bin_lo", "bin_hi", "count"]]
        for g, p in enumerate(self.points):
            for c, lo, hi in zip(p.counts, p.edges[:-1], p.edges[1:]):
                out.append([str(g), *[str(p.point[k]) for k in keys], repr(float(lo)), repr(float(hi)), str(int(c))])
        return out

    def table(self) -> str:
        q = self.spec.quantity
        from .summary import CANNOT_JUDGE, CONVERGED, NO_NE, NOT_CONVERGED

        judged = [CONVERGED, NOT_CONVERGED, NO_NE] + ([CANNOT_JUDGE] if any(CANNOT_JUDGE in p.verdicts
                                                                            for p in self.points) else [])
        rows = [("grid point", "members", "failed", *judged, f"mean {q}", f"std {q}", "bins")]
        for p in self.points:
            v = p.verdicts
            rows.append((p.label, str(p.members), str(p.failed), *[str(v.get(j, 0)) for j in judged],
                         f"{p.mean:.6g}", f"{p.std:.4g}", str(len(p.counts))))
        from .summary import format_table

        return format_table(rows)


def histogram(x: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Counts in bins of ``width`` aligned on multiples of it (a whole multiple of it where the
    samples' range would take more than MAX_BINS bins)."""
    x = x[np.isfinite(x)]
    if not x.size:
        return np.zeros(0, np.int64), np.zeros(1)
    span = (float(x.max()) - float(x.min())) / width
    if span >= MAX_BINS:
        width = width * math.ceil((span + 1) / (MAX_BINS - 1))
    lo, hi = math.floor(x.min() / width), math.floor(x.max() / width) + 1
    edges = np.arange(lo, hi + 1) * width
    counts, edges = np.histogram(x, edges)
    return counts, edges


def _num(x) -> str:
    """A number for a CSV cell: round-trip exact, empty where there is none (NaN)."""
    x = float(x)
    return "" if x != x else repr(x)


def aggregate(spec: SweepSpec, out: Path, renderer=None) -> SweepResult:
    done = _load_done(out / "chunks")
    missing = [i for i in range(spec.n_members) if i not in done]
    if missing:
        raise RuntimeError(f"sweep incomplete: {len(missing)} members have no result (first: {missing[0]})")
    base = scn.load(spec.scenario, list(spec.sets))
    names = base.agent_names
    qj = names.index(spec.quantity)
    keys = [k for k, _ in spec.grid]
    points = spec.points
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["index", *keys, "seed", "status", "verdict", "time_to_ne", "censored",
                *[f"{c}_{a}" for a in names for c in ("final", "mean", "std", "ripple", "bias", "regret")], "message"])
    summaries = []
    from .summary import time_to_ne, verdict

    for g, point in enumerate(points):
        idx = range(g * spec.runs, (g + 1) * spec.runs)
        qs, failed, verdicts = [], 0, {}
        judged = member_scenarios(spec, (g * spec.runs,))[0]
        for i in idx:
            d = done[i]
            ok = str(d["status"]) == "ok"
            failed += not ok
            s = d["samples"]                       # (samples, agents)
            mm = member_metrics(d) if ok else None
            v, _ = verdict(judged, str(d["status"]), mm)
            verdicts[v] = verdicts.get(v, 0) + 1
            t_ne = time_to_ne(judged, mm) if mm is not None else None
            nan = np.full(len(names), np.nan)
            mean, std, rip, bias = ((mm[k] for k in ("mean", "spread", "ripple_rms", "bias")) if mm is not None
                                    else (nan, nan, nan, nan))
            regret = mm.get("regret", nan) if mm is not None else nan
            cells = []
            for j in range(len(names)):
                cells += [_num(d["final"][j]), _num(mean[j]), _num(std[j]), _num(rip[j]), _num(bias[j]),
                          _num(regret[j])]
            w.writerow([i, *[point[k] for k in keys], int(d["seed"]), str(d["status"]), v,
                        "" if t_ne is None else repr(float(t_ne)), int(t_ne is None), *cells, str(d["message"])])
            if ok:
                qs.append(s[:, qj])
        q = np.array(qs) if qs else np.zeros((0, 0))
        counts, edges = histogram(q.ravel(), spec.bin_width)
        if len(edges) > 1 and edges[1] - edges[0] > spec.bin_width * (1 + 1e-9):
            import sys

            print(f"nesc-cosim: note: [sweep] bin_width = {spec.bin_width:g} would make more than {MAX_BINS} bins of "
                  f"{point_label(point)}; its histogram has bins {edges[1] - edges[0]:.3g} wide", file=sys.stderr)
        summaries.append(PointSummary(point_label(point), point, spec.runs, failed, verdicts,
                                      float(q.mean()) if q.size else math.nan,
                                      float(q.std()) if q.size else math.nan, counts, edges, q))
    (out / "members.csv").write_text(buf.getvalue())
    hist = {}
    result = SweepResult(spec, out, summaries)
    with open(out / "histograms.csv", "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(result.histogram_rows())
    for g, p in enumerate(summaries):
        hist[f"counts_{g}"], hist[f"edges_{g}"] = p.counts, p.edges
    np.savez(out / "histograms.npz", **hist)
    from . import provenance

    provenance.write(out, Path(spec.scenario), [f.path for f in base.fmus])
    if renderer is not None:
        renderer.finish(result, out / "histograms.png", out / "summary.rrd")
    else:
        from .sweep_outputs import figure, record

        figure(result, out / "histograms.png")
        record(result, out / "summary.rrd")
    return result


class _CallableModule(types.ModuleType):
    """``nesc_cosim.sweep(...)`` runs a sweep and returns its members table (api.sweep), while
    ``nesc_cosim.sweep.spec_from`` and the rest stay this module's."""

    def __call__(self, *args, **kwargs):
        from .api import sweep

        return sweep(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
