"""Bad input: one clear message naming the file and the field, exit code 2, no
traceback, nothing run."""

from __future__ import annotations


import pytest

from conftest import SCENARIOS

FIXED = SCENARIOS / "fixed_demand.toml"


def check(cli, *args):
    r = cli("check", *args)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.mark.parametrize("override,field,words", [
    ("agents.producer1.measures=producer1.Jx", "agents.producer1.measures", "has no variable 'Jx' (did you mean: J"),
    ("agents.producer1.measures=producer1.u", "agents.producer1.measures", "is an input; it must be an output"),
    ("agents.producer1.drives=producer1.J", "agents.producer1.drives", "is an output; it must be an input"),
    ("agents.producer1.drives=nobody.u", "agents.producer1.drives", "no FMU instance 'nobody'"),
    ("run.step=0", "run.step", "must be positive"),
    ("run.step=-0.5", "run.step", "must be positive"),
    ("run.stop_time=0.015", "run.stop_time", "whole number of steps"),
    ("agents.producer1.algorithm=newtonian", "agents.producer1.algorithm", "must be one of nesc, frihauf"),
    ("agents.producer1.gama=0.1", "agents.producer1.gama", "unknown field (did you mean 'gamma'?"),
    ("agents.producer1.a=\"big\"", "agents.producer1.a", "must be a number, got 'big'"),
    ("agents.producer1.kind=reward", "agents.producer1.kind", "must be one of cost, payoff, gradient"),
    ("agents.regulator.kind=cost", "agents.regulator.kind", "cannot use a measurement of kind 'cost'"),
    ("agents.producer2.kappa=0.1778", "agents", "distinct kappa"),
    ("fmus.producer1.parameters.UU=3.0", "fmus.producer1.parameters.UU",
     "plant 'Producer' has no variable 'UU' (did you mean: U"),
    ("fmus.producer1.parameters.u=3.0", "fmus.producer1.parameters.u", "not a parameter that can be set"),
    ("fmus.producer1.parameters.U=\"x\"", "fmus.producer1.parameters.U", "is of type Real, got 'x'"),
    ("fmus.market.fmu=missing.fmu", "fmus.market.fmu", "no such FMU file"),
    ("fmus.market.fmu=NoSuchPlant", "fmus.market.fmu", "neither a .fmu path nor a plant of the library"),
    ("fmus.market.build.M=3", "fmus.market.build", "has no build parameter 'M'"),
    ("agents.regulator.drives=producer1.u", "agents.regulator.drives", "already driven by agent 'producer1'"),
    ("record.every=0", "record.every", "must be at least 1"),
    ("run.scheme=random", "run.scheme", "must be one of ordered, jacobi, gauss-seidel"),
    ("nash.someone=1.0", "nash.someone", "unknown field"),
])
def test_bad_field_is_named(cli, override, field, words):
    line = check(cli, str(FIXED), "--set", override)
    assert f"{FIXED}: {field}" in line, line
    assert words in line, line


def variant(tmp_path, old: str, new: str):
    """fixed_demand.toml with one piece of text replaced, as a scenario file of its own."""
    text = FIXED.read_text()
    assert old in text
    path = tmp_path / "s.toml"
    path.write_text(text.replace(old, new))
    return path


def test_missing_scenario_file(cli, tmp_path):
    line = check(cli, str(tmp_path / "nope.toml"))
    assert f"{tmp_path / 'nope.toml'}: no such scenario file" in line


