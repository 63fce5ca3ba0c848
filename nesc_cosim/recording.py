"""rerun recordings of runs, and reading them back: what is written (the Writer: batching, the
room on the disk, flushes, the atomic rename). What a recording looks like (its entities, styles,
blueprint and phase plane) is nesc_cosim/views.py, which the Writer asks for all but the rows'
series. Timelines ``sim_time`` (exact) and ``seconds`` (whole seconds, what long runs are shown
on: views.SECONDS); ``/summary_data`` holds the summary as JSON with the time grid,
the NE and the units (what ``read`` and the exports use).

Every array handed to ``send_columns`` is a fresh copy: rerun does not copy
numpy arrays and encodes them later on another thread. Every recording gets a
fresh recording id (the viewer merges files that share one).
"""

from __future__ import annotations

import json
import re
import uuid
from pathlib import Path

import numpy as np

from .master import FIELDS, Trace
from .scenario import Scenario
from .summary import Summary
from .views import PALETTE, fmu_entity as _fmu_entity, scenario_document, time_index, unescape  # noqa: F401 - part of the API
from . import views as _views

APP_ID = "nesc-cosim"

class _Tee:
    """The file's stream and a live one, called alike; the live one's failures (a viewer gone,
    never reached) end only the live stream, with one warning."""

    def __init__(self, main, live_rec, live: "Live"):
        self.main, self.live_rec, self.live = main, live_rec, live

    def __getattr__(self, name):
        main_fn = getattr(self.main, name)

        def both(*args, **kw):
            result = main_fn(*args, **kw)
            if self.live_rec is not None:
                try:
                    getattr(self.live_rec, name)(*args, **kw)
                except Exception as exc:  # noqa: BLE001 - worded once; the file goes on
                    import sys

                    print(f"nesc-cosim: warning: live streaming stopped ({self.live.url}: {exc}); the recording "
                          "file goes on", file=sys.stderr)
                    self.live.failed = str(exc)
                    try:
                        self.live_rec.disconnect()
                    except Exception:  # noqa: BLE001
                        pass
                    self.live_rec = None
            return result

        return both


class Live:
    """Where a run streams beside its file, as it runs: ``spawn`` a native viewer, ``connect``
    to a running viewer (or any rerun gRPC server, e.g. ``rerun --save copy.rrd``), or ``serve``
    gRPC on a port for viewers to connect to (``rerun rerun+http://HOST:PORT/proxy``)."""

    def __init__(self, how: str, where: str | int | None = None):
        self.how, self.where, self.url, self.failed = how, where, "", ""
        if how == "serve":
            if where is None:
                self.where = free_port()       # not rerun's own 9876: a viewer there would take it
            self.url = f"rerun+http://127.0.0.1:{int(self.where)}/proxy"
        elif how == "connect":                 # HOST:PORT, or a URL
            self.url = str(where) if "://" in str(where) else f"rerun+http://{where}/proxy"

    def attach(self, rec, rr, blueprint) -> None:
        """Point the stream ``rec`` where this says."""
        if self.how == "connect":
            rec.connect_grpc(self.url, default_blueprint=blueprint)
        elif self.how == "spawn":
            port = free_port()
            self.url = f"rerun+http://127.0.0.1:{port}/proxy"
            import shutil
            import sys

            viewer = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))   # rerun-sdk's own
            rr.spawn(port=port, connect=False, hide_welcome_screen=True, executable_path=viewer, recording=rec)
            rec.connect_grpc(self.url, default_blueprint=blueprint)
        else:                                  # this machine only (tunnel it to share)
            rec.set_sinks(rr.GrpcServerSink(bind_ip="127.0.0.1", port=int(self.where)), default_blueprint=blueprint)

    def probe(self) -> str:
        """Before the run: why this cannot work ('' when it can). --connect: the viewer must be
        listening now (a gRPC client to nowhere retries for ~6 s and waits 5 s more at the end);
        --serve: the port must be free (rerun would report serving after failing to bind)."""
        import socket
        from urllib.parse import urlsplit

        if self.how == "serve":
            port = int(self.where)
            with socket.socket() as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError as exc:
                    return f"--serve {port}: cannot listen on 127.0.0.1:{port} ({exc.strerror}); choose another " \
                           "port, or give none for a free one"
            return ""
        if self.how == "connect":
            parts = urlsplit(self.url)
            try:
                host, port = parts.hostname or "127.0.0.1", parts.port or 9876
            except ValueError:
                return f"--connect {self.where}: not HOST:PORT or a rerun+http:// URL"
            try:
                socket.create_connection((host, port), timeout=1.0).close()
            except OSError as exc:
                self.failed = f"nothing listens at {host}:{port}: {exc.strerror or exc}"
        return ""

    def describe(self) -> str:
        if self.failed:
            return f"live streaming to {self.url} failed ({self.failed})"
        return {"connect": f"streamed to {self.url}", "spawn": f"streamed to a viewer ({self.url})",
                "serve": f"served at {self.url} while it ran"}[self.how]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# the longest a flush of the recording may wait for its sink: a file sink takes milliseconds, and a
