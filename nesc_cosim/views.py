"""What a run's recording looks like: its entities' styles, the blueprint (one time-series view per
quantity, the phase plane of a two-agent game, the text documents), the phase plane's drawing and
the NE's reference lines. The writer (recording.Writer) sends the rows and asks a Layout for the
rest, so a new view never touches the writer.

Entities: ``/u/<agent>``, ``/z/<agent>``, ``/xi/<agent>``, ``/applied/<agent>``,
``/measured/<agent>``: scalars per agent; ``/ne_error``: ||u - u*|| where known; ``/nash/<agent>``:
the NE as a line; ``/phase``: for two-agent games, the (u1, u2) trajectory, the current point,
u(0) and the NE, drawn at (u1, -u2) with axes and ticks of their own (rerun's 2-D view counts y
downwards; the tick labels give u2); ``/fmu/<instance>/<variable>``: the FMU variables of
``[record] variables``; ``/scenario``, ``/summary``, ``/fault``: text documents.
"""

from __future__ import annotations

import numpy as np

from .scenario import FIELDS, Scenario
from .summary import Summary, ne_error

# one colour per agent, the same in every view (matplotlib's tab10)
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


# Every row is on two timelines: ``sim_time``, the exact time (a duration: what the exports and the
# readers use), and ``seconds``, its whole seconds as a sequence. rerun (0.41; 0.47 is no different)
# labels a duration axis of a long run in minutes and hours (+10m, +1h: a 4000 s run gets two ticks)
# and has no setting for it, while a sequence's ticks are plain numbers (#1 000, #2 000): the layout
# shows runs of SECONDS_FROM s and longer on ``seconds`` (a second is then under 1 % of the axis; the
# rows within one second share its tick), shorter ones on ``sim_time``, whose axis reads seconds there.
SECONDS = "seconds"
SECONDS_FROM = 120.0


def time_index(rr, t) -> list:
    """The index columns of rows at the times t (s): both timelines."""
    t = np.asarray(t, dtype=float)
    return [rr.TimeColumn("sim_time", duration=t.copy()),
            rr.TimeColumn(SECONDS, sequence=np.floor(t + 1e-9).astype(np.int64))]


def timeline(sc: Scenario) -> str:
    """The timeline a run's layout shows (see SECONDS)."""
    return SECONDS if sc.stop_time - sc.start_time >= SECONDS_FROM else "sim_time"


def scenario_document(sc: Scenario) -> str:
    """The text a recording holds at /scenario (figures.py compares it to reuse a recording)."""
    return f"```toml\n{sc.text}\n```"


def _nice_step(span: float) -> float:
    """A tick spacing of 1, 2 or 5 times a power of ten giving 4-10 ticks over span."""
    import math

    raw = max(span, 1e-12) / 6.0
    mag = 10.0 ** math.floor(math.log10(raw))
    return next(m * mag for m in (1.0, 2.0, 5.0, 10.0) if m * mag >= raw)


