"""Turn a plant of ``fmus/`` (equations + variable table) into a real FMI 2.0
or FMI 3.0 ``.fmu`` offering co-simulation and model exchange.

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
import re
import tempfile
import tomllib
import uuid
import zipfile
from pathlib import Path


def quoteattr(text: str) -> str:
    """An XML attribute value in double quotes (xml.sax.saxutils.quoteattr without its imports)."""
    text = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;")
    return '"' + text.replace("\n", "&#10;").replace("\r", "&#13;").replace("\t", "&#9;") + '"'

BUILDER_VERSION = "3"   # 3: FMU state get/set offered (canGetAndSetFMUstate)
FMI_VERSIONS = (2, 3)
PLATFORM = {2: "linux64", 3: "x86_64-linux"}   # the binaries/ folder of each standard
CFLAGS = ("-std=gnu11", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror=implicit-function-declaration",
          "-Wno-unused-parameter", "-Wl,-Bsymbolic")
FMI_HEADERS = {2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
               3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")}
CAUSALITIES = ("parameter", "input", "output", "local")
UNITS = {  # unit name -> BaseUnit attributes, for the UnitDefinitions of the model description
    "kW": {"kg": "1", "m": "2", "s": "-3", "factor": "1000"},
    "s": {"s": "1"},
    "1/s": {"s": "-1"},
    "m": {"m": "1"},
    "m/s": {"m": "1", "s": "-1"},
    "kg": {"kg": "1"},
    "N": {"kg": "1", "m": "1", "s": "-2"},
    "N/m": {"kg": "1", "s": "-2"},
    "W": {"kg": "1", "m": "2", "s": "-3"},
    "J": {"kg": "1", "m": "2", "s": "-2"},
    "K": {"K": "1"},
    "degC": {"K": "1", "offset": "273.15"},
    "J/K": {"kg": "1", "m": "2", "s": "-2", "K": "-1"},
    "W/K": {"kg": "1", "m": "2", "s": "-3", "K": "-1"},
    "Pa": {"kg": "1", "m": "-1", "s": "-2"},
    "V": {"kg": "1", "m": "2", "s": "-3", "A": "-1"},
    "A": {"A": "1"},
    "rad": {"rad": "1"},
    "rad/s": {"rad": "1", "s": "-1"},
    "kg/s": {"kg": "1", "s": "-1"},
    "m3/s": {"m": "3", "s": "-1"},
    "kWh": {"kg": "1", "m": "2", "s": "-2", "factor": "3.6e6"},
}
# any other unit a plant names is declared by its name alone (FMI: a Unit's BaseUnit is optional),
# so a plant of one's own never needs this table


class BuildError(Exception):
    """A plant could not be turned into an FMU; the message names the model."""


def _shipped_library() -> Path:
    """``fmus/`` of a source checkout (beside the package), or the copy a wheel carries as the
    package ``nesc_cosim.plants`` (pyproject maps it to ``fmus/``)."""
    here = Path(__file__).resolve().parent
    checkout = here.parent / "fmus"
    if (checkout / "common" / "model.h").is_file():
        return checkout
    return here / "plants"


def fmus_dir() -> Path:
    """The plant library: ``$NESC_COSIM_FMUS`` or the shipped one."""
    env = os.environ.get("NESC_COSIM_FMUS")
    return Path(env) if env else _shipped_library()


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
    state: bool = False               # a continuous state (model exchange integrates it)
    derivative: str | None = None     # for a state: the local variable holding its derivative
    initial: str | None = None        # for a state: the parameter whose value it starts from
    depends: tuple[str, ...] | None = None   # what an output depends on (None: everything)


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
    substep: str | None = None     # the RK4 sub-step of co-simulation, a C expression of parameters

    @property
    def states(self) -> list[Variable]:
        return [v for v in self.variables if v.state]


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
        extra = {"state": bool(v.get("state", False)), "derivative": v.get("derivative"),
                 "initial": v.get("initial"),
                 "depends": tuple(v["depends"]) if isinstance(v.get("depends"), list) else None}
        if extra["state"] and (count is not None or not isinstance(extra["derivative"], str)):
            raise BuildError(f"{where}: a state needs derivative = \"<local variable>\" (and no count)")
        if count is None:
            variables.append(Variable(v["name"], v["causality"], None if start is None else float(start),
                                      v.get("description", ""), v.get("unit"), **extra))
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
    by_name = {v.name: v for v in variables}
    for v in variables:
        if v.state and (by_name.get(v.derivative) is None or by_name[v.derivative].causality != "local"):
            raise BuildError(f"{path}: variable '{v.name}': derivative '{v.derivative}' is not a local variable")
        if v.initial is not None and (by_name.get(v.initial) is None or by_name[v.initial].causality != "parameter"):
            raise BuildError(f"{path}: variable '{v.name}': initial '{v.initial}' is not a parameter")
        for d in v.depends or ():
            if d not in by_name:
                raise BuildError(f"{path}: variable '{v.name}': depends on unknown variable '{d}'")
    return ModelTable(name=name, model_identifier=raw.get("model_identifier", name),
                      description=raw.get("description", ""), build=params,
                      has_step=bool(raw.get("has_step", False)), variables=tuple(variables), folder=folder,
                      substep=_substep(raw.get("substep"), by_name, path))


def _substep(expr, by_name: dict, path: Path) -> str | None:
    """``substep = "0.1 * tau"``: the co-simulation step's RK4 sub-step from the plant's own time
    constants (default CS_MAX_SUBSTEP, 1 ms, whatever the plant). Arithmetic on numbers and
    parameters only, turned into C here, so a typo is the builder's message, not gcc's."""
    if expr is None:
        return None
    where = f"{path}: substep"
    if not isinstance(expr, str) or not expr.strip():
        raise BuildError(f"{where} must be an expression of the parameters, e.g. \"0.1 * tau\"")
    out, pos = [], 0
    token = re.compile(r"\s*(?:(\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)|([A-Za-z_]\w*)|([-+*/()]))")
    while pos < len(expr.rstrip()):
        mt = token.match(expr, pos)
        if mt is None:
            raise BuildError(f"{where}: cannot read {expr[pos:].strip()!r} (numbers, parameters, + - * / ( ))")
        num, ident, op = mt.groups()
        if ident is not None:
            v = by_name.get(ident)
            if v is None or v.causality != "parameter":
                params = ", ".join(n for n, x in by_name.items() if x.causality == "parameter") or "none"
                raise BuildError(f"{where}: '{ident}' is not a parameter of the plant (its parameters: {params})")
            out.append(f"(m)->r[VR_{ident}]")
        else:
            out.append(num if num is not None else op)
        pos = mt.end()
    return " ".join(out)


def _vars_h(table: ModelTable, guid: str) -> str:
    lines = ["/* generated by nesc_cosim.fmu_build from model.toml: do not edit */", "#ifndef NESC_VARS_H",
             "#define NESC_VARS_H", f'#define MODEL_IDENTIFIER "{table.model_identifier}"',
             f'#define MODEL_GUID "{guid}"', f"#define NR {len(table.variables)}",
             "enum { CAUS_PARAMETER, CAUS_INPUT, CAUS_OUTPUT, CAUS_LOCAL };"]
    if table.has_step:
        lines.append("#define MODEL_HAS_STEP 1")
    if table.substep:
        lines.append(f"#define CS_SUBSTEP(m) ({table.substep})")
    for key, value in sorted(table.build.items()):
        lines.append(f"#define {key} {value}")
    for vr, v in enumerate(table.variables):
        lines.append(f"#define VR_{v.name} {vr}")
    vr_of = {v.name: vr for vr, v in enumerate(table.variables)}
    states = table.states
    lines.append(f"#define NX {len(states)}")
    if states:
        lines.append(f"#define STATE_VRS {{ {', '.join(str(vr_of[v.name]) for v in states)} }}")
        lines.append(f"#define DERIVATIVE_VRS {{ {', '.join(str(vr_of[v.derivative]) for v in states)} }}")
        pairs = [f"{{ {vr_of[v.name]}, {vr_of[v.initial]} }}" for v in states if v.initial]
        if pairs:
            lines.append(f"#define STATE_INIT {{ {', '.join(pairs)} }}")
    starts = ", ".join(repr(v.start if v.start is not None else 0.0) for v in table.variables)
    lines.append(f"#define START_VALUES {{ {starts} }}")
    caus = ", ".join(f"CAUS_{v.causality.upper()}" for v in table.variables)
    lines.append(f"#define CAUSALITIES {{ {caus} }}")
    lines.append("#endif")
    return "\n".join(lines) + "\n"


def _model_description(table: ModelTable, guid: str, sources: list[str], fmi_version: int = 2) -> str:
    return (_model_description3 if fmi_version == 3 else _model_description2)(table, guid, sources)


def _units(table: ModelTable) -> list[str]:
    units = sorted({v.unit for v in table.variables if v.unit})
    if not units:
        return []
    out = ["  <UnitDefinitions>"]
    for u in units:
        if u in UNITS:
            attrs = " ".join(f'{k}="{val}"' for k, val in UNITS[u].items())
            out.append(f'    <Unit name={quoteattr(u)}><BaseUnit {attrs}/></Unit>')
        else:
            out.append(f'    <Unit name={quoteattr(u)}/>')
    out.append("  </UnitDefinitions>")
    return out


def _interfaces(table: ModelTable, sources: list[str], fmi_version: int) -> list[str]:
    """Both kinds: co-simulation (the glue integrates any states) and model exchange."""
    mi = table.model_identifier
    files = ["    <SourceFiles>", *(f'      <File name="{s}"/>' for s in sources), "    </SourceFiles>"]
    if fmi_version == 3:  # FMI 3 lists sources in the build description, not here
        return [f'  <ModelExchange modelIdentifier="{mi}" canGetAndSetFMUState="true"/>',
                f'  <CoSimulation modelIdentifier="{mi}" canHandleVariableCommunicationStepSize="true"'
                ' canGetAndSetFMUState="true" hasEventMode="false"/>']
    return [f'  <ModelExchange modelIdentifier="{mi}" canBeInstantiatedOnlyOncePerProcess="false"'
            ' canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="true">', *files, "  </ModelExchange>",
            f'  <CoSimulation modelIdentifier="{mi}" canHandleVariableCommunicationStepSize="true"'
            ' canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="true"'
            ' canGetAndSetFMUstate="true">', *files, "  </CoSimulation>"]


def _model_description2(table: ModelTable, guid: str, sources: list[str]) -> str:
    index = {v.name: i + 1 for i, v in enumerate(table.variables)}   # FMI 2 counts variables from 1
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(table.model_identifier)} guid="{guid}"'
           f' description={quoteattr(table.description)} generationTool="nesc-cosim"'
           ' variableNamingConvention="flat" numberOfEventIndicators="0">']
    out += _interfaces(table, sources, 2)
    out += _units(table)
    out.append('  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.01"/>')
    out.append("  <ModelVariables>")
    derivative_of = {v.derivative: v.name for v in table.states}
    for vr, v in enumerate(table.variables):
        unit = f' unit={quoteattr(v.unit)}' if v.unit else ""
        if v.causality == "parameter":
            attrs, real = 'variability="fixed" initial="exact"', f'<Real start="{v.start!r}"{unit}/>'
        elif v.causality == "input":
            attrs, real = 'variability="continuous"', f'<Real start="{v.start!r}"{unit}/>'
        else:
            attrs = 'variability="continuous" initial="calculated"'
            der = f' derivative="{index[derivative_of[v.name]]}"' if v.name in derivative_of else ""
            real = f"<Real{unit}{der}/>"
        out.append(f'    <ScalarVariable name="{v.name}" valueReference="{vr}" causality="{v.causality}" {attrs}'
                   f' description={quoteattr(v.description)}>{real}</ScalarVariable>')
    out.append("  </ModelVariables>")

    def unknown(v: Variable) -> str:
        dep = "" if v.depends is None else f' dependencies="{" ".join(str(index[d]) for d in v.depends)}"'
        return f'      <Unknown index="{index[v.name]}"{dep}/>'

    outputs = [v for v in table.variables if v.causality == "output"]
    derivatives = [v for v in table.variables if v.name in derivative_of]
    out.append("  <ModelStructure>")
    for tag, items in (("Outputs", outputs), ("Derivatives", derivatives)):
        if items:
            out += [f"    <{tag}>", *(unknown(v) for v in items), f"    </{tag}>"]
    initial = sorted(outputs + derivatives, key=lambda v: index[v.name])
    if initial:
        out += ["    <InitialUnknowns>", *(f'      <Unknown index="{index[v.name]}"/>' for v in initial),
                "    </InitialUnknowns>"]
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


def _model_description3(table: ModelTable, guid: str, sources: list[str]) -> str:
    vr_of = {v.name: vr for vr, v in enumerate(table.variables)}
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="3.0" modelName={quoteattr(table.model_identifier)}'
           f' instantiationToken="{guid}" description={quoteattr(table.description)} generationTool="nesc-cosim"'
           ' variableNamingConvention="flat">']
    out += _interfaces(table, sources, 3)
    out += _units(table)
    out.append('  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.01"/>')
    out.append("  <ModelVariables>")
    out.append(f'    <Float64 name="time" valueReference="{len(table.variables)}" causality="independent"'
               ' variability="continuous" description="simulation time"/>')
    derivative_of = {v.derivative: v.name for v in table.states}
    for vr, v in enumerate(table.variables):
        unit = f' unit={quoteattr(v.unit)}' if v.unit else ""
        if v.causality == "parameter":
            attrs = f'variability="fixed" start="{v.start!r}"'
        elif v.causality == "input":
            attrs = f'start="{v.start!r}"'
        else:
            attrs = 'initial="calculated"'
            if v.name in derivative_of:
                attrs += f' derivative="{vr_of[derivative_of[v.name]]}"'
        out.append(f'    <Float64 name="{v.name}" valueReference="{vr}" causality="{v.causality}" {attrs}{unit}'
                   f' description={quoteattr(v.description)}/>')
    out.append("  </ModelVariables>")

    def unknown(tag: str, v: Variable, deps: bool = True) -> str:
        dep = ("" if v.depends is None or not deps else
               f' dependencies="{" ".join(str(vr_of[d]) for d in v.depends)}"')
        return f'    <{tag} valueReference="{vr_of[v.name]}"{dep}/>'

    outputs = [v for v in table.variables if v.causality == "output"]
    derivatives = [v for v in table.variables if v.name in derivative_of]
    out.append("  <ModelStructure>")
    out += [unknown("Output", v) for v in outputs]
    out += [unknown("ContinuousStateDerivative", v) for v in derivatives]
    out += [unknown("InitialUnknown", v, deps=False) for v in sorted(outputs + derivatives, key=lambda v: vr_of[v.name])]
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


def _fmi2_header_dir() -> Path:
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


def _glue_dir(table: ModelTable, fmi_version: int) -> Path:
    own = table.folder.parent / "common"  # a library of one's own may bring its glue, else ours
    ours = _shipped_library() / "common"
    return own if (own / f"fmi{fmi_version}_glue.c").is_file() and (own / "model_common.c").is_file() else ours


def _sources(table: ModelTable, fmi_version: int = 2) -> dict[str, bytes]:
    """Every file the build reads, by its name inside the FMU's sources/ folder."""
    common = _glue_dir(table, fmi_version)
    glue = f"fmi{fmi_version}_glue.c"
    files = {glue: common / glue, "model_common.c": common / "model_common.c", "model.h": common / "model.h",
             "model.c": table.folder / "model.c", "model.toml": table.folder / "model.toml"}
    hdr = _fmi2_header_dir()
    files.update({h: hdr / h for h in FMI_HEADERS[fmi_version]})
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


