"""The benchmark matrix: every problem's NE formula against the full-information solver, every
algorithm on the strongly monotone game, the paper's claim as one row, and a bench that is
killed and resumed giving the same table byte for byte."""

from __future__ import annotations

import math

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nesc_cosim import bench, nash, problems, scenario, sweep
from conftest import ROOT, run_cli


def cell_scenario(tmp_path, problem, algorithm="nesc", **params):
    raw = problems.scenario_dict(problem, algorithm, params)
    f = tmp_path / f"{problem}_{algorithm}.toml"
    f.write_text(scenario._dump_toml(raw))
    return scenario.load(f)


@pytest.mark.parametrize("problem,params", [("bilinear", {"N": 2}), ("bilinear", {"N": 4}), ("quadratic", {"q": 0.5}),
                                            ("market", {"N": 3}), ("market", {"N": 5}),
                                            pytest.param("lag-market", {}, marks=pytest.mark.slow),
                                            ("cournot", {"N": 3}), ("cournot", {"N": 4}),
                                            ("source-seeking", {"N": 4, "c": 2.0}), ("exp-game", {"N": 2}),
                                            ("exp-game", {"N": 3}), ("ev-charging", {"N": 3}),
                                            ("ev-charging", {"N": 12}),
                                            pytest.param("delay-market", {}, marks=pytest.mark.slow),
                                            ("congested-market", {}), ("congested-market", {"capacity": 250.0})])
def test_each_problems_ne_formula_is_the_solvers(tmp_path, problem, params):
    sc = cell_scenario(tmp_path, problem, **params)
    start = np.array(sc.nash) * 1.1 + 0.5       # near, not at, the formula's NE
    sol = nash.solve(sc, u0=start)
    np.testing.assert_allclose(sol.u, sc.nash, rtol=1e-6, atol=1e-6)


def test_the_paper_bilinear_game_is_the_n_player_games_n2_case(tmp_path):
    """MonotoneGame with N = 2, q = 0 has the costs of BilinearGame: J1 = (u1 - 2)(u2 + 3), J2 = -J1."""
    sc = cell_scenario(tmp_path, "bilinear")
    ev = nash.SteadyStateEvaluator(sc)
    try:
        for u in ([0.0, 0.0], [1.5, -2.0], [3.0, 1.0]):
            J = ev.measure(np.array(u))
            assert J[0] == pytest.approx((u[0] - 2) * (u[1] + 3)) and J[1] == pytest.approx(-J[0])
    finally:
        ev.close()


def small_spec(tmp_path, problems_toml: str, algorithms: list, seeds: int = 1) -> Path:
    f = tmp_path / "spec.toml"
    f.write_text(f"[bench]\nseeds = {seeds}\nseed = 5\nalgorithms = {algorithms!r}\n\n{problems_toml}".replace("'", '"'))
    return f


def test_every_algorithm_reaches_the_ne_of_the_strongly_monotone_game(tmp_path):
    """... or comes as near as its theory says: fixed-time only practically (its flow is not
    Lipschitz at the NE, so the estimate's ripple keeps it about 1.5 % off), tikhonov to the
    regularised NE of its weight delta(t) (its bias is that point's distance, checked here)."""
    f = small_spec(tmp_path, "[problems.quadratic]\nq = 1.0\n", list(problems.ALGORITHMS))
    spec = bench.load(f, out=tmp_path / "out")
    res = bench.run(spec, sweep.LocalExecutor(2), progress=False)
    by = {r.cell.algorithm: r for r in res.cells}
    for name, r in by.items():
        if name in ("fixed-time", "tikhonov"):
            continue
        assert r.verdicts == {"converged": 1}, (r.cell.algorithm, r.verdicts)
        assert all(np.isfinite(r.t_ne)) and max(r.final_error) < 0.01
    assert max(by["fixed-time"].final_error) < 0.025
    # every algorithm has a regret, the full-information ones too (their cost named for them)
    assert all(np.isfinite(r.regret).all() for r in by.values()), {n: r.regret for n, r in by.items()}
    # tikhonov: F(u) + delta (u - u0) = 0 with F(u) = M (u - u*), M = [[q, k], [-k, q]] = [[1, 1], [-1, 1]],
    # u0 = 0, u* = (2, -3), delta = 0.1 / sqrt(1 + t / 100) at the window's middle (t = 1000 - 166.7 / 2)
    delta = 0.1 / math.sqrt(1 + (1000 - 166.66666666666666 / 2) / 100)
    ustar = np.array([2.0, -3.0])
    offset = -delta * np.linalg.solve(np.array([[1.0, 1.0], [-1.0, 1.0]]) + delta * np.eye(2), ustar)
    predicted = np.max(np.abs(offset) / np.abs(ustar))
    assert by["tikhonov"].bias[0] == pytest.approx(predicted, rel=0.1), (by["tikhonov"].bias, predicted)
    assert (tmp_path / "out" / "bench.png").stat().st_size > 10_000
    assert "| quadratic | nesc | 1 | 1 | 1 | 0 |" in (tmp_path / "out" / "bench.md").read_text()


def test_the_papers_claim_as_one_row_nesc_converges_on_the_bilinear_game_frihauf_does_not(tmp_path):
    """... and plain pseudogradient play, with the exact gradient, does not either: the paper's
    argument (a merely monotone game's pseudogradient is a rotation about the NE; following it
    keeps the orbit's radius, and with F held over each step the radius grows)."""
    f = small_spec(tmp_path, "[problems.bilinear]\nN = 2\n", ["nesc", "frihauf", "frihauf-filtered",
                                                             "pseudogradient"], seeds=2)
    res = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False)
    by = {r.cell.algorithm: r for r in res.cells}
    assert by["nesc"].verdicts == {"converged": 2}
    assert by["frihauf"].verdicts == {"not converged": 2}
    assert by["frihauf-filtered"].verdicts == {"not converged": 2}
    assert all(t == float("inf") for t in by["frihauf"].t_ne + by["frihauf-filtered"].t_ne)
    assert max(by["nesc"].final_error) < 0.02 < min(by["frihauf"].final_error)
    pg = by["pseudogradient"]
    sc = scenario.load(next((tmp_path / "out" / "scenarios").glob("bilinear*pseudogradient*.toml")))
    start = np.linalg.norm((np.array([a.u0 for a in sc.agents]) - sc.nash) / np.maximum(1.0, np.abs(sc.nash)))
    assert pg.verdicts == {"not converged": 2} and min(pg.final_error) >= 0.99 * start, (pg.final_error, start)