# sink whose disk failed must not hold the run's end (the file is then cut to its last whole message)
FLUSH_TIMEOUT = 30.0


class RecordingError(Exception):
    """The recording could not be written (the disk is full, the path is not writable)."""


def check_output(path: str | Path) -> Path:
    """Where a recording may go; raises RecordingError with the reason before anything runs."""
    import os

    path = Path(path)
    if path.is_dir():
        raise RecordingError(f"--out {path} is a folder; name a file (e.g. {path / 'run.rrd'})")
    if path.exists():
        if not path.is_file():
            raise RecordingError(f"--out {path} is not a regular file")
        with open(path, "rb") as fh:
            magic = fh.read(4)
        if magic not in (b"RRF2", b""):
            raise RecordingError(f"--out {path} exists and is not a rerun recording; refusing to overwrite it")
    parent = path.parent if str(path.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(f"--out {path}: cannot create its folder ({exc.strerror})") from None
    if not os.access(parent, os.W_OK):
        raise RecordingError(f"--out {path}: the folder {parent} is not writable")
    return path


def _room(path: Path) -> float:
    """Bytes that may still be written to ``path``: free disk space, and the file-size limit."""
    import resource
    import shutil

    free = float(shutil.disk_usage(path.parent if str(path.parent) else ".").free)
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    if soft != resource.RLIM_INFINITY:
        size = path.stat().st_size if path.exists() else 0
        free = min(free, float(soft - size))
    return free


def cut_to_whole_messages(path: Path) -> bool:
    """Cut a recording whose last message was cut (a write that failed: a full disk, a file-size
    limit) back to its last whole message, so that rerun's reader reads every message before it
    (without a footer, as after kill -9). RRD framing: a 12-byte file header, then messages of
    a 16-byte header (kind, length: little-endian u64) and their payload; the End message (kind 0)
    carries the footer, and 32 bytes of trailer follow it. Returns whether it cut."""
    import struct

    size = path.stat().st_size
    with open(path, "r+b") as f:
        if size < 12 or f.read(4) != b"RRF2":
            return False
        off = 12
        while off + 16 <= size:
            f.seek(off)
            kind, length = struct.unpack("<QQ", f.read(16))
            end = off + 16 + length
            if end > size:
                break                       # this message was cut
            if kind == 0:                   # End: the footer, then its trailer
                if end + 32 <= size:
                    return False
                break
            off = end
        else:
            if off == size:
                return False
        f.truncate(off)
    return True


def rows_readable(path: Path, entity: str) -> int:
    """How many rows of ``entity`` rerun's reader yields from the file."""
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")     # "no footer": expected after a cut
        try:
            return sum(c.num_rows for c in RrdReader(str(path)).stream() if c.entity_path == entity)
        except Exception:  # noqa: BLE001 - unreadable: nothing can be read back
            return 0


class Writer:
    """A recording written as the run goes: rows are sent as they come and flushed to
    ``<path>.<random>.partial`` at least every ``flush_every`` seconds of wall time; ``finish``
    adds the summary and renames the file into place (a reader never sees half a file,
    concurrent writers never interleave). Before each flush it checks the room left on the
    disk (and under the process's file-size limit): when the next rows would not fit it
    closes the file properly (valid, with what it holds) and says so in ``stopped``."""

    MARGIN = 64 * 1024           # kept free for the summary documents and the file's footer
    FLUSH_ROWS = 20_000

    def __init__(self, path: str | Path, sc: Scenario, member: int = 0, *, flush_every: float = 2.0,
                 live: "Live | None" = None):
        import os
        import time

        import rerun as rr

        self.rr, self.sc, self.member = rr, sc, member
        self.path = Path(path)
        # an unpredictable name, created here exclusively and not through a symlink (a name known in
        # advance could be planted as a symlink to another file, which the run would overwrite)
        import secrets

        for _ in range(8):
            self.partial = self.path.with_name(f"{self.path.name}.{secrets.token_hex(8)}.partial")
            try:
                os.close(os.open(self.partial, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644))
                break
            except FileExistsError:
                continue
            except OSError as exc:
                raise RecordingError(f"cannot write the recording {self.path}: {exc.strerror}") from None
        self.flush_every, self.last_flush = flush_every, time.monotonic()
        self.layout = _views.Layout(sc)
        self.rows = 0
        self.stopped = ""            # why the recording stopped early, if it did
        self.bytes_per_row = 0.0
        self.unflushed = 0
        self._full_message = ""
        self._pending: list = []      # rows gathered since the last send (see add)
        self._pending_rows, self._last_send = 0, 0.0
        # a live viewer gets rows every BATCH_SECONDS; a file alone when it is flushed: every send is a
        # chunk per entity, and the file's footer keeps each chunk's metadata in memory (~0.8 KB) to the end
        self._send_every = self.BATCH_SECONDS if live is not None else flush_every
        try:
            rid = uuid.uuid4()
            self.rec = rr.RecordingStream(APP_ID, recording_id=rid)
            bp = self.layout.blueprint()
            self.rec.save(str(self.partial), default_blueprint=bp)
            if live is not None:  # a stream of its own with the same id: a viewer that fails loses the file nothing
                other = rr.RecordingStream(APP_ID, recording_id=rid)
                try:
                    live.attach(other, rr, bp)
                    self.rec = _Tee(self.rec, other, live)
                except Exception as exc:  # noqa: BLE001 - no viewer: the file goes on without one
                    import sys

                    live.failed = str(exc).strip().splitlines()[0]
                    print(f"nesc-cosim: warning: no live stream ({live.failed}); the recording file goes on",
                          file=sys.stderr)
            self.layout.static(self.rec, rr)
        except Exception as exc:  # noqa: BLE001 - the writer's own errors, worded once
            raise RecordingError(f"cannot write the recording {self.path}: {exc}") from None

    BATCH_ROWS, BATCH_SECONDS = 4096, 0.25

    def add(self, t: np.ndarray, data: np.ndarray, rec: np.ndarray | None = None) -> None:
        """Rows: times (r,), data (r, K, agents, FIELDS) and the recorded FMU variables (r, K, R).
        A supervised run hands rows on in many small batches as it drains them: they are gathered
        and sent together (at most BATCH_ROWS rows apart, and BATCH_SECONDS of wall time with a live
        stream, flush_every without), so the cost of a send (some twenty entity columns, twice with
        a live stream) is paid rarely and the file holds few, large chunks."""
        import time

        if self.stopped or not len(t):
            return
        self._pending.append((t, data, rec))
        self._pending_rows += len(t)
        if self._pending_rows >= self.BATCH_ROWS or time.monotonic() - self._last_send >= self._send_every:
            self._send_pending()

    def _send_pending(self) -> None:
        import time

        pending = self._pending
        if not pending:
            return
        self._pending, self._pending_rows, self._last_send = [], 0, time.monotonic()
        if len(pending) == 1:
            t, data, rec = pending[0]
        else:
            t = np.concatenate([p[0] for p in pending])
            data = np.concatenate([p[1] for p in pending])
            rec = None if pending[0][2] is None else np.concatenate([p[2] for p in pending])
        self._send(t, data, rec)

    def _send(self, t: np.ndarray, data: np.ndarray, rec: np.ndarray | None = None) -> None:
        """Rows to the stream(s); copies are sent (rerun keeps references)."""
        import time

        if self.stopped or not len(t):
            return
        if len(t) > self.FLUSH_ROWS:          # in slices, each flushed: rerun's buffers stay small
            for a in range(0, len(t), self.FLUSH_ROWS):
                self._send(t[a: a + self.FLUSH_ROWS], data[a: a + self.FLUSH_ROWS],
                           None if rec is None else rec[a: a + self.FLUSH_ROWS])
            return
        rr, m = self.rr, self.member
        try:
            fit = self._rows_that_fit(len(t))
            if fit < len(t):                   # what fits goes in, then the file is closed cleanly
                if fit:
                    self._send(t[:fit], data[:fit], None if rec is None else rec[:fit])
                self._stop(self._full_message)
                return
            for fi, f in enumerate(FIELDS):
                for j, a in enumerate(self.sc.agents):
                    self._series(f"/{f}/{a.name}", t, data[:, m, j, fi])
            if rec is not None:
                for q, ref in enumerate(self.sc.record.variables):
                    self._series(_fmu_entity(rr, ref), t, rec[:, m, q])
            self.layout.rows(self.rec, rr, t, data[:, m])
            self.rows += len(t)
            self.unflushed += len(t)
            # flushed every flush_every seconds, and every FLUSH_ROWS rows: what rerun buffers stays bounded
            if time.monotonic() - self.last_flush >= self.flush_every or self.unflushed >= self.FLUSH_ROWS:
                self.flush()
        except RecordingError:
            raise
        except Exception as exc:  # noqa: BLE001
            self._stop(f"writing the recording failed: {exc}")

    def _series(self, entity: str, t: np.ndarray, col: np.ndarray) -> None:
        """A scalar series' recorded samples (NaN: not recorded at that row, e.g. the final row's
        applied action)."""
        ok = ~np.isnan(col)
        if ok.any():
            rr = self.rr
            self.rec.send_columns(entity, indexes=time_index(rr, t[ok]),
                                  columns=rr.Scalars.columns(scalars=col[ok].copy()))

    def _rows_that_fit(self, rows: int) -> int:
        """How many of the next rows fit on the disk (twice their expected size, and the margin)."""
        n = len(self.sc.agents)
        per_row = max(self.bytes_per_row, 16.0 * (len(FIELDS) * n + 3))
        per_call = 600.0 * (len(FIELDS) * n + 3)          # a chunk's own overhead per entity
        room = _room(self.partial) - self.MARGIN - 2.0 * self.unflushed * per_row
        fit = int((room / 2.0 - per_call) / per_row)
        if fit < rows:
            self._full_message = (f"the disk is full: {max(room, 0) / 1e6:.3g} MB left for {self.path.name}; the "
                                  f"recording stopped after {self.rows + max(fit, 0)} rows")
        return max(0, min(rows, fit))

    def flush(self) -> None:
        import time

        if self.stopped:
            return
        self._send_pending()
        if self.stopped:
            return
        t0 = time.monotonic()
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT)
        self.last_flush = time.monotonic()
        # a disk filled by another process since the last check (the check before each block cannot
        # see it coming): rerun's sink fails and every later flush waits for it, so the file is
        # closed here, once, instead of at every flush
        room = _room(self.partial)
        if room < self.MARGIN or self.last_flush - t0 >= FLUSH_TIMEOUT:
            self._stop(f"the disk is full: {max(room, 0) / 1e6:.3g} MB left for {self.path.name}; the recording "
                       f"stopped after {self.rows} rows")
            return
        size = self.partial.stat().st_size if self.partial.exists() else 0
        if self.rows:
            self.bytes_per_row = max(self.bytes_per_row, size / self.rows)
        self.unflushed = 0

    def _stop(self, why: str) -> None:
        if not self.stopped:
            self.stopped = why
            try:
                self.rec.log("/fault", self.rr.TextDocument(f"recording stopped: {why}"), static=True)
                self.rec.flush(timeout_sec=1.0)     # (a sink that failed will not take it)
            except Exception:  # noqa: BLE001 - the file keeps what was flushed
                pass

    def finish(self, summary: Summary) -> Path:
        """The summary documents, the file closed and renamed into place; returns the final path."""
        import os

        self._send_pending()
        rr = self.rr
        try:
            if not self.stopped:
                self.layout.finish(self.rec, rr, summary)
            if not self.stopped or _room(self.partial) > 64 * 1024:
                self.rec.log("/summary", rr.TextDocument(summary.markdown(), media_type=rr.MediaType.MARKDOWN),
                             static=True)
                self.rec.log("/summary_data", rr.TextDocument(json.dumps(summary_data(self.sc, summary),
                                                                         allow_nan=False)), static=True)
                if summary.status != "ok" and not self.stopped:
                    self.rec.log("/fault", rr.TextDocument(f"{summary.status} at t = {summary.time:g} s: "
                                                           f"{summary.message}"), static=True)
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT)
        except Exception as exc:  # noqa: BLE001
            self.stopped = self.stopped or f"writing the recording failed: {exc}"
        finally:
            try:
                self.rec.disconnect()
            except Exception:  # noqa: BLE001
                pass
        try:
            if cut_to_whole_messages(self.partial) or self.stopped:
                # what the message says is what can be read back
                n = rows_readable(self.partial, f"/u/{self.sc.agents[0].name}")
                self.stopped = re.sub(r"stopped after \d+ rows", f"stopped after {n} rows", self.stopped or
                                      f"writing the recording failed: {n} rows can be read back")
        except OSError as exc:
            self.stopped = self.stopped or f"writing the recording failed: {exc}"
        try:
            os.replace(self.partial, self.path)
        except OSError as exc:
            raise RecordingError(f"cannot put the recording in place at {self.path} ({exc.strerror}); it is "
                                 f"in {self.partial}") from None
        return self.path


