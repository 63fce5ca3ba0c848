"""``python -m benchmarks.replicates A B``: how far two draws of the same tuned bench agree.

A and B are the folders of ``nesc-cosim bench SPEC`` and ``nesc-cosim bench SPEC --seed N`` (the
same spec, every cell's seeds drawn from another seed). From their tuned.csv and B's bench.csv it
prints what README's "A second draw of the seeds" reports: per (problem, algorithm) whether both
draws found a best point and the same one, how much the best median time to the NE moved, whether
B's median lies in A's >= 95 % interval and whether the intervals overlap; then A's best points
evaluated on B's seeds (B ran every point of the grid): the ratio of B's median there to A's, which
is the optimism of picking the fastest of a grid on the seeds that also report it. Nothing is
rerun.
"""

from __future__ import annotations

import csv
import math
import statistics
import sys
from pathlib import Path

from benchmarks.readme_tables import HIGH, LOW, MEDIAN


def _rows(path: Path) -> list[dict]:
    if not path.is_file():
        raise SystemExit(f"{path}: not there (run nesc-cosim bench first; a tuned spec writes tuned.csv)")
    return list(csv.DictReader(path.open()))


def _t(x: str) -> float:
    return math.inf if x in ("", "inf") else float(x)


def _point(r: dict) -> tuple:
    return r["best gain"], r.get("best own x") or "1"


def compare(a: Path, b: Path) -> dict:
    """The figures, as numbers (the test reads them)."""
    ta = {(r["problem"], r["algorithm"]): r for r in _rows(a / "tuned.csv")}
    tb = {(r["problem"], r["algorithm"]): r for r in _rows(b / "tuned.csv")}
    cells_b = {(r["problem"], r["algorithm"], r["gain"], r.get("own x") or "1"): r for r in _rows(b / "bench.csv")}
    out = {"pairs": len(ta), "neither": 0, "one only": [], "both": 0, "same point": 0, "changes": [],
           "inside": 0, "overlap": 0, "with interval": 0, "ratios": [], "not run in B": [], "diverged in B": []}
    for key, ra in ta.items():
        rb = tb.get(key)
        has_a, has_b = bool(ra["best gain"]), rb is not None and bool(rb["best gain"])
        if has_a:           # A's best point on B's seeds
            cb = cells_b.get((*key, *_point(ra)))
            if cb is None:
                out["not run in B"].append(key)
            else:
                out["ratios"].append((_t(cb[MEDIAN]) / _t(ra[MEDIAN]), key))
                if cb["diverged"] not in ("", "0") or cb["failed"] not in ("", "0"):
                    out["diverged in B"].append((key, cb["diverged"] or cb["failed"]))
        if not has_a and not has_b:
            out["neither"] += 1
            continue
        if not (has_a and has_b):
            out["one only"].append(key)
            continue
        out["both"] += 1
        out["same point"] += _point(ra) == _point(rb)
        ma, mb = _t(ra[MEDIAN]), _t(rb[MEDIAN])
        out["changes"].append((abs(mb / ma - 1.0), key))
        if ra[LOW] and rb[LOW]:
            out["with interval"] += 1
            out["inside"] += _t(ra[LOW]) <= mb <= _t(ra[HIGH])
            out["overlap"] += _t(ra[LOW]) <= _t(rb[HIGH]) and _t(rb[LOW]) <= _t(ra[HIGH])
    return out


def report(a: Path, b: Path) -> str:
    c = compare(a, b)
    ch = sorted(x for x, _ in c["changes"])
    rs = sorted(c["ratios"])
    finite = [r for r, _ in rs if math.isfinite(r)]
    lines = [f"{a} against {b}: {c['pairs']} (problem, algorithm) pairs",
             f"best point in neither: {c['neither']}; in one only: {len(c['one only'])} "
             f"({', '.join('/'.join(k) for k in c['one only']) or '-'}); in both: {c['both']}, the same one: "
             f"{c['same point']}"]
    if ch:
        lines.append(f"|change| of the best median: median {100 * statistics.median(ch):.1f} %, 90th percentile "
                     f"{100 * ch[min(len(ch) - 1, int(0.9 * len(ch)))]:.1f} %, largest {100 * ch[-1]:.0f} %")
    if c["with interval"]:
        lines.append(f"B's median inside A's interval: {c['inside']} of {c['with interval']}; the intervals overlap: "
                     f"{c['overlap']}")
    if rs:
        geo = math.exp(statistics.mean(math.log(r) for r in finite)) if finite else math.nan
        lines.append(f"A's best points on B's seeds ({len(rs)}; not run in B: {len(c['not run in B'])}): B's median / "
                     f"A's, geometric mean {geo:.3f}, median {statistics.median(r for r, _ in rs):.3f}; slower "
                     f"{sum(r > 1 for r, _ in rs)}, faster {sum(r < 1 for r, _ in rs)}, never reached "
                     f"{sum(not math.isfinite(r) for r, _ in rs)}; largest "
                     + ", ".join(f"{'/'.join(k)} {r:.2f}" for r, k in reversed(rs[-3:])))
        lines.append("a seed diverged or failed in B at A's best point: "
                     + (", ".join(f"{'/'.join(k)} ({n})" for k, n in c["diverged in B"]) or "none"))
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__.split("\n\n")[0])
    print(report(Path(sys.argv[1]), Path(sys.argv[2])))
