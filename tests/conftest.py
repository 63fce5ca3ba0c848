"""Shared helpers: the repository paths and a CLI runner that uses a real
subprocess (exit codes, stderr and crashes are what a user sees)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 600, env: dict | None = None):
    full_env = dict(os.environ)
    full_env.update(env or {})
    return subprocess.run([sys.executable, "-m", "nesc_cosim", *args], cwd=cwd or ROOT, capture_output=True,
                          text=True, timeout=timeout, env=full_env)


@pytest.fixture
def cli():
    return run_cli


def build_own_plant(tmp_path: Path, name: str, model_toml: str, model_c: str, *, fmi_version: int = 2,
                    cache: Path | None = None) -> Path:
    """A plant of one's own built by nesc-cosim's builder, as a user builds one: its model.toml and
    model.c in a library of its own under tmp_path, beside the shared FMI glue (and in the FMU cache
    ``cache``, where given); the environment is as it was afterwards."""
    from nesc_cosim import fmu_build

    lib = tmp_path / "own_plants"
    if not (lib / "common").is_dir():
        shutil.copytree(ROOT / "fmus" / "common", lib / "common")
    (lib / name).mkdir(parents=True, exist_ok=True)
    (lib / name / "model.toml").write_text(model_toml)
    (lib / name / "model.c").write_text(model_c)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NESC_COSIM_FMUS", str(lib))
        if cache is not None:
            mp.setenv("NESC_COSIM_CACHE", str(cache))
        return fmu_build.build_fmu(name, fmi_version=fmi_version)
