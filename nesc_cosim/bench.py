"""``nesc-cosim bench SPEC.toml``: a benchmark matrix of payoff-based NE seeking, problems x
algorithms x a tuning grid x seeds, with a verdict per member.

Every cell (problem, algorithm, gain) becomes a scenario file under ``<out>/scenarios/`` and a
sweep over seeds under ``<out>/cells/``; all cells' chunks run through one executor (local
processes or a Dask scheduler), are stored as they finish and are keyed on what produced them
(the sweeps' machinery), so an interrupted bench resumes and gives the same table, byte for
byte. Every number comes from the members' full-rate metrics (nesc_cosim/metrics.py: every
communication step, not samples), judged as ``run`` judges (``summary.verdict``):

- verdict: the dither-period average of u within the tolerance of the NE (set) over the whole
  analysis window (per coordinate, over max(|u*_i|, 1));
- time to the NE: the first time after which it stays within (censored, "not reached": still
  outside at the end); a member that converged has one by construction;
- final distance: that distance at the stop time; ripple: half the peak-to-peak of u about its
  period average, bias: the window mean of the period average minus u* (both relative, the
  largest agent's); integrated distance: over the run (distance x seconds); NE gap: the natural
  map's residual at the window mean, from the problem's pseudogradient formula.

Outputs in ``<out>``: ``bench.csv`` (a row per cell), ``bench.md`` (the same as a markdown
table), ``members.csv`` (a row per member), ``bench.png`` (heatmaps of the median time to the NE per
problem x algorithm, one per gain), ``summary.rrd`` and ``provenance.json`` (the spec, the code's
commit and digest, each FMU's hash, the machine); a tuned bench (``tune``) adds ``tuned.csv`` and
``tuned.md`` (each algorithm at its best gain per problem), a step study (``steps``) ``steps.csv``
and ``steps.md`` (each cell over h, and whether it settles as h -> 0).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from . import problems as pb
from . import scenario as scn
from . import sweep
from .files import write_text, write_whole
from .metrics import exponential_rate
from .sweep_outputs import csv_text
from .views import PALETTE

TUNABLE = ("stop_time", "gamma", "epsilon", "a", "kappa", "sigma")   # what every problem's template takes


@dataclasses.dataclass(frozen=True)
class Cell:
    problem: str
    params: tuple               # ((key, value), ...) of the problem's template
    algorithm: str
    gain: float
    file: Path
    step: float = 0.0           # the communication step h of a step study (0: the template's)
    noise: float | None = None  # a noise study: the multiplier of the template's measurement noise sigma
    own: float = 1.0            # the multiplier of the algorithm's own parameter (problems.OWN; a tuned bench)
    delay: float | None = None  # a delay study: the players' measurement delay, s

    @property
    def point(self) -> tuple:
        """(gain, own): where the cell sits on its algorithm's tuning grid."""
        return (self.gain, self.own)

    @property
    def label(self) -> str:
        return f"{self.problem} / {self.algorithm}" + (f" / gain {self.gain:g}" if self.gain != 1.0 else "") \
            + (f" / {pb.OWN[self.algorithm]} x{self.own:g}" if self.own != 1.0 else "") \
            + (f" / h {self.step:g}" if self.step else "") + (f" / noise x{self.noise:g}" if self.noise is not None
                                                             else "") \
            + (f" / delay {self.delay:g} s" if self.delay is not None else "")


@dataclasses.dataclass(frozen=True)
class BenchSpec:
    file: Path
    out: Path
    seeds: int
    seed: int
    chunk: int
    tolerance: float
    problems: tuple             # ((name, params dict as tuple), ...)
    algorithms: tuple
    gains: tuple
    draw: tuple = ()            # what each seed draws besides its noise ([sweep.draw] of every cell)
    tune: tuple = ()            # (gains grid, widen, (ripple, bias) budget, horizon, own grid): see _read_tune
    steps: tuple = ()           # a step study: every cell at each communication step h (finest last)
    noise: tuple = ()           # a noise study: every cell at each multiple of its template's sigma (increasing)
    delays: tuple = ()          # a delay study: every cell at each measurement delay of its players, s (increasing)
    step: float = 0.0           # every cell's communication step h, s (0: each template's), its noise's
                                # intensity kept: sigma x sqrt(h_template / h) per sample


MAX_SEEDS = 10_000   # members per cell


def load(path: str | Path, out: str | Path | None = None, seeds: int | None = None,
         seed: int | None = None) -> BenchSpec:
    """Read and check a bench spec (errors name the file and the field). ``seeds`` and ``seed``
    (the command line's) override [bench] seeds and seed; another seed is another draw of every
    cell's seeds, a replicate of the whole table, and its results go to bench/<spec name>-seed<N>
    unless ``out`` or [bench] out says where."""
    path = Path(path)
    if not path.is_file():
        raise scn.ScenarioError(path, None, "no such bench spec")
    raw = scn.parse_toml(path)
    top = scn._Table(path, "", raw)
    b = top.table("bench", {})
    n_seeds = b.integer("seeds", 3, minimum=1)
    if seeds is not None:                # the command line's --seeds
        n_seeds = seeds
    if not 1 <= n_seeds <= MAX_SEEDS:
        raise b.err("seeds", f"is {n_seeds}; a cell runs 1 to {MAX_SEEDS} seeds")
    spec_seed = b.integer("seed", 0, minimum=0)
    if seed is not None and seed < 0:
        raise b.err("seed", f"is {seed} (--seed); a seed is a whole number >= 0")
    seed = spec_seed if seed is None else seed
    chunk = b.integer("chunk", 10, minimum=1)
    tol = b.number("tolerance", 0.01, positive=True)
    algos = b.raw("algorithms", list(pb.ALGORITHMS))
    old = next((a for a in algos if a in pb.RENAMED), None) if isinstance(algos, list) else None
    if old is not None:
        raise b.err("algorithms", f"'{old}' is now {pb.RENAMED[old]}")
    if not isinstance(algos, list) or not algos or not all(a in pb.ALGORITHMS for a in algos):
        raise b.err("algorithms", f"must be a list of: {', '.join(pb.ALGORITHMS)}")
    gains = b.raw("gains", [1.0])
    if not isinstance(gains, list) or not gains or not all(isinstance(g, (int, float)) and g > 0 for g in gains):
        raise b.err("gains", "must be a list of positive numbers (multipliers of the algorithms' gamma)")
    rel_out = b.string("out", "") or None
    draw = sweep._read_draw(b.table("draw", {}))
    tune = _read_tune(b, gains_given=b.has("gains")) if b.has("tune") else ()
    steps = b.raw("steps", [])
    if not isinstance(steps, list) or (steps and (len(steps) < 3 or len(set(steps)) != len(steps) or not all(
            isinstance(h, (int, float)) and not isinstance(h, bool) and 0 < h <= 1.0 for h in steps))):
        raise b.err("steps", "must be a list of at least 3 distinct communication steps in (0, 1] s")
    if steps and (tune or len(gains) > 1):
        raise b.err("steps", "a step study runs one gain: leave tune and several gains out")
    step = b.number("step", 0.0, positive=True) if b.has("step") else 0.0
    if step > 1.0:
        raise b.err("step", f"is {step:g} s; a communication step is in (0, 1] s")
    if step and steps:
        raise b.err("step", "a step study gives each cell its steps: leave step out (or steps)")
    noise = b.raw("noise", [])
    if not isinstance(noise, list) or (noise and (len(noise) < 2 or len(set(noise)) != len(noise) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and 0 <= x <= 1e6 for x in noise))):
        raise b.err("noise", "must be a list of at least 2 distinct multipliers (>= 0) of each problem's "
                             "measurement noise sigma")
    if noise and (tune or len(gains) > 1 or steps):
        raise b.err("noise", "a noise study runs one gain at one step: leave tune, steps and several gains out")
    delays = b.raw("delay", [])
    if not isinstance(delays, list) or (delays and (len(delays) < 2 or len(set(delays)) != len(delays) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and 0 <= x <= 1e4 for x in delays))):
        raise b.err("delay", "must be a list of at least 2 distinct measurement delays (>= 0 s; each a whole number "
                             "of the cells' communication steps)")
    if delays and (tune or len(gains) > 1 or steps or noise):
        raise b.err("delay", "a delay study runs one gain at one step and noise level: leave tune, steps, noise and "
                             "several gains out")
    b.done()
    pt = top.table("problems", {})
    probs = []
    for name in list(pt.data):
        t = scn._Table(path, f"problems.{name}", pt.raw(name))
        kind = t.string("problem", name)
        if kind not in pb.PROBLEMS:
            raise t.err("problem", f"unknown problem '{kind}' (known: {', '.join(pb.PROBLEMS)})")
        params = {}
        for k in list(t.data):
            if k == "problem":
                continue
            v = t.raw(k)
            known = [*pb.PROBLEMS[kind].defaults, *TUNABLE]
            if k not in known:
                raise t.err(k, f"not a parameter of '{kind}' (it has: {', '.join(known)})")
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                raise t.err(k, f"must be a number, got {v!r}")
            if k == "N" and not (isinstance(v, int) and 1 <= v <= scn.MAX_BUILD_PARAMETER):
                raise t.err(k, f"is {v!r}: the number of agents is a whole number from 1 to "
                               f"{scn.MAX_BUILD_PARAMETER} (it is checked before any scenario is written)")
            params[k] = v
        probs.append((name, kind, tuple(sorted(params.items()))))
    top.done()
    if not probs:
        raise scn.ScenarioError(path, "problems", "names no problem")
    out_dir = Path(out) if out else (path.parent / rel_out if rel_out else Path("bench") / (
        path.stem + (f"-seed{seed}" if seed != spec_seed else "")))
    return BenchSpec(file=path, out=out_dir, seeds=n_seeds, seed=seed, chunk=chunk, tolerance=tol,
                     problems=tuple(probs), algorithms=tuple(algos), gains=tuple(float(g) for g in gains),
                     draw=draw, tune=tune, steps=tuple(sorted((float(h) for h in steps), reverse=True)),
                     noise=tuple(sorted(float(x) for x in noise)), delays=tuple(sorted(float(x) for x in delays)),
                     step=float(step))