def fmu_path(name: str, build: dict[str, int] | None = None,
             fmi_version: int = 2) -> tuple[ModelTable, Path, dict[str, bytes], str]:
    """Where the FMU for these sources and build parameters lives in the cache. Remembered per
    process while no source file changes (sweeps resolve the same plants for every member)."""
    folder = fmus_dir() / name
    dirs = (folder, folder.parent / "common", _shipped_library() / "common")
    stamp = tuple((str(p), p.stat().st_mtime_ns, p.stat().st_size) for d in dirs if d.is_dir()
                  for p in sorted(d.glob("*")) if p.is_file())
    memo = (str(folder), tuple(sorted((build or {}).items())), fmi_version, stamp, str(cache_dir()),
            os.environ.get("CC", ""))
    if memo in _PATHS:
        return _PATHS[memo]
    result = _fmu_path(name, build, fmi_version)
    _PATHS[memo] = result
    return result


def _fmu_path(name: str, build: dict[str, int] | None, fmi_version: int) -> tuple[ModelTable, Path, dict[str, bytes], str]:
    if fmi_version not in FMI_VERSIONS:
        raise BuildError(f"plant '{name}': FMI version must be one of {FMI_VERSIONS}, got {fmi_version!r}")
    table = load_table(name, build)
    sources = _sources(table, fmi_version)
    h = hashlib.sha256()
    h.update(f"{BUILDER_VERSION}|{CFLAGS}|{sorted(table.build.items())}|fmi{fmi_version}".encode())
    for fname in sorted(sources):
        h.update(fname.encode() + b"\0" + hashlib.sha256(sources[fname]).digest())
    key = h.hexdigest()
    suffix = "".join(f"_{k}{v}" for k, v in sorted(table.build.items())) + ("_fmi3" if fmi_version == 3 else "")
    return table, cache_dir() / f"{table.model_identifier}{suffix}-{key[:16]}.fmu", sources, key


