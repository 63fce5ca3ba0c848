"""Where a sweep's or bench's numbers come from, written beside them as provenance.json: the spec
(its text and hash), the code (the package version, the git commit of a checkout and whether it
had changes, the digest of the code that computes a member), each FMU's hash, and the machine.
A reader of a results folder can tell what produced it without the command line that did."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path


def _git(here: Path) -> dict:
    """The checkout's commit and whether its tracked files differ from it ({} outside a checkout)."""
    def run(*args: str) -> str:
        return subprocess.run(["git", "-C", str(here), *args], capture_output=True, text=True, timeout=10,
                              check=True).stdout.strip()

    try:
        commit = run("rev-parse", "HEAD")
        dirty = bool(run("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"commit": commit, "changed_since_commit": dirty}


def _versions() -> dict:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in ("nesc-cosim", "numpy", "scipy", "fmpy", "rerun-sdk"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def collect(spec_file: Path, fmu_paths: list[Path]) -> dict:
    from .sweep import _engine_digest, _file_digest

    spec_file = Path(spec_file)
    text = spec_file.read_text()
    here = Path(__file__).resolve().parent
    return {
        "spec": {"file": str(spec_file.resolve()), "sha256": hashlib.sha256(text.encode()).hexdigest(), "text": text},
        "code": {**_versions(), **_git(here.parent), "engine_digest": _engine_digest().hex()[:16]},
        "fmus": {str(p): _file_digest(Path(p)).hex() for p in sorted({str(Path(x).resolve()) for x in fmu_paths})},
        "machine": {"system": platform.platform(), "machine": platform.machine(),
                    "processor": platform.processor() or None, "cpus": os.cpu_count(),
                    "executable": sys.executable},
        "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def write(folder: Path, spec_file: Path, fmu_paths: list[Path]) -> Path:
    from .files import write_text

    return write_text(Path(folder) / "provenance.json", json.dumps(collect(spec_file, fmu_paths), indent=1) + "\n")