def _read_tune(b, gains_given: bool) -> tuple:
    """[bench] tune = { gains = [...], widen = 2, ripple = 0.05, bias = 0.01, horizon = 3,
    own = [0.5, 1, 2] }: every algorithm's gain searched per problem on the same grid, widened by
    factors of 2 (at most ``widen`` times per side) while the best is at an edge; ``ripple`` and
    ``bias`` (relative medians, optional) are the common budget a cell must keep to count (the
    dither amplitude is the template's, the same for all); ``own`` (optional, multipliers with 1
    among them): then each algorithm's own parameter (problems.OWN: epsilon, a washout corner,
    tikhonov's weight) searched at its best gain on that grid, widened the same way (a coordinate
    search: gain first, then its own parameter); ``horizon`` (optional): each problem is run once
    more, every algorithm at its best point, over ``horizon`` times the slowest best median time
    to the NE."""
    if gains_given:
        raise b.err("gains", "is the tuning grid's job when tune is given: put it in tune.gains")
    t = b.table("tune")
    gains = t.raw("gains", [0.25, 0.5, 1.0, 2.0, 4.0])
    if not isinstance(gains, list) or len(gains) < 3 or not all(
            isinstance(g, (int, float)) and not isinstance(g, bool) and g > 0 for g in gains) \
            or len(set(gains)) != len(gains):
        raise t.err("gains", "must be a list of at least 3 distinct positive numbers (multipliers of gamma)")
    widen = t.integer("widen", 2, minimum=0)
    ripple = t.number("ripple", 0.0, nonneg=True)
    bias = t.number("bias", 0.0, nonneg=True)
    horizon = t.number("horizon", 0.0, nonneg=True)
    if horizon and horizon < 1.0:
        raise t.err("horizon", f"is a multiple of the slowest tuned time to the NE: at least 1, got {horizon:g}")
    own = t.raw("own", [])
    if not isinstance(own, list) or (own and (len(own) < 3 or len(set(own)) != len(own) or 1 not in own or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0 for x in own))):
        raise t.err("own", "must be a list of at least 3 distinct positive multipliers of each algorithm's own "
                           "parameter, 1 among them (the gain search's point)")
    t.done()
    return (tuple(sorted(float(g) for g in gains)), widen, (ripple, bias), horizon, tuple(sorted(float(x) for x in own)))


def cells(spec: BenchSpec, grids: dict | None = None) -> list[Cell]:
    """The cells, each written as a scenario file (rewritten only when its text changes); with
    ``grids``, (problem, algorithm) -> its own points (gain, own) (a tuning round)."""
    folder = spec.out / "scenarios"
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    named = grids is not None or len(spec.gains) > 1
    for name, kind, params in spec.problems:
        for algo in spec.algorithms:
            points = grids[(name, algo)] if grids is not None else [(g, 1.0) for g in spec.gains]
            for (gain, own), h, x, dl in ((pt, h, x, dl) for pt in points for h in (spec.steps or (0.0,))
                                          for x in (spec.noise or (None,)) for dl in (spec.delays or (None,))):
                raw = pb.scenario_dict(kind, algo, dict(params), gain, spec.tolerance, own, dl or 0.0)
                at = h or spec.step
                if at and at != raw["run"]["step"]:
                    # the noise is one sample per step: sigma^2 h, its intensity (what a controller
                    # integrating it sees), is kept, so that a step changes the numerics, not the problem
                    # (per-sample sigma at h = 0.02 doubled the lag-market's times; noise-free, h = 0.02
                    # is within 2 % of h = 0.0025 there)
                    if "noise" in raw:
                        raw["noise"]["sigma"] = raw["noise"]["sigma"] * math.sqrt(raw["run"]["step"] / at)
                    raw["run"]["step"] = at
                if x is not None and "noise" in raw:      # the template's sigma, scaled (x 0: no noise)
                    if x == 0:
                        del raw["noise"]
                    else:
                        raw["noise"]["sigma"] = raw["noise"]["sigma"] * x
                raw["title"] = f"bench cell: {name}, " + raw["title"]
                if spec.draw:          # what each seed draws: the cell's sweep reads it from here
                    raw["sweep"] = {"draw": dict(spec.draw)}
                text = ("# written by nesc-cosim bench from " + spec.file.name + "; run it with nesc-cosim run\n"
                        + scn._dump_toml(raw))
                f = folder / (f"{name}__{algo}" + (f"__g{gain:g}" if named else "") + (f"__o{own:g}" if own != 1.0 else "")
                              + (f"__h{h:g}" if h else "") + (f"__n{x:g}" if x is not None else "")
                              + (f"__d{dl:g}" if dl is not None else "") + ".toml")
                if not f.is_file() or f.read_text() != text:
                    f.write_text(text)
                out.append(Cell(name, params, algo, gain, f, h, x, own, dl))
    return out


_LOADED: dict = {}


def _load_cell(path: Path):
    """A cell's scenario, parsed once per content of its file (a tuned bench reads each cell's file
    in every round and in every aggregate: 56 s of a resumed tuned bench's 284 s)."""
    st = Path(path).stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _LOADED:
        _LOADED[key] = scn.load(path)
    return _LOADED[key]


def _sweep_of(spec: BenchSpec, cell: Cell) -> sweep.SweepSpec:
    st = Path(cell.file).stat()
    key = ("sweep", str(cell.file), st.st_mtime_ns, st.st_size, spec.seeds, spec.seed, spec.chunk)
    if key not in _LOADED:
        _LOADED[key] = _make_sweep(spec, cell)
    return _LOADED[key]