def summary_data(sc: Scenario, summary: Summary) -> dict:
    """The summary as plain data (no NaN: JSON), with what a reader needs to use the series: the time
    grid (every row is at start_time + k step), the NE and each signal's unit from the FMUs' model
    descriptions."""
    d = summary.as_dict()
    d.update({"start_time": sc.start_time, "step": sc.step, "every": sc.record.every,
              "nash": {a.name: (None if sc.nash is None or sc.nash[j] != sc.nash[j] else sc.nash[j])
                       for j, a in enumerate(sc.agents)},
              "nash_directions": [list(v) for v in sc.nash_directions],
              "units": {**{f"{f}.{a.name}": (a.measures.unit if f == "measured" else
                                             a.drives[0].unit if a.drives else "")
                           for a in sc.agents for f in ("u", "z", "applied", "measured")},
                        **{str(r): r.unit for r in sc.record.variables}}})
    return d


def write(path: str | Path, sc: Scenario, trace: Trace, summary: Summary, member: int = 0) -> Path:
    """Write one member of a whole trace to ``path`` (parent folders are created)."""
    w = Writer(check_output(path), sc, member)
    rows = trace.rows
    w.add(trace.t[:rows], trace.data[:rows], trace.vars[:rows])
    w.finish(summary)
    if w.stopped:
        raise RecordingError(f"the recording {path} is incomplete: {w.stopped}")
    return Path(path)


