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
        return _optional("pandas", "to_pandas").DataFrame(self.columns())

    def to_polars(self):
        return _optional("polars", "to_polars").DataFrame(self.columns())


def _optional(module: str, method: str, owner: str = "RunResult"):
    """A library the core does not depend on, or one line on how to get it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ImportError(f"{owner}.{method}() needs {module}, which is not installed here: pip install {module} "
                          f"(or nesc-cosim[{module}]); columns() and to_arrow() need nothing more") from None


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


class SweepError(Exception):
    """A sweep that could not finish: ``str()`` is the one-line message (what it stored is kept)."""


@dataclass
class MembersTable:
    """A sweep's members, one row each (``members.csv`` of its folder, typed): index, the grid's
    fields, seed, status, verdict, time_to_ne, censored, then per agent final/mean/std/ripple/
    bias/regret, then message. ``points`` are the grid points' summaries, ``out`` the folder."""

    data: dict[str, np.ndarray]
    points: list = field(default_factory=list)
    out: Path | None = None
    result: Any = None               # sweep.SweepResult

    def columns(self) -> dict[str, np.ndarray]:
        return dict(self.data)

    def __getitem__(self, column: str) -> np.ndarray:
        return self.data[column]

    def __len__(self) -> int:
        return len(next(iter(self.data.values()))) if self.data else 0

    def table(self) -> str:
        """The per-grid-point table the CLI prints."""
        return self.result.table() if self.result is not None else ""

    def to_arrow(self):
        import pyarrow as pa

        return pa.table(self.columns())

    def to_pandas(self):
        return _optional("pandas", "to_pandas", "MembersTable").DataFrame(self.columns())

    def to_polars(self):
        return _optional("polars", "to_polars", "MembersTable").DataFrame(self.columns())


_TEXT = ("status", "verdict", "message")
_INT = ("index", "seed", "censored")


def read_members(path: str | Path) -> dict[str, np.ndarray]:
    """A sweep's ``members.csv`` as columns: the counts as integers, the words as strings, every
    other column as floats (NaN where empty); a grid field whose values are not numbers stays text."""
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    head, body = rows[0], rows[1:]
    out: dict[str, np.ndarray] = {}
    for c, name in enumerate(head):
        col = [r[c] for r in body]
        if name in _TEXT:
            out[name] = np.array(col, dtype=str)
        elif name in _INT:
            out[name] = np.array([int(x) for x in col], dtype=np.int64)
        else:
            try:
                out[name] = np.array([float(x) if x != "" else np.nan for x in col])
            except ValueError:
                out[name] = np.array(col, dtype=str)
    return out


def sweep(scenario: str | Path, *, out: str | Path | None = None, runs: int | None = None,
          seed: int | None = None, grid: dict[str, list] | None = None, workers: int | None = None,
          scheduler: str | None = None, chunk: int | None = None, window: float | None = None,
          quantity: str | None = None, fresh: bool = False, progress: bool = False,
          **overrides: Any) -> MembersTable:
    """Run a scenario's Monte Carlo sweep (its ``[sweep]`` table, overridden by the arguments, as
    ``nesc-cosim sweep`` does) and return its members table. ``grid`` maps a field path to its
    values (``{"noise.sigma": [250, 500]}``); ``overrides`` are fixed fields for every member, as in
    ``run``; ``chunk``, ``window`` and ``quantity`` as the CLI's options. Results go to ``out``
    (default ``sweeps/<scenario>``, as the CLI's); a folder holding the same sweep's members
    resumes them, one holding another sweep is refused. Members run in processes of their own
    (``workers`` local ones, or the Dask scheduler at ``scheduler``)."""
    from . import sweep as sw

    path = Path(scenario)
    out = Path(out) if out is not None else Path("sweeps") / path.stem
    axes = [(k, tuple(v)) for k, v in (grid or {}).items()]
    spec = sw.spec_from(path, sets=_sets(overrides), runs=runs, seed=seed, grid=axes or None, chunk=chunk,
                        window=window, quantity=quantity, out=str(out))
    executor = sw.DaskExecutor(scheduler) if scheduler else sw.LocalExecutor(workers)
    try:
        res = sw.run(spec, out, executor, progress=progress, fresh=fresh)
    except sw.SweepIncomplete as exc:
        raise SweepError(f"{path}: {exc}") from None
    finally:
        if hasattr(executor, "close"):
            executor.close()
    return MembersTable(read_members(out / "members.csv"), res.points, out, res)