class Plane:
    """The phase plane in rerun's 2-D view, whose y axis points down: everything is drawn at
    (u1, -u2), with axes, ticks and labels of its own, so that u2 reads upwards. While a run
    streams the box holds u(0) and u* with a margin of twice their distance (the trajectory is not
    known yet); at its end (``extent``: the trajectory's corners) it is fitted to the trajectory,
    u(0) and u* with a margin of a tenth of their span."""

    def __init__(self, sc: Scenario, extent: tuple | None = None):
        a, b = sc.agents[0], sc.agents[1]
        self.names = (a.name, b.name)
        self.u0 = (a.u0, b.u0)
        self.ne = tuple(sc.nash[:2]) if sc.nash is not None and not any(np.isnan(sc.nash[:2])) else None
        pts = np.array([self.u0] + ([self.ne] if self.ne else []) + (list(extent) if extent else []), dtype=float)
        pts = pts[np.isfinite(pts).all(axis=1)]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        if extent:        # fitted: a tenth of the span (at least 0.5)
            r = max(0.1 * float(max(hi - lo)), 0.5)
        else:             # streaming: twice the distance from u(0) to u* (at least 1)
            r = max(2.0 * float(np.linalg.norm(hi - lo)), 1.0)
        self.lo, self.hi = lo - r, hi + r
        self.step = _nice_step(float(max(self.hi - self.lo)))
        if not extent:          # (a fitted box keeps its edges: rounded out to the ticks it would grow by two)
            self.lo = np.floor(self.lo / self.step) * self.step
            self.hi = np.ceil(self.hi / self.step) * self.step
        self.size = float(max(self.hi - self.lo))

    @staticmethod
    def flip(uv: np.ndarray) -> np.ndarray:
        out = np.array(uv, dtype=float, copy=True)
        out[..., 1] = -out[..., 1]
        return out

    def bounds(self):
        import rerun.blueprint as rrb

        m = 0.08 * self.size
        return rrb.VisualBounds2D(x_range=[self.lo[0] - 2 * m, self.hi[0] + m],
                                  y_range=[-self.hi[1] - m, -self.lo[1] + 2 * m])

    def draw_static(self, rec, rr) -> None:
        x0, y0 = self.lo
        x1, y1 = self.hi
        grey, tick = (150, 150, 150), 0.012 * self.size
        f = self.flip
        rec.log("/phase/axes/lines", rr.LineStrips2D([f([[x0, y0], [x1, y0]]), f([[x0, y0], [x0, y1]])],
                                                     colors=[grey]), static=True)
        s = self.step       # ticks at the multiples of the step within the box
        xs = np.arange(np.ceil(x0 / s - 1e-9) * s, x1 + s * 1e-9, s)
        ys = np.arange(np.ceil(y0 / s - 1e-9) * s, y1 + s * 1e-9, s)
        xs, ys = np.round(xs / s) * s + 0.0, np.round(ys / s) * s + 0.0     # (no -0 or 1.9999999 in the labels)
        rec.log("/phase/axes/ticks", rr.LineStrips2D([f([[x, y0], [x, y0 - tick]]) for x in xs]
                                                     + [f([[x0, y], [x0 - tick, y]]) for y in ys], colors=[grey]),
                static=True)
        rec.log("/phase/axes/x_labels", rr.Points2D(f([[x, y0 - 3 * tick] for x in xs]), radii=[0.0],
                                                    labels=[f"{x:g}" for x in xs], colors=[grey]), static=True)
        rec.log("/phase/axes/y_labels", rr.Points2D(f([[x0 - 4 * tick, y] for y in ys]), radii=[0.0],
                                                    labels=[f"{y:g}" for y in ys], colors=[grey]), static=True)
        # the axes' names in dark boxes (rerun writes a label in white on its point's colour), clear of the ticks
        rec.log("/phase/axes/names", rr.Points2D(f([[x1 - 2 * tick, y0 + 3 * tick], [x0 + 6 * tick, y1 - tick]]),
                                                 radii=[0.0], labels=[f"{self.names[0]} \u2192",
                                                                      f"{self.names[1]} \u2191"],
                                                 colors=[(70, 70, 70)]), static=True)
        rad = 0.012 * self.size
        rec.log("/phase/start", rr.Points2D(f([self.u0]), colors=[(230, 230, 230)], radii=[rad]), static=True)
        rec.log("/phase/start_label", rr.Points2D(f([[self.u0[0] + 2 * rad, self.u0[1] + 2 * rad]]), radii=[0.0],
                                                  labels=["u(0)"], colors=[(70, 70, 70)]), static=True)
        if self.ne is not None:
            rec.log("/phase/nash", rr.Points2D(f([self.ne]), colors=[(150, 60, 200)], radii=[1.3 * rad]), static=True)
            rec.log("/phase/nash_label", rr.Points2D(f([[self.ne[0] + 2 * rad, self.ne[1] - 2 * rad]]), radii=[0.0],
                                                     labels=["u*"], colors=[(190, 120, 240)]), static=True)