@pytest.mark.slow
def test_a_killed_bench_resumes_to_the_same_table_byte_for_byte(tmp_path):
    text = ("[problems.market]\nN = 3\nstop_time = 600.0\n\n[problems.source-seeking]\nN = 3\nstop_time = 600.0\n")
    f = small_spec(tmp_path, text, ["nesc", "frihauf", "frihauf-washout", "nesc-full"], seeds=3)
    whole = tmp_path / "whole"
    r = run_cli("bench", str(f), "--out", str(whole), "--no-progress")
    assert r.returncode == 0, r.stderr
    cut = tmp_path / "cut"
    cmd = [sys.executable, "-m", "nesc_cosim", "bench", str(f), "--out", str(cut), "--no-progress", "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    end = time.monotonic() + 120
    while time.monotonic() < end and len(list(cut.glob("cells/*/chunks/*.npz"))) < 2:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)          # the bench and its workers, mid-way
    proc.wait()
    stored = len(list(cut.glob("cells/*/chunks/*.npz")))
    assert 2 <= stored < 8 and not (cut / "bench.csv").exists()
    r = run_cli("bench", str(f), "--out", str(cut), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert f"({stored * 3} resumed)" in r.stdout              # a chunk per cell: its 3 seeds
    for name in ("bench.csv", "members.csv", "bench.md"):
        assert (cut / name).read_bytes() == (whole / name).read_bytes(), name


def test_bad_bench_specs_are_one_line_naming_the_field(tmp_path):
    f = tmp_path / "bad.toml"
    for body, expect in (("[bench]\nalgorithms = [\"nope\"]\n[problems.market]\n", "bench.algorithms"),
                         ("[bench]\nalgorithms = [\"stankovic\"]\n[problems.market]\n", "is now frihauf-washout"),
                         ("[problems.market]\nwhat = 1\n", "problems.market.what"),
                         ("[problems.x]\nproblem = \"nope\"\n", "problems.x.problem"),
                         ("[bench]\nseeds = 2\n", "problems")):
        f.write_text(body)
        r = run_cli("bench", str(f), "--out", str(tmp_path / "o"), "--no-progress")
        assert r.returncode == 2 and expect in r.stderr and "Traceback" not in r.stderr, (body, r.stderr)


@pytest.mark.slow
def test_a_bench_on_a_real_dask_cluster_gives_the_local_table(tmp_path):
    distributed = pytest.importorskip("distributed")
    f = small_spec(tmp_path, "[problems.quadratic]\nq = 1.0\nstop_time = 300.0\n\n[problems.source-seeking]\n"
                             "N = 3\nstop_time = 300.0\n", ["nesc", "frihauf", "nesc-full"], seeds=2)
    local = bench.run(bench.load(f, out=tmp_path / "local"), sweep.LocalExecutor(2), progress=False)
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address="127.0.0.1:0")
    try:
        ex = sweep.DaskExecutor(cluster.scheduler_address)
        try:
            bench.run(bench.load(f, out=tmp_path / "dask"), ex, progress=False)
        finally:
            ex.close()
    finally:
        cluster.close()
    for name in ("bench.csv", "members.csv", "bench.md"):
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "local" / name).read_bytes(), name
    assert len(local.cells) == 6


@pytest.mark.slow
def test_bench_seeds_sample_starts_frequencies_and_phases(tmp_path):
    """[bench] draw: every cell's seeds draw u(0), the dither frequencies and phases (before, seeds
    changed only the small measurement noise). The cells' scenarios say what is drawn."""
    f = tmp_path / "spec.toml"
    f.write_text('[bench]\nseeds = 3\nseed = 5\nalgorithms = ["nesc"]\n'
                 'draw = { u0_spread = 0.5, kappa_spread = 0.05, phase = true }\n[problems.quadratic]\nq = 1.0\n')
    (tmp_path / "p").mkdir()
    plain = small_spec(tmp_path / "p", "[problems.quadratic]\nq = 1.0\n", ["nesc"], seeds=3)
    res = bench.run(bench.load(f, out=tmp_path / "drawn"), sweep.LocalExecutor(2), progress=False)
    same = bench.run(bench.load(plain, out=tmp_path / "plain"), sweep.LocalExecutor(2), progress=False)
    (cell,), (fixed,) = res.cells, same.cells
    assert cell.verdicts == {"converged": 3}
    # the noise alone spreads the times by about a second; the draws by tens of seconds
    assert np.ptp(cell.t_ne) > 10 * np.ptp(fixed.t_ne), (cell.t_ne, fixed.t_ne)
    assert "[sweep.draw]" in cell.cell.file.read_text()


