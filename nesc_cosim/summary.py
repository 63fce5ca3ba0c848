"""What a run comes to: final actions, the analysis-window statistics, the verdict, the
distance to the NE and the time to the NE, all from the run's full-rate metrics
(nesc_cosim/metrics.py), never from the decimated recording."""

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
    mean: float        # exact mean of u over the analysis window (every step)
    std: float         # RMS spread of u about that mean
    nash: float        # nan where unknown
    ripple_rms: float = math.nan   # RMS of u about its dither-period average, over the window
    ripple_pp: float = math.nan    # peak-to-peak of the same
    bias: float = math.nan         # the window mean of the period average minus u*
    unit: str = ""
    regret: float = math.nan       # integral of J_i(t) - J_i(u*) over the run (metrics: the cost integral)
    regret_unit: str = ""          # the cost's unit times s


CONVERGED, NOT_CONVERGED, NO_NE, CANNOT_JUDGE = "converged", "not converged", "no NE known", "cannot judge"
MIN_PERIODS = 3.0      # a window holds at least this many periods of the slowest dither to be judged


@dataclass
class Summary:
    title: str
    status: str
    message: str
    time: float
    agents: list[AgentSummary]
    verdict: str               # converged | not converged | no NE known | cannot judge
    verdict_reason: str        # the numbers behind it, one line
    ne_error: float            # normalised distance of the period-averaged u(T) to the NE set; nan where none
    ne_error_mean: float       # the largest such distance over the analysis window
    time_to_ne: float | None   # the first time after which the period average stays within tolerance
    window: float
    tolerance: float = 0.01
    periods: float = math.inf  # periods of the slowest dither in the window
    integrated_error: float = math.nan   # the normalised distance integrated over the run (distance x s)
    nash_set: bool = False     # the NE is a set (analysis.nash_directions)
    regret_note: str = ""      # why there are no regrets (the cost at the NE could not be had)

    @property
    def time_to_1pct(self) -> float | None:   # the earlier name
        return self.time_to_ne

    def rows(self) -> list[tuple[str, ...]]:
        """The per-agent table, header first."""
        rows = [("agent", "final u", f"mean (last {self.window:g} s)", "spread", "ripple (p-p)", "NE", "bias",
                 "regret")]
        for a in self.agents:
            ne = "" if math.isnan(a.nash) else f"{a.nash:.6g}"
            bias = "" if math.isnan(a.bias) else f"{a.bias:+.3g}"
            regret = "" if math.isnan(a.regret) else f"{a.regret:.4g}" + (f" {a.regret_unit}" if a.regret_unit else "")
            unit = f" {a.unit}" if a.unit else ""
            rows.append((a.name, f"{a.final:.6g}{unit}", f"{a.mean:.6g}", f"{a.std:.3g}", f"{a.ripple_pp:.3g}", ne,
                         bias, regret))
        return rows

    def notes(self) -> list[str]:
        """The lines under the table: status, verdict, distance, time to the NE."""
        lines = [f"status: {self.status} at t = {self.time:g} s" + (f" ({self.message})" if self.message else ""),
                 f"verdict: {self.verdict} ({self.verdict_reason})"]
        if not math.isnan(self.ne_error):
            ttc = ("not reached (still outside at the end)" if self.time_to_ne is None
                   else f"{self.time_to_ne:g} s")
            what = "the NE set" if self.nash_set else "the NE"
            lines.append(f"NE error (the period-averaged u's distance to {what}, per coordinate over its scale): "
                         f"{self.ne_error:.3g} at the end, at most {self.ne_error_mean:.3g} over the window; "
                         f"within {100 * self.tolerance:g} % from {ttc}")
        if any(not math.isnan(a.regret) for a in self.agents):
            lines.append("regret: the integral of each agent's cost minus its cost at the NE (a payoff: at the NE "
                         "minus now), over the run")
        elif self.regret_note:
            lines.append(self.regret_note)
        return lines

    def table(self) -> str:
        return format_table(self.rows()) + "\n\n" + "\n".join(self.notes())

    def markdown(self) -> str:
        """The summary for the viewer's text panel: a real table, which wraps better than text."""
        head, *body = self.rows()
        md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        md += ["| " + " | ".join(r) + " |" for r in body]
        return f"# {self.title}\n\n" + "\n".join(md) + "\n\n" + "\n\n".join(self.notes()) + "\n"

    def as_dict(self) -> dict:
        """Plain data (JSON): what a recording and an export carry beside the trajectories."""
        def num(x):
            return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x

        return {"title": self.title, "status": self.status, "message": self.message, "time": self.time,
                "verdict": self.verdict, "verdict_reason": self.verdict_reason, "tolerance": self.tolerance,
                "window": self.window, "periods_in_window": num(self.periods), "time_to_ne": num(self.time_to_ne),
                "distance_final": num(self.ne_error), "distance_window": num(self.ne_error_mean),
                "integrated_error": num(self.integrated_error), "nash_set": self.nash_set,
                "agents": [{"name": a.name, "unit": a.unit, "nash": num(a.nash), "final": num(a.final),
                            "mean": num(a.mean), "spread": num(a.std), "ripple_rms": num(a.ripple_rms),
                            "ripple_pp": num(a.ripple_pp), "bias": num(a.bias), "regret": num(a.regret),
                            "regret_unit": a.regret_unit} for a in self.agents]}


