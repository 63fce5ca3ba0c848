"""``python -m benchmarks.readme_tables OUT``: README's compact bench tables from a bench's results.

OUT is the folder of ``nesc-cosim bench SPEC`` (bench/matrix/ or bench/tuned/). From bench.csv it
prints the matrix table (per problem and algorithm "converged/members, median time to the NE",
with the diverged and failed seeds), from tuned.csv the tuned one ("median @ best gain", "+" / "-" where
the best is still at the grid's upper / lower edge, and ", ε×2" where the best multiplier of the
algorithm's own parameter is not 1), the worst agent's median regret at those cells, and per
problem the payoff-based schemes that the seeds cannot rank apart from the fastest (the median's
>= 95 % order-statistic intervals overlapping), each as README shows it; nothing is rerun, so the tables
of README's "A benchmark matrix" section come back from a bench's files in one command.
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path


def _grid(rows: list[dict], cell) -> str:
    algs = list(dict.fromkeys(r["algorithm"] for r in rows))
    probs = list(dict.fromkeys(r["problem"] for r in rows))
    by = {(r["problem"], r["algorithm"]): r for r in rows}
    out = ["| problem | " + " | ".join(algs) + " |", "|---" * (len(algs) + 1) + "|"]
    for p in probs:
        out.append(f"| {p} | " + " | ".join(cell(by[(p, a)]) if (p, a) in by else "" for a in algs) + " |")
    return "\n".join(out)


def matrix_cell(r: dict) -> str:
    med = r["time to NE median s"]
    text = f"{r['converged']}/{r['members']}, " + (f"{float(med):.0f} s" if med else "—")
    for what in ("diverged", "failed"):
        if r.get(what, "0") not in ("0", ""):
            text += f" ({r[what]} {what})"
    return text


def tuned_cell(r: dict) -> str:
    if not r["best gain"]:
        return "—"
    edge = {"high": "+", "low": "-"}.get(r["at the grid's edge"], "")
    text = f"{float(r['time to NE median s']):.0f} s @ {r['best gain']}{edge}"
    own = r.get("best own x", "")
    if own and own != "1":      # tune.own: its own parameter's multiplier where it is not the template's
        sym = {"epsilon": "ε", "washout": "washout", "reg": "reg"}.get(r["own parameter"], r["own parameter"])
        text += f", {sym}×{own}" + {"high": "+", "low": "-"}.get(r.get("at the own grid's edge", ""), "")
    return text


REGRET = "regret median (worst agent) cost s"


def regret_cell(r: dict) -> str:
    """The worst agent's median regret at the best-tuned cell (3 significant digits; the units are
    the problem's cost times s, so only a row compares)."""
    x = r.get(REGRET, "")
    return "—" if not x or not r["best gain"] else ("∞" if x == "inf" else f"{float(x):.3g}")


LOW, HIGH = "time to NE median >=95 % low s", "time to NE median >=95 % high s"


def _t(x: str) -> str:
    return "∞" if x == "inf" else f"{float(x):.0f}"


def _ranked(r: dict) -> str:
    text = f"{r['algorithm']} {float(r['time to NE median s']):.0f} s"
    return text + (f" [{_t(r[LOW])}, {_t(r[HIGH])}]" if r[LOW] else "")


def sign_test(a: list[float], b: list[float]) -> tuple[int, int, float]:
    """The paired sign test of two schemes' times on the same seeds: (seeds where b is slower, seeds
    that differ, the two-sided p). Ties (both never reached, say) are left out."""
    pairs = [(x, y) for x, y in zip(a, b) if x != y]
    n, k = len(pairs), sum(1 for x, y in pairs if y > x)
    p = min(1.0, 2.0 * sum(math.comb(n, i) for i in range(min(k, n - k) + 1)) / 2.0 ** n) if n else 1.0
    return k, n, p


def _times(members: list[dict], r: dict) -> list[float]:
    """A best cell's times to the NE by seed index (inf: never reached, or diverged)."""
    own = r.get("best own x") or "1"
    got = sorted((int(m["index"]), float(m["time_to_ne"]) if m["time_to_ne"] else math.inf) for m in members
                 if (m["problem"], m["algorithm"], m["gain"], m.get("own x") or "1")
                 == (r["problem"], r["algorithm"], r["best gain"], own))
    return [t for _, t in got]


def ranking(rows: list[dict], members: list[dict] | None = None) -> str:
    """Per problem, the fastest payoff-based scheme at its best point (median, and the median's
    >= 95 % order-statistic interval over the seeds), the payoff-based schemes whose interval
    overlaps it (these seeds do not tell them apart from it) and how many are slower beyond it.
    Overlapping intervals are the conservative reading: two that overlap may still differ. With
    ``members`` (members.csv), those of the overlapping ones that are slower on the same seeds by a
    paired sign test (p < 0.05): member i of every cell of a problem has the same seed (the same
    u(0), dither frequencies and phases, noise), so the schemes can be compared seed by seed."""
    from nesc_cosim.problems import FULL

    out = ["| problem | fastest payoff-based: median [interval] | not told apart from it | slower, intervals apart |",
           "|---|---|---|---|"]
    if members is not None:
        out = [out[0].replace(" | slower, intervals apart |", " | of these, slower on the same seeds (sign test, "
                              "p < 0.05) | slower, intervals apart |"), "|---|---|---|---|---|"]
    for p in dict.fromkeys(r["problem"] for r in rows):
        ok = [r for r in rows if r["problem"] == p and r["algorithm"] not in FULL and r["best gain"]
              and r["time to NE median s"]]
        if not ok:
            out.append(f"| {p} | — | — | — |" + (" — |" if members is not None else ""))
            continue
        ok.sort(key=lambda r: float(r["time to NE median s"]))
        best = ok[0]
        top = float(best[HIGH]) if best[HIGH] else float("inf")
        tied = [r for r in ok[1:] if not r[LOW] or float(r[LOW]) <= top]     # (no interval: not told apart)
        apart = len(ok) - 1 - len(tied)
        paired = ""
        if members is not None:
            fast = _times(members, best)
            slower = []
            for r in tied:
                k, n, pv = sign_test(fast, _times(members, r))
                if pv < 0.05 and k > n - k:
                    slower.append(f"{r['algorithm']} ({k} of {n}, p = {pv:.3f})")
            paired = " " + (", ".join(slower) or "none") + " |"
        out.append(f"| {p} | {_ranked(best)} | " + (", ".join(_ranked(r) for r in tied) or "none") + " |" + paired
                   + f" {apart} |")
    return "\n".join(out)


def tables(out: Path) -> str:
    parts = []
    if (out / "tuned.csv").is_file():
        rows = list(csv.DictReader((out / "tuned.csv").open()))
        parts.append(_grid(rows, tuned_cell))
        if rows and REGRET in rows[0]:
            parts.append(_grid(rows, regret_cell))
        if rows and LOW in rows[0]:
            members = list(csv.DictReader((out / "members.csv").open())) if (out / "members.csv").is_file() else None
            parts.append(ranking(rows, members))
    elif (out / "bench.csv").is_file():
        parts.append(_grid(list(csv.DictReader((out / "bench.csv").open())), matrix_cell))
    else:
        raise SystemExit(f"{out}: no bench.csv or tuned.csv (run nesc-cosim bench first)")
    return "\n\n".join(parts)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__.split("\n\n")[0])
    print(tables(Path(sys.argv[1])))