def test_toml_syntax_error(cli, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[run\nstep = 0.01\n")
    line = check(cli, str(bad))
    assert f"{bad}: not valid TOML" in line


def test_missing_required_field(cli, tmp_path):
    path = variant(tmp_path, 'measures = "producer1.J"\n', "")
    line = check(cli, str(path))
    assert f"{path}: agents.producer1.measures: is required" in line
    # kappa is required of a dithering agent only (the declaration cannot say so), and its typo is named too
    path = variant(tmp_path, "kappa = 0.1778", "kapa = 0.1778")
    line = check(cli, str(path))
    assert f"{path}: agents.producer1.kappa: is required (did you mean 'kappa' where it says 'kapa'?)" in line


def test_fmu_path_relative_to_the_scenario_file(cli, tmp_path):
    """A .fmu named by path resolves against the scenario's folder; a broken one is named."""
    (tmp_path / "plants").mkdir()
    (tmp_path / "plants" / "broken.fmu").write_bytes(b"not a zip file")
    path = variant(tmp_path, 'fmu = "Market"\nbuild = { N = 3 }', 'fmu = "plants/broken.fmu"')
    line = check(cli, str(path))
    assert f"{path}: fmus.market.fmu: cannot read FMU {tmp_path / 'plants' / 'broken.fmu'}" in line


def test_run_with_bad_input_records_nothing(cli, tmp_path):
    out = tmp_path / "x.rrd"
    r = cli("run", str(FIXED), "--out", str(out), "--set", "run.step=0")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert not out.exists()


def test_bad_set_syntax(cli):
    line = check(cli, str(FIXED), "--set", "run.step")
    assert "expected field.path=value" in line


@pytest.mark.slow
def test_good_scenarios_check(cli):
    for path in sorted(SCENARIOS.glob("*.toml")):
        r = cli("check", str(path))
        assert r.returncode == 0, (path, r.stderr)
        assert ": ok:" in r.stdout


def test_fmu_without_the_kind_asked_is_named(cli, tmp_path):
    """A model-exchange-only FMU runs as model exchange by default; asked to run as
    co-simulation, the message names the instance's kind field."""
    import re
    import zipfile

    from nesc_cosim import fmu_build

    src = fmu_build.build_fmu("Market")
    dst = tmp_path / "me_only.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = re.sub(rb"<CoSimulation .*?</CoSimulation>", b"", data, flags=re.S)
            zout.writestr(item, data)
    path = variant(tmp_path, 'fmu = "Market"\nbuild = { N = 3 }', f'fmu = "{dst}"')
    r = cli("check", str(path))
    assert r.returncode == 0, r.stderr
    path = variant(tmp_path, 'fmu = "Market"\nbuild = { N = 3 }', f'fmu = "{dst}"\nkind = "cs"')
    line = check(cli, str(path))
    assert f"{path}: fmus.market.kind: {dst} does not offer co-simulation (it offers: model exchange)" in line


@pytest.mark.parametrize("table,what", [("fmus", "an FMU instance"), ("agents", "an agent")])
def test_names_that_no_reference_could_reach_are_refused(tmp_path, table, what):
    """[fmus."a.b"] or [agents."p.1"]: a dot separates the parts of a reference, so such a name
    could never be measured, driven or connected; it is refused where it is declared."""
    import tomllib

    from nesc_cosim import scenario

    raw = tomllib.loads((SCENARIOS / "quadratic_nesc.toml").read_text())
    old = next(iter(raw[table]))
    raw[table]["odd.name"] = raw[table].pop(old)
    path = tmp_path / "dots.toml"
    path.write_text(scenario._dump_toml(raw))
    with pytest.raises(scenario.ScenarioError) as err:
        scenario.load(path)
    assert f"{table}.odd.name: {what}'s name cannot be empty or contain '.'" in str(err.value)


def test_mistakes_in_set_out_and_export_are_one_line(cli, tmp_path):
    """--set on an agent the scenario does not have (it used to create one silently), a recording
    --out that is not an .rrd, and an export of a file that is not a recording."""
    r = cli("check", str(FIXED), "--set", "agents.producr1.gamma=0.1")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "agents.producr1.gamma: --set agents.producr1.gamma: the scenario has no agent 'producr1' (did you " \
           "mean 'producer1'?" in r.stderr
    r = cli("check", str(FIXED), "--set", "fmus.markt.parameters.U_d=300")
    assert r.returncode == 2 and "no FMU instance 'markt' (did you mean 'market'?" in r.stderr
    r = cli("run", str(FIXED), "--out", str(tmp_path / "x.csv"), "--no-progress")
    assert r.returncode == 2 and "a recording is an .rrd file" in r.stderr and not (tmp_path / "x.csv").exists()
    (tmp_path / "notes.txt").write_text("not a recording")
    r = cli("export", str(tmp_path / "notes.txt"), "--to", str(tmp_path / "y.csv"))
    assert r.returncode == 2 and "not a rerun recording" in r.stderr and "Traceback" not in r.stderr
