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
import sys
from pathlib import Path

from nesc_cosim.bench import APART, FASTEST, MEDIAN_HEAD, NOT_APART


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


LOW, HIGH = MEDIAN_HEAD
MEDIAN = "time to NE median s"


def _t(x: str) -> str:
    return "∞" if x == "inf" else f"{float(x):.0f}"


def _ranked(r: dict) -> str:
    text = f"{r['algorithm']} {float(r[MEDIAN]):.0f} s"
    return text + (f" [{_t(r[LOW])}, {_t(r[HIGH])}]" if r[LOW] else "")


def ranking(problems: list[str], ranked: list[dict]) -> str:
    """README's form of ranking.csv (bench.ranking_rows): per problem the fastest payoff-based
    scheme (median [interval]), those its interval does not tell apart from it, which of these are
    slower on the same seeds by the paired sign test (p < 0.05), and how many are slower with
    their intervals apart; "—" for a problem where no payoff-based scheme has a best point."""
    out = ["| problem | fastest payoff-based: median [interval] | not told apart from it | of these, slower on the "
           "same seeds (sign test, p < 0.05) | slower, intervals apart |", "|---|---|---|---|---|"]
    for p in problems:
        rows = [r for r in ranked if r["problem"] == p]
        fast = [r for r in rows if r["against the fastest"] == FASTEST]
        if not fast:
            out.append(f"| {p} | — | — | — | — |")
            continue
        tied = [r for r in rows if r["against the fastest"] == NOT_APART]
        paired = [f"{r['algorithm']} ({r['slower seeds']} of {r['differing seeds']}, p = {float(r['sign test p']):.3f})"
                  for r in tied if float(r["sign test p"]) < 0.05
                  and int(r["slower seeds"]) > int(r["differing seeds"]) - int(r["slower seeds"])]
        apart = sum(1 for r in rows if r["against the fastest"] == APART)
        out.append(f"| {p} | {_ranked(fast[0])} | " + (", ".join(_ranked(r) for r in tied) or "none") + " | "
                   + (", ".join(paired) or "none") + f" | {apart} |")
    return "\n".join(out)


def tables(out: Path) -> str:
    parts = []
    if (out / "tuned.csv").is_file():
        rows = list(csv.DictReader((out / "tuned.csv").open()))
        parts.append(_grid(rows, tuned_cell))
        if rows and REGRET in rows[0]:
            parts.append(_grid(rows, regret_cell))
        if (out / "ranking.csv").is_file():
            parts.append(ranking(list(dict.fromkeys(r["problem"] for r in rows)),
                                 list(csv.DictReader((out / "ranking.csv").open()))))
    elif (out / "bench.csv").is_file():
        parts.append(_grid(list(csv.DictReader((out / "bench.csv").open())), matrix_cell))
    else:
        raise SystemExit(f"{out}: no bench.csv or tuned.csv (run nesc-cosim bench first)")
    return "\n\n".join(parts)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__.split("\n\n")[0])
    print(tables(Path(sys.argv[1])))