def _make_sweep(spec: BenchSpec, cell: Cell) -> sweep.SweepSpec:
    sc = _load_cell(cell.file)
    length = sc.stop_time - sc.start_time
    sw = sweep.spec_from(cell.file, runs=spec.seeds, seed=spec.seed, chunk=spec.chunk, window=length)
    # every figure of a cell is its members' full-rate metrics; the samples (the histograms' input
    # in a sweep) are the cell's dense error curve here: CURVE_POINTS period averages over the run
    every = max(1, sc.n_steps // CURVE_POINTS)
    return dataclasses.replace(sw, sample_every=every * sc.step)


CURVE_POINTS = 256       # points of each cell's dense error curve (curves.csv)


def run(spec: BenchSpec, executor, *, progress: bool = True, fresh: bool = False) -> "BenchResult":
    from .sweep_outputs import Renderer

    if spec.tune:
        return _run_tuned(spec, executor, progress=progress, fresh=fresh)
    # the heatmaps and the summary recording are drawn by helpers that import while the cells run
    renderer = Renderer({"nesc_cosim.bench:figure": "matplotlib", "nesc_cosim.bench:record": "rerun"}, start=False)
    try:
        with scn.shared_fmus():      # the cells name the same few FMUs: each looked up once
            cs = cells(spec)
            jobs = [(_sweep_of(spec, c), spec.out / "cells" / c.file.stem) for c in cs]
            resumed = sweep.run_many(jobs, executor, progress=progress, fresh=fresh,
                                     desc=f"bench {spec.file.stem}", on_tail=renderer.start,
                                     on_stored=_judging(spec, cs, jobs))
            result = aggregate(spec, cs, jobs, renderer)
    finally:
        renderer.close()
    result.resumed = resumed
    return result


def _run_tuned(spec: BenchSpec, executor, *, progress: bool, fresh: bool) -> "BenchResult":
    """Rounds of cells: every (problem, algorithm) on the tuning grid; where its best gain is at
    the grid's edge, the grid grows by a factor of 2 on that side (at most ``widen`` times), and
    the new cells run; then (tune.own) each algorithm's own parameter on its grid at the best
    gain, widened the same way. Cells already run are resumed, never run twice."""
    from .sweep_outputs import Renderer

    base, widen, budget, horizon, own_grid = spec.tune
    gains = {(name, algo): list(base) for name, _, _ in spec.problems for algo in spec.algorithms}
    owns: dict = {}         # (problem, algorithm) -> (its best gain, its own grid) once the gain search settled
    grown = {k: [0, 0] for k in gains}
    renderer = Renderer({"nesc_cosim.bench:figure": "matplotlib", "nesc_cosim.bench:record": "rerun"}, start=False)
    resumed, ran = 0, set()

    def points(key):
        pts = [(g, 1.0) for g in gains[key]]
        if key in owns:
            g0, ms = owns[key]
            pts += [(g0, m) for m in ms if m != 1.0]
        return pts

    def widened(grid: list, best: float, key) -> bool:
        if best == grid[0] and grown[key][0] < widen:
            grid.insert(0, best / 2.0)
            grown[key][0] += 1
            return True
        if best == grid[-1] and grown[key][1] < widen:
            grid.append(best * 2.0)
            grown[key][1] += 1
            return True
        return False

    try:
        with scn.shared_fmus():
            while True:
                grids = {k: points(k) for k in gains}
                cs = cells(spec, grids)
                jobs = [(_sweep_of(spec, c), spec.out / "cells" / c.file.stem) for c in cs]
                pending = [(c, j) for c, j in zip(cs, jobs) if c.file not in ran]
                new_cells, new = [c for c, _ in pending], [j for _, j in pending]
                # (fresh: every round's new cells start over too, the widened and the own ones; cells
                # already run by this call are not in new)
                got = sweep.run_many(new, executor, progress=progress, fresh=fresh,
                                     desc=f"bench {spec.file.stem} (" + ("own parameters" if owns else "tuning") + ")",
                                     on_tail=renderer.start, on_stored=_judging(spec, new_cells, new))
                resumed += got
                ran |= {c.file for c in cs}
                res = aggregate(spec, cs, jobs, write=False)
                grew = False
                for key in gains:
                    if key in owns:          # its own parameter, at its best gain
                        best = best_cell(res, key, budget, gain=owns[key][0])
                        grew |= best is not None and widened(owns[key][1], best.cell.own, key)
                    elif not owns:
                        best = best_cell(res, key, budget)
                        grew |= best is not None and widened(gains[key], best.cell.gain, key)
                if not grew and own_grid and not owns:      # the gain search has settled: the own round
                    for key in gains:
                        best = best_cell(res, key, budget)
                        if key[1] in pb.OWN and best is not None:
                            owns[key] = (best.cell.gain, list(own_grid))
                            grown[key] = [0, 0]
                            grew = True
                if not grew:
                    break
            res = aggregate(spec, cs, jobs, renderer=None, write=True, draw=False)
            res.tuned = tuned_rows(res, gains, owns, budget)
            best = BenchResult(spec, [r.best for r in res.tuned if r.best is not None], tuned=res.tuned)
            write_text(spec.out / "tuned.csv", csv_text(best.tuned_table_rows()))
            write_text(spec.out / "tuned.md", best.tuned_markdown())
            ranked = ranking_rows(res.tuned)
            write_text(spec.out / "ranking.csv", csv_text(ranked))
            write_text(spec.out / "ranking.md", _markdown(ranked))
            if horizon:
                rows, got = _rehorizon(spec, res.tuned, horizon, executor, progress, fresh)
                resumed += got
                res.horizon_rows = rows
                write_text(spec.out / "horizon.csv", csv_text(rows))
                write_text(spec.out / "horizon.md", _markdown(rows))
            renderer.finish(best, spec.out / "bench.png", spec.out / "summary.rrd")
    finally:
        renderer.close()
    res.resumed = resumed
    return res


def _judging(spec: BenchSpec, cs: list[Cell], jobs: list):
    """run_many's on_stored: the cell whose last member was just stored is judged now, while the
    workers run the others (the aggregate after the last chunk then finds it in _cell_members'
    memo). The matrix's parent judged 100 cells after the run, 1.2 s of a 2-worker run's 19 s
    during which both cores had nothing else to do. A failure here is left to the aggregate, which
    judges the cell again and reports it."""
    def judge(i: int) -> None:
        try:
            _cell_members(spec, cs[i], jobs[i][0], Path(jobs[i][1]))
        except Exception:  # noqa: BLE001 - only a head start: aggregate() computes it again and says why
            pass
    return judge


def _markdown(rows: list[list[str]]) -> str:
    """A table (header row first) in markdown, "—" where a cell is empty."""
    head = "| " + " | ".join(rows[0]) + " |\n|" + "---|" * len(rows[0]) + "\n"
    return head + "".join("| " + " | ".join(c or "—" for c in r) + " |\n" for r in rows[1:])


def best_cell(res: "BenchResult", key: tuple, budget: tuple = (0.0, 0.0), gain: float | None = None) \
        -> "CellResult | None":
    """The cell of (problem, algorithm) (at ``gain``, if given) with the shortest median time to
    the NE among those where at least half the seeds converged and the median ripple and bias
    stay within the budget (0: none); ties go to the lower gain, then to the own parameter
    nearest the template's."""
    ok = [r for r in res.cells if (r.cell.problem, r.cell.algorithm) == key and (gain is None or r.cell.gain == gain)
          and not _why_not(r, budget)]
    return min(ok, key=lambda r: (r.median(r.t_ne), r.cell.gain, abs(math.log(r.cell.own)))) if ok else None


def _why_not(r: "CellResult", budget: tuple) -> str:
    """Why a cell does not count in the tuning ("" when it does): a member failed (a diverging
    controller), most seeds did not converge, or the median ripple or bias of the members that
    ran is over the budget."""
    ripple, bias = budget
    for what in ("failed", DIVERGED):
        if r.verdicts.get(what, 0):
            return f"{r.verdicts[what]} of {r.members} {what}"
    if 2 * r.verdicts.get("converged", 0) < r.members or not math.isfinite(r.median(r.t_ne)):
        return "most seeds not converged"
    with np.errstate(all="ignore"):
        if (ripple and np.nanmedian(r.ripple) > ripple) or (bias and np.nanmedian(r.bias) > bias):
            return "over the budget"
    return ""


HORIZON_ROUND = 50.0       # s: a re-chosen horizon is rounded up to a multiple of this


def _rehorizon(spec: BenchSpec, tuned: list, factor: float, executor, progress: bool, fresh: bool):
    """Every (problem, algorithm) with a best gain run once more at that gain over the problem's
    horizon re-chosen from the tuning: ``factor`` times the slowest best median time to the NE
    (rounded up to HORIZON_ROUND s; the analysis window scales with it, as the templates take it).
    Returns the table rows (with the censored seeds: still outside at the new horizon) and the
    members resumed."""
    slowest: dict[str, float] = {}
    for t in tuned:
        if t.best is not None and math.isfinite(t.best.median(t.best.t_ne)):
            slowest[t.problem] = max(slowest.get(t.problem, 0.0), t.best.median(t.best.t_ne))
    horizons = {p: HORIZON_ROUND * math.ceil(factor * s / HORIZON_ROUND) for p, s in slowest.items()}
    problems, grids, names = [], {}, {}
    for name, kind, params in spec.problems:
        if name not in horizons:
            continue
        new = f"{name}@{horizons[name]:g}s"
        names[new] = name
        problems.append((new, kind, tuple(p for p in params if p[0] != "stop_time")
                         + (("stop_time", horizons[name]),)))
        for t in tuned:
            if t.problem == name and t.best is not None:
                grids[(new, t.algorithm)] = [t.best.cell.point]
    owned = _owned(spec)
    head = ["problem", "horizon s", "algorithm", "gain"] + (["own x"] if owned else []) + [
        "converged", "members", "time to NE q1 s", "time to NE median s", "time to NE q3 s", *MEDIAN_HEAD,
        "censored", "final distance median"]
    if not problems:
        return [head], 0
    hs = dataclasses.replace(spec, problems=tuple(problems), algorithms=tuple(dict.fromkeys(a for _, a in grids)))
    cs = cells(hs, {(p, a): grids.get((p, a), []) for p, _, _ in hs.problems for a in hs.algorithms})
    jobs = [(_sweep_of(hs, c), spec.out / "cells" / c.file.stem) for c in cs]
    got = sweep.run_many(jobs, executor, progress=progress, fresh=fresh, desc=f"bench {spec.file.stem} (horizons)",
                         on_stored=_judging(hs, cs, jobs))
    res = aggregate(hs, cs, jobs, write=False)
    rows = [head]
    for r in res.cells:
        q1, med, q3 = r.quartiles(r.t_ne)
        lo, hi, _ = median_interval(r.t_ne)
        p = names[r.cell.problem]
        rows.append([p, f"{horizons[p]:g}", r.cell.algorithm, f"{r.cell.gain:g}"]
                    + ([f"{r.cell.own:g}"] if owned else []) + [str(r.verdicts.get("converged", 0)),
                     str(r.members), _fmt_t(q1), _fmt_t(med), _fmt_t(q3), _fmt_end(lo), _fmt_end(hi),
                     str(sum(1 for t in r.t_ne if t == math.inf)),
                     _fmt(r.median(r.final_error))])
    return rows, got


@dataclasses.dataclass
class Tuned:
    problem: str
    algorithm: str
    gains: tuple                # the grid searched (after widening)
    best: "CellResult | None"
    edge: str                   # "", "low" or "high": the best is at the grid's edge after widening
    lower: float                # median time at the next lower / higher gain over the best's (inf: not reached)
    higher: float
    lower_ok: bool = True       # that neighbour counts: most seeds converged and the budget kept
    higher_ok: bool = True      # (a faster one that does not count is said so)
    lower_why: str = ""
    higher_why: str = ""
    owns: tuple = ()            # its own parameter's grid (multipliers), searched at its best gain; () none
    own_edge: str = ""          # as edge, on that grid
    own_lower: float = math.nan     # as lower / higher, at the neighbouring multipliers
    own_higher: float = math.nan
    own_lower_why: str = ""
    own_higher_why: str = ""


def tuned_rows(res: "BenchResult", gains: dict, owns: dict, budget: tuple) -> list[Tuned]:
    """One Tuned per (problem, algorithm): its best cell and its sensitivity, the times at the
    neighbouring gains (at the template's own parameter, where the gain was searched) and at the
    neighbouring multipliers of its own parameter (at the best gain) over the best's."""
    out = []
    by = {(r.cell.problem, r.cell.algorithm, r.cell.gain, r.cell.own): r for r in res.cells}
    for (p, a), grid in gains.items():
        best = best_cell(res, (p, a), budget)
        own_grid = tuple(owns[(p, a)][1]) if (p, a) in owns else ()
        if best is None:
            out.append(Tuned(p, a, tuple(grid), None, "", math.nan, math.nan, owns=own_grid))
            continue
        t = best.median(best.t_ne)

        def around(points, x, at) -> tuple:
            """x's edge on its grid ("low", "high" or "") and the (ratio, counts, why) of the cells at
            its neighbours (at: a grid point -> its cell) against the best's time."""
            i = points.index(x)
            ratios = []
            for j in (i - 1, i + 1):
                cell = at(points[j]) if 0 <= j < len(points) else None
                why = _why_not(cell, budget) if cell is not None else ""
                ratios.append((math.nan, True, "") if cell is None else
                              ((cell.median(cell.t_ne) / t if t > 0 else math.nan), not why, why))
            return ("low" if i == 0 else "high" if i == len(points) - 1 else "", *ratios)

        g0 = owns[(p, a)][0] if (p, a) in owns else best.cell.gain
        edge, (lo, lo_ok, lo_why), (hi, hi_ok, hi_why) = around(grid, g0, lambda g: by.get((p, a, g, 1.0)))
        row = Tuned(p, a, tuple(grid), best, edge, lo, hi, lo_ok, hi_ok, lo_why, hi_why, owns=own_grid)
        if own_grid:
            row.own_edge, (row.own_lower, _, row.own_lower_why), (row.own_higher, _, row.own_higher_why) = around(
                own_grid, best.cell.own, lambda m: by.get((p, a, g0, m)))
        out.append(row)
    return out


# ------------------------------------------------------------ analysis --

DIVERGED = "diverged"      # a member whose controller diverged: the algorithm's result, not a fault of the run


def member_metrics(sc, mm: dict | None, status: str, problem: str = "", params: dict | None = None,
                   message: str = "") -> dict[str, Any]:
    """One member's row, from its full-rate metrics (summary.verdict, the definition ``run`` uses):
    the verdict, the time to the NE (inf: censored, still outside at the end), the final distance
    of the period average to the NE (set), the ripple (half the peak-to-peak of u about its period
    average) and the bias (the window mean of the period average minus u*), both the largest over
    the agents relative to each one's scale, the distance integrated over the run and the NE gap
    at the window mean. A member that failed because its controller diverged is "diverged" (a
    finding about the algorithm), any other failure "failed" (the run's)."""
    from .summary import time_to_ne, verdict

    v, _ = verdict(sc, status, mm)
    if mm is None or status != "ok":
        why = (DIVERGED if "its controller diverged" in message else "failed") if status != "ok" else v
        return {"verdict": why, "t_ne": math.inf, "final_error": math.nan,
                "ripple": math.nan, "bias": math.nan, "integrated_error": math.nan, "gap": math.nan,
                "regret": math.inf if why == DIVERGED else math.nan}   # a diverged controller's costs run away
    t = time_to_ne(sc, mm)
    with np.errstate(all="ignore"):
        scale = np.asarray(mm["scale"], dtype=float)
        ripple = float(np.max(np.asarray(mm["ripple_pp"]) / 2.0 / scale))
        bias = float(np.nanmax(np.abs(np.asarray(mm["bias"])) / scale))
    gap = pb.ne_gap(problem, params or {}, [float(x) for x in mm["mean"]]) if problem else math.nan
    regret = np.asarray(mm.get("regret", [math.nan]), dtype=float)    # the worst agent's
    regret = float(np.max(regret[~np.isnan(regret)])) if (~np.isnan(regret)).any() else math.nan
    return {"verdict": v, "t_ne": math.inf if t is None else float(t), "final_error": float(mm["dist_final"]),
            "ripple": ripple, "bias": bias, "integrated_error": float(mm["dist_integral"]), "gap": gap,
            "regret": regret}


COLUMNS = ("final_error", "ripple", "bias", "integrated_error", "gap", "rate", "regret")
MEDIAN_LEVEL = 0.95      # the least coverage of the median's interval in the tables
MEDIAN_HEAD = ("time to NE median >=95 % low s", "time to NE median >=95 % high s")


def _half_binomial_cdf(n: int, k: int) -> float:
    """P(B <= k), B ~ Binomial(n, 1/2), exactly: the order-statistic interval's and the sign
    test's tail."""
    return sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n


def median_interval(xs: list, level: float = MEDIAN_LEVEL) -> tuple[float, float, float]:
    """A distribution-free interval for the median of what the seeds sample: the k-th smallest and
    the k-th largest of n values, k the largest with P(x_(k) <= m <= x_(n+1-k)) = 1 - 2 P(B <= k - 1)
    >= level, B ~ Binomial(n, 1/2) (the order-statistic interval; e.g. Hollander, Wolfe & Chicken,
    Nonparametric Statistical Methods, 3rd ed., sec. 3.6). It needs no model of the times and
    takes censored seeds (inf) as they are: an upper end at inf says the seeds do not bound the
    median from above. At 10 seeds it is (2nd, 9th), coverage 97.9 %; below 6 seeds no k reaches
    95 % and it is (nan, nan). Returns (low, high, its coverage). A bootstrap would be the other
    choice; for the median of 10 values its percentile interval undercovers, and it cannot say
    more than the order statistics do."""
    n = len(xs)
    k, cover = 0, math.nan
    for j in range(1, n // 2 + 1):
        c = 1.0 - 2.0 * _half_binomial_cdf(n, j - 1)
        if c < level:
            break
        k, cover = j, c
    if k == 0:
        return math.nan, math.nan, math.nan
    v = sorted(float(x) for x in xs)
    return v[k - 1], v[n - k], cover


def sign_test(a: list[float], b: list[float]) -> tuple[int, int, float]:
    """The paired sign test of two schemes' times to the NE on the same seeds: (the seeds on which
    b is slower, the seeds on which they differ, the two-sided p of Binomial(n, 1/2)). Ties (both
    never reached, say) are left out."""
    pairs = [(x, y) for x, y in zip(a, b) if x != y]
    n, k = len(pairs), sum(1 for x, y in pairs if y > x)
    p = min(1.0, 2.0 * _half_binomial_cdf(n, min(k, n - k))) if n else 1.0
    return k, n, p


RANKING_HEAD = ("problem", "algorithm", "by median", "time to NE median s", *MEDIAN_HEAD, "against the fastest",
                "slower seeds", "differing seeds", "sign test p")
FASTEST, NOT_APART, APART = "fastest", "not told apart", "slower, intervals apart"


def ranking_rows(tuned: list) -> list[list[str]]:
    """ranking.csv: per problem, each payoff-based scheme with a best point, by its median time to
    the NE; against the fastest: "not told apart" where its >= 95 % interval overlaps the
    fastest's (or either has none), "slower, intervals apart" where it lies wholly above; and the
    paired sign test against the fastest over the seeds (member i of every cell of a problem has
    the same seed: the same u(0), dither frequencies and phases, and noise). Overlap is the
    conservative reading, the sign test is per comparison (no correction for the many), and the
    fastest was picked on these same seeds."""
    out = [list(RANKING_HEAD)]
    for problem in dict.fromkeys(t.problem for t in tuned):
        ok = [t.best for t in tuned if t.problem == problem and t.algorithm not in pb.FULL and t.best is not None
              and math.isfinite(t.best.median(t.best.t_ne))]
        ok.sort(key=lambda b: b.median(b.t_ne))       # (stable: ties keep the spec's order of algorithms)
        if not ok:
            continue
        fast = ok[0]
        top = median_interval(fast.t_ne)[1]
        for rank, b in enumerate(ok, 1):
            lo, hi, _ = median_interval(b.t_ne)
            if b is fast:
                against, k, n, p = FASTEST, "", "", ""
            else:
                against = NOT_APART if lo != lo or top != top or lo <= top else APART
                k, n, pv = sign_test(fast.t_ne, b.t_ne)
                p = f"{pv:.3g}"
            out.append([problem, b.cell.algorithm, str(rank), _fmt_t(b.median(b.t_ne)), _fmt_end(lo), _fmt_end(hi),
                        against, str(k), str(n), p])
    return out


@dataclasses.dataclass
class CellResult:
    cell: Cell
    members: int
    verdicts: dict
    t_ne: list                  # per member (inf: not reached, censored)
    final_error: list
    integrated_error: list
    ripple: list = dataclasses.field(default_factory=list)
    bias: list = dataclasses.field(default_factory=list)
    gap: list = dataclasses.field(default_factory=list)
    rate: list = dataclasses.field(default_factory=list)    # exponential rates of the period averages' distance
    regret: list = dataclasses.field(default_factory=list)  # the worst agent's regret (cost x s)

    def median(self, xs: list) -> float:
        return float(np.median(xs)) if xs else math.nan

    def quartiles(self, xs: list) -> tuple[float, float, float]:
        """Lower quartile, median, upper quartile (inf where censored members push them there).
        The median is ``median``'s, the one the tuning ranks by and the horizons are chosen from
        (for an even count the mean of the middle two; the tables showed the lower of the two
        before, so a table's median and the horizon chosen from it disagreed)."""
        if not xs:
            return math.nan, math.nan, math.nan
        with np.errstate(all="ignore"):
            q = np.quantile(np.asarray(xs, dtype=float), [0.25, 0.75], method="lower")
        med = self.median(xs)
        # (the lower upper quartile of 2 seeds is the smaller one, below their mean: kept at the median)
        return min(float(q[0]), med), med, max(float(q[1]), med)


@dataclasses.dataclass
class BenchResult:
    spec: BenchSpec
    cells: list
    resumed: int = 0
    tuned: list | None = None       # a tuned bench: one Tuned per (problem, algorithm)
    horizon_rows: list = dataclasses.field(default_factory=list)   # tune.horizon: the re-run at new horizons

    TUNED_HEAD = ("problem", "algorithm", "best gain", "at the grid's edge", "gains searched", "converged",
                  "members", "time to NE q1 s", "time to NE median s", "time to NE q3 s", *MEDIAN_HEAD, "ripple median",
                  "bias median", "time at the lower gain / best", "time at the higher gain / best",
                  "regret median (worst agent) cost s")
    OWN_HEAD = ("own parameter", "best own x", "at the own grid's edge", "own x searched",
                "time at the lower own / best", "time at the higher own / best")

    def tuned_table_rows(self) -> list[list[str]]:
        owned = _owned(self.spec)      # tune.own: the own parameter's columns
        out = [list(self.TUNED_HEAD) + (list(self.OWN_HEAD) if owned else [])]
        for t in self.tuned or []:
            b = t.best
            own = ([pb.OWN.get(t.algorithm, ""), "" if b is None or not t.owns else f"{b.cell.own:g}", t.own_edge,
                    " ".join(f"{m:g}" for m in t.owns), _fmt_ratio(t.own_lower, t.own_lower_why),
                    _fmt_ratio(t.own_higher, t.own_higher_why)] if owned else [])
            if b is None:
                out.append([t.problem, t.algorithm, "", "", " ".join(f"{g:g}" for g in t.gains), "0", "", "", "", "",
                            "", "", "", "", "", "", ""] + own)
                continue
            q1, med, q3 = b.quartiles(b.t_ne)
            lo, hi, _ = median_interval(b.t_ne)
            out.append([t.problem, t.algorithm, f"{b.cell.gain:g}", t.edge, " ".join(f"{g:g}" for g in t.gains),
                        str(b.verdicts.get("converged", 0)), str(b.members), _fmt_t(q1), _fmt_t(med), _fmt_t(q3),
                        _fmt_end(lo), _fmt_end(hi),
                        _fmt(b.median(b.ripple)), _fmt(b.median(b.bias)), _fmt_ratio(t.lower, t.lower_why),
                        _fmt_ratio(t.higher, t.higher_why), _fmt(b.median(b.regret))] + own)
        return out

    def totals(self) -> tuple[int, int]:
        """(cells, members) the bench ran: its cells, and a tuned bench's horizon round besides."""
        cells, members = len(self.cells), sum(r.members for r in self.cells)
        if len(self.horizon_rows) > 1:
            head = self.horizon_rows[0]
            cells += len(self.horizon_rows) - 1
            members += sum(int(r[head.index("members")]) for r in self.horizon_rows[1:])
        return cells, members

    def tuned_markdown(self) -> str:
        return _markdown(self.tuned_table_rows())

    HEAD = ("problem", "algorithm", "gain", "members", "converged", "not converged", "no NE known", "cannot judge",
            "failed", DIVERGED, "time to NE q1 s", "time to NE median s", "time to NE q3 s", *MEDIAN_HEAD, "censored",
            "final distance median", "ripple median", "bias median", "integrated distance median",
            "NE gap median", "rate median 1/s", "regret median (worst agent) cost s")

    def rows(self) -> list[list[str]]:
        """A row per cell, numbers only (empty where there is none, e.g. a median time to the NE
        that half the seeds or more did not reach: the censored column counts those)."""
        from .summary import CANNOT_JUDGE, CONVERGED, NO_NE, NOT_CONVERGED

        out = [key_head(self.spec) + list(self.HEAD[3:])]      # (the cell's key: see key_head)
        for r in self.cells:
            v = r.verdicts
            q1, med, q3 = r.quartiles(r.t_ne)
            lo, hi, _ = median_interval(r.t_ne)
            out.append(key_values(self.spec, r.cell)
                       + [str(r.members),
                        str(v.get(CONVERGED, 0)), str(v.get(NOT_CONVERGED, 0)), str(v.get(NO_NE, 0)),
                        str(v.get(CANNOT_JUDGE, 0)), str(v.get("failed", 0)), str(v.get(DIVERGED, 0)),
                        _fmt_t(q1), _fmt_t(med), _fmt_t(q3), _fmt_end(lo), _fmt_end(hi),
                        str(sum(1 for t in r.t_ne if t == math.inf)),
                        *[_fmt(r.median(getattr(r, c))) for c in COLUMNS]])
        return out

    def step_rows(self) -> list[list[str]]:
        """A step study: per (problem, algorithm, gain) the median time to the NE and the median
        final distance at each h, and whether they settle as h -> 0: the change between the two
        finest steps within 5 % of the finer value (an absolute 1e-3 of the scale for distances
        below it)."""
        hs = list(self.spec.steps)
        out = [["problem", "algorithm", "gain"] + [f"time to NE median s at h = {h:g}" for h in hs]
               + [f"final distance median at h = {h:g}" for h in hs] + ["as h -> 0"]]
        by: dict = {}
        for r in self.cells:
            by.setdefault((r.cell.problem, r.cell.algorithm, r.cell.gain), {})[r.cell.step] = r
        for (p, a, g), per in by.items():
            t = [per[h].median(per[h].t_ne) for h in hs]
            d = [per[h].median(per[h].final_error) for h in hs]
            out.append([p, a, f"{g:g}"] + [_fmt_t(x) or ("not reached" if x == math.inf else "") for x in t]
                       + [_fmt(x) for x in d] + [_h_verdict(t, d)])
        return out

    def noise_rows(self) -> list[list[str]]:
        """A noise study: per (problem, algorithm, gain) the converged seeds, the median time to the
        NE (with its quartiles) and the median final distance at each multiple of the template's
        sigma, and the largest multiple up to which most seeds converge at every level."""
        return self._level_rows("noise", self.spec.noise, lambda x: f"x{x:g}")

    def delay_rows(self) -> list[list[str]]:
        """A delay study: as noise_rows, at each measurement delay."""
        return self._level_rows("delay", self.spec.delays, lambda x: f"{x:g} s")

    def _level_rows(self, attr: str, levels: tuple, name) -> list[list[str]]:
        xs = list(levels)
        out = [["problem", "algorithm", "gain"] + [f"converged at {name(x)}" for x in xs]
               + [f"time to NE s at {name(x)} (median [q1, q3])" for x in xs]
               + [f"final distance median at {name(x)}" for x in xs] + ["converges up to"]]
        by: dict = {}
        for r in self.cells:
            by.setdefault((r.cell.problem, r.cell.algorithm, r.cell.gain), {})[getattr(r.cell, attr)] = r
        for (p, a, g), per in by.items():
            conv = [per[x].verdicts.get("converged", 0) for x in xs]
            times = []
            for x in xs:
                q1, med, q3 = per[x].quartiles(per[x].t_ne)
                times.append("not reached" if med == math.inf else
                             f"{_fmt_t(med)} [{_fmt_t(q1) or '-'}, {_fmt_t(q3) or 'not reached'}]" if med == med else "")
            upto = ""
            for x, c in zip(xs, conv):
                if 2 * c <= per[x].members:
                    break
                upto = name(x)
            out.append([p, a, f"{g:g}"] + [f"{c}/{per[x].members}" for x, c in zip(xs, conv)] + times
                       + [_fmt(per[x].median(per[x].final_error)) for x in xs]
                       + [upto or "not at the lowest level"])
        return out

    def markdown(self) -> str:
        return _markdown(self.rows())

    def table(self) -> str:
        from .summary import format_table

        if self.tuned is not None:     # the best-tuned cells (every cell is in bench.csv)
            rows = self.tuned_table_rows()
            names = ["problem", "algorithm", "best gain", "at the grid's edge", "converged", "time to NE median s",
                     *MEDIAN_HEAD, "ripple median", "time at the lower gain / best", "time at the higher gain / best"]
            if _owned(self.spec):      # the own parameter, its best multiplier and its neighbours
                names[3:3] = ["own parameter", "best own x"]
                names += ["time at the lower own / best", "time at the higher own / best"]
            keep = [rows[0].index(c) for c in names]
            text = format_table([tuple((r[i] or "—") for i in keep) for r in rows])
            if len(self.horizon_rows) > 1:   # and each at its best gain over the re-chosen horizon
                text += ("\n\nat each problem's horizon re-chosen from the tuned times (horizon.md):\n"
                         + format_table([tuple(c or "—" for c in r) for r in self.horizon_rows]))
            return text
        if self.spec.steps:            # a step study: its curves over h and their verdicts
            return format_table([tuple(c or "—" for c in r) for r in self.step_rows()])
        if self.spec.noise:            # a noise study: its curves over sigma
            return format_table([tuple(c or "—" for c in r) for r in self.noise_rows()])
        if self.spec.delays:           # a delay study: its curves over the delay
            return format_table([tuple(c or "—" for c in r) for r in self.delay_rows()])
        rows = self.rows()
        keep = [rows[0].index(c) for c in ("problem", "algorithm", "gain", "members", "converged", "not converged",
                                           "failed", DIVERGED, "time to NE median s", "censored",
                                           "final distance median", "ripple median")]
        return format_table([tuple((r[i] or "—") for i in keep) for r in rows])


def _h_verdict(t: list[float], d: list[float]) -> str:
    """Whether a cell's figures settle as the step h shrinks (coarse to fine)."""
    def settles(xs: list[float], floor: float) -> tuple[bool, float]:
        if any(not math.isfinite(x) for x in xs[-2:]):
            return False, math.nan
        last = abs(xs[-1] - xs[-2])
        return last <= max(0.05 * abs(xs[-1]), floor), last / max(abs(xs[-1]), floor)

    ok_d, rd = settles(d, 1e-3)
    if all(x == math.inf for x in t[-2:]):
        return ("settles (the NE not reached at any h; the final distance settles)" if ok_d else
                f"does not settle: the final distance still changes by {rd:.0%} between the two finest steps"
                if rd == rd else "does not settle")
    ok_t, rt = settles(t, 1e-9)
    if ok_t and ok_d:
        return "settles"
    what = "the time to the NE" if not ok_t else "the final distance"
    r = rt if not ok_t else rd
    return f"does not settle: {what} still changes by {r:.0%} between the two finest steps" if r == r else \
        f"does not settle: {what} is not reached at every step"


def _fmt_t(x: float) -> str:
    return "" if x != x or x == math.inf else f"{x:.1f}"


def _fmt_end(x: float) -> str:
    """An end of the median's interval: "inf" where the seeds do not bound it, "" where too few."""
    return "" if x != x else "inf" if x == math.inf else f"{x:.1f}"


def _fmt(x: float) -> str:
    return "" if x != x else f"{x:.3g}"


def _fmt_ratio(x: float, why: str = "") -> str:
    if x != x:
        return ""
    return ("not reached" if x == math.inf else f"{x:.2f}") + (f" ({why})" if why and x != math.inf else "")


def _member_curve(sc, d: dict) -> np.ndarray | None:
    """A member's dense error curve: the distance of the period averages the engines sampled
    (CURVE_POINTS over the run) to the NE, the run's own measure (metrics.distance_curve); None
    for a member that failed (or a chunk stored before the engines sampled them)."""
    from .metrics import distance_curve

    if str(d["status"]) != "ok" or "avg_samples" not in d:
        return None
    return distance_curve(sc, d["avg_samples"])


def nan_quartiles(D: np.ndarray) -> np.ndarray:
    """np.nanquantile(D, [0.25, 0.5, 0.75], axis=0), the same numbers (its linear method and its
    lerp), vectorised: numpy's runs a 1-d quantile per column once D holds a NaN, 36 ms per cell
    of 256 points, 125 s of a 284 s resumed call of the tuned spec."""
    S = np.sort(D, axis=0)                                  # NaNs last
    n = np.sum(~np.isnan(D), axis=0)
    cols = np.arange(D.shape[1])
    out = np.full((3, D.shape[1]), np.nan)
    top = np.maximum(n - 1, 0)
    for k, q in enumerate((0.25, 0.5, 0.75)):
        pos = q * top
        lo = np.floor(pos).astype(np.int64)
        t = pos - lo
        a, b = S[lo, cols], S[np.minimum(lo + 1, top), cols]
        d = b - a
        with np.errstate(all="ignore"):
            v = np.where(t >= 0.5, b - d * (1 - t), a + d * t)
        out[k] = np.where(n > 0, v, np.nan)
    return out


def _curve(rows: list, cell: Cell, t: np.ndarray, curves: list, spec: BenchSpec) -> None:
    """A cell's dense error curve: at each sampled time t the quartiles over its members' curves
    (_member_curve; failed members left out)."""
    ok = [c for c in curves if c is not None]
    if not ok:
        return
    q = nan_quartiles(np.array(ok))                         # (members x times; the median as CellResult.median takes it)
    head = key_values(spec, cell)
    for j in range(len(t)):
        rows.append(head + [f"{t[j]:g}", _fmt(q[1, j]), _fmt(q[0, j]), _fmt(q[2, j]), str(len(ok))])


def _owned(spec: BenchSpec) -> bool:
    """The spec tunes each algorithm's own parameter (tune.own): the tables carry its multiplier."""
    return bool(spec.tune and spec.tune[4])


def key_head(spec: BenchSpec) -> list[str]:
    """The columns that name a cell in bench.csv, members.csv and curves.csv: problem, algorithm,
    gain, and what the spec varies besides (the own parameter's multiplier, the step, the noise
    level, the measurement delay)."""
    return (["problem", "algorithm", "gain"] + (["own x"] if _owned(spec) else []) + (["step s"] if spec.steps else [])
            + (["noise x"] if spec.noise else []) + (["delay s"] if spec.delays else []))


def key_values(spec: BenchSpec, cell: Cell) -> list[str]:
    return ([cell.problem, cell.algorithm, f"{cell.gain:g}"] + ([f"{cell.own:g}"] if _owned(spec) else [])
            + ([f"{cell.step:g}"] if spec.steps else []) + ([f"{cell.noise:g}"] if spec.noise else [])
            + ([f"{cell.delay:g}"] if spec.delays else []))


_CELLS: dict = {}


def _cell_members(spec: BenchSpec, cell: Cell, sw, out: Path) -> tuple:
    """One cell's members judged (summary.verdict, member_metrics, the rate of each dense error
    curve): its verdict counts, its columns, its rows of members.csv and curves.csv. Computed once
    per process per content of the cell's file and of its stored chunks: a tuned bench
    aggregates every cell again after each of its rounds (8 times)."""
    files = sorted((out / "chunks").glob("*.npz"))
    key = (str(cell.file), Path(cell.file).read_bytes(), tuple((f.name, sweep.chunk_digest(f)[1]) for f in files),
           tuple(key_head(spec)), tuple(spec.problems))
    got = _CELLS.get(key)
    if got is not None:
        return got
    done = sweep._load_done(out / "chunks")
    sc = _load_cell(cell.file)
    member_curves = [_member_curve(sc, done[i]) for i in range(sw.n_members)]
    curve_rows: list = []
    _curve(curve_rows, cell, done[0]["t"], member_curves, spec)
    kind = next(k for n, k, _ in spec.problems if n == cell.problem)
    verdicts: dict[str, int] = {}
    cols: dict[str, list] = {c: [] for c in ("t_ne", *COLUMNS)}
    member_rows = []
    for i in range(sw.n_members):
        d = done[i]
        status = str(d["status"])
        m = member_metrics(sc, sweep.member_metrics(d), status, kind, dict(cell.params), str(d["message"]))
        c = member_curves[i]
        m["rate"] = math.nan if c is None else exponential_rate(d["t"], c, sc.tolerance)
        verdicts[m["verdict"]] = verdicts.get(m["verdict"], 0) + 1
        for c in cols:
            cols[c].append(m[c])
        member_rows.append(key_values(spec, cell) + [i, int(d["seed"]), status, m["verdict"],
                           "" if m["t_ne"] == math.inf else repr(m["t_ne"]), int(m["t_ne"] == math.inf),
                           *["" if m[c] != m[c] else repr(m[c]) for c in COLUMNS]])
    _CELLS[key] = got = (verdicts, cols, member_rows, curve_rows)
    return got


def aggregate(spec: BenchSpec, cs: list[Cell], jobs: list, renderer=None, write: bool = True,
              draw: bool = True) -> BenchResult:
    results = []
    members_buf = io.StringIO()
    mw = csv.writer(members_buf, lineterminator="\n")
    mw.writerow(key_head(spec) + ["index", "seed", "status", "verdict", "time_to_ne", "censored", *COLUMNS])
    curves = [key_head(spec) + ["time s", "distance median", "distance q1", "distance q3", "members"]]
    for cell, (sw, out) in zip(cs, jobs):
        verdicts, cols, member_rows, curve_rows = _cell_members(spec, cell, sw, Path(out))
        if write:       # (a tuning round's aggregate only picks the best cells)
            curves += curve_rows
            mw.writerows(member_rows)
        results.append(CellResult(cell, sw.n_members, dict(verdicts), *(list(cols[c]) for c in (
            "t_ne", "final_error", "integrated_error", "ripple", "bias", "gap", "rate", "regret"))))
    res = BenchResult(spec, results)
    if not write:
        return res
    spec.out.mkdir(parents=True, exist_ok=True)
    write_text(spec.out / "bench.csv", csv_text(res.rows()))
    write_text(spec.out / "members.csv", members_buf.getvalue())
    write_text(spec.out / "curves.csv", csv_text(curves))
    write_text(spec.out / "bench.md", res.markdown())
    if spec.steps:
        rows = res.step_rows()
        write_text(spec.out / "steps.csv", csv_text(rows))
        write_text(spec.out / "steps.md", _markdown(rows))
    for study, levels, rows_of in (("noise", spec.noise, res.noise_rows), ("delay", spec.delays, res.delay_rows)):
        if levels:
            rows = rows_of()
            write_text(spec.out / f"{study}.csv", csv_text(rows))
            write_text(spec.out / f"{study}.md", _markdown(rows))
    from . import provenance

    provenance.write(spec.out, spec.file, [f.path for c in cs for f in _load_cell(c.file).fmus])
    if not draw:
        return res
    shown = res if not spec.steps else BenchResult(spec, [r for r in results if r.cell.step == min(spec.steps)])
    if spec.noise:                       # (a noise study draws its template's level, or its lowest)
        level = 1.0 if 1.0 in spec.noise else spec.noise[0]
        shown = BenchResult(spec, [r for r in results if r.cell.noise == level])
    if spec.delays:                      # (a delay study draws its shortest delay)
        shown = BenchResult(spec, [r for r in results if r.cell.delay == spec.delays[0]])
    if renderer is not None:             # (a step study draws its finest step)
        renderer.finish(shown, spec.out / "bench.png", spec.out / "summary.rrd")
    else:
        figure(shown, spec.out / "bench.png")
        record(shown, spec.out / "summary.rrd")
    return res


# a cell without a median time (half its seeds or more never stayed within the tolerance): grey
# when no seed converged, sand when some did by the verdict (they were white alike)
NO_TIME = {False: ("#d0d0d0", "no seed converged"), True: ("#f3d9a4", "some seeds converged, the median never "
                                                                     "within the tolerance")}


def figure(res: BenchResult, path: Path) -> None:
    """bench.png: the heatmaps (draw), written whole or not at all."""
    import matplotlib.pyplot as plt

    fig = draw(res)
    write_whole(path, lambda tmp: fig.savefig(tmp, dpi=150, format="png"))
    plt.close(fig)


def draw(res: BenchResult):
    """Heatmaps of the median time to the NE, problem x algorithm, one per gain."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    probs = list(dict.fromkeys(r.cell.problem for r in res.cells))
    algos = list(dict.fromkeys(r.cell.algorithm for r in res.cells))
    tuned = res.tuned is not None       # one panel: each (problem, algorithm)'s best-tuned cell
    gains = [None] if tuned else list(dict.fromkeys(r.cell.gain for r in res.cells))
    fig, axes = plt.subplots(1, len(gains), figsize=(1.3 * len(algos) * len(gains) + 2.5, 0.55 * len(probs) + 2.2),
                             squeeze=False, layout="constrained")
    by = {(r.cell.problem, r.cell.algorithm, None if tuned else r.cell.gain): r for r in res.cells}
    for ax, g in zip(axes[0], gains):
        M = np.full((len(probs), len(algos)), np.nan)
        for i, p in enumerate(probs):
            for j, a in enumerate(algos):
                r = by.get((p, a, g))
                if r is not None:
                    med = r.median(r.t_ne)
                    M[i, j] = med if math.isfinite(med) else np.nan
        im = ax.imshow(M, cmap="viridis_r", aspect="auto")
        finite = M[np.isfinite(M)]
        mid = float(finite.min() + finite.max()) / 2 if finite.size else 0.0
        for i, p in enumerate(probs):
            for j, a in enumerate(algos):
                r = by.get((p, a, g))
                if r is None:
                    continue
                med = r.median(r.t_ne)
                conv = r.verdicts.get("converged", 0)
                if not math.isfinite(med):   # no colour on the scale: say which kind of "not reached" it is
                    ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, facecolor=NO_TIME[conv > 0][0], edgecolor="none",
                                           label=NO_TIME[conv > 0][1], zorder=1))
                txt = (f"{med:.0f} s" if math.isfinite(med) else "not\nreached") + f"\n{conv}/{r.members}" \
                    + (f"\ngain {r.cell.gain:g}" if tuned else "") \
                    + (f"\n{pb.OWN[a]} x{r.cell.own:g}" if tuned and r.cell.own != 1.0 else "")
                ax.text(j, i, txt, ha="center", va="center", fontsize=7,    # dark text on the light (short) end
                        color="white" if math.isfinite(med) and med > mid else "black")
        ax.set_xticks(range(len(algos)), algos, rotation=30, ha="right", fontsize=8)
        ax.set_yticks(range(len(probs)), probs, fontsize=8)
        ax.set_title("median time to the NE, each algorithm at its best-tuned gain; converged / members"
                     if tuned else f"median time to the NE (gain {g:g}); converged / members", fontsize=9)
        fig.colorbar(im, ax=ax, label="s", shrink=0.8)
        seen = {}
        for patch in ax.patches:
            seen.setdefault(patch.get_label(), patch)
        if seen:
            ax.legend(seen.values(), seen.keys(), fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.22),
                      ncol=2, frameon=False)
    return fig


def record(res: BenchResult, path: Path) -> None:
    """summary.rrd: the table as a document, and a bar chart of the converged members per cell
    for each problem."""
    import rerun as rr
    import rerun.blueprint as rrb

    probs = list(dict.fromkeys(r.cell.problem for r in res.cells))
    views = []
    for p in probs:      # horizontal bars, one row per algorithm, named at their left, in a 2-D view:
        n = sum(1 for r in res.cells if r.cell.problem == p)     # rerun 0.41's bar charts have no labels
        top = max(1, res.spec.seeds)
        views.append(rrb.Spatial2DView(origin=f"/converged/{rr.escape_entity_path_part(p)}",
                                       name=f"{p}: converged members per algorithm",
                                       visual_bounds=rrb.VisualBounds2D(x_range=[-0.75 * top, 1.15 * top],
                                                                        y_range=[-1.2, n + 0.2])))
    bp = rrb.Blueprint(rrb.Vertical(rrb.Grid(*views), rrb.TextDocumentView(origin="/table", name="bench table"),
                                    row_shares=[2, 2]), collapse_panels=True)
    write_whole(path, lambda tmp: _record_into(res, tmp, probs, bp))


def _record_into(res: BenchResult, tmp: Path, probs: list, bp) -> None:
    import uuid

    import rerun as rr

    rec = rr.RecordingStream("nesc-cosim", recording_id=uuid.uuid4())
    rec.save(str(tmp), default_blueprint=bp)
    try:
        algos = list(dict.fromkeys(r.cell.algorithm for r in res.cells))
        for p in probs:
            cells = [r for r in res.cells if r.cell.problem == p]
            # a bar per cell, each its own entity named after its algorithm (and gain): a row of its own
            # (row k at y = k: rerun's 2-D view counts y downwards, so the first is on top), its name
            # at its left, its count at its end, with lines at 0 and at all seeds
            top = max(1, res.spec.seeds)
            base = f"/converged/{rr.escape_entity_path_part(p)}"
            rec.log(f"{base}/axis", rr.LineStrips2D([[[0.0, -0.6], [0.0, len(cells) - 0.4]],
                                                     [[top, -0.6], [top, len(cells) - 0.4]]],
                                                    colors=[(150, 150, 150)], radii=[0.004 * top]), static=True)
            rec.log(f"{base}/axis/all", rr.Points2D([[top, -0.9]], radii=[0.0], labels=[f"{top} seeds"],
                                                    colors=[(150, 150, 150)]), static=True)
            for k, r in enumerate(cells):
                name = r.cell.algorithm + (f" @ gain {r.cell.gain:g}" if len(res.spec.gains) > 1 else "")
                v = float(r.verdicts.get("converged", 0))
                colour = PALETTE[algos.index(r.cell.algorithm) % len(PALETTE)]
                ent = f"{base}/{rr.escape_entity_path_part(name)}"
                rec.log(ent, rr.Boxes2D(mins=[[0.0, k - 0.35]], sizes=[[max(v, 0.01 * top), 0.7]], colors=[colour],
                                        labels=[f"{name}: {v:g}"], show_labels=False), static=True)
                rec.log(f"{ent}/name", rr.Points2D([[-0.38 * top, k]], radii=[0.0], labels=[name], colors=[colour]),
                        static=True)
                rec.log(f"{ent}/count", rr.Points2D([[v + 0.07 * top, k]], radii=[0.0], labels=[f"{v:g}"],
                                                    colors=[colour]), static=True)
        legend = "; ".join(f"{p}: " + ", ".join(f"{k}={r.cell.algorithm}" + (f"@{r.cell.gain:g}" if len(res.spec.gains) > 1 else "")
                                                 for k, r in enumerate(x for x in res.cells if x.cell.problem == p))
                           for p in probs)
        rec.log("/table", rr.TextDocument(res.markdown() + f"\n\nBars, left to right: {legend}",
                                          media_type=rr.MediaType.MARKDOWN), static=True)
        from .sweep_outputs import log_tables

        log_tables(rec, ({"tuned": res.tuned_table_rows()} if res.tuned is not None else {}) | {"bench": res.rows()})
    finally:
        rec.flush()
        rec.disconnect()