def blueprint(sc: Scenario, phase: bool, legends: dict | None = None, plane: "Plane | None" = None):
    """The layout; ``legends``: a time-series view's name -> the corner its legend takes (the one
    its lines leave free, known at the end of a run: Occupancy), rerun's own corner otherwise."""
    import rerun.blueprint as rrb

    import rerun as rr

    legends = legends or {}

    def TimeSeriesView(**kw):        # noqa: N802 - rrb.TimeSeriesView with the view's legend corner
        corner = legends.get(kw["name"])
        if corner is not None:
            kw["plot_legend"] = rrb.PlotLegend(corner=getattr(rrb.components.Corner2D, corner), visible=True)
        return rrb.TimeSeriesView(**kw)

    # the whole run on the time axis (the viewer's default is a window around the cursor)
    whole = rrb.TimeAxis(view_range=rr.TimeRange(start=rr.TimeRangeBoundary.infinite(),
                                                 end=rr.TimeRangeBoundary.infinite()))
    series = []
    gradients = [a.name for a in sc.agents if a.kind == "gradient"]
    others = [a.name for a in sc.agents if a.kind != "gradient"]
    for f in FIELDS:
        if f == "u" and sc.nash is not None:      # the NE as reference lines beside the actions
            series.append(TimeSeriesView(origin="/u", name="u", contents=["/u/**", "/nash/**"], axis_x=whole))
        elif f == "measured" and gradients and others:
            # costs (thousands) and gradients (near zero) on one axis would flatten the gradients
            series.append(TimeSeriesView(origin="/measured", name="measured (costs, payoffs)",
                                             contents=[f"/measured/{a}" for a in others], axis_x=whole))
            series.append(TimeSeriesView(origin="/measured", name="measured (gradients)",
                                             contents=[f"/measured/{a}" for a in gradients], axis_x=whole))
        else:
            series.append(TimeSeriesView(origin=f"/{f}", name=f, axis_x=whole))
    if sc.nash is not None:
        series.append(TimeSeriesView(origin="/ne_error", name="NE error", axis_x=whole))
    if sc.record.variables:       # [record] variables: one view per FMU instance
        for inst in dict.fromkeys(r.instance for r in sc.record.variables):
            series.append(TimeSeriesView(origin=f"/fmu/{inst}", name=f"{inst} (recorded variables)",
                                             axis_x=whole))
    views = list(series)
    if phase:
        views.insert(0, rrb.Spatial2DView(origin="/phase", name=f"phase plane ({sc.agents[0].name}, "
                                                             f"{sc.agents[1].name})",
                                          visual_bounds=(plane or Plane(sc)).bounds()))
    # (a fault is in the summary's status line, and at /fault: no tab that reads "(empty)" on a run that ran)
    docs = rrb.Tabs(rrb.TextDocumentView(origin="/summary", name="summary"),
                    rrb.TextDocumentView(origin="/scenario", name="scenario"))
    return rrb.Blueprint(rrb.Horizontal(rrb.Grid(*views), docs, column_shares=[3, 1.2]),
                         rrb.TimePanel(timeline=timeline(sc), state="collapsed"), collapse_panels=True)


