"""The Python API and the exports: the same numbers as the run and its recording."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import nesc_cosim
from nesc_cosim import master, scenario
from conftest import ROOT, SCENARIOS


@pytest.fixture(scope="module")
def api_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("api") / "b.rrd"
    return nesc_cosim.run(SCENARIOS / "bilinear_nesc.toml", out=out, run__stop_time=200.0), out


def test_run_gives_the_engine_numbers_and_read_gives_them_back(api_run):
    res, out = api_run
    sc = scenario.load(SCENARIOS / "bilinear_nesc.toml", [("run.stop_time", 200.0)])
    _, trace = master.simulate(sc)
    np.testing.assert_array_equal(res.t, trace.t[: trace.rows])
    np.testing.assert_array_equal(res.u["player1"], trace.column("u")[:, 0, 0])
    assert res.nash == {"player1": 2.0, "player2": -3.0}
    assert res.verdict == "not converged" and res.summary.verdict == res.verdict
    back = nesc_cosim.read(out)
    assert back.agents == ["player1", "player2"] and back.verdict == res.verdict and back.status == "ok"
    for f in ("u", "z", "xi", "applied", "measured"):
        for a in res.agents:
            np.testing.assert_array_equal(getattr(back, f)[a], getattr(res, f)[a])


@pytest.mark.parametrize("suffix", [".parquet", ".csv", ".mat"])
def test_exports_read_back_equal(api_run, tmp_path, cli, suffix):
    res, out = api_run
    to = tmp_path / f"b{suffix}"
    r = cli("export", str(out), "--to", str(to))
    assert r.returncode == 0, r.stderr
    cols = nesc_cosim.read(out).columns()          # exports are of the recording, on the run's time grid
    np.testing.assert_array_equal(cols["time"], res.t)
    if suffix == ".parquet":
        import pyarrow.parquet as pq

        got = {k: v.to_numpy() for k, v in zip(pq.read_table(to).column_names, pq.read_table(to).columns)}
    elif suffix == ".csv":
        raw = np.loadtxt(to, delimiter=",", skiprows=1)
        header = to.read_text().splitlines()[0].split(",")
        got = {h: raw[:, i] for i, h in enumerate(header)}
    else:
        # the Modelica result layout, read by DyMat (the reader Dymola and OpenModelica users have),
        # and each column as a MATLAB variable of its own under an identifier
        import DyMat
        from scipy.io import loadmat

        d = DyMat.DyMatFile(str(to))
        assert sorted(d.names()) == sorted(k for k in cols if k != "time")
        got = {k: d.data(k) for k in cols if k != "time"}
        got["time"] = d.abscissa("u." + res.agents[0], True)
        assert d.description("u.player1").startswith("action of agent player1")
        m = loadmat(to)
        for k, ident in zip(cols, nesc_cosim.api.matlab_names(list(cols))):
            np.testing.assert_array_equal(m[ident].ravel(), cols[k], err_msg=ident)
        # the mapping table, in the file (matlab_name beside name, a column each) and in the JSON
        c = loadmat(to, chars_as_strings=False)       # character matrices, a column per name
        table = {"".join(c["matlab_name"][:, j]).strip(): "".join(c["name"][:, j]).strip()
                 for j in range(c["name"].shape[1])}
        assert table == {ident: k for k, ident in zip(cols, nesc_cosim.api.matlab_names(list(cols)))}
        import json

        assert json.loads(to.with_suffix(".mat.json").read_text())["matlab_names"] == table
    for k, v in cols.items():
        np.testing.assert_array_equal(got[k], v, err_msg=k)
    assert '"verdict": "not converged"' in to.with_suffix(suffix + ".json").read_text()


def test_export_refuses_other_formats(cli, api_run, tmp_path):
    _, out = api_run
    r = cli("export", str(out), "--to", str(tmp_path / "b.xlsx"))
    assert r.returncode == 2 and "export writes .parquet, .csv or .mat" in r.stderr


def test_the_worked_example_runs(tmp_path):
    png = tmp_path / "example.png"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "python" / "api_example.py"), str(png)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "noise-free: verdict converged" in r.stdout and "sigma = 500: verdict" in r.stdout
    assert png.stat().st_size > 10_000


def test_matlab_names_are_identifiers():
    assert nesc_cosim.api.matlab_names(["time", "u.firm-a", "1x", "u.firm_a", "a" * 70, "a" * 70]) == [
        "time", "u_firm_a", "x1x", "u_firm_a_2", "a" * 63, "a" * 61 + "_2"]


def test_the_command_line_does_not_import_pandas(tmp_path):
    """pyarrow imports pandas where it is installed at its first numpy conversion (rerun's):
    0.24 s of a 0.7 s run. A stand-in pandas that leaves a mark when imported shows that the
    console script keeps it out, and that it would be imported otherwise."""
    fake = tmp_path / "site" / "pandas"
    fake.mkdir(parents=True)
    mark = tmp_path / "imported"
    fake.joinpath("__init__.py").write_text(f"open({str(mark)!r}, 'w').close()\n__version__ = '0.1'\n")
    env = {**__import__("os").environ, "PYTHONPATH": str(tmp_path / "site")}
    cmd = [sys.executable, "-m", "nesc_cosim", "run", str(SCENARIOS / "quadratic_nesc.toml"), "--no-progress",
           "--out", str(tmp_path / "q.rrd")]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert not mark.exists()
    subprocess.run(cmd, capture_output=True, text=True, env={**env, "NESC_COSIM_PANDAS": "1"}, cwd=ROOT)
    assert mark.exists()