@pytest.mark.slow
def test_bench_views_name_their_bars_and_tell_empty_cells_apart(tmp_path):
    """summary.rrd: each bar is an entity named after its algorithm, a box labelled with its name
    and count (rerun 0.41's bar charts have no x labels). bench.png: a cell without a median time is grey
    when no seed converged and sand when some did (both were white)."""
    import dataclasses

    from rerun.chunk import RrdReader

    f = small_spec(tmp_path, "[problems.bilinear]\nN = 2\nstop_time = 600.0\n", ["nesc", "frihauf"], seeds=2)
    res = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False)
    labels = {}
    for c in RrdReader(str(tmp_path / "out" / "summary.rrd")).stream():
        rb = c.to_record_batch()
        if "Boxes2D:labels" in rb.schema.names:
            labels[c.entity_path] = rb.column("Boxes2D:labels")[0].as_py()
    assert labels["/converged/bilinear/nesc"] == ["nesc: 0"] and labels["/converged/bilinear/frihauf"] == ["frihauf: 0"]
    assert all(not np.isfinite(r.median(r.t_ne)) and not r.verdicts.get("converged") for r in res.cells)
    (ax,) = [a for a in bench.draw(res).axes if a.get_title().startswith("median time")]
    assert {p.get_facecolor()[:3] for p in ax.patches} == {tuple(int(bench.NO_TIME[False][0][k:k + 2], 16) / 255
                                                                for k in (1, 3, 5))}
    some = dataclasses.replace(res.cells[0], verdicts={"converged": 1, "not converged": 1})
    (ax,) = [a for a in bench.draw(dataclasses.replace(res, cells=[some] + res.cells[1:])).axes
             if a.get_title().startswith("median time")]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [bench.NO_TIME[True][1], bench.NO_TIME[False][1]]


def test_bench_outputs_carry_their_provenance(tmp_path):
    """provenance.json beside the tables: the spec's text and hash, the checkout's commit, the
    engine's digest, every FMU's hash (of the file the cells ran), the machine."""
    import hashlib
    import json

    f = small_spec(tmp_path, "[problems.quadratic]\nq = 1.0\nstop_time = 100.0\n", ["nesc"], seeds=1)
    bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(1), progress=False)
    prov = json.loads((tmp_path / "out" / "provenance.json").read_text())
    assert prov["spec"]["sha256"] == hashlib.sha256(f.read_bytes()).hexdigest() and prov["spec"]["text"] == f.read_text()
    head = subprocess.run(["git", "-C", str(Path(bench.__file__).parent), "rev-parse", "HEAD"], capture_output=True,
                          text=True)
    if head.returncode == 0:
        assert prov["code"]["commit"] == head.stdout.strip()
    assert len(prov["code"]["engine_digest"]) == 16 and prov["machine"]["cpus"] >= 1
    (fmu,) = prov["fmus"]
    assert prov["fmus"][fmu] == hashlib.sha256(Path(fmu).read_bytes()).hexdigest()
    # the summary recording keeps the table: export writes it, bench.csv to the byte
    import nesc_cosim

    assert nesc_cosim.export(tmp_path / "out" / "summary.rrd", tmp_path / "t.csv") == tmp_path / "t.csv"
    assert (tmp_path / "t.csv").read_bytes() == (tmp_path / "out" / "bench.csv").read_bytes()


def test_each_algorithm_is_tuned_on_the_same_grid_until_its_best_is_interior(tmp_path):
    """[bench] tune: every (problem, algorithm) searched on one gain grid, the grid doubled outwards
    while the best sits at its edge (at most widen times), a common ripple budget; the tuned table
    gives each best gain with its times at the neighbouring gains (>= 1: the best is the fastest),
    and a cell is never run twice."""
    import csv

    f = tmp_path / "spec.toml"
    f.write_text('[bench]\nseeds = 2\nseed = 5\nalgorithms = ["nesc", "frihauf"]\n'
                 'tune = { gains = [0.5, 1.0, 2.0], widen = 2, ripple = 0.0005 }\n'
                 '[problems.quadratic]\nq = 1.0\nstop_time = 600.0\n')
    spec = bench.load(f, out=tmp_path / "out")
    res = bench.run(spec, sweep.LocalExecutor(2), progress=False)
    from nesc_cosim import api

    # its summary recording exports the tuned table first (tuned.csv to the byte), the best cells beside it
    main, cells = api.export_tables(spec.out / "summary.rrd", tmp_path / "x.csv")
    assert main.read_bytes() == (spec.out / "tuned.csv").read_bytes() and cells.name == "x.bench.csv"
    rows = {r.algorithm: r for r in res.tuned}
    nesc, fri = rows["nesc"], rows["frihauf"]
    assert nesc.best is not None and len(nesc.gains) > 3            # its best was at 2: the grid grew
    assert nesc.best.cell.gain in nesc.gains[1:-1] or nesc.edge      # interior, or said to be at the edge
    for t in (nesc, fri):            # the best is the fastest of the cells within the budget
        assert all(x >= 1.0 for x, ok in ((t.lower, t.lower_ok), (t.higher, t.higher_ok)) if x == x and ok)
        assert t.best.median(t.best.ripple) <= 0.0005
    # the budget binds: Frihauf's unfiltered update ripples more at higher gains, and a faster cell
    # over the budget is said to be so
    assert not (fri.higher_ok and nesc.higher_ok)
    assert "(over the budget)" in (tmp_path / "out" / "tuned.md").read_text()
    table = list(csv.reader(open(tmp_path / "out" / "tuned.csv")))
    assert table[0][:3] == ["problem", "algorithm", "best gain"] and len(table) == 3
    ranked = list(csv.reader(open(tmp_path / "out" / "ranking.csv")))      # (both payoff-based, both counted)
    assert ranked[0] == list(bench.RANKING_HEAD) and sorted(r[1] for r in ranked[1:]) == ["frihauf", "nesc"]
    files = [p.name for p in (tmp_path / "out" / "cells").iterdir()]
    assert len(files) == len(set(files)) == len(nesc.gains) + len(fri.gains)
    with pytest.raises(scenario.ScenarioError, match="put it in tune.gains"):
        f.write_text(f.read_text().replace("[bench]\n", "[bench]\ngains = [1.0]\n"))
        bench.load(f, out=tmp_path / "o2")


