"""The README's set-up commands stay true: the main job runs the shipped
fixed-demand scenario headless and writes its recording."""

from __future__ import annotations

import re
import shutil

from nesc_cosim import recording
from conftest import ROOT, run_cli


def makefile_target(name: str) -> list[str]:
    text = (ROOT / "Makefile").read_text()
    m = re.search(rf"^{name}:.*\n((?:\t.*\n)+)", text, re.M)
    assert m, f"no target {name} in the Makefile"
    return [line.strip() for line in m.group(1).splitlines()]


def test_readme_names_the_two_commands():
    readme = (ROOT / "README.md").read_text()
    assert "make run" in readme and "make test" in readme
    assert makefile_target("test") == ["$(BIN)/python -m pytest"]
    assert "bash .ci/run" in (ROOT / ".ci" / "run").read_text() or "make test" in (ROOT / ".ci" / "run").read_text()


def test_main_job_writes_the_fixed_demand_recording(tmp_path):
    (command,) = makefile_target("run")
    assert command == "$(BIN)/nesc-cosim run scenarios/fixed_demand.toml"
    shutil.copytree(ROOT / "scenarios", tmp_path / "scenarios")
    r = run_cli("run", "scenarios/fixed_demand.toml", "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    rec = recording.read(tmp_path / "runs" / "fixed_demand.rrd")
    t, lam = rec["/u/regulator"]
    assert t.max() == 3000.0
    assert abs(lam[t >= 2750.0].mean() - 130 / 3) < 0.01 * 130 / 3
