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


def trailing_mean(v, k: int) -> np.ndarray:
    """At every sample, the mean of the last k samples (fewer at the start), along axis 0: u over
    a dither period, so that an ESC's ripple does not count as its error."""
    v = np.asarray(v, dtype=float)
    c = np.cumsum(np.concatenate([np.zeros((1,) + v.shape[1:]), v]), axis=0)
    idx = np.arange(1, len(v) + 1)
    lo = np.maximum(0, idx - k)
    return (c[idx] - c[lo]) / (idx - lo).reshape((-1,) + (1,) * (v.ndim - 1))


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
    with np.errstate(all="ignore"):    # a diverged run has huge actions: its error is inf, not a warning
        return np.linalg.norm(u[..., known] - ne[known], axis=-1)


class Accumulator:
    """The summary of one member, fed rows as they come (a supervised run streams them): it keeps
    only the rows of the analysis window and what the time to 1 % needs, so its memory does not
    grow with the run."""

    def __init__(self, sc: Scenario, member: int = 0):
        self.sc, self.member = sc, member
        n = len(sc.agents)
        self.ne = np.array(sc.nash) if sc.nash is not None else np.full(n, np.nan)
        self.known = ~np.isnan(self.ne)
        self.tol = 0.01 * max(float(np.linalg.norm(self.ne[self.known])), 1e-12) if self.known.any() else math.inf
        dt = sc.record.every * sc.step
        self.keep = int(min(sc.analysis_window, sc.stop_time - sc.start_time) / dt) + 3
        self.t_parts: list[np.ndarray] = []
        self.u_parts: list[np.ndarray] = []
        self.kept = 0
        self.first_t: float | None = None
        self.ttc: float | None = None
        self.pending = False        # the last row seen was outside the 1 % band
        self.rows = 0

    def add(self, t: np.ndarray, u: np.ndarray) -> None:
        """Rows of times t (r,) and actions u (r, agents)."""
        if not len(t):
            return
        if self.first_t is None:
            self.first_t = float(t[0])
        self.rows += len(t)
        if self.sc.nash is not None:   # the time to 1 %: the first row of the last stretch inside the band
            err = ne_error(self.sc, u)
            outside = np.nonzero(err > self.tol)[0]
            if outside.size:
                last = int(outside[-1])
                self.ttc = float(t[last + 1]) if last + 1 < len(t) else None
                self.pending = last + 1 == len(t)
            elif self.ttc is None:
                self.ttc = float(t[0])
                self.pending = False
        self.t_parts.append(np.asarray(t, float).copy())
        self.u_parts.append(np.asarray(u, float).copy())
        self.kept += len(t)
        while self.kept - len(self.t_parts[0]) >= self.keep:
            self.kept -= len(self.t_parts.pop(0))
            self.u_parts.pop(0)

    def finish(self, result: Result) -> "Summary":
        sc = self.sc
        n = len(sc.agents)
        t = np.concatenate(self.t_parts) if self.t_parts else np.zeros(0)
        u = np.concatenate(self.u_parts) if self.u_parts else np.zeros((0, n))
        win = t >= t[-1] - sc.analysis_window - 1e-9 if len(t) else np.zeros(0, bool)
        if result.final:
            final_u = result.final["u"][self.member]
        else:  # the process died: the last recorded row is the last state known
            final_u = u[-1] if len(u) else np.full(n, np.nan)
        agents = []
        with np.errstate(all="ignore"):
            for j, a in enumerate(sc.agents):
                seg = u[win, j]
                agents.append(AgentSummary(a.name, float(final_u[j]), float(seg.mean()) if seg.size else math.nan,
                                           float(seg.std()) if seg.size else math.nan, float(self.ne[j])))
        mean_u = np.array([a.mean for a in agents])
        ttc = self.ttc if sc.nash is not None and self.rows and not self.pending else None
        verdict, reason = judge(sc, result.status, u[win], mean_u, self.ne)
        return Summary(title=sc.title, status=result.status, message=result.message, time=result.time,
                       agents=agents, verdict=verdict, verdict_reason=reason,
                       ne_error=float(ne_error(sc, final_u)), ne_error_mean=float(ne_error(sc, mean_u)),
                       time_to_1pct=ttc, resolution=sc.record.every * sc.step,
                       window=min(sc.analysis_window, sc.stop_time - sc.start_time))


def summarize(sc: Scenario, trace: Trace, result: Result, member: int = 0) -> Summary:
    """The summary of a whole trace (in-process runs, sweeps' member recordings, tests)."""
    acc = Accumulator(sc, member)
    acc.add(trace.t[: trace.rows], trace.column("u")[:, member, :])
    return acc.finish(result)


def judge(sc: Scenario, status: str, u_window: np.ndarray, mean_u: np.ndarray, ne: np.ndarray) -> tuple[str, str]:
    """converged: the window mean within tolerance of the NE and the window's spread of u below the
    spread bound (both relative to max(|u*|, 1)); else not converged, with the distance; or no NE known."""
    known = ~np.isnan(ne)
    if sc.nash is None or not known.any():
        return NO_NE, "the scenario gives no [nash] and the solver found none"
    scale = max(float(np.linalg.norm(ne[known])), 1.0)
    if status != "ok" or not len(u_window):
        return NOT_CONVERGED, f"the run did not finish ({status})"
    with np.errstate(all="ignore"):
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
