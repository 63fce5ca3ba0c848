"""A sweep's figure (histograms.png) and summary recording (summary.rrd), each drawn by a
helper process that the sweep starts at its beginning: the helpers import matplotlib and rerun
(about 0.5 s each) while the chunks run, so a sweep's fixed cost is the drawing alone. Without
a helper (it failed to start or died) its output is drawn in this process.

``python -m nesc_cosim.sweep_outputs WHAT PREPARE`` is a helper: it imports PREPARE
(matplotlib or rerun), then reads one pickled job (a result and a path) from stdin, draws it
with WHAT ('figure', 'record' or 'module:function'), and exits; at EOF (the run ended without
a result) it exits quietly. The bench draws its heatmaps and summary the same way."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np

from .files import write_whole


WRITE_FAILED = "nesc-cosim-write-failed"   # a helper's last line when it could not write its output




def figure(result, path: Path, dpi: int = 200) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = result.points
    w, h = 4.2 * len(pts), 3.4
    # margins fixed in inches (constrained layout cost 0.1-0.2 s of a sweep's 0.9 s fixed cost)
    fig, axes = plt.subplots(1, len(pts), figsize=(w, h), squeeze=False,
                             gridspec_kw=dict(left=0.75 / w, right=1 - 0.15 / w, bottom=0.5 / h, top=1 - 0.62 / h,
                                              wspace=0.32))
    for ax, p in zip(axes[0], pts):
        total = max(1, int(p.counts.sum()))
        if p.counts.size:   # one artist per panel (a bar per bin costs ~0.3 ms each to draw)
            ax.stairs(p.counts / total, p.edges, fill=True, color="#4c72b0")
        ax.set_title(p.label, fontsize=10)
        ax.set_xlabel(result.spec.label)
        ax.set_ylabel("frequency")
        ax.text(0.02, 0.97, f"mean {p.mean:.4g}\nstd {p.std:.3g}\n{p.members - p.failed} runs",
                transform=ax.transAxes, va="top", fontsize=8)
    fig.suptitle(f"{Path(result.spec.scenario).stem}: {result.spec.label} over the last "
                 f"{result.spec.window:g} s, sampled every {result.spec.sample_every:g} s, bins of "
                 f"{result.spec.bin_width:g}", fontsize=10)
    fmt = Path(path).suffix.lstrip(".") or "png"
    write_whole(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=fmt))
    plt.close(fig)


def histogram_path(label: str) -> str:
    """The entity of a grid point's histogram: named by the point (the viewer's legend reads it)."""
    import rerun as rr

    return "/histogram/" + rr.escape_entity_path_part(label)


TABLES = "/tables/"      # a summary recording's tables as CSV text (no view shows them; export writes them)


def csv_text(rows: list[list[str]]) -> str:
    import csv
    import io

    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()


def log_tables(rec, tables: dict[str, list[list[str]]]) -> None:
    """Each table (header row first) as a CSV text document under TABLES + its name."""
    import rerun as rr

    for name, rows in tables.items():
        rec.log(TABLES + name, rr.TextDocument(csv_text(rows), media_type=rr.MediaType.TEXT), static=True)


def record(result, path: Path) -> None:
    import rerun as rr
    import rerun.blueprint as rrb

    q = result.spec.label
    # one histogram per view, named in its title: no legend (it would show the entity's escaped path)
    views = [rrb.BarChartView(origin=histogram_path(p.label), name=f"{q}: {p.label}",
                              plot_legend=rrb.PlotLegend(visible=False)) for p in result.points]
    bp = rrb.Blueprint(rrb.Vertical(rrb.Grid(*views), rrb.TextDocumentView(origin="/summary", name="summary"),
                                    row_shares=[4, 1]), collapse_panels=True)

    def write(tmp: Path) -> None:
        rec = rr.RecordingStream("nesc-cosim", recording_id=uuid.uuid4())
        rec.save(str(tmp), default_blueprint=bp)
        try:
            for p in result.points:
                centers = (p.edges[:-1] + p.edges[1:]) / 2 if p.counts.size else np.zeros(0)
                rec.log(histogram_path(p.label),
                        rr.BarChart(p.counts.astype(np.float64).copy(), abscissa=centers.copy(),
                                    widths=np.full(len(centers), result.spec.bin_width, np.float32)), static=True)
            rec.log("/summary", rr.TextDocument(f"```\n{result.table()}\n```\n\nEach bar chart: {q} (x) against "
                                                f"the number of samples in the bin (y).",
                                                media_type=rr.MediaType.MARKDOWN), static=True)
            log_tables(rec, {"points": result.rows(), "histograms": result.histogram_rows()})
        finally:
            rec.flush()
            rec.disconnect()

    write_whole(path, write)


DRAW = {"figure": figure, "record": record}
# what each helper imports while it waits: matplotlib for figures, rerun for recordings
PREPARE = {"figure": "matplotlib", "record": "rerun"}


def _resolve(what: str):
    """A drawing function by name: 'figure', 'record', or 'module:function'."""
    if what in DRAW:
        return DRAW[what]
    import importlib

    mod, _, fn = what.partition(":")
    return getattr(importlib.import_module(mod), fn)


class Renderer:
    """The helpers, started early; ``finish`` hands them the result and waits. ``jobs`` maps a
    drawing function's name to what its helper imports ("matplotlib" or "rerun")."""

    def __init__(self, jobs: dict[str, str] | None = None, *, start: bool = True) -> None:
        self.jobs = dict(PREPARE if jobs is None else jobs)
        self.procs: dict[str, subprocess.Popen] = {}
        self.started = False
        if start:
            self.start()

    def start(self) -> None:
        """Start the helpers (once). A sweep starts them when a core falls idle: at its tail,
        when fewer chunks remain than workers (or at once for a sweep that small)."""
        if self.started:
            return
        self.started = True
        for what, prepare in self.jobs.items():
            try:
                self.procs[what] = subprocess.Popen([sys.executable, "-m", "nesc_cosim.sweep_outputs", what, prepare],
                                                    stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                                    stderr=subprocess.PIPE)
            except OSError:
                pass

    def finish(self, result, *paths: Path) -> None:
        """Draw ``result``: the i-th job to ``paths[i]``."""
        targets = dict(zip(self.jobs, paths))
        procs, self.procs = self.procs, {}
        for what, proc in procs.items():
            try:
                pickle.dump((result, str(targets[what])), proc.stdin)
                proc.stdin.close()
            except (OSError, pickle.PicklingError):
                pass
        for what in self.jobs:
            proc = procs.get(what)
            if proc is not None:
                err = proc.stderr.read().decode("utf-8", "replace").strip()
                if proc.wait() == 0:
                    continue
                last = err.splitlines()[-1] if err else f"exit code {proc.returncode}"
                if last.startswith(WRITE_FAILED):
                    _, errno, strerror, filename = last.split("\t", 3)
                    raise OSError(int(errno), strerror, filename)
                print(f"nesc-cosim: note: the {what} helper failed ({last}); drawing it here", file=sys.stderr)
            _resolve(what)(result, Path(targets[what]))

    def close(self) -> None:
        """No result (the run failed): the helpers see EOF and end."""
        procs, self.procs = self.procs, {}
        for proc in procs.values():
            try:
                proc.stdin.close()
            except OSError:
                pass
            proc.wait()


