"""rerun recordings, read back with rerun's own reader and compared with the
run's own results."""

from __future__ import annotations

import numpy as np
import pytest
from rerun.chunk import RrdReader

from nesc_cosim import master, recording, scenario
from nesc_cosim.master import FIELDS
from conftest import SCENARIOS


@pytest.fixture(scope="module")
def bilinear_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "bilinear.rrd"
    from conftest import run_cli

    r = run_cli("run", str(SCENARIOS / "bilinear_nesc.toml"), "--stop-time", "200", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    sc = scenario.load(SCENARIOS / "bilinear_nesc.toml", [("run.stop_time", 200.0)])
    result, trace = master.simulate(sc)
    return out, sc, result, trace, r


def first_values(path, column: str) -> dict:
    """Each entity's first value of a component column in a recording (e.g. its static style)."""
    out = {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        if column in rb.schema.names:
            out[chunk.entity_path] = rb.column(column)[0].as_py()
    return out


def test_recording_holds_the_runs_trace(bilinear_run):
    out, sc, result, trace, _ = bilinear_run
    rec = recording.read(out)
    t_run = trace.t[: trace.rows]
    for fi, field in enumerate(FIELDS):
        for j, agent in enumerate(sc.agents):
            t, v = rec[f"/{field}/{agent.name}"]
            expected = trace.data[: trace.rows, 0, j, fi]
            keep = ~np.isnan(expected)
            np.testing.assert_allclose(t, t_run[keep], atol=1e-9)
            np.testing.assert_array_equal(v, expected[keep])
    t, err = rec["/ne_error"]
    u = trace.column("u")[:, 0, :]
    np.testing.assert_allclose(err, np.linalg.norm(u - np.array([2.0, -3.0]), axis=1), rtol=1e-15)
    assert rec["/u/player1"][1][-1] == result.final["u"][0, 0]


def test_recording_has_scenario_summary_blueprint_and_phase_plane(bilinear_run):
    out, sc, result, trace, cli_result = bilinear_run
    rec = recording.read(out)
    assert "stop_time = 200.0" in rec["/scenario"]
    assert "player1" in rec["/summary"] and "NE error" in rec["/summary"]
    t, now = rec["/phase/now"]
    assert len(t) == trace.rows
    # drawn at (u1, -u2): rerun's 2-D view counts y downwards, so u2 reads upwards
    _, u1 = rec["/u/player1"]
    _, u2 = rec["/u/player2"]
    np.testing.assert_allclose(now[:, 0], u1, rtol=1e-6, atol=1e-6)       # rerun keeps positions as float32
    np.testing.assert_allclose(now[:, 1], -u2, rtol=1e-6, atol=1e-6)
    labels = first_values(out, "Points2D:labels")
    assert labels["/phase/start_label"] == ["u(0)"] and labels["/phase/nash_label"] == ["u*"]
    assert labels["/phase/axes/y_labels"][:2] == ["-15", "-10"] and "5" in labels["/phase/axes/x_labels"]
    assert labels["/phase/axes/names"] == ["player1 \u2192", "player2 \u2191"]
    reader = RrdReader(str(out))
    assert len(reader.blueprints()) == 2     # at the start (a live viewer's), and at the end with the legends placed
    assert reader.recordings()[0].application_id == "nesc-cosim"
    # the CLI's summary table names the final actions and the NE error
    assert "NE error" in cli_result.stdout and "player2" in cli_result.stdout


def test_blueprint_views(bilinear_run, tmp_path):
    out, sc, result, trace, _ = bilinear_run
    v = recording.views(out)
    series = {(name, origin) for kind, name, origin in v if kind == "TimeSeries"}
    assert series == {("u", "/u"), ("z", "/z"), ("xi", "/xi"), ("applied", "/applied"), ("measured", "/measured"),
                      ("NE error", "/ne_error")}
    assert ("2D", "phase plane (player1, player2)", "/phase") in v
    assert {name for kind, name, _ in v if kind == "TextDocument"} == {"summary", "scenario"}
    # the NE as reference lines in the u view
    rec = recording.read(out)
    t, ne = rec["/nash/player1"]
    # ... from the first row on (a point at the start, one with every batch, one at the end), so
    # that a viewer watching the run live has them while it runs
    assert set(ne) == {2.0} and len(ne) >= 3 and t[0] == 0.0 and t[-1] == pytest.approx(200.0)
    assert list(t) == sorted(t)
    # a market of four agents has no phase plane
    sc4 = scenario.load(SCENARIOS / "fixed_demand.toml", [("run.stop_time", 10.0)])
    r4, t4 = master.simulate(sc4)
    from nesc_cosim.summary import summarize

    p4 = recording.write(tmp_path / "m.rrd", sc4, t4, summarize(sc4, t4, r4))
    v4 = recording.views(p4)
    assert not [x for x in v4 if x[0] == "2D"]
    # producers' costs and the regulator's gradient in views of their own
    names = {name for kind, name, _ in v4 if kind == "TimeSeries"}
    assert {"measured (costs, payoffs)", "measured (gradients)"} <= names and "measured" not in names


def test_legends_sit_where_the_lines_are_not(bilinear_run):
    """rerun draws a legend inside its plot; the run's layout, sent again at its end, puts each
    time-series view's legend in the corner its lines left free. Checked against the lines read
    back from the recording: the chosen corner's quarter-width box holds (almost) none of them,
    and no other corner holds fewer."""
    out, sc, *_ = bilinear_run
    corners = recording.legends(out)
    assert set(corners) >= {"u", "z", "xi", "applied", "measured", "NE error"}, corners
    rec = recording.read(out)
    for view, prefix, levels in (("u", "/u/", [2.0, -3.0]), ("xi", "/xi/", []), ("NE error", "/ne_error", [])):
        series = [rec[e] for e in rec if e.startswith(prefix)]
        t = np.concatenate([s[0] for s in series] + [series[0][0] for _ in levels])
        v = np.concatenate([s[1] for s in series] + [np.full(len(series[0][0]), c) for c in levels])
        x = (t - t.min()) / np.ptp(t)
        y = (v - v.min()) / np.ptp(v)
        w, h = 0.2, 0.2
        share = {"RightTop": np.mean((x > 1 - w) & (y > 1 - h)), "RightBottom": np.mean((x > 1 - w) & (y < h)),
                 "LeftTop": np.mean((x < w) & (y > 1 - h)), "LeftBottom": np.mean((x < w) & (y < h))}
        assert share[corners[view]] <= 0.01 and share[corners[view]] == min(share.values()), (view, corners, share)
    # the layout's views are those of the last blueprint sent, once each
    assert len(recording.views(out)) == len(set(recording.views(out)))


def test_every_recording_gets_its_own_id(tmp_path):
    sc = scenario.load(SCENARIOS / "quadratic_nesc.toml", [("run.stop_time", 5.0)])
    result, trace = master.simulate(sc)
    from nesc_cosim.summary import summarize

    s = summarize(sc, trace, result)
    a = recording.write(tmp_path / "a.rrd", sc, trace, s)
    b = recording.write(tmp_path / "b.rrd", sc, trace, s)
    ida = RrdReader(str(a)).recordings()[0].recording_id
    idb = RrdReader(str(b)).recordings()[0].recording_id
    assert ida != idb


def test_default_output_goes_under_runs(tmp_path):
    from conftest import run_cli

    src = (SCENARIOS / "quadratic_nesc.toml").read_text().replace('path = "runs/quadratic_nesc.rrd"\n', "")
    (tmp_path / "q.toml").write_text(src)
    r = run_cli("run", str(tmp_path / "q.toml"), "--stop-time", "5", "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "runs" / "q.rrd").is_file()
    assert recording.read(tmp_path / "runs" / "q.rrd")["/u/player1"][0].max() == pytest.approx(5.0)


def test_applied_and_measured_are_drawn_as_min_max_bands(bilinear_run):
    """The viewer averages rows that share a pixel, which hides the +-a dither in 'applied' (and its
    echo in 'measured'); the recording asks for the min-max band there, and for nothing on u."""
    out = bilinear_run[0]
    policy = first_values(out, "SeriesLines:aggregation_policy")
    import rerun as rr

    minmax = int(rr.components.AggregationPolicy.MinMax.value)
    assert policy["/applied/player1"] == [minmax] and policy["/measured/player2"] == [minmax]
    assert policy.get("/u/player1") in (None, [])


def test_the_phase_plane_is_fitted_to_the_trajectory_at_the_end(bilinear_run):
    """While a run streams, the phase plane's box is u(0) and u* with a wide margin (the path is not
    known yet); the layout sent at the end fits it to the path (and u(0), u*) with a tenth's margin
    and its ticks: the whole path inside, and it fills most of the box (before: a 25 x 25 box for
    a path of 5 x 6 on the bilinear game)."""
    out, sc, result, trace, _ = bilinear_run
    ((x0, x1), (y0, y1)), = [b for name, b in recording.visual_bounds(out).items() if name.startswith("phase plane")]
    u1 = trace.data[: trace.rows, 0, 0, FIELDS.index("u")]
    u2 = trace.data[: trace.rows, 0, 1, FIELDS.index("u")]
    assert x0 < u1.min() and u1.max() < x1 and y0 < -u2.max() and -u2.min() < y1     # drawn at (u1, -u2)
    span = max(u1.max() - u1.min(), u2.max() - u2.min(), 5.0)        # u(0) = (0, 0) and u* = (2, -3) inside too
    assert max(x1 - x0, y1 - y0) < 2.2 * span, ((x0, x1), (y0, y1), span)


def test_long_runs_are_shown_on_a_timeline_of_seconds(tmp_path):
    """rerun labels a long duration axis in minutes and hours (+10m, +1h); every row is also on
    ``seconds`` (its whole seconds, a sequence, whose ticks are plain numbers), and the layout of a
    run of 120 s or more shows that one; a shorter run keeps sim_time, which reads seconds there."""
    from conftest import run_cli

    for stop, shown in ((130.0, "seconds"), (20.0, "sim_time")):
        out = tmp_path / f"q{stop:g}.rrd"
        r = run_cli("run", str(SCENARIOS / "quadratic_nesc.toml"), "--stop-time", str(stop), "--no-progress",
                    "--out", str(out))
        assert r.returncode == 0, r.stderr
        assert recording.timeline(out) == shown
    pairs = []
    for chunk in RrdReader(str(out)).stream():
        rb = chunk.to_record_batch()
        if chunk.entity_path == "/u/player1" and "Scalars:scalars" in rb.schema.names:
            pairs.append((rb.column("sim_time").cast("int64").to_numpy() / 1e9, rb.column("seconds").to_numpy()))
    t = np.concatenate([p[0] for p in pairs])
    s = np.concatenate([p[1] for p in pairs])
    assert len(t) == 2001 and np.array_equal(s, np.floor(t + 1e-9).astype(np.int64)) and s[-1] == 20


def test_an_agent_has_one_colour_in_every_view_recorded_variables_too(tmp_path):
    """A recorded FMU variable that an agent measures or drives is drawn in that agent's colour;
    the others take colours no agent has (the palette after the agents')."""
    from conftest import run_cli
    from nesc_cosim.views import PALETTE

    out = tmp_path / "fd.rrd"
    r = run_cli("run", str(SCENARIOS / "fixed_demand.toml"), "--stop-time", "1", "--no-progress", "--out", str(out),
                "--set", 'record.variables=["producer1.J", "market.lambda", "market.U_d"]')
    assert r.returncode == 0, r.stderr
    colours = {e: ((c[0] >> 24) & 255, (c[0] >> 16) & 255, (c[0] >> 8) & 255)
               for e, c in first_values(out, "SeriesLines:colors").items()}
    agents = ["producer1", "producer2", "producer3", "regulator"]
    assert colours["/fmu/producer1/J"] == colours["/u/producer1"] == PALETTE[0]
    assert colours["/fmu/market/lambda"] == colours["/u/regulator"] == PALETTE[3]      # the regulator drives it
    assert colours["/fmu/market/U_d"] == PALETTE[4] and PALETTE[4] not in [colours[f"/u/{a}"] for a in agents]


def test_legend_entries_carry_the_fmus_units(tmp_path):
    """rerun's time-series views have no axis titles: each series' legend entry carries its unit
    from the FMUs' model descriptions (the market's actions in kW, the regulator's measured excess
    supply in kW, the price none), the NE lines too."""
    out = tmp_path / "fd.rrd"
    from conftest import run_cli

    r = run_cli("run", str(SCENARIOS / "fixed_demand.toml"), "--stop-time", "2", "--no-progress", "--out", str(out))
    assert r.returncode == 0, r.stderr
    names = first_values(out, "SeriesLines:names")
    assert names["/u/producer1"] == ["producer1 [kW]"] and names["/nash/producer2"] == ["producer2* [kW]"]
    assert names["/measured/regulator"] == ["regulator [kW]"] and names["/xi/regulator"] == ["regulator [kW]"]
    assert names["/u/regulator"] == ["regulator"] and names["/measured/producer1"] == ["producer1"]


def test_a_streamed_file_holds_few_large_chunks_and_every_row(tmp_path):
    """A supervised run hands rows on in many small drains. Each send to rerun is a chunk per entity,
    and a file's footer keeps every chunk's metadata in memory to the end (~0.8 KB each): a writer
    without a live stream sends when it flushes (every 2 s) or when BATCH_ROWS are pending, not
    every 0.25 s as it does for a viewer."""
    import time

    from nesc_cosim.summary import summarize

    sc = scenario.load(SCENARIOS / "quadratic_nesc.toml", [("run.stop_time", 20.0), ("record.every", 1)])
    result, trace = master.simulate(sc)
    t, data, _ = trace.take(0, trace.rows)
    w = recording.Writer(tmp_path / "s.rrd", sc)
    for idx in np.array_split(np.arange(len(t)), 20):     # 20 drains of 100 rows over 1.2 s
        w.add(t[idx], data[idx])
        time.sleep(0.06)
    path = w.finish(summarize(sc, trace, result))
    chunks = [c for c in RrdReader(str(path)).stream() if c.entity_path == "/u/player1"
              and "Scalars:scalars" in c.to_record_batch().schema.names]   # the static SeriesLines aside
    assert len(chunks) == 2, len(chunks)                  # the first drain at once, the rest at the end
    tu, u = recording.read(path)["/u/player1"]
    assert len(tu) == len(t) and np.array_equal(u, data[:, 0, 0, FIELDS.index("u")])
