"""A sweep's figure (histograms.png) and summary recording (summary.rrd), each drawn by a
helper process that the sweep starts at its beginning: the helpers import matplotlib and rerun
(about 0.5 s each) while the chunks run, so a sweep's fixed cost is the drawing alone. Without
a helper (it failed to start or died) its output is drawn in this process.

``python -m nesc_cosim.sweep_outputs figure|record`` is a helper: it imports, then reads one
pickled job (the sweep's result and the path) from stdin, draws, and exits; at EOF (the sweep
ended without a result) it exits quietly."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np


def _atomic(path: Path, write) -> None:
    """``write(tmp)`` then rename: a reader sees the old file or the whole new one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def figure(result, path: Path, dpi: int = 200) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = result.points
    fig, axes = plt.subplots(1, len(pts), figsize=(4.2 * len(pts), 3.4), squeeze=False, layout="constrained")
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
    _atomic(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=fmt))
    plt.close(fig)


def histogram_path(label: str) -> str:
    """The entity of a grid point's histogram: named by the point (the viewer's legend reads it)."""
    import rerun as rr

    return "/histogram/" + rr.escape_entity_path_part(label)


def record(result, path: Path) -> None:
    import rerun as rr
    import rerun.blueprint as rrb

    q = result.spec.label
    views = [rrb.BarChartView(origin=histogram_path(p.label), name=f"{q}: {p.label}") for p in result.points]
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
        finally:
            rec.flush()
            rec.disconnect()

    _atomic(path, write)


DRAW = {"figure": figure, "record": record}


class Renderer:
    """The helpers, started early; ``finish`` hands them the result and waits."""

    def __init__(self) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        for what in DRAW:
            try:
                self.procs[what] = subprocess.Popen([sys.executable, "-m", "nesc_cosim.sweep_outputs", what],
                                                    stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                                    stderr=subprocess.PIPE)
            except OSError:
                pass

    def finish(self, result, png: Path, rrd: Path) -> None:
        paths = {"figure": png, "record": rrd}
        procs, self.procs = self.procs, {}
        for what, proc in procs.items():
            try:
                pickle.dump((result, str(paths[what])), proc.stdin)
                proc.stdin.close()
            except (OSError, pickle.PicklingError):
                pass
        for what in DRAW:
            proc = procs.get(what)
            if proc is not None:
                err = proc.stderr.read().decode("utf-8", "replace").strip()
                if proc.wait() == 0:
                    continue
                last = err.splitlines()[-1] if err else f"exit code {proc.returncode}"
                print(f"nesc-cosim: note: the sweep's {what} helper failed ({last}); drawing it here",
                      file=sys.stderr)
            DRAW[what](result, paths[what])

    def close(self) -> None:
        """No result (the sweep failed): the helpers see EOF and end."""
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
    what = argv[0] if argv else ""
    if what not in DRAW:
        print(f"usage: python -m nesc_cosim.sweep_outputs {'|'.join(DRAW)}", file=sys.stderr)
        return 2
    _die_with_parent()
    if what == "figure":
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
    DRAW[what](result, Path(path))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
