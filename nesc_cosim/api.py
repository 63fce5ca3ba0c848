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
    units: dict[str, str] = field(default_factory=dict)   # column name -> unit, from the FMUs' model descriptions
    summary_data: dict = field(default_factory=dict)      # the summary as plain data (summary.Summary.as_dict)

    def columns(self) -> dict[str, np.ndarray]:
        """A wide table: time (s, the name fmpy and OMSimulator give it), then ``<field>.<agent>``
        for every field and agent, then each recorded FMU variable by its name ``instance.variable``.
        Each row holds the values at its time (see README, "What a row holds")."""
        out = {"time": self.t}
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
    from .recording import summary_data

    data = summary_data(sc, summ)
    res = RunResult(t=trace.t[:rows].copy(), agents=sc.agent_names, status=summ.status, message=summ.message,
                    verdict=summ.verdict, verdict_reason=summ.verdict_reason, summary=summ,
                    summary_text=summ.markdown(), units=data["units"], summary_data=data)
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
    import json

    from . import recording

    rec = recording.read(path)
    try:
        data = json.loads(rec["/summary_data"]) if isinstance(rec.get("/summary_data"), str) else {}
    except ValueError:
        data = {}
    if "step" in data:     # the times on the run's own grid, start_time + k step, exactly (rerun keeps whole ns)
        t0, h = float(data["start_time"]), float(data["step"])
        for key, v in list(rec.items()):
            if isinstance(v, tuple):
                rec[key] = (t0 + np.round((v[0] - t0) / h) * h, v[1])
    agents = sorted({k.split("/", 2)[2] for k in rec if k.startswith("/u/")},
                    key=lambda a: list(rec).index(f"/u/{a}"))
    t = rec[f"/u/{agents[0]}"][0] if agents else np.zeros(0)
    res = RunResult(t=t, agents=agents, summary_data=data, units=dict(data.get("units", {})))
    res.nash = {a: float(v) for a, v in data.get("nash", {}).items() if v is not None}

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
    res.verdict, res.verdict_reason, res.status = (data.get("verdict", ""), data.get("verdict_reason", ""),
                                                   data.get("status", ""))
    for line in ([] if data else res.summary_text.splitlines()):     # a recording from before summary_data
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
    elif suffix == ".csv":     # every number written as repr writes it: the shortest text that reads back exactly
        import csv

        names = list(cols)
        data = np.column_stack([cols[n] for n in names]) if names else np.zeros((0, 0))
        with open(to, "w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(names)
            w.writerows([["" if x != x else repr(x) for x in row] for row in data.tolist()])
    elif suffix == ".mat":
        from scipy.io import savemat

        savemat(to, {k.replace(".", "_"): v for k, v in cols.items()}, do_compression=True)
    else:
        raise ValueError(f"{to}: export writes .parquet, .csv or .mat files")
    meta = {"recording": str(recording_path), "agents": res.agents, "status": res.status, "verdict": res.verdict,
            "verdict_reason": res.verdict_reason, "nash": res.nash,
            "units": {k: v for k, v in res.units.items() if k in cols}, "summary_data": res.summary_data,
            "summary": res.summary_text}
    to.with_suffix(to.suffix + ".json").write_text(json.dumps(meta, indent=1))
    return to