def test_each_algorithms_own_parameter_is_tuned_at_its_best_gain(tmp_path):
    """tune.own: after the gain search, each algorithm's own parameter (problems.OWN: NESC's
    epsilon) is searched at its best gain on the multipliers given, widened like the gains; an
    algorithm without one (Frihauf's law takes gamma eps as one product) keeps its gain search
    only. The best is the fastest of all the cells searched, and its neighbours on both grids are
    reported; no cell runs twice."""
    import csv

    f = tmp_path / "spec.toml"
    f.write_text('[bench]\nseeds = 2\nseed = 5\nalgorithms = ["nesc", "frihauf"]\n'
                 'tune = { gains = [0.5, 1.0, 2.0], widen = 1, ripple = 0.05, own = [0.5, 1, 2] }\n'
                 '[problems.quadratic]\nq = 1.0\nstop_time = 600.0\n')
    res = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False)
    rows = {r.algorithm: r for r in res.tuned}
    nesc, fri = rows["nesc"], rows["frihauf"]
    assert fri.owns == () and nesc.best is not None and len(nesc.owns) >= 3
    mine = [r for r in res.cells if r.cell.algorithm == "nesc"]
    owned = [r for r in mine if r.cell.own != 1.0]
    assert owned and {r.cell.gain for r in owned} == {nesc.best.cell.gain}   # at its best gain
    assert {r.cell.own for r in owned} | {1.0} == set(nesc.owns)
    for r in owned:      # the scaled parameter is in the cell's own scenario
        sc = scenario.load(r.cell.file)
        assert all(a.epsilon == pytest.approx(0.2 * r.cell.own) for a in sc.agents)
    ok = [r for r in mine if not bench._why_not(r, res.spec.tune[2])]
    assert nesc.best.median(nesc.best.t_ne) == min(r.median(r.t_ne) for r in ok)
    assert all(x >= 1.0 for x in (nesc.own_lower, nesc.own_higher) if x == x)
    table = list(csv.DictReader(open(tmp_path / "out" / "tuned.csv")))
    by = {r["algorithm"]: r for r in table}
    assert by["nesc"]["own parameter"] == "epsilon" and by["nesc"]["best own x"] == f"{nesc.best.cell.own:g}"
    assert by["frihauf"]["own parameter"] == "" and by["frihauf"]["own x searched"] == ""
    members = list(csv.DictReader(open(tmp_path / "out" / "members.csv")))
    assert {m["own x"] for m in members if m["algorithm"] == "nesc"} == {f"{m:g}" for m in nesc.owns}
    files = [p.name for p in (tmp_path / "out" / "cells").iterdir()]
    assert len(files) == len(set(files)) == len(nesc.gains) + len(nesc.owns) - 1 + len(fri.gains)
    # --fresh runs every round's cells again, the own round's too (it resumed those before)
    chunks = sorted((tmp_path / "out" / "cells").glob("*/chunks/*.npz"))
    before = {p: p.stat().st_mtime_ns for p in chunks}
    again = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False, fresh=True)
    assert again.resumed == 0
    assert sorted((tmp_path / "out" / "cells").glob("*/chunks/*.npz")) == chunks
    assert all(p.stat().st_mtime_ns > t for p, t in before.items())        # every chunk written anew
    assert [r.median(r.t_ne) for r in again.cells] == [r.median(r.t_ne) for r in res.cells]
    with pytest.raises(scenario.ScenarioError, match="1 among them"):
        f.write_text(f.read_text().replace("own = [0.5, 1, 2]", "own = [0.5, 2, 4]"))
        bench.load(f, out=tmp_path / "o2")


def test_the_own_parameters_are_the_laws_own():
    """problems.OWN scales the field each law has besides gamma: frihauf-washout's corner, tikhonov's
    weight; Frihauf's law has none (gamma eps is one product)."""
    base = problems.scenario_dict("quadratic", "frihauf-washout", {"q": 1.0})
    twice = problems.scenario_dict("quadratic", "frihauf-washout", {"q": 1.0}, own=2.0)
    for a, b in zip(base["agents"].values(), twice["agents"].values()):
        assert b["washout"] == pytest.approx(2.0 * a["washout"]) and b["epsilon"] == a["epsilon"]
    tik = problems.scenario_dict("quadratic", "tikhonov", {"q": 1.0}, own=0.5)
    assert all(a["reg"] == pytest.approx(0.05) for a in tik["agents"].values())    # the declaration's 0.1, halved
    with pytest.raises(ValueError, match="no parameter of its own"):
        problems.scenario_dict("quadratic", "frihauf", {"q": 1.0}, own=2.0)


def test_a_non_quadratic_cost_shows_the_dithers_predicted_bias(tmp_path):
    """The exponential-cost game: the third derivative exp(e) does not vanish, so a dither of
    amplitude a leads the averaged dynamics to the root of exp(e_i) 2 I1(a)/a - 1 + k (S e)_i = 0,
    not to the NE. NESC's window mean lands there (4.5 % of the scale from u* at a = 0.6, measured
    within 5e-4 of the prediction) while NESC on the exact gradient reaches the NE itself."""
    from nesc_cosim import master

    predicted = np.array(problems.exp_biased_point(2, 0.6))
    means = {}
    for algo in ("nesc", "nesc-full"):
        raw = problems.scenario_dict("exp-game", algo, {})
        raw.pop("noise", None)
        f = tmp_path / f"{algo}.toml"
        f.write_text(scenario._dump_toml(raw))
        res, _ = master.simulate(scenario.load(f))
        means[algo] = res.metrics["mean"][0]
    assert np.abs(predicted - [1.0, -1.0]).max() > 0.04                  # the bias is not small ...
    np.testing.assert_allclose(means["nesc"], predicted, atol=5e-4)     # ... and it is the predicted one
    np.testing.assert_allclose(means["nesc-full"], [1.0, -1.0], atol=1e-6)


