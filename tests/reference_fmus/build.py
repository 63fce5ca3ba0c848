"""Build a Modelica Reference-FMU (https://github.com/modelica/Reference-FMUs, BSD-2-Clause,
vendored here unchanged from commit 1258711a, 2026-08-12) from its source, as its CMake
build does: the model's ``model.c`` with the shared ``src/fmi{2,3}Functions.c`` and
``src/cosimulation.c``, ``FMI_VERSION`` and ``DISABLE_PREFIX`` defined. These are plants
written by other people, in another style than ``fmus/`` (a bouncing ball with state events,
the stiff Van der Pol oscillator, a stair of time events, a feedthrough of every variable type)."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
MODELS = ("BouncingBall", "VanDerPol", "Stair", "Feedthrough")


def build(model: str, fmi: int, out_dir: Path, root: Path = HERE) -> Path:
    """``out_dir/<model>-fmi<fmi>.fmu`` built from source (both CS and ME in one FMU): the model's
    folder (``model.c``, ``config.h``, ``FMI<fmi>.xml``) under ``root``, which is this one for the
    Reference-FMUs themselves and another for a model of ours written in their framework."""
    src = Path(root) / model
    out = Path(out_dir) / f"{model}-fmi{fmi}.fmu"
    if out.is_file():
        return out
    platform = "linux64" if fmi == 2 else "x86_64-linux"
    with tempfile.TemporaryDirectory() as tmp:
        so = Path(tmp) / f"{model}.so"
        cmd = [shutil.which("gcc") or "cc", "-shared", "-fPIC", "-O2", f"-DFMI_VERSION={fmi}", "-DDISABLE_PREFIX",
               f"-I{HERE / 'include'}", f"-I{src}", str(src / "model.c"),
               str(HERE / "src" / f"fmi{fmi}Functions.c"), str(HERE / "src" / "cosimulation.c"), "-o", str(so), "-lm"]
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        part = out.with_suffix(f".{os.getpid()}.part")     # processes building it at once: each its own
        out.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
            z.write(src / f"FMI{fmi}.xml", "modelDescription.xml")
            z.write(so, f"binaries/{platform}/{model}.so")
        part.replace(out)
    return out


def cached(model: str, fmi: int, root: Path = HERE) -> Path:
    """``build`` into the FMU cache (``NESC_COSIM_CACHE``), under a name with the digest of every
    source it compiles: built once for all test processes and sessions, anew when a source changes
    (the gcc runs were 6 s of every test session)."""
    from nesc_cosim.fmu_build import cache_dir

    src = Path(root) / model
    sources = [src / "model.c", src / f"FMI{fmi}.xml", src / "config.h",
               HERE / "src" / f"fmi{fmi}Functions.c", HERE / "src" / "cosimulation.c",
               *sorted((HERE / "include").rglob("*.h")), *sorted((HERE / "src").glob("*.h")), Path(__file__)]
    h = hashlib.sha256()
    for p in sources:
        if p.is_file():
            h.update(p.name.encode() + b"\0" + p.read_bytes())
    out_dir = cache_dir() / "reference" / f"{model}-fmi{fmi}-{h.hexdigest()[:16]}"
    return build(model, fmi, out_dir, root)


if __name__ == "__main__":
    dest = Path(sys.argv[1]) if len(sys.argv) > 1 else Path.cwd()
    for m in MODELS:
        for v in (2, 3):
            print(build(m, v, dest))
