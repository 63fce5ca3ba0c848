"""Turn a plant of ``fmus/`` (equations + variable table) into a real FMI 2.0
co-simulation ``.fmu``.

The builder generates, from ``model.toml``, the C header ``vars.h`` (value
references, start values) and ``modelDescription.xml`` with the same GUID, then
compiles the shared glue and the model with gcc into a content-keyed cache
outside the source tree. A rebuild happens only when a source, a build
parameter or the compiler flags change; concurrent builders write to temporary
files and rename them into place, so the cache is never seen half-written.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
import tomllib
import uuid
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

BUILDER_VERSION = "1"
CFLAGS = ("-std=gnu11", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror=implicit-function-declaration",
          "-Wno-unused-parameter", "-Wl,-Bsymbolic")
FMI2_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
CAUSALITIES = ("parameter", "input", "output", "local")
UNITS = {  # unit name -> BaseUnit attributes, for the UnitDefinitions of the model description
    "kW": {"kg": "1", "m": "2", "s": "-3", "factor": "1000"},
    "s": {"s": "1"},
}


class BuildError(Exception):
    """A plant could not be turned into an FMU; the message names the model."""


def fmus_dir() -> Path:
    """The plant library: ``$NESC_COSIM_FMUS`` or ``fmus/`` beside the package."""
    env = os.environ.get("NESC_COSIM_FMUS")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "fmus"


def cache_dir() -> Path:
    """Where built FMUs go: ``$NESC_COSIM_CACHE`` or the user's cache folder."""
    env = os.environ.get("NESC_COSIM_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "nesc-cosim" / "fmus"


@dataclasses.dataclass(frozen=True)
class Variable:
    name: str
    causality: str
    start: float | None
    description: str = ""
    unit: str | None = None


@dataclasses.dataclass(frozen=True)
class ModelTable:
    """A plant's variable table, arrays expanded for the given build parameters."""

    name: str
    model_identifier: str
    description: str
    build: dict[str, int]
    has_step: bool
    variables: tuple[Variable, ...]
    folder: Path


def list_models() -> list[str]:
    """Names of the plants in the library (folders holding model.toml)."""
    root = fmus_dir()
    return sorted(p.parent.name for p in root.glob("*/model.toml"))


def load_table(name: str, build: dict[str, int] | None = None) -> ModelTable:
    folder = fmus_dir() / name
    path = folder / "model.toml"
    if not path.is_file():
        known = ", ".join(list_models()) or "none"
        raise BuildError(f"unknown plant '{name}': no {path} (the library has: {known})")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise BuildError(f"{path}: not valid TOML: {exc}") from None
    defaults = dict(raw.get("build", {}))
    params = dict(defaults)
    for key, value in (build or {}).items():
        if key not in defaults:
            raise BuildError(f"plant '{name}' has no build parameter '{key}' (it has: {', '.join(defaults) or 'none'})")
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise BuildError(f"plant '{name}': build parameter '{key}' must be a positive integer, got {value!r}")
        params[key] = value
    variables: list[Variable] = []
    for i, v in enumerate(raw.get("variables", [])):
        where = f"{path}: variables[{i}]"
        if v.get("causality") not in CAUSALITIES:
            raise BuildError(f"{where}: causality must be one of {CAUSALITIES}")
        start = v.get("start")
        if v["causality"] in ("parameter", "input") and start is None:
            raise BuildError(f"{where}: a {v['causality']} needs a start value")
        count = v.get("count")
        if count is None:
            variables.append(Variable(v["name"], v["causality"], None if start is None else float(start),
                                      v.get("description", ""), v.get("unit")))
            continue
        n = params.get(count) if isinstance(count, str) else count
        if not isinstance(n, int):
            raise BuildError(f"{where}: count {count!r} is not a build parameter of '{name}'")
        for k in range(1, n + 1):
            variables.append(Variable(f"{v['name']}_{k}", v["causality"], None if start is None else float(start),
                                      v.get("description", "").replace("{i}", str(k)), v.get("unit")))
    names = [v.name for v in variables]
    if len(set(names)) != len(names):
        raise BuildError(f"{path}: duplicate variable names")
    return ModelTable(name=name, model_identifier=raw.get("model_identifier", name),
                      description=raw.get("description", ""), build=params,
                      has_step=bool(raw.get("has_step", False)), variables=tuple(variables), folder=folder)


def _vars_h(table: ModelTable, guid: str) -> str:
    lines = ["/* generated by nesc_cosim.fmu_build from model.toml: do not edit */", "#ifndef NESC_VARS_H",
             "#define NESC_VARS_H", f'#define MODEL_IDENTIFIER "{table.model_identifier}"',
             f'#define MODEL_GUID "{guid}"', f"#define NR {len(table.variables)}",
             "enum { CAUS_PARAMETER, CAUS_INPUT, CAUS_OUTPUT, CAUS_LOCAL };"]
    if table.has_step:
        lines.append("#define MODEL_HAS_STEP 1")
    for key, value in sorted(table.build.items()):
        lines.append(f"#define {key} {value}")
    for vr, v in enumerate(table.variables):
        lines.append(f"#define VR_{v.name} {vr}")
    starts = ", ".join(repr(v.start if v.start is not None else 0.0) for v in table.variables)
    lines.append(f"#define START_VALUES {{ {starts} }}")
    caus = ", ".join(f"CAUS_{v.causality.upper()}" for v in table.variables)
    lines.append(f"#define CAUSALITIES {{ {caus} }}")
    lines.append("#endif")
    return "\n".join(lines) + "\n"


def _model_description(table: ModelTable, guid: str, sources: list[str]) -> str:
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(table.model_identifier)} guid="{guid}"'
           f' description={quoteattr(table.description)} generationTool="nesc-cosim"'
           ' variableNamingConvention="flat" numberOfEventIndicators="0">',
           f'  <CoSimulation modelIdentifier="{table.model_identifier}" canHandleVariableCommunicationStepSize="true"'
           ' canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="true">',
           "    <SourceFiles>"]
    out += [f'      <File name="{s}"/>' for s in sources]
    out += ["    </SourceFiles>", "  </CoSimulation>"]
    units = sorted({v.unit for v in table.variables if v.unit})
    if units:
        out.append("  <UnitDefinitions>")
        for u in units:
            attrs = " ".join(f'{k}="{val}"' for k, val in UNITS[u].items())
            out.append(f'    <Unit name="{u}"><BaseUnit {attrs}/></Unit>')
        out.append("  </UnitDefinitions>")
    out.append('  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.01"/>')
    out.append("  <ModelVariables>")
    outputs: list[int] = []
    for vr, v in enumerate(table.variables):
        unit = f' unit="{v.unit}"' if v.unit else ""
        if v.causality == "parameter":
            attrs, real = 'variability="fixed" initial="exact"', f'<Real start="{v.start!r}"{unit}/>'
        elif v.causality == "input":
            attrs, real = 'variability="continuous"', f'<Real start="{v.start!r}"{unit}/>'
        else:
            attrs, real = 'variability="continuous" initial="calculated"', f"<Real{unit}/>"
            if v.causality == "output":
                outputs.append(vr + 1)
        out.append(f'    <ScalarVariable name="{v.name}" valueReference="{vr}" causality="{v.causality}" {attrs}'
                   f' description={quoteattr(v.description)}>{real}</ScalarVariable>')
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    if outputs:
        out.append("    <Outputs>")
        out += [f'      <Unknown index="{i}"/>' for i in outputs]
        out.append("    </Outputs>")
        out.append("    <InitialUnknowns>")
        out += [f'      <Unknown index="{i}"/>' for i in outputs]
        out.append("    </InitialUnknowns>")
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