def read(path: str | Path) -> dict[str, object]:
    """Read a recording back: {entity path: (times in s, values)} for scalar and
    point series, {entity path: text} for text documents."""
    from rerun.chunk import RrdReader

    import warnings

    out: dict[str, object] = {}
    series: dict[str, list] = {}
    with warnings.catch_warnings():   # a streamed copy (rerun --save, download) has no footer: read it whole
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        reader = RrdReader(str(path))
    for chunk in reader.stream():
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


def _last_blueprint(path: str | Path) -> list:
    """The record batches of a recording's last blueprint (the one a viewer shows: a run sends its
    layout again at the end, with the legends placed)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    best, latest = [], -1
    for store in reader.blueprints():        # (not in the file's order): the one sent last
        chunks = list(reader.stream(store=store))
        t = max((max(c.to_record_batch().column("log_time").cast("int64").to_pylist() or [-1])
                 for c in chunks if "log_time" in c.to_record_batch().schema.names), default=-1)
        if t > latest:
            best, latest = chunks, t
    return best


def views(path: str | Path) -> list[tuple[str, str, str]]:
    """The views of a recording's blueprint: (kind, name, origin), e.g. ("TimeSeries", "u", "/u")."""
    out = []
    for chunk in _last_blueprint(path):
        rb = chunk.to_record_batch()
        if "ViewBlueprint:class_identifier" not in rb.schema.names:
            continue
        get = {n: rb.column(n).to_pylist()[0] for n in
               ("ViewBlueprint:class_identifier", "ViewBlueprint:display_name", "ViewBlueprint:space_origin")}
        out.append(tuple((v or [""])[0] for v in get.values()))
    return sorted(out)