def ne_error(sc: Scenario, u: np.ndarray) -> np.ndarray:
    """||u - u*|| over the agents whose NE is known; u has agents on its last axis."""
    if sc.nash is None:
        return np.full(u.shape[:-1], np.nan)
    ne = np.array(sc.nash)
    known = ~np.isnan(ne)
    with np.errstate(all="ignore"):    # a diverged run has huge actions: its error is inf, not a warning
        return np.linalg.norm(u[..., known] - ne[known], axis=-1)


def member(metrics: dict, m: int) -> dict:
    """One member's entries of a Result's metrics (or of a sweep chunk's)."""
    return {k: v[m] for k, v in metrics.items()}


def time_to_ne(sc: Scenario, mm: dict) -> float | None:
    """From one member's metrics: the first time after which the period-averaged u stays within the
    tolerance of the NE set; None where it is outside at the end (or the NE is unknown)."""
    last, steps = int(mm["last_out"]), int(mm["steps"])
    if last < -1 or last >= steps:
        return None
    return sc.start_time + (last + 1) * sc.step


def verdict(sc: Scenario, status: str, mm: dict | None) -> tuple[str, str]:
    """The one definition of convergence, for run, sweep and bench alike: the dither-period average
    of u stays within ``tolerance`` (per coordinate, over its scale) of the NE set over the whole
    analysis window, i.e. the time to the NE is at most the window's start; with
    ``analysis.spread``, the window's RMS spread of u (over the scale) is also at most that."""
    from .metrics import periods_in_window, window_steps

    if sc.nash is None or all(math.isnan(v) for v in sc.nash):
        return NO_NE, "the scenario gives no [nash] and the solver found none"
    if status != "ok" or mm is None:
        return NOT_CONVERGED, f"the run did not finish ({status})"
    periods = periods_in_window(sc)
    if periods < MIN_PERIODS:
        shown = f"{periods:.3g}" if float(f"{periods:.3g}") < MIN_PERIODS else f"{periods:.6f}".rstrip("0")
        return CANNOT_JUDGE, (f"the window holds {shown} periods of the slowest dither; at least "
                              f"{MIN_PERIODS:g} are needed (a longer analysis.window or run)")
    dist = float(mm["dist_window"])
    t_ne = time_to_ne(sc, mm)
    numbers = (f"period-averaged u within {dist:.3g} of the NE{' set' if sc.nash_directions else ''} over the last "
               f"{window_steps(sc) * sc.step:g} s, against {sc.tolerance:g}")
    if not math.isfinite(dist):
        return NOT_CONVERGED, "the actions are not finite"
    if t_ne is None or int(mm["last_out"]) >= sc.n_steps - window_steps(sc):
        when = "" if t_ne is None else f"; inside only from t = {t_ne:g} s, after the window's start"
        return NOT_CONVERGED, numbers + when
    if sc.spread is not None:
        known = ~np.isnan(np.array(sc.nash, dtype=float))
        sp = float(np.max((mm["spread"] / mm["scale"])[known]))
        numbers += f"; spread {sp:.3g} against {sc.spread:g}"
        if not sp <= sc.spread:
            return NOT_CONVERGED, numbers
    return CONVERGED, numbers


def regret_unit(a) -> str:
    """The unit of an agent's regret: its cost's unit times s ('s' for a dimensionless cost, none
    where the FMU declares none)."""
    unit = a.cost.unit if a.cost is not None else ""
    return "" if not unit else "s" if unit == "1" else f"{unit}.s"


def summarize(sc: Scenario, trace: Trace | None, result: Result, member_index: int = 0,
              last_u: np.ndarray | None = None) -> Summary:
    """The summary of one member of a run, from the run's full-rate metrics (the recording is not
    read: ``trace`` only gives the last recorded action of a run whose process died)."""
    n = len(sc.agents)
    ne = np.array(sc.nash, dtype=float) if sc.nash is not None else np.full(n, np.nan)
    if result.final:
        final_u = result.final["u"][member_index]
    elif last_u is not None:
        final_u = last_u
    elif trace is not None and trace.rows and not trace.ring:
        final_u = trace.data[trace.rows - 1, member_index, :, 0]
    else:
        final_u = np.full(n, np.nan)
    mm = member(result.metrics, member_index) if result.metrics is not None else None
    units = [a.drives[0].unit if a.drives else "" for a in sc.agents]
    agents = []
    for j, a in enumerate(sc.agents):
        get = (lambda key: float(mm[key][j])) if mm is not None else (lambda key: math.nan)
        regret = get("regret") if mm is not None and "regret" in mm else math.nan
        agents.append(AgentSummary(a.name, float(final_u[j]), get("mean"), get("spread"), float(ne[j]),
                                   get("ripple_rms"), get("ripple_pp"), get("bias"), units[j], regret,
                                   regret_unit(a)))
    status = result.status
    if result.failed and member_index < len(result.failed) and result.failed[member_index] is not None:
        status = "failed"
    v, reason = verdict(sc, status, mm)
    from .metrics import periods_in_window, window_steps

    return Summary(title=sc.title, status=result.status, message=result.message, time=result.time,
                   agents=agents, verdict=v, verdict_reason=reason,
                   ne_error=float(mm["dist_final"]) if mm is not None else math.nan,
                   ne_error_mean=float(mm["dist_window"]) if mm is not None else math.nan,
                   time_to_ne=time_to_ne(sc, mm) if mm is not None else None,
                   window=window_steps(sc) * sc.step, tolerance=sc.tolerance, periods=periods_in_window(sc),
                   integrated_error=float(mm["dist_integral"]) if mm is not None else math.nan,
                   nash_set=bool(sc.nash_directions), regret_note=getattr(result, "regret_note", ""))
