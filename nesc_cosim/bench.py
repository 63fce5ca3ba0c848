"""``nesc-cosim bench SPEC.toml``: a benchmark matrix of payoff-based NE seeking, problems x
algorithms x a tuning grid x seeds, with a verdict per member.

Every cell (problem, algorithm, gain) becomes a scenario file under ``<out>/scenarios/`` and a
sweep over seeds under ``<out>/cells/``; all cells' chunks run through one executor (local
processes or a Dask scheduler), are stored as they finish and are keyed on what produced them
(the sweeps' machinery), so an interrupted bench resumes and gives the same table, byte for
byte. Each member is sampled over its whole run; from the samples:

- verdict: the run's ``summary.judge`` on the samples of the analysis window;
- time to the NE: the first time after which the error (of u averaged over one period of the
  slowest dither and at least 4 samples, in the max norm, relative to max(|u*|, 1)) stays
  within the tolerance to the end (not reached: infinite);
- final error: |u(T) - u*| in the same measure;
- cost of getting there: the integral of the error over the run (error x seconds).

Outputs in ``<out>``: ``bench.csv`` (a row per cell), ``bench.md`` (the same as a markdown
table), ``members.csv`` (a row per member), ``bench.png`` (heatmaps of the median time to the NE per
problem x algorithm, one per gain) and ``summary.rrd``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from . import problems as pb
from . import scenario as scn
from . import sweep

SAMPLES = 400                   # per member, over the whole run
TUNABLE = ("stop_time", "gamma", "epsilon", "a", "kappa", "sigma")   # what every problem's template takes


@dataclasses.dataclass(frozen=True)
class Cell:
    problem: str
    params: tuple               # ((key, value), ...) of the problem's template
    algorithm: str
    gain: float
    file: Path

    @property
    def label(self) -> str:
        return f"{self.problem} / {self.algorithm}" + (f" / gain {self.gain:g}" if self.gain != 1.0 else "")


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


def load(path: str | Path, out: str | Path | None = None, seeds: int | None = None) -> BenchSpec:
    """Read and check a bench spec (errors name the file and the field)."""
    path = Path(path)
    if not path.is_file():
        raise scn.ScenarioError(path, None, "no such bench spec")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise scn.ScenarioError(path, None, f"not valid TOML: {exc}") from None
    top = scn._Table(path, "", raw)
    b = top.table("bench", {})
    n_seeds = b.integer("seeds", 3, minimum=1)
    if seeds is not None:                # the command line's --seeds
        n_seeds = seeds
    seed = b.integer("seed", 0, minimum=0)
    chunk = b.integer("chunk", 10, minimum=1)
    tol = b.number("tolerance", 0.01, positive=True)
    algos = b.raw("algorithms", list(pb.ALGORITHMS))
    if not isinstance(algos, list) or not algos or not all(a in pb.ALGORITHMS for a in algos):
        raise b.err("algorithms", f"must be a list of: {', '.join(pb.ALGORITHMS)}")
    gains = b.raw("gains", [1.0])
    if not isinstance(gains, list) or not gains or not all(isinstance(g, (int, float)) and g > 0 for g in gains):
        raise b.err("gains", "must be a list of positive numbers (multipliers of the algorithms' gamma)")
    rel_out = b.string("out", "") or None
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
            params[k] = v
        probs.append((name, kind, tuple(sorted(params.items()))))
    top.done()
    if not probs:
        raise scn.ScenarioError(path, "problems", "names no problem")
    out_dir = Path(out) if out else (path.parent / rel_out if rel_out else Path("bench") / path.stem)
    return BenchSpec(file=path, out=out_dir, seeds=n_seeds, seed=seed, chunk=chunk, tolerance=tol,
                     problems=tuple(probs), algorithms=tuple(algos), gains=tuple(float(g) for g in gains))


def cells(spec: BenchSpec) -> list[Cell]:
    """The cells, each written as a scenario file (rewritten only when its text changes)."""
    folder = spec.out / "scenarios"
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, kind, params in spec.problems:
        for algo in spec.algorithms:
            for gain in spec.gains:
                raw = pb.scenario_dict(kind, algo, dict(params), gain)
                raw["title"] = f"bench cell: {name}, " + raw["title"]
                text = ("# written by nesc-cosim bench from " + spec.file.name + "; run it with nesc-cosim run\n"
                        + scn._dump_toml(raw))
                f = folder / (f"{name}__{algo}" + (f"__g{gain:g}" if len(spec.gains) > 1 else "") + ".toml")
                if not f.is_file() or f.read_text() != text:
                    f.write_text(text)
                out.append(Cell(name, params, algo, gain, f))
    return out


def _sweep_of(spec: BenchSpec, cell: Cell) -> sweep.SweepSpec:
    sc = scn.load(cell.file)
    length = sc.stop_time - sc.start_time
    every = max(1, round(length / SAMPLES / sc.step)) * sc.step
    sw = sweep.spec_from(cell.file, runs=spec.seeds, seed=spec.seed, chunk=spec.chunk, window=length)
    return dataclasses.replace(sw, sample_every=every)


def run(spec: BenchSpec, executor, *, progress: bool = True, fresh: bool = False) -> "BenchResult":
    from .sweep_outputs import Renderer

    # the heatmaps and the summary recording are drawn by helpers that import while the cells run
    renderer = Renderer({"nesc_cosim.bench:figure": "matplotlib", "nesc_cosim.bench:record": "rerun"}, start=False)
    try:
        with scn.shared_fmus():      # the cells name the same few FMUs: each looked up once
            cs = cells(spec)
            jobs = [(_sweep_of(spec, c), spec.out / "cells" / c.file.stem) for c in cs]
            resumed = sweep.run_many(jobs, executor, progress=progress, fresh=fresh,
                                     desc=f"bench {spec.file.stem}", on_tail=renderer.start)
            result = aggregate(spec, cs, jobs, renderer)
    finally:
        renderer.close()
    result.resumed = resumed
    return result


# ------------------------------------------------------------ analysis --

def member_metrics(sc, t: np.ndarray, u: np.ndarray, status: str, tol: float) -> dict[str, Any]:
    """The verdict, time to the NE, final error and integrated error of one member from its
    samples (t: times, u: samples x agents)."""
    from .summary import judge, trailing_mean

    ne = np.array(sc.nash, dtype=float)
    scale = max(1.0, float(np.abs(ne).max()))
    win = t >= sc.stop_time - sc.analysis_window - 1e-9
    s = u[win]
    mean = s.mean(axis=0) if len(s) else np.full(len(ne), np.nan)
    verdict, _ = judge(sc, status, s, mean, ne)
    # u averaged over one period of the slowest dither (the ESC's ripple is not its error)
    periods = [1.0 / a.kappa for a in sc.agents if a.algorithm != "gradient" and a.kappa > 0]
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    k = max(4, int(round(max(periods, default=dt) / dt)))   # and at least 4 samples (a sample may alias the ripple)
    err = np.abs(trailing_mean(u, k) - ne).max(axis=1) / scale
    raw_err = np.abs(u - ne).max(axis=1) / scale
    bad = np.nonzero(~(err <= tol))[0]
    if status != "ok" or not np.all(np.isfinite(err)):
        t_ne = math.inf
    elif len(bad) == 0:
        t_ne = float(t[0])
    elif bad[-1] == len(err) - 1:
        t_ne = math.inf
    else:
        t_ne = float(t[bad[-1] + 1])
    integ = float(np.trapezoid(np.nan_to_num(raw_err, nan=0.0), t)) if len(t) > 1 else math.nan
    return {"verdict": verdict, "t_ne": t_ne, "final_error": float(raw_err[-1]) if len(raw_err) else math.nan,
            "integrated_error": integ}


@dataclasses.dataclass
class CellResult:
    cell: Cell
    members: int
    verdicts: dict
    t_ne: list                  # per member
    final_error: list
    integrated_error: list

    def median(self, xs: list) -> float:
        return float(np.median(xs)) if xs else math.nan


@dataclasses.dataclass
class BenchResult:
    spec: BenchSpec
    cells: list
    resumed: int = 0

    def rows(self) -> list[list[str]]:
        from .summary import CONVERGED, NO_NE, NOT_CONVERGED

        out = [["problem", "algorithm", "gain", "members", CONVERGED, NOT_CONVERGED, NO_NE, "failed",
                "time to NE median s", "time to NE min s", "time to NE max s", "final error median",
                "integrated error median"]]
        for r in self.cells:
            v = r.verdicts
            t = sorted(r.t_ne)
            out.append([r.cell.problem, r.cell.algorithm, f"{r.cell.gain:g}", str(r.members),
                        str(v.get(CONVERGED, 0)), str(v.get(NOT_CONVERGED, 0)), str(v.get(NO_NE, 0)),
                        str(v.get("failed", 0)), _fmt_t(r.median(t)), _fmt_t(t[0] if t else math.nan),
                        _fmt_t(t[-1] if t else math.nan), f"{r.median(r.final_error):.3g}",
                        f"{r.median(r.integrated_error):.4g}"])
        return out

    def markdown(self) -> str:
        rows = self.rows()
        head = "| " + " | ".join(rows[0]) + " |\n|" + "---|" * len(rows[0]) + "\n"
        return head + "".join("| " + " | ".join(r) + " |\n" for r in rows[1:])

    def table(self) -> str:
        from .summary import format_table

        keep = [0, 1, 2, 3, 4, 5, 8, 11]
        return format_table([tuple(r[i] for i in keep) for r in self.rows()])


def _fmt_t(x: float) -> str:
    return "not reached" if x == math.inf else ("" if x != x else f"{x:.1f}")


def aggregate(spec: BenchSpec, cs: list[Cell], jobs: list, renderer=None) -> BenchResult:
    results = []
    members_buf = io.StringIO()
    mw = csv.writer(members_buf, lineterminator="\n")
    mw.writerow(["problem", "algorithm", "gain", "index", "seed", "status", "verdict", "time_to_ne",
                 "final_error", "integrated_error"])
    for cell, (sw, out) in zip(cs, jobs):
        done = sweep._load_done(Path(out) / "chunks")
        sc = scn.load(cell.file)
        verdicts: dict[str, int] = {}
        t_ne, fin, integ = [], [], []
        for i in range(sw.n_members):
            d = done[i]
            status = str(d["status"])
            t = np.asarray(d["t"], dtype=float)
            u = np.asarray(d["samples"], dtype=float)
            m = member_metrics(sc, t, u, status, spec.tolerance) if status == "ok" else \
                {"verdict": "failed", "t_ne": math.inf, "final_error": math.nan, "integrated_error": math.nan}
            verdicts[m["verdict"]] = verdicts.get(m["verdict"], 0) + 1
            t_ne.append(m["t_ne"])
            fin.append(m["final_error"])
            integ.append(m["integrated_error"])
            mw.writerow([cell.problem, cell.algorithm, f"{cell.gain:g}", i, int(d["seed"]), status, m["verdict"],
                         repr(m["t_ne"]), repr(m["final_error"]), repr(m["integrated_error"])])
        results.append(CellResult(cell, sw.n_members, verdicts, t_ne, fin, integ))
    res = BenchResult(spec, results)
    spec.out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(res.rows())
    _write(spec.out / "bench.csv", buf.getvalue())
    _write(spec.out / "members.csv", members_buf.getvalue())
    _write(spec.out / "bench.md", res.markdown())
    if renderer is not None:
        renderer.finish(res, spec.out / "bench.png", spec.out / "summary.rrd")
    else:
        figure(res, spec.out / "bench.png")
        record(res, spec.out / "summary.rrd")
    return res


def _write(path: Path, text: str) -> None:
    import os

    tmp = path.with_name(f".{path.name}.part")
    tmp.write_text(text)
    os.replace(tmp, path)


def figure(res: BenchResult, path: Path) -> None:
    """Heatmaps of the median time to the NE, problem x algorithm, one per gain."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    probs = list(dict.fromkeys(r.cell.problem for r in res.cells))
    algos = list(dict.fromkeys(r.cell.algorithm for r in res.cells))
    gains = list(dict.fromkeys(r.cell.gain for r in res.cells))
    fig, axes = plt.subplots(1, len(gains), figsize=(1.3 * len(algos) * len(gains) + 2.5, 0.55 * len(probs) + 2.2),
                             squeeze=False, layout="constrained")
    by = {(r.cell.problem, r.cell.algorithm, r.cell.gain): r for r in res.cells}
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
                txt = (f"{med:.0f} s" if math.isfinite(med) else "not\nreached") + f"\n{conv}/{r.members}"
                ax.text(j, i, txt, ha="center", va="center", fontsize=7,    # dark text on the light (short) end
                        color="white" if math.isfinite(med) and med > mid else "black")
        ax.set_xticks(range(len(algos)), algos, rotation=30, ha="right", fontsize=8)
        ax.set_yticks(range(len(probs)), probs, fontsize=8)
        ax.set_title(f"median time to the NE (gain {g:g}); converged / members", fontsize=9)
        fig.colorbar(im, ax=ax, label="s", shrink=0.8)
    import os

    tmp = path.with_name(f".{path.stem}.part.png")
    fig.savefig(tmp, dpi=150, format="png")
    os.replace(tmp, path)
    plt.close(fig)