def _fmi2_header_dir() -> Path:
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


def _sources(table: ModelTable) -> dict[str, bytes]:
    """Every file the build reads, by its name inside the FMU's sources/ folder."""
    own = table.folder.parent / "common"  # a library of one's own may bring its glue, else ours
    common = own if (own / "fmi2_glue.c").is_file() else Path(__file__).resolve().parent.parent / "fmus" / "common"
    files = {"fmi2_glue.c": common / "fmi2_glue.c", "model.h": common / "model.h",
             "model.c": table.folder / "model.c", "model.toml": table.folder / "model.toml"}
    hdr = _fmi2_header_dir()
    files.update({h: hdr / h for h in FMI2_HEADERS})
    missing = [str(p) for p in files.values() if not p.is_file()]
    if missing:
        raise BuildError(f"cannot build FMU '{table.name}': missing source {', '.join(missing)}")
    return {name: path.read_bytes() for name, path in files.items()}


def _compiler() -> str:
    cc = os.environ.get("CC", "gcc")
    found = shutil.which(cc)
    if not found:
        raise BuildError(f"no C compiler: '{cc}' is not on PATH (install gcc, or set CC)")
    return found


_PATHS: dict[tuple, tuple] = {}


def fmu_path(name: str, build: dict[str, int] | None = None) -> tuple[ModelTable, Path, dict[str, bytes], str]:
    """Where the FMU for these sources and build parameters lives in the cache. Remembered per
    process while no source file changes (sweeps resolve the same plants for every member)."""
    folder = fmus_dir() / name
    dirs = (folder, folder.parent / "common", Path(__file__).resolve().parent.parent / "fmus" / "common")
    stamp = tuple((str(p), p.stat().st_mtime_ns, p.stat().st_size) for d in dirs if d.is_dir()
                  for p in sorted(d.glob("*")) if p.is_file())
    memo = (str(folder), tuple(sorted((build or {}).items())), stamp, str(cache_dir()), os.environ.get("CC", ""))
    if memo in _PATHS:
        return _PATHS[memo]
    result = _fmu_path(name, build)
    _PATHS[memo] = result
    return result