def read(path: str | Path) -> RunResult:
    """A recording read back: the same result type as ``run`` (times of the u series)."""
    from . import recording

    return _result_of(recording.read(path))


def _result_of(rec: dict) -> RunResult:
    """read's RunResult from a recording's entities (recording.read)."""
    import json

    from . import recording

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


_DESCRIBE = {"u": "action", "z": "NESC's extra state z", "xi": "filtered pseudogradient estimate xi",
             "applied": "applied action (with the dither)", "measured": "measured cost or payoff"}


def matlab_names(names: list[str]) -> list[str]:
    """Each name as a MATLAB identifier: letters, digits and _, a letter first, at most 63
    characters, unique (u.firm-a -> u_firm_a)."""
    import re

    out: list[str] = []
    seen: set[str] = set()
    for name in names:
        ident = re.sub(r"\W", "_", name, flags=re.ASCII)
        if not ident or not ident[0].isalpha():
            ident = "x" + ident
        ident = base = ident[:63]
        i = 2
        while ident in seen:
            ident = f"{base[:63 - len(str(i)) - 1]}_{i}"
            i += 1
        seen.add(ident)
        out.append(ident)
    return out


def write_dsres(to: Path, cols: dict[str, np.ndarray], units: dict[str, str]) -> None:
    """The columns in the Modelica result layout that Dymola and OpenModelica write (MAT v4,
    'binTrans': Aclass, name, description, dataInfo, data_1, data_2 with time first), which
    OMEdit, OMPlot and DyMat read, plus each column as a MATLAB variable of its own under a
    valid identifier (time, u_producer1, ...) for load() in MATLAB, with ``matlab_name`` beside
    ``name`` saying which is which."""
    from scipy.io import savemat

    names = list(cols)
    if not names or names[0] != "time":
        raise ValueError("the columns must start with time")

    def chars(strings: list[str], per_column: bool = True) -> np.ndarray:   # binTrans: a string per column
        width = max(1, max(len(x) for x in strings))
        rows = np.array([list(x.ljust(width)) for x in strings], dtype="U1")
        # contiguous: scipy's MAT v4 writer scrambles the characters of a transposed view
        return np.ascontiguousarray(rows.T) if per_column else rows

    def describe(name: str) -> str:
        field, _, agent = name.partition(".")
        text = f"{_DESCRIBE[field]} of agent {agent}" if field in _DESCRIBE and name != "time" else \
            ("simulation time" if name == "time" else f"FMU variable {name}")
        unit = "s" if name == "time" else units.get(name, "")
        return f"{text} [{unit}]" if unit else text

    n = len(names)
    info = np.zeros((4, n), dtype=np.int32)
    info[0, :], info[1, :], info[3, :] = 2, np.arange(1, n + 1), -1
    info[0, 0] = 0                                       # time: the abscissa
    t = np.asarray(cols["time"], dtype=float)
    data_2 = np.vstack([np.asarray(cols[k], dtype=float) for k in names])   # (variables, times)
    data_1 = np.array([[t[0] if t.size else 0.0, t[-1] if t.size else 0.0]])  # no parameters: time only
    idents = matlab_names(names)
    # the mapping table: matlab_name(:, k) is the MATLAB variable of the column name(:, k) names
    mat = {"Aclass": chars(["Atrajectory", "1.1", "", "binTrans"], per_column=False),
           "name": chars(names), "description": chars([describe(k) for k in names]),
           "dataInfo": info, "data_1": data_1, "data_2": data_2, "matlab_name": chars(idents)}
    plain = dict(zip(idents, (np.asarray(cols[k], dtype=float).reshape(-1, 1) for k in names)))
    mat.update({k: v for k, v in plain.items() if k not in mat})
    from .files import write_whole

    write_whole(to, lambda tmp: savemat(tmp, mat, format="4"))