def test_a_bench_step_sets_every_cells_step_and_keeps_its_noise_intensity(tmp_path):
    """[bench] step = h: every cell at h, its measurement noise (one sample per step) at sigma x
    sqrt(h_template / h), so that sigma^2 h, what a controller integrating it sees, stays the
    template's; a step study's steps scale the same way. step and steps together are refused."""
    import math
    import tomllib

    f = tmp_path / "spec.toml"
    f.write_text('[bench]\nseeds = 2\nstep = 0.02\nalgorithms = ["nesc", "nesc-full"]\n'
                 '[problems.market]\nN = 3\n[problems.bilinear]\nN = 2\n')
    spec = bench.load(f, out=tmp_path / "out")
    assert spec.step == 0.02
    for c in bench.cells(spec):
        raw = tomllib.loads(c.file.read_text())
        template = problems.scenario_dict(c.problem, c.algorithm, dict(c.params))
        assert template["run"]["step"] == 0.01 and raw["run"]["step"] == 0.02
        if "noise" in template:             # the ESC cells (the full-information ones measure no noise)
            assert raw["noise"]["sigma"] == pytest.approx(template["noise"]["sigma"] * math.sqrt(0.5), rel=1e-15)
            assert raw["noise"]["sigma"] ** 2 * 0.02 == pytest.approx(template["noise"]["sigma"] ** 2 * 0.01)
        else:
            assert "noise" not in raw
        assert not c.step                   # not a step study: the cells' names and tables say nothing of h
    study = tmp_path / "study.toml"
    study.write_text('[bench]\nseeds = 1\nalgorithms = ["nesc"]\nsteps = [0.04, 0.01, 0.0025]\n'
                     '[problems.market]\nN = 3\n')
    by = {c.step: tomllib.loads(c.file.read_text())["noise"]["sigma"]
          for c in bench.cells(bench.load(study, out=tmp_path / "s"))}
    assert by[0.01] == 250.0 and by[0.04] == pytest.approx(125.0) and by[0.0025] == pytest.approx(500.0)
    for text, match in (("step = 0.02\nsteps = [0.02, 0.01, 0.005]", "a step study gives each cell its steps"),
                        ("step = 2.0", "a communication step is in"), ("step = 0", "positive")):
        f.write_text(f'[bench]\n{text}\n[problems.market]\nN = 3\n')
        with pytest.raises(scenario.ScenarioError, match=match):
            bench.load(f, out=tmp_path / "o")


@pytest.mark.slow          # (a study: 4 steps x 2 algorithms x the bilinear horizon)
def test_a_step_study_says_which_results_settle_as_h_shrinks(tmp_path):
    """[bench] steps: every cell at each communication step. NESC's bilinear result settles as
    h -> 0; Frihauf's final distance on the bilinear game grows as h shrinks (0.23, 0.34, 0.49,
    0.58 here: its "41 %" was a property of the step, the issue measured), and the study says so."""
    import csv

    f = tmp_path / "spec.toml"
    f.write_text('[bench]\nseeds = 1\nseed = 5\nalgorithms = ["nesc", "frihauf"]\nsteps = [0.02, 0.01, 0.005, 0.0025]\n'
                 '[problems.bilinear]\nN = 2\n')
    res = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False)
    assert len(res.cells) == 8 and {r.cell.step for r in res.cells} == {0.02, 0.01, 0.005, 0.0025}
    rows = {r[1]: r for r in list(csv.reader(open(tmp_path / "out" / "steps.csv")))[1:]}
    assert rows["nesc"][-1] == "settles"
    assert rows["frihauf"][-1].startswith("does not settle: the final distance still changes by")
    d = [float(x) for x in rows["frihauf"][7:11]]
    assert d == sorted(d) and d[-1] > 2 * d[0]                       # it grows as h shrinks
    assert "step s" in (tmp_path / "out" / "bench.csv").read_text().splitlines()[0]
    with pytest.raises(scenario.ScenarioError, match="at least 3 distinct"):
        f.write_text(f.read_text().replace("steps = [0.02, 0.01, 0.005, 0.0025]", "steps = [0.01]"))
        bench.load(f, out=tmp_path / "o2")


@pytest.mark.slow
def test_a_noise_study_scales_each_problems_sigma_and_the_error_follows_it(tmp_path):
    """[bench] noise = multipliers of each template's sigma (Fig. 4's axis for every cell): at x0
    there is no noise at all, and a linear loop's error about the NE grows in proportion to sigma
    (measured 0.0025 at x30 and 0.025 at x300 on the quadratic game)."""
    f = small_spec(tmp_path, "[problems.quadratic]\nq = 1.0\n", ["nesc"], seeds=2)
    f.write_text(f.read_text().replace("[bench]\n", "[bench]\nnoise = [0, 30, 300]\n"))
    spec = bench.load(f, out=tmp_path / "out")
    by = {r.cell.noise: r for r in bench.run(spec, sweep.LocalExecutor(2), progress=False).cells}
    sc0 = scenario.load(next((tmp_path / "out" / "scenarios").glob("*__n0.toml")))
    sc30 = scenario.load(next((tmp_path / "out" / "scenarios").glob("*__n30.toml")))
    assert all(a.noise_sigma == 0.0 for a in sc0.agents) and all(a.noise_sigma == pytest.approx(0.06)
                                                                  for a in sc30.agents)
    assert by[0.0].verdicts == {"converged": 2} and by[300.0].verdicts.get("converged", 0) == 0
    ratio = by[300.0].median(by[300.0].final_error) / by[30.0].median(by[30.0].final_error)
    assert 5 < ratio < 20, ratio
    rows = (tmp_path / "out" / "noise.md").read_text()
    assert "| quadratic | nesc | 1 | 2/2 | 2/2 | 0/2 |" in rows and rows.rstrip().endswith("x30 |")
    with pytest.raises(scenario.ScenarioError, match="a noise study runs one gain at one step"):
        f.write_text(f.read_text().replace("noise = [0, 30, 300]", "noise = [0, 30, 300]\nsteps = [0.02, 0.01, 0.005]"))
        bench.load(f, out=tmp_path / "out2")