def _per_view(path: str | Path, column: str) -> dict:
    """A component of the views in a recording's blueprint (sent last), by view name: the first
    value of ``column`` in a chunk below each view's entity (e.g. its PlotLegend or VisualBounds2D)."""
    names, values = {}, {}
    for chunk in _last_blueprint(path):
        rb = chunk.to_record_batch()
        ent = str(chunk.entity_path)
        if "ViewBlueprint:display_name" in rb.schema.names:
            names[ent] = (rb.column("ViewBlueprint:display_name").to_pylist()[0] or [""])[0]
        if column in rb.schema.names:
            v = (rb.column(column).to_pylist()[0] or [None])[0]
            if v is not None:
                values[ent.rsplit("/", 1)[0]] = v
    return {names[v]: x for v, x in values.items() if v in names}


def visual_bounds(path: str | Path) -> dict[str, tuple]:
    """Each 2-D view's visual bounds in a recording's blueprint, by view name: (x_range, y_range)."""
    return {name: (tuple(v["x_range"]), tuple(v["y_range"])) for name, v in
            _per_view(path, "VisualBounds2D:range").items()}


def timeline(path: str | Path) -> str:
    """The timeline a recording's layout shows (views.timeline: ``seconds`` for long runs)."""
    for chunk in _last_blueprint(path):
        rb = chunk.to_record_batch()
        if "TimePanelBlueprint:timeline" in rb.schema.names:
            return (rb.column("TimePanelBlueprint:timeline").to_pylist()[0] or [""])[0]
    return ""


def legends(path: str | Path) -> dict[str, str]:
    """Each time-series view's legend corner in a recording's blueprint ("RightTop", ...), by view name."""
    import rerun.blueprint as rrb

    return {name: rrb.components.Corner2D(v).name for name, v in _per_view(path, "PlotLegend:corner").items()}