def record(res: BenchResult, path: Path) -> None:
    """summary.rrd: the table as a document, and a bar chart of the converged members per cell
    for each problem."""
    import uuid

    import rerun as rr
    import rerun.blueprint as rrb

    probs = list(dict.fromkeys(r.cell.problem for r in res.cells))
    views = [rrb.BarChartView(origin=f"/converged/{rr.escape_entity_path_part(p)}", name=f"{p}: converged members "
                                                                                       "per algorithm")
             for p in probs]
    bp = rrb.Blueprint(rrb.Vertical(rrb.Grid(*views), rrb.TextDocumentView(origin="/table", name="bench table"),
                                    row_shares=[2, 2]), collapse_panels=True)
    tmp = path.with_name(f".{path.name}.part")
    rec = rr.RecordingStream("nesc-cosim", recording_id=uuid.uuid4())
    rec.save(str(tmp), default_blueprint=bp)
    try:
        for p in probs:
            cells = [r for r in res.cells if r.cell.problem == p]
            vals = np.array([float(r.verdicts.get("converged", 0)) for r in cells])
            rec.log(f"/converged/{rr.escape_entity_path_part(p)}", rr.BarChart(vals), static=True)
        legend = "; ".join(f"{p}: " + ", ".join(f"{k}={r.cell.algorithm}" + (f"@{r.cell.gain:g}" if len(res.spec.gains) > 1 else "")
                                                 for k, r in enumerate(x for x in res.cells if x.cell.problem == p))
                           for p in probs)
        rec.log("/table", rr.TextDocument(res.markdown() + f"\n\nBars, left to right: {legend}",
                                          media_type=rr.MediaType.MARKDOWN), static=True)
    finally:
        rec.flush()
        rec.disconnect()
    import os

    os.replace(tmp, path)