def build_fmu(name: str, build: dict[str, int] | None = None, *, force: bool = False, fmi_version: int = 2) -> Path:
    """Build (or find in the cache) the FMU of plant ``name``; returns its path."""
    table, target, sources, key = fmu_path(name, build, fmi_version)
    if target.is_file() and not force:
        return target
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        if not os.access(target.parent, os.W_OK):
            raise PermissionError(13, "not writable")
    except OSError as exc:
        raise BuildError(f"cannot build FMU '{name}': the FMU cache {target.parent} is not writable "
                         f"({exc.strerror}); set NESC_COSIM_CACHE to a writable folder") from None
    lock_path = target.with_suffix(".lock")
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one builder at a time for this key; others wait, then reuse
        if target.is_file() and not force:
            return target
        _build_into(table, target, sources, key, fmi_version)
    return target


def _build_into(table: ModelTable, target: Path, sources: dict[str, bytes], key: str, fmi_version: int) -> None:
    try:
        cc = _compiler()
    except BuildError as exc:
        raise BuildError(f"cannot build FMU '{table.name}': {exc}") from None
    guid = "{" + str(uuid.UUID(key[:32])) + "}"
    vars_h = _vars_h(table, guid)
    c_files = [f"fmi{fmi_version}_glue.c", "model.c"]
    md = _model_description(table, guid, c_files, fmi_version)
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
            zf.write(lib, f"binaries/{PLATFORM[fmi_version]}/{table.model_identifier}.so")
            if fmi_version == 3:
                zf.writestr("sources/buildDescription.xml", _build_description(table, c_files))
            for f in sorted(src.iterdir()):
                zf.write(f, f"sources/{f.name}")
        fd, part = tempfile.mkstemp(dir=target.parent, prefix=target.name, suffix=".part")
        os.close(fd)
        shutil.copyfile(tmp_fmu, part)
        os.replace(part, target)  # atomic: readers see the old file or the whole new one


def _build_description(table: ModelTable, c_files: list[str]) -> str:
    """FMI 3 names the sources to compile in sources/buildDescription.xml."""
    files = "".join(f'\n      <SourceFile name="{f}"/>' for f in c_files)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{table.model_identifier}">\n    <SourceFileSet language="C99">'
            f'{files}\n    </SourceFileSet>\n  </BuildConfiguration>\n</fmiBuildDescription>\n')


def describe(name: str, build: dict[str, int] | None = None) -> str:
    """One line per variable, for ``nesc-cosim fmus list``."""
    table = load_table(name, build)
    rows = [f"{table.name}: {table.description}"]
    for v in table.variables:
        start = "" if v.start is None else f" = {v.start:g}"
        rows.append(f"    {v.causality:<9} {v.name}{start}  {v.description}")
    return "\n".join(rows)