def export_tables(recording_path: str | Path, to: str | Path, rec: dict | None = None) -> list[Path]:
    """A summary recording's tables (a sweep's per grid point table and its histograms, a bench's
    cells and its tuned table), each as CSV or Parquet: the first at ``to``, each other beside it
    as ``<to's stem>.<table>.<suffix>``. Returns the paths written. ``rec``: the recording as
    recording.read gave it, where it was read already."""
    from . import recording
    from .sweep_outputs import TABLES

    to = Path(to)
    suffix = to.suffix.lower()
    rec = recording.read(recording_path) if rec is None else rec
    tables = {k[len(TABLES):]: v for k, v in rec.items() if k.startswith(TABLES) and isinstance(v, str)}
    first = ("tuned", "points", "bench")          # the table a reader wants at ``to``: the summary's own
    tables = dict(sorted(tables.items(), key=lambda kv: (first.index(kv[0]) if kv[0] in first else len(first), kv[0])))
    if not tables:
        raise ValueError(f"{recording_path}: holds neither a run's trajectories nor a summary's tables (a summary "
                         "written before nesc-cosim kept them: run the same sweep or bench again to rewrite it)")
    if suffix not in (".csv", ".parquet"):
        raise ValueError(f"{recording_path}: a sweep's or bench's summary exports its tables to .csv or .parquet "
                         "(.mat takes a run's trajectories)")
    to.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for k, (name, text) in enumerate(tables.items()):
        path = to if k == 0 else to.with_name(f"{to.stem}.{name}{to.suffix}")
        if suffix == ".csv":
            path.write_text(text)
        else:
            import io

            import pyarrow.csv as pcsv
            import pyarrow.parquet as pq

            pq.write_table(pcsv.read_csv(io.BytesIO(text.encode())), path)
        out.append(path)
    return out


def export(recording_path: str | Path, to: str | Path) -> Path:
    """A recording's trajectories as Parquet, CSV or MATLAB .mat (by the file's ending), and the
    summary as JSON beside it; a sweep's or bench's summary recording: its tables (export_tables).
    Returns the file at ``to``."""
    return export_files(recording_path, to)[0]


def export_files(recording_path: str | Path, to: str | Path) -> list[Path]:
    """export's work, the recording read once: every path written (a run's: ``to`` and its JSON;
    a summary's: its tables)."""
    import json

    from . import recording

    rec = recording.read(recording_path)
    res = _result_of(rec)
    to = Path(to)
    suffix = to.suffix.lower()
    if not res.agents:          # a sweep's or a bench's summary.rrd: its tables
        return export_tables(recording_path, to, rec)
    cols = res.columns()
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
        write_dsres(to, cols, res.units)
    else:
        raise ValueError(f"{to}: export writes .parquet, .csv or .mat files")
    meta = {"recording": str(recording_path), "agents": res.agents, "status": res.status, "verdict": res.verdict,
            **({"matlab_names": dict(zip(matlab_names(list(cols)), cols))} if suffix == ".mat" else {}),
            "verdict_reason": res.verdict_reason, "nash": res.nash,
            "units": {k: v for k, v in res.units.items() if k in cols}, "summary_data": res.summary_data,
            "summary": res.summary_text}
    meta_path = to.with_suffix(to.suffix + ".json")
    meta_path.write_text(json.dumps(meta, indent=1))
    return [to, meta_path]
