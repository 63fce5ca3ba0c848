"""The Python API: a scenario in, numbers out, for one's own analysis.

    import nesc_cosim
    res = nesc_cosim.run("scenarios/fixed_demand.toml", **{"noise.sigma": 500.0})
    res.t, res.u["producer1"], res.verdict
    df = res.to_pandas()                       # or .to_polars(), .to_arrow()
    again = nesc_cosim.read("runs/fixed_demand.rrd")

``run`` simulates in a supervised child process, as the CLI does (an FMU that crashes is a
failed result, not the end of the caller's interpreter); ``read`` reads a recording back into
the same result type.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .scenario import FIELDS, Scenario


def _sets(overrides: dict[str, Any]) -> list[tuple[str, Any]]:
    """Keyword overrides: dotted field paths (``**{"noise.sigma": 500}``) or ``run__stop_time=...``."""
    return [(k.replace("__", "."), v) for k, v in overrides.items()]


def load(path: str | Path, **overrides: Any) -> Scenario:
    """Read and check a scenario, with fields overridden as ``--set`` would."""
    from .scenario import load as _load

    return _load(path, _sets(overrides))


@dataclass
class RunResult:
    """One run's trajectories (per agent, on the recorded time axis) and its summary."""

    t: np.ndarray
    agents: list[str]
    u: dict[str, np.ndarray] = field(default_factory=dict)
    z: dict[str, np.ndarray] = field(default_factory=dict)
    xi: dict[str, np.ndarray] = field(default_factory=dict)
    applied: dict[str, np.ndarray] = field(default_factory=dict)
    measured: dict[str, np.ndarray] = field(default_factory=dict)
    status: str = ""
    message: str = ""
    verdict: str = ""
    verdict_reason: str = ""
    nash: dict[str, float] = field(default_factory=dict)
    summary: Any = None              # summary.Summary for a run; None when read back
    summary_text: str = ""           # the summary as the recording holds it
    variables: dict[str, np.ndarray] = field(default_factory=dict)   # [record] variables: "inst.var" -> values

    def columns(self) -> dict[str, np.ndarray]:
        """A wide table: t, then ``<field>.<agent>`` for every field and agent, then each
        recorded FMU variable by its name ``instance.variable``."""
        out = {"t": self.t}
        for f in FIELDS:
            for a in self.agents:
                out[f"{f}.{a}"] = getattr(self, f)[a]
        out.update(self.variables)
        return out

    def to_arrow(self):
        import pyarrow as pa

        return pa.table(self.columns())

    def to_pandas(self):
        import pandas as pd   # optional: pip install pandas

        return pd.DataFrame(self.columns())

    def to_polars(self):
        import polars as pl   # optional: pip install polars

        return pl.DataFrame(self.columns())


def _from_trace(sc: Scenario, trace, summ) -> RunResult:
    rows = trace.rows
    res = RunResult(t=trace.t[:rows].copy(), agents=sc.agent_names, status=summ.status, message=summ.message,
                    verdict=summ.verdict, verdict_reason=summ.verdict_reason, summary=summ,
                    summary_text=summ.markdown())
    for fi, f in enumerate(FIELDS):
        getattr(res, f).update({a: trace.data[:rows, 0, j, fi].copy() for j, a in enumerate(sc.agent_names)})
    if sc.nash is not None:
        res.nash = {a: float(v) for a, v in zip(sc.agent_names, sc.nash)}
    res.variables = {str(r): trace.vars[:rows, 0, q].copy() for q, r in enumerate(sc.record.variables)}
    return res


def run(scenario: str | Path | Scenario, *, engine: str = "auto", out: str | Path | None = None,
        **overrides: Any) -> RunResult:
    """Run one scenario (a path or a loaded Scenario) and return its trajectories and summary;
    with ``out``, also write its recording there."""
    from . import recording, summary, supervise

    sc = load(scenario, **overrides) if not isinstance(scenario, Scenario) else scenario
    if overrides and isinstance(scenario, Scenario):
        raise TypeError("overrides apply to a scenario file; pass load(path, ...) or the path")
    result, trace, sc, _ = supervise.run_whole(sc, progress=False, engine=engine)
    summ = summary.summarize(sc, trace, result)
    if out is not None:
        recording.write(out, sc, trace, summ)
    return _from_trace(sc, trace, summ)


def read(path: str | Path) -> RunResult:
    """A recording read back: the same result type as ``run`` (times of the u series)."""
    from . import recording

    rec = recording.read(path)
    agents = sorted({k.split("/", 2)[2] for k in rec if k.startswith("/u/")},
                    key=lambda a: list(rec).index(f"/u/{a}"))
    t = rec[f"/u/{agents[0]}"][0] if agents else np.zeros(0)
    res = RunResult(t=t, agents=agents)

    def on_t(key: str) -> np.ndarray:
        """A series on the u series' time axis (NaN where it has no row)."""
        col = np.full(len(t), np.nan)
        if key in rec:
            ts, vs = rec[key]
            idx = np.searchsorted(t, ts)
            ok = (idx < len(t)) & (np.abs(t[np.minimum(idx, len(t) - 1)] - ts) < 1e-9)
            col[idx[ok]] = vs[ok]
        return col

    for f in FIELDS:
        for a in agents:
            getattr(res, f)[a] = on_t(f"/{f}/{a}")
    for key in rec:
        if key.startswith("/fmu/") and key.count("/") == 3:
            _, _, inst, var = key.split("/")
            res.variables[f"{recording.unescape(inst)}.{recording.unescape(var)}"] = on_t(key)
    text = rec.get("/summary", "")
    res.summary_text = text if isinstance(text, str) else ""
    for line in res.summary_text.splitlines():
        if line.startswith("verdict: "):
            v = line[len("verdict: "):]
            res.verdict, _, reason = v.partition(" (")
            res.verdict_reason = reason.rstrip(")")
        if line.startswith("status: "):
            res.status = line.split()[1]
    return res


def export(recording_path: str | Path, to: str | Path) -> Path:
    """A recording's trajectories as Parquet, CSV or MATLAB .mat (by the file's ending), and the
    summary as JSON beside it."""
    import json

    res = read(recording_path)
    to = Path(to)
    cols = res.columns()
    suffix = to.suffix.lower()
    to.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".parquet":
        import pyarrow.parquet as pq

        pq.write_table(res.to_arrow(), to)
    elif suffix == ".csv":
        names = list(cols)
        data = np.column_stack([cols[n] for n in names]) if names else np.zeros((0, 0))
        np.savetxt(to, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
    elif suffix == ".mat":
        from scipy.io import savemat

        savemat(to, {k.replace(".", "_"): v for k, v in cols.items()}, do_compression=True)
    else:
        raise ValueError(f"{to}: export writes .parquet, .csv or .mat files")
    meta = {"recording": str(recording_path), "agents": res.agents, "status": res.status, "verdict": res.verdict,
            "verdict_reason": res.verdict_reason, "summary": res.summary_text}
    to.with_suffix(to.suffix + ".json").write_text(json.dumps(meta, indent=1))
    return to