@pytest.mark.slow   # (3.4 s) the delay's physics stays in make test (test_measurement_delay)
def test_a_delay_study_delays_the_players_measurements_and_krstic_wang_compensates(tmp_path):
    """[bench] delay = seconds: every cell with its players' measurements delayed. 0.4 s is about a
    quarter of the first dither period and more than that of the second (omega D = 1.53 and 2.08
    rad): NESC's demodulated estimate loses its sign and it no longer converges, where Krstic-Wang,
    whose demodulation phase takes omega D by its design rule, still does."""
    f = small_spec(tmp_path, "[problems.quadratic]\nq = 1.0\nstop_time = 1000.0\n", ["nesc", "krstic-wang"], seeds=2)
    f.write_text(f.read_text().replace("[bench]\n", "[bench]\ndelay = [0, 0.4]\n"))
    res = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False)
    by = {(r.cell.algorithm, r.cell.delay): r for r in res.cells}
    sc = scenario.load(next((tmp_path / "out" / "scenarios").glob("*krstic-wang__d0.4.toml")))
    assert all(a.delay == 0.4 and a.demod_phase == pytest.approx(2 * math.pi * a.kappa * 0.4) for a in sc.agents)
    assert by[("nesc", 0.0)].verdicts == {"converged": 2} and by[("krstic-wang", 0.0)].verdicts == {"converged": 2}
    assert by[("nesc", 0.4)].verdicts.get("converged", 0) == 0
    assert by[("krstic-wang", 0.4)].verdicts == {"converged": 2}
    rows = (tmp_path / "out" / "delay.md").read_text()
    assert "converged at 0.4 s" in rows.splitlines()[0]
    assert "| quadratic | nesc | 1 | 2/2 | 0/2 |" in rows and "| 0 s |" in rows and "| 0.4 s |" in rows
    import csv

    assert list(csv.DictReader((tmp_path / "out" / "bench.csv").open()))[0]["delay s"] in ("0", "0.4")
    with pytest.raises(scenario.ScenarioError, match="a delay study runs one gain"):
        f.write_text(f.read_text().replace("delay = [0, 0.4]", "delay = [0, 0.4]\nnoise = [0, 1]"))
        bench.load(f, out=tmp_path / "out2")


def test_each_cell_stores_its_dense_error_curve(tmp_path):
    """curves.csv: per cell, the quartiles over its seeds of the period average's distance to the
    NE at 256 times over the run (the engines sample the exact period averages); its last point is
    the cell's final distance, and NESC's curve on the strongly monotone game falls from its start."""
    f = small_spec(tmp_path, "[problems.quadratic]\nq = 1.0\n", ["nesc", "frihauf"], seeds=2)
    res = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False)
    import csv

    rows = list(csv.DictReader((tmp_path / "out" / "curves.csv").open()))
    for r in res.cells:
        mine = [x for x in rows if x["algorithm"] == r.cell.algorithm]
        assert len(mine) == bench.CURVE_POINTS and float(mine[-1]["time s"]) == pytest.approx(1000.0)
        assert float(mine[-1]["distance median"]) == pytest.approx(r.median(r.final_error), rel=1e-2)
        assert all(float(x["distance q1"]) <= float(x["distance median"]) <= float(x["distance q3"]) for x in mine)
    nesc = [float(x["distance median"]) for x in rows if x["algorithm"] == "nesc"]
    assert nesc[0] > 0.5 and nesc[-1] < 0.01


@pytest.mark.slow   # (3.8 s) a tuning round's detail; the gain and own searches stay in make test
def test_tuned_horizons_are_rechosen_from_the_slowest_tuned_time(tmp_path):
    """tune.horizon = 3: each problem runs once more, every algorithm at its best gain, over 3x the
    slowest best median time to the NE (rounded up to 50 s), its window scaled with it, censoring
    counted; measured on the quadratic game: best medians 99.6 s (NESC) and 83.7 s -> 300 s."""
    f = small_spec(tmp_path, "[problems.quadratic]\nq = 1.0\n", ["nesc", "frihauf-filtered"], seeds=2)
    f.write_text(f.read_text().replace("[bench]\n", "[bench]\ntune = { gains = [0.5, 1, 2], widen = 1, "
                                                    "ripple = 0.05, horizon = 3 }\n"))
    res = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False)
    slowest = max(t.best.median(t.best.t_ne) for t in res.tuned if t.best is not None)
    expected = 50.0 * math.ceil(3 * slowest / 50.0)
    head, *rows = res.horizon_rows
    assert len(rows) == 2 and all(float(r[1]) == expected for r in rows), rows
    sc = scenario.load(next((tmp_path / "out" / "scenarios").glob("quadratic@*__nesc__*.toml")))
    assert sc.stop_time == expected and sc.analysis_window == pytest.approx(expected / 6.0)
    assert (tmp_path / "out" / "horizon.md").read_text().count("| quadratic |") == 2
    assert all(r[head.index("censored")] == "0" for r in rows)
    with pytest.raises(scenario.ScenarioError, match="at least 1"):
        f.write_text(f.read_text().replace("horizon = 3", "horizon = 0.5"))
        bench.load(f, out=tmp_path / "out2")


def test_exponential_rate_of_a_known_curve():
    """metrics.exponential_rate: minus the log-slope where the curve falls from half its start to
    the tolerance; nan for a curve that does not fall or has too few points there."""
    from nesc_cosim.metrics import exponential_rate

    t = np.linspace(0.0, 50.0, 501)
    d = 2.0 * np.exp(-0.3 * t) + np.where(t < 1.0, 1.0, 0.0)     # a shoulder before the fall: not fitted
    assert exponential_rate(t, d, 0.01) == pytest.approx(0.3, rel=1e-9)
    assert math.isnan(exponential_rate(t, np.ones_like(t), 0.01))
    assert math.isnan(exponential_rate(t[:4], d[:4], 0.01))