def _fmu_path(name: str, build: dict[str, int] | None = None) -> tuple[ModelTable, Path, dict[str, bytes], str]:
    table = load_table(name, build)
    sources = _sources(table)
    h = hashlib.sha256()
    h.update(f"{BUILDER_VERSION}|{CFLAGS}|{sorted(table.build.items())}".encode())
    for fname in sorted(sources):
        h.update(fname.encode() + b"\0" + hashlib.sha256(sources[fname]).digest())
    key = h.hexdigest()
    suffix = "".join(f"_{k}{v}" for k, v in sorted(table.build.items()))
    return table, cache_dir() / f"{table.model_identifier}{suffix}-{key[:16]}.fmu", sources, key


def build_fmu(name: str, build: dict[str, int] | None = None, *, force: bool = False) -> Path:
    """Build (or find in the cache) the FMU of plant ``name``; returns its path."""
    table, target, sources, key = fmu_path(name, build)
    if target.is_file() and not force:
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    lock_path = target.with_suffix(".lock")
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one builder at a time for this key; others wait, then reuse
        if target.is_file() and not force:
            return target
        _build_into(table, target, sources, key)
    return target


def _build_into(table: ModelTable, target: Path, sources: dict[str, bytes], key: str) -> None:
    try:
        cc = _compiler()
    except BuildError as exc:
        raise BuildError(f"cannot build FMU '{table.name}': {exc}") from None
    guid = "{" + str(uuid.UUID(key[:32])) + "}"
    vars_h = _vars_h(table, guid)
    c_files = ["fmi2_glue.c", "model.c"]
    md = _model_description(table, guid, c_files)
    with tempfile.TemporaryDirectory(prefix=f"nesc-build-{table.name}-") as tmp:
        src = Path(tmp) / "sources"
        src.mkdir()
        for fname, data in sources.items():
            (src / fname).write_bytes(data)
        (src / "vars.h").write_text(vars_h)
        lib = Path(tmp) / f"{table.model_identifier}.so"
        cmd = [cc, *CFLAGS, "-I", str(src), "-o", str(lib), *(str(src / f) for f in c_files), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            err = proc.stderr.strip().replace(f"{src}/model.c", str(table.folder / "model.c"))
            err = err.replace(f"{src}/", str(fmus_dir() / "common") + "/")
            raise BuildError(f"cannot build FMU '{table.name}': the compiler failed:\n{err}")
        tmp_fmu = Path(tmp) / "out.fmu"
        with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", md)
            zf.write(lib, f"binaries/linux64/{table.model_identifier}.so")
            for f in sorted(src.iterdir()):
                zf.write(f, f"sources/{f.name}")
        fd, part = tempfile.mkstemp(dir=target.parent, prefix=target.name, suffix=".part")
        os.close(fd)
        shutil.copyfile(tmp_fmu, part)
        os.replace(part, target)  # atomic: readers see the old file or the whole new one


def describe(name: str, build: dict[str, int] | None = None) -> str:
    """One line per variable, for ``nesc-cosim fmus list``."""
    table = load_table(name, build)
    rows = [f"{table.name}: {table.description}"]
    for v in table.variables:
        start = "" if v.start is None else f" = {v.start:g}"
        rows.append(f"    {v.causality:<9} {v.name}{start}  {v.description}")
    return "\n".join(rows)