def _die_with_parent() -> None:
    import ctypes
    import signal

    try:
        ctypes.CDLL(None).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG: a killed sweep leaves no helper
    except (OSError, AttributeError):   # pragma: no cover - not Linux
        pass


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[1] not in ("matplotlib", "rerun"):
        print("usage: python -m nesc_cosim.sweep_outputs figure|record|module:function matplotlib|rerun",
              file=sys.stderr)
        return 2
    what, prepare = argv
    _die_with_parent()
    if "pandas" not in sys.modules and not os.environ.get("NESC_COSIM_PANDAS"):
        from .cli import _NoPandas

        sys.meta_path.insert(0, _NoPandas())   # (rerun's arrays would import it: see cli._NoPandas)
    try:   # the chunks come first: the helper's imports take the CPU they leave idle
        os.nice(10)
    except OSError:
        pass
    if prepare == "matplotlib":
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt   # imported now, while the sweep runs

        warm = plt.figure(figsize=(2, 1), layout="constrained")   # and the fonts loaded, the first draw made
        warm.add_subplot().set_title("mean 0.123")
        warm.canvas.draw()
        plt.close(warm)
    else:
        import rerun  # noqa: F401
        import rerun.blueprint  # noqa: F401
    try:
        result, path = pickle.load(sys.stdin.buffer)
    except EOFError:
        return 0
    try:
        _resolve(what)(result, Path(path))
    except OSError as exc:   # a full disk, say: the parent reports it, drawing it again would fail alike
        print(f"{WRITE_FAILED}\t{exc.errno}\t{exc.strerror}\t{exc.filename or path}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