@pytest.mark.slow   # (2.5 s) a study; the rate's definition is tested on its own (test_exponential_rate_of_a_known_curve)
def test_the_exponential_rate_of_pseudogradient_play_is_its_theory(tmp_path):
    """rate median 1/s: the least-squares slope of log distance where it falls from half its start
    to the tolerance. Plain pseudogradient play u' = -g F(u) on the quadratic game F = M (u - u*),
    M = [[1, 1], [-1, 1]] (eigenvalues 1 +- i), closes its distance at g Re(lambda) = g = 0.02 / s
    (the template's gamma eps); the distance measured is the per-coordinate max over the scales
    (2, 3) of a vector that also rotates at 0.02 rad/s, which modulates the fit: 0.0186 measured,
    within 10 % of the theory. NESC on the same row is slower."""
    f = small_spec(tmp_path, "[problems.quadratic]\nq = 1.0\n", ["pseudogradient", "nesc"])
    res = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False)
    by = {r.cell.algorithm: r for r in res.cells}
    assert by["pseudogradient"].median(by["pseudogradient"].rate) == pytest.approx(0.02, rel=0.1)
    assert 0 < by["nesc"].median(by["nesc"].rate) < 0.02
    assert "rate median 1/s" in (tmp_path / "out" / "bench.md").read_text().splitlines()[0]


