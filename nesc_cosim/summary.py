"""What a run comes to: final actions, the analysis-window statistics, the
Nash-equilibrium error and the time to come within 1 % of the NE."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .master import Result, Trace
from .scenario import Scenario


def format_table(rows: list[tuple]) -> str:
    """Plain-text table: the first row is the header, first column left-aligned, the rest right."""
    rows = [tuple(str(c) for c in r) for r in rows]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


@dataclass
class AgentSummary:
    name: str
    final: float
    mean: float       # over the analysis window
    std: float
    nash: float       # nan where unknown


CONVERGED, NOT_CONVERGED, NO_NE = "converged", "not converged", "no NE known"


@dataclass
class Summary:
    title: str
    status: str
    message: str
    time: float
    agents: list[AgentSummary]
    verdict: str               # converged | not converged | no NE known
    verdict_reason: str        # the numbers behind it, one line
    ne_error: float            # ||u(T) - u*|| over the agents with a known NE; nan where none
    ne_error_mean: float       # ||mean_window(u) - u*||
    time_to_1pct: float | None # first recorded time after which ||u - u*|| <= 1 % ||u*|| for good
    resolution: float          # the recording's time resolution (bounds time_to_1pct's accuracy)
    window: float

    def rows(self) -> list[tuple[str, ...]]:
        """The per-agent table, header first."""
        rows = [("agent", "final u", f"mean (last {self.window:g} s)", "std", "NE", "mean - NE")]
        for a in self.agents:
            ne = "" if math.isnan(a.nash) else f"{a.nash:.6g}"
            err = "" if math.isnan(a.nash) else f"{a.mean - a.nash:+.3g}"
            rows.append((a.name, f"{a.final:.6g}", f"{a.mean:.6g}", f"{a.std:.3g}", ne, err))
        return rows

    def notes(self) -> list[str]:
        """The lines under the table: status, NE error, time to 1 %."""
        lines = [f"status: {self.status} at t = {self.time:g} s" + (f" ({self.message})" if self.message else ""),
                 f"verdict: {self.verdict} ({self.verdict_reason})"]
        if not math.isnan(self.ne_error):
            ttc = ("not reached" if self.time_to_1pct is None
                   else f"{self.time_to_1pct:g} s (recorded every {self.resolution:g} s)")
            lines.append(f"NE error |u(T) - u*| = {self.ne_error:.4g}; |mean - u*| = {self.ne_error_mean:.4g}; "
                         f"within 1 % of the NE from {ttc}")
        return lines

    def table(self) -> str:
        return format_table(self.rows()) + "\n\n" + "\n".join(self.notes())

    def markdown(self) -> str:
        """The summary for the viewer's text panel: a real table, which wraps better than text."""
        head, *body = self.rows()
        md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        md += ["| " + " | ".join(r) + " |" for r in body]
        return f"# {self.title}\n\n" + "\n".join(md) + "\n\n" + "\n\n".join(self.notes()) + "\n"


def ne_error(sc: Scenario, u: np.ndarray) -> np.ndarray:
    """||u - u*|| over the agents whose NE is known; u has agents on its last axis."""
    if sc.nash is None:
        return np.full(u.shape[:-1], np.nan)
    ne = np.array(sc.nash)
    known = ~np.isnan(ne)
    return np.linalg.norm(u[..., known] - ne[known], axis=-1)


def summarize(sc: Scenario, trace: Trace, result: Result, member: int = 0) -> Summary:
    t = trace.t[: trace.rows]
    u = trace.column("u")[:, member, :]
    if len(t):
        win = t >= t[-1] - sc.analysis_window - 1e-9
    else:
        win = np.zeros(0, bool)
    if result.final:
        final_u = result.final["u"][member]
    else:  # the process died: the last recorded row is the last state known
        final_u = u[-1] if len(u) else np.full(len(sc.agents), np.nan)
    agents = []
    ne = np.array(sc.nash) if sc.nash is not None else np.full(len(sc.agents), np.nan)
    for j, a in enumerate(sc.agents):
        seg = u[win, j]
        agents.append(AgentSummary(a.name, float(final_u[j]),
                                   float(seg.mean()) if seg.size else math.nan,
                                   float(seg.std()) if seg.size else math.nan, float(ne[j])))
    err_t = ne_error(sc, u)
    final_err = float(ne_error(sc, final_u))
    mean_u = np.array([a.mean for a in agents])
    ttc = None
    if sc.nash is not None and len(t):
        known = ~np.isnan(ne)
        tol = 0.01 * max(float(np.linalg.norm(ne[known])), 1e-12)
        outside = np.nonzero(err_t > tol)[0]
        if not outside.size:
            ttc = float(t[0])
        elif outside[-1] + 1 < len(t):
            ttc = float(t[outside[-1] + 1])
    verdict, reason = judge(sc, result.status, u[win], mean_u, ne)
    return Summary(title=sc.title, status=result.status, message=result.message, time=result.time, agents=agents,
                   verdict=verdict, verdict_reason=reason,
                   ne_error=final_err, ne_error_mean=float(ne_error(sc, mean_u)), time_to_1pct=ttc,
                   resolution=sc.record.every * sc.step,
                   window=min(sc.analysis_window, sc.stop_time - sc.start_time))


def judge(sc: Scenario, status: str, u_window: np.ndarray, mean_u: np.ndarray, ne: np.ndarray) -> tuple[str, str]:
    """converged: the window mean within tolerance of the NE and the window's spread of u below the
    spread bound (both relative to max(|u*|, 1)); else not converged, with the distance; or no NE known."""
    known = ~np.isnan(ne)
    if sc.nash is None or not known.any():
        return NO_NE, "the scenario gives no [nash] and the solver found none"
    scale = max(float(np.linalg.norm(ne[known])), 1.0)
    if status != "ok" or not len(u_window):
        return NOT_CONVERGED, f"the run did not finish ({status})"
    dist = float(np.linalg.norm(mean_u[known] - ne[known]))
    dev = u_window[:, known] - mean_u[known]
    spread = float(np.sqrt((dev ** 2).sum(axis=1).mean()))     # RMS distance from the window mean
    tol, sp = sc.tolerance * scale, sc.spread * scale
    numbers = (f"|mean - u*| = {dist:.3g} against {tol:.3g}, spread {spread:.3g} against {sp:.3g}, over the last "
               f"{min(sc.analysis_window, sc.stop_time - sc.start_time):g} s")
    if not (np.isfinite(dist) and np.isfinite(spread)):
        return NOT_CONVERGED, "the actions are not finite"
    if dist <= tol and spread <= sp:
        return CONVERGED, numbers
    return NOT_CONVERGED, numbers