class Occupancy:
    """Where each time-series view's lines run, coarsely (about KEEP rows of the run, evenly), so
    that at the end its legend goes to the corner they leave free: rerun draws a legend inside the
    plot, over whatever runs there (its default, the top right, covers a converging action that
    settles high)."""

    KEEP = 2048
    CORNERS = ("RightTop", "RightBottom", "LeftTop", "LeftBottom")   # the first wins a tie

    def __init__(self, total_rows: int):
        self.stride = max(1, total_rows // self.KEEP)
        self.seen = 0
        self.t: list[np.ndarray] = []
        self.v: dict[str, list[np.ndarray]] = {}

    def add(self, t: np.ndarray, series: dict) -> None:
        """A batch of rows: times (r,) and per view its lines' values (r, lines)."""
        pick = (np.arange(self.seen, self.seen + len(t)) % self.stride) == 0
        self.seen += len(t)
        if not pick.any():
            return
        self.t.append(t[pick])
        for name, v in series.items():
            self.v.setdefault(name, []).append(np.asarray(v, dtype=float).reshape(len(t), -1)[pick])

    def corner(self, view: str, levels=(), entries: int = 1) -> str | None:
        """The corner of ``view`` its lines (and the constant ``levels``, e.g. the NE) cross least;
        None before any row."""
        if not self.t or view not in self.v:
            return None
        t = np.concatenate(self.t)
        v = np.concatenate(self.v[view])
        pts_t = np.repeat(t, v.shape[1])
        pts_v = v.reshape(-1)
        for c in levels:
            pts_t = np.concatenate([pts_t, t])
            pts_v = np.concatenate([pts_v, np.full(len(t), c)])
        ok = np.isfinite(pts_v)
        if not ok.any():
            return None
        pts_t, pts_v = pts_t[ok], pts_v[ok]
        t0, t1 = float(t.min()), float(t.max())
        y0, y1 = float(pts_v.min()), float(pts_v.max())
        x = (pts_t - t0) / ((t1 - t0) or 1.0)
        pad = 0.05 * ((y1 - y0) or 1.0)                   # the viewer's margin about the data
        y = (pts_v - (y0 - pad)) / ((y1 - y0) + 2 * pad or 1.0)
        w, h = 0.25, min(0.9, 0.08 + 0.07 * entries)       # the legend's size, a fraction of the plot
        boxes = {"RightTop": (x > 1 - w) & (y > 1 - h), "RightBottom": (x > 1 - w) & (y < h),
                 "LeftTop": (x < w) & (y > 1 - h), "LeftBottom": (x < w) & (y < h)}
        return min(self.CORNERS, key=lambda c: int(boxes[c].sum()))


def field_unit(agent, field: str) -> str:
    """The unit of an agent's signal, from the FMUs' model descriptions (rerun's time-series views
    have no axis titles: the legend entries carry it). u, z and the applied action are in the
    driven variable's unit, the measurement in the measured one's, xi (a gradient estimate) in
    their ratio ("" where a unit is unknown)."""
    du = agent.drives[0].unit if agent.drives else ""
    mu = agent.measures.unit if agent.measures is not None else ""
    if field in ("u", "z", "applied"):
        return du
    if field == "measured":
        return mu
    if field == "xi":
        return mu if agent.kind == "gradient" else f"{mu}/{du}" if mu and du else ""
    return ""


def variable_colours(sc: Scenario) -> list:
    """A colour per recorded FMU variable: an agent's own (the variable it measures or drives) where
    it is one of those, so that an agent has one colour in every view; the others take the
    palette's colours after the agents' (then around again)."""
    mine = {}
    for j, a in enumerate(sc.agents):
        for r in (a.measures, *a.drives):
            if r is not None:
                mine.setdefault(str(r), PALETTE[j % len(PALETTE)])
    out, q = [], len(sc.agents)
    for ref in sc.record.variables:
        if str(ref) in mine:
            out.append(mine[str(ref)])
        else:
            out.append(PALETTE[q % len(PALETTE)])
            q += 1
    return out


def with_unit(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def fmu_entity(rr, ref) -> str:
    """Where a recorded FMU variable goes: /fmu/<instance>/<variable> (names escaped: 'der(x)', 'a[1]')."""
    return f"/fmu/{rr.escape_entity_path_part(ref.instance)}/{rr.escape_entity_path_part(ref.name)}"


def unescape(part: str) -> str:
    """An entity path part as named (rerun escapes with backslashes)."""
    import re

    return re.sub(r"\\(.)", r"\1", part)


class Layout:
    """Everything but the rows' scalar series: called by the writer when the recording opens
    (``static``), with every batch of rows it sends (``rows``) and at its end (``finish``)."""

    def __init__(self, sc: Scenario):
        self.sc = sc
        self.phase = len(sc.agents) == 2
        self.plane = Plane(sc) if self.phase else None
        self.segments, self.last_uv = 0, None
        self.uv_lo, self.uv_hi = np.full(2, np.inf), np.full(2, -np.inf)     # the trajectory's corners
        from .scenario import n_rows

        self.occupancy = Occupancy(n_rows(sc))

    def blueprint(self, legends: dict | None = None):
        return blueprint(self.sc, self.phase, legends, self.plane)

    def legends(self) -> dict:
        """Each time-series view's legend corner, from where its lines ran (Occupancy)."""
        sc, occ = self.sc, self.occupancy
        n = len(sc.agents)
        out = {}
        for f in FIELDS:
            levels = [v for v in (sc.nash or []) if v == v] if f == "u" else []
            c = occ.corner(f, levels, entries=n + len(levels))
            if c is not None:
                out[f] = c
        if sc.nash is not None and (c := occ.corner("ne_error")) is not None:
            out["NE error"] = c
        return out

    def static(self, rec, rr) -> None:
        sc = self.sc
        for j, a in enumerate(sc.agents):
            for f in FIELDS:
                # the applied action carries the dither and the measurement its echo: where many rows
                # share a pixel the viewer draws their min-max band (its default average hides it)
                agg = rr.components.AggregationPolicy.MinMax if f in ("applied", "measured") else None
                rec.log(f"/{f}/{a.name}", rr.SeriesLines(colors=[PALETTE[j % len(PALETTE)]],
                                                         names=[with_unit(a.name, field_unit(a, f))],
                                                         aggregation_policy=agg), static=True)
        for ref, colour in zip(sc.record.variables, variable_colours(sc)):
            rec.log(fmu_entity(rr, ref), rr.SeriesLines(colors=[colour], names=[with_unit(str(ref), ref.unit)]),
                    static=True)
        rec.log("/scenario", rr.TextDocument(scenario_document(sc), media_type=rr.MediaType.MARKDOWN), static=True)
        if self.plane is not None:
            self.plane.draw_static(rec, rr)
        self._nash_points(rec, rr, sc.start_time, style=True)   # from the first row: a live viewer sees them

    def _nash_points(self, rec, rr, t: float, style: bool = False) -> None:
        """The NE's reference lines, a point at t (at the start, with every batch, at the end: the
        line grows with the run, so that a viewer streaming it live sees it from the first row)."""
        sc = self.sc
        if sc.nash is None:
            return
        for j, a in enumerate(sc.agents):
            v = sc.nash[j]
            if v == v:
                if style:
                    rec.log(f"/nash/{a.name}", rr.SeriesLines(colors=[PALETTE[j % len(PALETTE)]],
                                                              names=[with_unit(f"{a.name}*", field_unit(a, "u"))],
                                                              widths=[0.5]), static=True)
                rec.send_columns(f"/nash/{a.name}", indexes=time_index(rr, [t]),
                                 columns=rr.Scalars.columns(scalars=np.array([v])))

    def rows(self, rec, rr, t: np.ndarray, data: np.ndarray) -> None:
        """What a batch of rows (data: rows x agents x FIELDS) adds besides the series: the NE error
        and the phase plane's path; and where the series ran, for the legends."""
        u = data[:, :, FIELDS.index("u")]
        occ = {f: data[:, :, i] for i, f in enumerate(FIELDS)}
        err = ne_error(self.sc, u) if self.sc.nash is not None else None
        if err is not None:
            occ["ne_error"] = err
        self.occupancy.add(t, occ)
        if self.sc.nash is not None:
            rec.send_columns("/ne_error", indexes=time_index(rr, t),
                             columns=rr.Scalars.columns(scalars=err.copy()))
            if len(t):
                self._nash_points(rec, rr, float(t[-1]))
        if self.plane is not None:
            # u2 upwards (see Plane); in rerun's float32 here, a diverging run's 1e176 made inf without
            # numpy's overflow warning reaching the user
            with np.errstate(over="ignore", invalid="ignore"):
                uv = np.ascontiguousarray(self.plane.flip(u[:, :2]), dtype=np.float32)
            strip = uv if self.last_uv is None else np.vstack([self.last_uv, uv])
            rec.log(f"/phase/trajectory/{self.segments:05d}", rr.LineStrips2D([strip], colors=[(90, 140, 230)]),
                    static=True)
            self.segments += 1
            self.last_uv = uv[-1:].copy()
            rec.send_columns("/phase/now", indexes=time_index(rr, t),
                             columns=rr.Points2D.columns(positions=uv.copy()))
            ok = u[:, :2][np.isfinite(u[:, :2]).all(axis=1)]
            if len(ok):
                np.minimum(self.uv_lo, ok.min(axis=0), out=self.uv_lo)
                np.maximum(self.uv_hi, ok.max(axis=0), out=self.uv_hi)

    def finish(self, rec, rr, summary: Summary) -> None:
        """The NE's reference lines to the end of the run, and the layout again with each legend in
        the corner its view's lines left free (the one sent at the start had rerun's corners)."""
        self._nash_points(rec, rr, max(summary.time, self.sc.start_time))
        legends = self.legends()
        # (not to a run that ran away: rerun draws in float32, and a box of 1e265 shows nothing)
        refit = (self.plane is not None and bool(np.isfinite(self.uv_lo).all())
                 and float(max(np.abs(self.uv_lo).max(), np.abs(self.uv_hi).max())) <= 1e30)
        if refit:         # the phase plane's box fitted to the trajectory (its axes drawn again, static)
            self.plane = Plane(self.sc, (tuple(self.uv_lo), tuple(self.uv_hi)))
            self.plane.draw_static(rec, rr)
        if legends or refit:
            rec.send_blueprint(self.blueprint(legends), make_active=True, make_default=True)
