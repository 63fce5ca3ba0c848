"""rerun recordings of runs, and reading them back.

Layout of a run's ``.rrd`` (timeline ``sim_time``):
- ``/u/<agent>``, ``/z/<agent>``, ``/xi/<agent>``, ``/applied/<agent>``,
  ``/measured/<agent>``: scalars per agent; ``/ne_error``: ||u - u*|| where known;
- ``/phase``: for two-agent games, the (u1, u2) trajectory, the current point,
  u(0) and the NE;
- ``/scenario`` (the scenario text as run), ``/summary``, and ``/fault`` when the
  run stopped early: text documents.
A blueprint in the file opens the viewer on one time-series view per quantity.

Every array handed to ``send_columns`` is a fresh copy: rerun does not copy
numpy arrays and encodes them later on another thread. Every recording gets a
fresh recording id (the viewer merges files that share one).
"""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np

from .master import FIELDS, Trace
from .scenario import Scenario
from .summary import Summary, ne_error

APP_ID = "nesc-cosim"
# one colour per agent, the same in every view (matplotlib's tab10)
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def scenario_document(sc: Scenario) -> str:
    """The text a recording holds at /scenario (figures.py compares it to reuse a recording)."""
    return f"```toml\n{sc.text}\n```"


def _blueprint(sc: Scenario, phase: bool):
    import rerun.blueprint as rrb

    import rerun as rr

    # the whole run on the time axis (the viewer's default is a window around the cursor)
    whole = rrb.TimeAxis(view_range=rr.TimeRange(start=rr.TimeRangeBoundary.infinite(),
                                                 end=rr.TimeRangeBoundary.infinite()))
    series = [rrb.TimeSeriesView(origin=f"/{f}", name=f, axis_x=whole) for f in FIELDS]
    if sc.nash is not None:
        series.append(rrb.TimeSeriesView(origin="/ne_error", name="NE error", axis_x=whole))
    views = list(series)
    if phase:
        views.insert(0, rrb.Spatial2DView(origin="/phase", name=f"phase plane ({sc.agents[0].name}, "
                                                             f"{sc.agents[1].name})"))
    docs = rrb.Tabs(rrb.TextDocumentView(origin="/summary", name="summary"),
                    rrb.TextDocumentView(origin="/scenario", name="scenario"),
                    rrb.TextDocumentView(origin="/fault", name="fault"))
    return rrb.Blueprint(rrb.Horizontal(rrb.Grid(*views), docs, column_shares=[3, 1.2]), collapse_panels=True)


def write(path: str | Path, sc: Scenario, trace: Trace, summary: Summary, member: int = 0) -> Path:
    """Write one member of a run to ``path`` (parent folders are created)."""
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    phase = len(sc.agents) == 2
    rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
    rec.save(str(path), default_blueprint=_blueprint(sc, phase))
    try:
        rows = trace.rows
        t = trace.t[:rows].copy()
        times = [rr.TimeColumn("sim_time", duration=t)]
        for fi, f in enumerate(FIELDS):
            for j, a in enumerate(sc.agents):
                col = trace.data[:rows, member, j, fi].copy()
                ok = ~np.isnan(col)
                rec.log(f"/{f}/{a.name}", rr.SeriesLines(colors=[PALETTE[j % len(PALETTE)]], names=[a.name]),
                        static=True)
                rec.send_columns(f"/{f}/{a.name}", indexes=[rr.TimeColumn("sim_time", duration=t[ok].copy())],
                                 columns=rr.Scalars.columns(scalars=col[ok].copy()))
        u = trace.data[:rows, member, :, FIELDS.index("u")]
        if sc.nash is not None:
            rec.send_columns("/ne_error", indexes=times, columns=rr.Scalars.columns(scalars=ne_error(sc, u).copy()))
        if phase and rows:
            uv = np.ascontiguousarray(u[:, :2]).copy()
            rec.log("/phase/trajectory", rr.LineStrips2D([uv], colors=[(90, 140, 230)]), static=True)
            rec.log("/phase/start", rr.Points2D([uv[0]], colors=[(40, 200, 60)], radii=[0.06], labels=["u(0)"]),
                    static=True)
            if sc.nash is not None and not any(np.isnan(sc.nash[:2])):
                rec.log("/phase/nash", rr.Points2D([list(sc.nash[:2])], colors=[(150, 60, 200)], radii=[0.08],
                                                   labels=["u*"]), static=True)
            rec.send_columns("/phase/now", indexes=[rr.TimeColumn("sim_time", duration=t.copy())],
                             columns=rr.Points2D.columns(positions=uv.copy()))
        rec.log("/scenario", rr.TextDocument(scenario_document(sc), media_type=rr.MediaType.MARKDOWN),
                static=True)
        rec.log("/summary", rr.TextDocument(summary.markdown(), media_type=rr.MediaType.MARKDOWN), static=True)
        if summary.status != "ok":
            rec.log("/fault", rr.TextDocument(f"{summary.status} at t = {summary.time:g} s: {summary.message}"),
                    static=True)
    finally:
        rec.flush()
        rec.disconnect()
    return path


def read(path: str | Path) -> dict[str, object]:
    """Read a recording back: {entity path: (times in s, values)} for scalar and
    point series, {entity path: text} for text documents."""
    from rerun.chunk import RrdReader

    out: dict[str, object] = {}
    series: dict[str, list] = {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        names = rb.schema.names
        ent = chunk.entity_path
        if "TextDocument:text" in names:
            out[ent] = rb.column("TextDocument:text")[0][0].as_py()
            continue
        data_col = next((n for n in names if n in ("Scalars:scalars", "Points2D:positions")), None)
        if data_col is None or "sim_time" not in names:
            continue
        t = rb.column("sim_time").cast("int64").to_numpy() / 1e9
        vals = np.array([v.as_py()[0] for v in rb.column(data_col)], dtype=float)
        series.setdefault(ent, []).append((t, vals))
    for ent, parts in series.items():
        t = np.concatenate([p[0] for p in parts])
        v = np.concatenate([p[1] for p in parts])
        order = np.argsort(t, kind="stable")
        out[ent] = (t[order], v[order])
    return out


def views(path: str | Path) -> list[tuple[str, str, str]]:
    """The views of a recording's blueprint: (kind, name, origin), e.g. ("TimeSeries", "u", "/u")."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    out = []
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            rb = chunk.to_record_batch()
            if "ViewBlueprint:class_identifier" not in rb.schema.names:
                continue
            get = {n: rb.column(n).to_pylist()[0] for n in
                   ("ViewBlueprint:class_identifier", "ViewBlueprint:display_name", "ViewBlueprint:space_origin")}
            out.append(tuple((v or [""])[0] for v in get.values()))
    return sorted(out)