def test_readmes_tables_come_back_from_a_benchs_files(tmp_path):
    """python -m benchmarks.readme_tables OUT prints README's compact table from bench.csv: each
    cell's converged seeds and median time to the NE, the diverged seeds said."""
    f = small_spec(tmp_path, "[problems.quadratic]\nq = 1.0\n", ["nesc", "pseudogradient"])
    res = bench.run(bench.load(f, out=tmp_path / "out"), sweep.LocalExecutor(2), progress=False)
    r = subprocess.run([sys.executable, "-m", "benchmarks.readme_tables", str(tmp_path / "out")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    by = {c.cell.algorithm: c for c in res.cells}
    row = f"| quadratic | 1/1, {by['nesc'].median(by['nesc'].t_ne):.0f} s | " \
          f"1/1, {by['pseudogradient'].median(by['pseudogradient'].t_ne):.0f} s |"
    assert r.stdout.splitlines() == ["| problem | nesc | pseudogradient |", "|---|---|---|", row], r.stdout


def test_nan_quartiles_are_numpys():
    """bench.nan_quartiles, the cells' dense curves' quartiles: np.nanquantile's numbers, bit for bit
    (numpy's own runs a 1-d quantile per column once a NaN is in: 125 s of a resumed tuned bench)."""
    import warnings

    rng = np.random.default_rng(7)
    for shape in [(10, 256), (5, 7), (1, 4), (2, 3)]:
        D = rng.standard_normal(shape) * 10.0 ** rng.integers(-3, 3, shape)
        D[rng.random(shape) < 0.3] = np.nan
        D[:, 0] = np.nan                                   # a time no member reached
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = np.nanquantile(D, [0.25, 0.5, 0.75], axis=0)
        got = bench.nan_quartiles(D)
        assert np.array_equal(ref, got, equal_nan=True)


def test_the_medians_interval_covers_as_its_order_statistics_say():
    """bench.median_interval: at 10 seeds the 2nd and the 9th smallest, coverage 1 - 2 * 11 / 1024
    = 97.85 %; censored seeds (inf) stay inf; below 6 seeds none reaches 95 %. Measured coverage
    over 4000 draws of 10 exponential times (median ln 2) within 1 % of the stated one."""
    lo, hi, cover = bench.median_interval([5.0, 1.0, 4.0, 2.0, 3.0, 9.0, 8.0, 7.0, 6.0, 10.0])
    assert (lo, hi) == (2.0, 9.0) and cover == pytest.approx(1 - 22 / 1024, abs=1e-15)
    assert bench.median_interval([1.0, 2, 3, 4, 5, 6, 7, 8, math.inf, math.inf])[:2] == (2.0, math.inf)
    assert all(math.isnan(x) for x in bench.median_interval([1.0, 2.0, 3.0, 4.0, 5.0]))
    assert bench.median_interval(list(range(20)))[:2] == (5, 14)          # k = 6 at n = 20: 95.86 %
    rng = np.random.default_rng(11)
    hits = [lo <= math.log(2) <= hi for lo, hi, _ in (bench.median_interval(list(rng.exponential(1.0, 10)))
                                                       for _ in range(4000))]
    assert np.mean(hits) == pytest.approx(cover, abs=0.01)


def test_another_seed_is_a_replicate_of_the_whole_table_in_its_own_folder(tmp_path, monkeypatch):
    """nesc-cosim bench --seed N: every cell's seeds drawn from N instead of [bench] seed (other
    members' seeds, so other results), the results in bench/<spec>-seed<N> unless --out
    says where; the spec's own seed given again changes nothing; a negative one is one line."""
    import csv

    f = small_spec(tmp_path, "[problems.quadratic]\nq = 1.0\nstop_time = 300.0\n", ["nesc"], seeds=2)
    monkeypatch.chdir(tmp_path)
    assert bench.load(f).out == Path("bench") / "spec" and bench.load(f, seed=5).out == Path("bench") / "spec"
    assert bench.load(f, seed=7).out == Path("bench") / "spec-seed7" and bench.load(f, seed=7).seed == 7
    for seed in (None, 7):
        r = run_cli("bench", str(f), "--no-progress", *(["--seed", str(seed)] if seed else []), cwd=tmp_path)
        assert r.returncode == 0, r.stderr
    rows = {d: list(csv.DictReader((tmp_path / "bench" / d / "members.csv").open())) for d in ("spec", "spec-seed7")}
    seeds = {d: [r["seed"] for r in rs] for d, rs in rows.items()}
    assert len(seeds["spec"]) == len(seeds["spec-seed7"]) == 2 and not set(seeds["spec"]) & set(seeds["spec-seed7"])
    assert seeds["spec-seed7"] == [str(sweep.member_seed(7, i)) for i in range(2)]
    assert [r["final_error"] for r in rows["spec"]] != [r["final_error"] for r in rows["spec-seed7"]]
    r = run_cli("bench", str(f), "--no-progress", "--seed", "-1", cwd=tmp_path)
    assert r.returncode == 2 and "bench.seed: is -1 (--seed)" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_two_draws_of_a_tuned_bench_are_compared_point_by_point(tmp_path):
    """benchmarks.replicates: pairs with a best point in both draws, the same one or not, B's
    median inside A's interval, and A's best point read off B's full grid (bench.csv): the ratio
    of B's median there to A's and the seeds that diverged there; from files written by hand."""
    import csv

    from benchmarks.readme_tables import HIGH, LOW
    from benchmarks.replicates import compare, report

    def write(path, head, rows):
        path.mkdir(parents=True, exist_ok=True)
        with (path / head[0]).open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=head[1])
            w.writeheader()
            w.writerows(rows)

    th = ["tuned.csv", ["problem", "algorithm", "best gain", "best own x", "time to NE median s", LOW, HIGH]]
    bh = ["bench.csv", ["problem", "algorithm", "gain", "own x", "time to NE median s", "diverged", "failed"]]
    write(tmp_path / "a", th, [dict(zip(th[1], r)) for r in (("p", "x", "1", "1", "100", "90", "110"),
                                                             ("p", "y", "2", "1", "50", "40", "60"),
                                                             ("p", "z", "", "", "", "", ""))])
    write(tmp_path / "b", th, [dict(zip(th[1], r)) for r in (("p", "x", "1", "1", "105", "95", "130"),
                                                             ("p", "y", "4", "1", "30", "25", "35"),
                                                             ("p", "z", "", "", "", "", ""))])
    write(tmp_path / "b", bh, [dict(zip(bh[1], r)) for r in (("p", "x", "1", "1", "105", "0", "0"),
                                                             ("p", "y", "2", "1", "", "2", "0"),
                                                             ("p", "y", "4", "1", "30", "0", "0"))])
    c = compare(tmp_path / "a", tmp_path / "b")
    assert (c["both"], c["same point"], c["neither"], c["inside"], c["overlap"]) == (2, 1, 1, 1, 1)
    assert sorted(c["ratios"]) == [(1.05, ("p", "x")), (math.inf, ("p", "y"))]
    assert c["diverged in B"] == [(("p", "y"), "2")]
    assert "never reached 1" in report(tmp_path / "a", tmp_path / "b")


def test_the_ranking_tells_apart_only_what_the_intervals_and_the_paired_seeds_do(tmp_path):
    """bench.sign_test: the seeds on which the second is slower, the seeds that differ, the
    two-sided p of Binomial(n, 1/2) (10 of 10: 2/1024; 9 of 10: 22/1024), ties left out.
    bench.ranking_rows (ranking.csv): per problem the payoff-based schemes by median; one whose
    interval starts at or below the fastest's upper end (or has none) is not told apart from it,
    one whose interval starts above it is slower; full-information schemes are left out. README's
    form (benchmarks.readme_tables.ranking) reads it back."""
    from benchmarks.readme_tables import ranking

    a = [float(t) for t in range(1, 11)]
    assert bench.sign_test(a, [t + 1 for t in a]) == (10, 10, pytest.approx(2 / 1024))
    assert bench.sign_test(a, [t + 1 for t in a[:9]] + [0.0]) == (9, 10, pytest.approx(22 / 1024))
    assert bench.sign_test(a + [math.inf], [t + 1 for t in a] + [math.inf]) == (10, 10, pytest.approx(2 / 1024))
    assert bench.sign_test(a, a) == (0, 0, 1.0)

    def tuned(algo, times, problem="p"):
        cell = bench.Cell(problem, (), algo, 1.0, Path(f"{algo}.toml"), 0.0, None, 1.0, None)
        best = bench.CellResult(cell, len(times), {"converged": len(times)}, list(times), [], [])
        return bench.Tuned(problem, algo, (1.0,), best, "", math.nan, math.nan)

    rows = bench.ranking_rows([tuned("krstic-wang", a), tuned("nesc", [t + 1 for t in a]),   # (2, 9) / (3, 10)
                               tuned("newton", [t + 8 for t in a]),                          # (10, 17): apart
                               tuned("fixed-time", [t + 3 for t in a[:5]]),                  # 5 seeds: no interval
                               tuned("pseudogradient", [0.1] * 10),                          # full information
                               tuned("nesc", [math.inf] * 10, problem="q")])                 # no median: none
    head, *body = rows
    got = {r[1]: dict(zip(head, r)) for r in body}
    assert [r[1] for r in body] == ["krstic-wang", "fixed-time", "nesc", "newton"]       # by median
    assert got["krstic-wang"]["against the fastest"] == "fastest"
    assert got["fixed-time"]["against the fastest"] == "not told apart"
    assert got["fixed-time"][bench.MEDIAN_HEAD[0]] == ""
    assert got["nesc"]["against the fastest"] == "not told apart"
    assert got["newton"]["against the fastest"] == "slower, intervals apart"
    assert (got["nesc"]["slower seeds"], got["nesc"]["differing seeds"]) == ("10", "10")
    assert (got["fixed-time"]["slower seeds"], got["fixed-time"]["sign test p"]) == ("5", "0.0625")
    text = ranking(["p", "q"], [dict(zip(head, r)) for r in body]).splitlines()
    assert text[2:] == ["| p | krstic-wang 6 s [2, 9] | fixed-time 6 s, nesc 6 s [3, 10] | nesc (10 of 10, p = 0.002) "
                        "| 1 |",
                        "| q | — | — | — | — |"]
