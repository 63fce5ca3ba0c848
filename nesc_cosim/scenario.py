"""Scenario files: read and check a TOML scenario once, into typed objects.

Every mistake raises :class:`ScenarioError` naming the file and the field; the
CLI turns it into one line and exit code 2. Nothing here runs an FMU: the model
descriptions are read (and library plants built) so that every variable a
scenario names is checked against the FMU that will run it.
"""

from __future__ import annotations

import contextlib
import copy
import difflib
import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any


from . import declaration as D
from .declaration import ALGORITHMS, FMU_KINDS, INTEGRATORS, KINDS, SCHEMES  # noqa: F401 - part of the API
REAL_TYPES = ("Real", "Float64")   # FMI 2.0 and FMI 3.0 names of a double
MAX_VALUE = 1e15                   # the largest |action| (u0, bounds, dither amplitude) a scenario may give


class ScenarioError(Exception):
    """A scenario that cannot run; ``str()`` is the one-line message for the user."""

    def __init__(self, file: str | Path, field: str | None, message: str):
        self.file, self.field, self.message = str(file), field, message
        where = f"{self.file}: {field}: " if field else f"{self.file}: "
        super().__init__(where + message)


@dataclasses.dataclass(frozen=True)
class VarRef:
    """A variable of an FMU instance, resolved to its value reference."""

    instance: str
    name: str
    vr: int
    type: str
    causality: str
    unit: str = dataclasses.field(default="", compare=False)   # from the model description ("" where none)

    def __str__(self) -> str:
        return f"{self.instance}.{self.name}"


@dataclasses.dataclass(frozen=True)
class FmuInstance:
    name: str
    path: Path                 # the .fmu file that runs
    source: str                # what the scenario said (a library plant or a path)
    model_identifier: str
    guid: str
    parameters: tuple[tuple[str, int, str, Any], ...]  # (name, vr, type, value)
    fmi: int = 2               # FMI version of the file: 2 or 3
    kind: str = "cs"           # run as co-simulation ("cs") or model exchange ("me", integrated by the master)
    substeps: int = 4          # model exchange: RK4 sub-steps per communication step
    integrator: str = "rk4"    # model exchange: "rk4" or "cvode"
    tolerance: float = 1e-6    # model exchange with CVODE: relative tolerance
    logging: bool = False      # print the FMU's log messages as they arrive
    inputs: tuple[tuple[str, int, str, Any], ...] = ()  # inputs held at a constant value (name, vr, type, value)
    table: "InputTable | None" = None   # inputs fed over time (their values at the start are among inputs)
    typed: tuple[tuple[int, str], ...] = ()   # Integer/Boolean variables exchanged: (own vr, type), j-th at
                                               # the synthetic vr plant.TYPED_BASE + j


@dataclasses.dataclass(frozen=True, eq=False)
class InputTable:
    """Inputs of one FMU instance fed over time from a table: the value of each at t (linear
    between rows, or each row held), the end values held outside the table's times."""
    file: Path
    refs: tuple                # the VarRefs of the inputs, in the table's column order
    times: Any                 # (rows,) non-decreasing
    values: Any                # (rows, inputs)
    interpolation: str         # linear | hold

    def at(self, t):
        """The inputs' values at the times t (an array): (len(t), inputs)."""
        import numpy as np

        t = np.asarray(t, dtype=float)
        if self.interpolation == "hold":
            i = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 1)
            return self.values[i]
        return np.stack([np.interp(t, self.times, self.values[:, j]) for j in range(len(self.refs))], axis=-1)


@dataclasses.dataclass(frozen=True)
class Connection:
    src: VarRef
    dst: VarRef
    delayed: bool = False      # the receiver reads the source's value from the start of the step


@dataclasses.dataclass(frozen=True)
class Agent:
    name: str
    algorithm: str
    kind: str
    drives: tuple[VarRef, ...]
    measures: VarRef
    a: float
    gamma: float
    epsilon: float
    kappa: float
    gain: float
    u0: float
    z0: float
    xi0: float
    noise_sigma: float
    u_min: float = -math.inf   # bounds on the action: the applied action and u are kept inside them
    u_max: float = math.inf
    washout: float = 0.0       # corner frequency (Hz) of a high-pass filter on the measurement; 0: none
    delay: float = 0.0         # a measurement delay (s, a whole number of steps): y(t - delay) is fed back at t
    phase: float = 0.0         # the dither's phase at the start time (rad): u + a cos(2 pi kappa t + phase)
    demod_phase: float = 0.0   # demodulation with cos(2 pi kappa t + phase - demod_phase) (rad)
    reg: float = 0.1           # tikhonov: delta(t) = reg / sqrt(1 + t / reg_time)
    reg_time: float = 100.0
    cost: VarRef | None = None  # the output its regret integrates (its cost, or its payoff with cost_sign -1)
    cost_sign: float = 1.0
    group: str = ""            # the agent that owns this action (a vector agent has several)
    component: int = 0         # which of its actions (0-based)

    @property
    def owner(self) -> str:
        return self.group or self.name


AGENT_SIGNALS = ("u", "applied")
FIELDS = ("u", "z", "xi", "applied", "measured")   # what a run records per agent (master.Trace)


def n_rows(sc: "Scenario") -> int:
    """Rows a run records: every record.every steps, and the final state."""
    return (sc.n_steps - 1) // sc.record.every + 2   # what an agent offers as a connection source: agents.NAME.u


@dataclasses.dataclass(frozen=True)
class Record:
    path: Path | None          # None: the CLI picks runs/<scenario>.rrd
    every: int                 # record one row every this many steps
    variables: tuple = ()      # VarRefs of FMU variables recorded beside the agents' signals


@dataclasses.dataclass(frozen=True)
class Scenario:
    file: Path
    text: str                  # the scenario as run (after --set overrides), for the recording
    title: str
    start_time: float
    step: float
    stop_time: float
    n_steps: int
    seed: int
    scheme: str
    integrator: str
    max_discard_retries: int
    record: Record
    analysis_window: float
    tolerance: float                 # the verdict: the period-averaged u within tolerance * scale of the NE set
    spread: float | None             # optional: also the window's RMS spread of u <= spread * scale (None: not judged)
    fmus: tuple[FmuInstance, ...]
    connections: tuple[Connection, ...]
    agents: tuple[Agent, ...]
    nash: tuple[float, ...] | None   # per agent, in agent order, where known
    order: tuple[int, ...] = ()      # the order in which the FMU instances are stepped (indexes into fmus)
    solver_settle_time: float | None = None   # the NE solver's longest wait for outputs to settle (default: run length)
    scale: tuple[float, ...] | None = None     # per agent: the scale of its distance to the NE (nan: max(|u*|, 1))
    nash_directions: tuple[tuple[float, ...], ...] = ()   # directions of an NE set (u* + span), per agent
    call_timeout: float | None = None          # s: an FMU call taking longer counts as hung (None: no limit)

    @property
    def agent_names(self) -> list[str]:
        return [a.name for a in self.agents]


# ---------------------------------------------------------------- raw access --

class _Table:
    """A TOML table being checked: typed getters that name the field on error,
    and a final check that no unknown key is left."""

    def __init__(self, file: Path, prefix: str, data: Any):
        self.file, self.prefix = file, prefix
        if not isinstance(data, dict):
            raise ScenarioError(file, prefix or None, f"must be a table, got {type(data).__name__}")
        self.data, self.used = data, set()
        self.decl = None       # the declaration read() was given: which of its keys are unknown

    def field(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def err(self, key: str | None, message: str) -> ScenarioError:
        return ScenarioError(self.file, self.field(key) if key else (self.prefix or None), message)

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = dataclasses.MISSING) -> Any:
        self.used.add(key)
        if key in self.data:
            return self.data[key]
        if default is dataclasses.MISSING:
            raise self.err(key, "is required" + self._typo_of(key))
        return default

    def _typo_of(self, key: str) -> str:
        """' (did you mean KEY where it says K?)' for an unknown key K of the table near KEY."""
        if self.decl is None:
            return ""
        strays = [k for k in self.data if self.decl.field(k) is None]
        near = difflib.get_close_matches(key, strays, n=1, cutoff=0.6)
        return f" (did you mean '{key}' where it says '{near[0]}'?)" if near else ""

    def number(self, key: str, default: Any = dataclasses.MISSING, *, positive: bool = False,
               nonneg: bool = False) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(key, f"must be a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.err(key, f"must be finite, got {v!r}")
        if positive and not v > 0:
            raise self.err(key, f"must be positive, got {v!r}")
        if nonneg and v < 0:
            raise self.err(key, f"must not be negative, got {v!r}")
        return v

    def integer(self, key: str, default: Any = dataclasses.MISSING, *, minimum: int | None = None) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(key, f"must be an integer, got {v!r}")
        if minimum is not None and v < minimum:
            raise self.err(key, f"must be at least {minimum}, got {v}")
        return v

    def string(self, key: str, default: Any = dataclasses.MISSING, *, choices: tuple[str, ...] | None = None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise self.err(key, f"must be a string, got {v!r}")
        if choices and v not in choices:
            raise self.err(key, f"must be one of {', '.join(choices)}; got '{v}'")
        return v

    def table(self, key: str, default: Any = dataclasses.MISSING) -> "_Table":
        return _Table(self.file, self.field(key), self.raw(key, default))

    def read(self, decl: "D.Table", *, finish: bool = True) -> dict[str, Any]:
        """Every field ``decl`` declares, typed and checked, with its default where absent (None for a
        default computed from other fields); with ``finish``, an unknown key is refused (naming the
        nearest known one). A missing required field names a near unknown key: a typo, most likely."""
        out = {}
        self.decl = decl
        for f in decl.fields:
            if f.default is D.REQUIRED and f.name not in self.data:
                hint = self._typo_of(f.name)
                if hint:
                    raise self.err(f.name, "is required" + hint)
            out[f.name] = self._typed(f)
        if finish and not decl.open:
            self.done()
        return out

    def _typed(self, f: "D.Field") -> Any:
        if f.default is D.COMPUTED and f.name not in self.data:
            self.used.add(f.name)
            return None
        default = dataclasses.MISSING if f.default in (D.REQUIRED, D.COMPUTED) else f.default
        if f.type == "number":
            return self.number(f.name, default, positive=f.positive, nonneg=f.nonneg)
        if f.type == "integer":
            v = self.integer(f.name, default, minimum=f.minimum)
            if f.choices and v not in f.choices:
                raise self.err(f.name, f"must be {' or '.join(map(str, f.choices))}, got {v}")
            if f.maximum is not None and v > f.maximum:
                raise self.err(f.name, f"must be at most {f.maximum}, got {v}")
            return v
        if f.type == "string":
            return self.string(f.name, default, choices=f.choices or None)
        v = self.raw(f.name, default)
        if f.type == "boolean" and not isinstance(v, bool):
            raise self.err(f.name, f"must be true or false, got {v!r}")
        return v

    def done(self) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            close = difflib.get_close_matches(extra[0], sorted(self.used), n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            known = ", ".join(sorted(self.used))
            raise self.err(extra[0], f"unknown field ({hint}known here: {known})")


# ---------------------------------------------------------------- overrides --

def parse_set(item: str) -> tuple[str, Any]:
    """``field.path=value`` from the command line; the value is read as TOML
    (numbers, booleans, strings, arrays), and as a bare string otherwise."""
    if "=" not in item:
        raise ValueError(f"--set {item!r}: expected field.path=value")
    key, text = item.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        value = text
    return key, value


def apply_sets(raw: dict, sets: list[tuple[str, Any]], file: Path) -> dict:
    """The scenario with ``field.path = value`` overrides. A table of named entries (agents, fmus)
    is not extended by an override: a name it does not hold is refused, with the nearest one."""
    raw = copy.deepcopy(raw)
    for key, value in sets:
        parts = key.split(".")
        if len(parts) >= 3 and parts[0] in ("agents", "fmus") and isinstance(raw.get(parts[0]), dict) \
                and parts[1] not in raw[parts[0]]:
            names = list(raw[parts[0]])
            close = difflib.get_close_matches(parts[1], names, n=1)
            what = "agent" if parts[0] == "agents" else "FMU instance"
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise ScenarioError(file, key, f"--set {key}: the scenario has no {what} '{parts[1]}' ({hint}"
                                           f"{parts[0]}: {', '.join(names)})")
        node = raw
        for i, part in enumerate(parts[:-1]):
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ScenarioError(file, ".".join(parts[: i + 1]), f"--set {key}: not a table")
            node = nxt
        node[parts[-1]] = value
    return raw


def _dump_toml(data: dict) -> str:
    """The scenario as run, for the recording (tomli-w style, enough for our types)."""
    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{key(k)} = {val(x)}" for k, x in v.items()) + " }"
        return repr(v)

    import re

    def key(k: str) -> str:         # a bare key where TOML allows one, else quoted
        return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else val(k)

    lines: list[str] = []

    def emit(prefix: str, table: dict) -> None:
        scalars = {k: v for k, v in table.items()
                   if not isinstance(v, dict) and not (isinstance(v, list) and v and isinstance(v[0], dict))}
        if prefix and (scalars or not table):
            lines.append(f"\n[{prefix}]")
        lines.extend(f"{key(k)} = {val(v)}" for k, v in scalars.items())
        for k, v in table.items():
            name = f"{prefix}.{key(k)}" if prefix else key(k)
            if isinstance(v, dict):
                emit(name, v)
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    lines.append(f"\n[[{name}]]")
                    lines.extend(f"{key(ik)} = {val(iv)}" for ik, iv in item.items())

    emit("", data)
    return "\n".join(lines).lstrip() + "\n"


# ---------------------------------------------------------------- loading --

MAX_DEPTH = 32   # tables and arrays within each other: far above any scenario's, far below Python's stack


def parse_toml(path: Path) -> dict:
    """A TOML file as plain data, every failure one ScenarioError naming the file (a deeply nested
    file made tomllib recurse until a RecursionError of 3000 lines)."""
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(path, None, f"not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ScenarioError(path, None, "not a text file") from None
    except RecursionError:
        raise ScenarioError(path, None, f"nested too deeply to read (at most {MAX_DEPTH} levels)") from None
    stack = [(raw, 1)]
    while stack:
        v, d = stack.pop()
        if d > MAX_DEPTH:
            raise ScenarioError(path, None, f"nested too deeply (at most {MAX_DEPTH} levels of tables and arrays)")
        items = v.values() if isinstance(v, dict) else v if isinstance(v, list) else ()
        stack.extend((w, d + 1) for w in items if isinstance(w, (dict, list)))
    return raw


def read_raw(file: str | Path) -> tuple[Path, dict]:
    path = Path(file)
    if not path.is_file():
        raise ScenarioError(path, None, "no such scenario file")
    return path, parse_toml(path)


def load(file: str | Path, sets: list[tuple[str, Any]] | None = None) -> Scenario:
    """Read, override and check a scenario file."""
    path, raw = read_raw(file)
    if sets:
        raw = apply_sets(raw, sets, path)
    return from_dict(raw, path, text=_dump_toml(raw) if sets else path.read_text())


_md_cache: dict[Path, Any] = {}


def _model_description(path: Path, file: Path, field: str):
    from fmpy import read_model_description

    st = path.stat()
    key = (path.resolve(), st.st_mtime_ns, st.st_size)    # a rebuilt FMU at the same path is read again
    if key not in _md_cache:
        try:
            _md_cache[key] = read_model_description(str(path), validate=False)
        except Exception as exc:  # noqa: BLE001 - fmpy raises many kinds; name the file
            raise ScenarioError(file, field, f"cannot read FMU {path}: {exc}") from None
    return _md_cache[key]


MAX_BUILD_PARAMETER = 10_000
MAX_DELAY_STEPS = 100_000   # a measurement delay, in steps (a ring of that many per member and agent)
MAX_STEPS = 10 ** 11      # communication steps of one run: about a day of the compiled engine


_shared: dict | None = None


@contextlib.contextmanager
def shared_fmus():
    """Inside, an FMU asked for again (the same plant and build, the same archive) is looked up
    once: a sweep's members name the same FMUs, and each lookup globs, hashes and unzips."""
    global _shared
    outer, _shared = _shared, {} if _shared is None else _shared
    try:
        yield
    finally:
        _shared = outer


def _once(key, compute):
    if _shared is None:
        return compute()
    if key not in _shared:
        _shared[key] = compute()
    return _shared[key]


def _resolve_fmu(t: _Table, file: Path) -> tuple[Path, str]:
    from . import fmu_build   # (imported when a scenario names FMUs: check and --help stay light)

    source = t.string("fmu")
    build_t = t.table("build", {})
    build = {}
    for k in list(build_t.data):
        build[k] = build_t.integer(k, minimum=1)
        if build[k] > MAX_BUILD_PARAMETER:
            raise build_t.err(k, f"must be at most {MAX_BUILD_PARAMETER}, got {build[k]}")
    build_t.done()
    fmi_version = t.integer("fmi_version", 2) if t.has("fmi_version") else 2
    if fmi_version not in fmu_build.FMI_VERSIONS:
        raise t.err("fmi_version", f"must be 2 or 3, got {fmi_version}")
    if source.endswith(".fmu") or "/" in source:
        p = Path(source)
        if not p.is_absolute():
            p = (file.parent / p)
        if not p.is_file():
            raise t.err("fmu", f"no such FMU file: {p}")
        if build:
            raise t.err("build", "applies only to plants of the library (fmus/), not to a .fmu path")
        if t.has("fmi_version"):
            raise t.err("fmi_version", "applies only to plants of the library (fmus/); a .fmu file has its own")
        return p, source
    models = _once(("models",), fmu_build.list_models)
    if source not in models:
        raise t.err("fmu", f"'{source}' is neither a .fmu path nor a plant of the library "
                           f"(known: {', '.join(models)})")
    try:
        path = _once(("build", source, tuple(sorted(build.items())), fmi_version),
                     lambda: fmu_build.build_fmu(source, build, fmi_version=fmi_version))
        return path, source
    except fmu_build.BuildError as exc:
        raise t.err("fmu" if not build else "build", str(exc)) from None


def _system(st: "_Table", file: Path, instance, aliases_in: dict, aliases_out: dict):
    """The ``[system]`` table: an SSP's components, parameters, connections and system connectors."""
    from . import ssp

    src = st.string("ssp")
    path = Path(src) if Path(src).is_absolute() else file.parent / src
    allow = st.raw("allow_outside", False)
    if not isinstance(allow, bool):
        raise st.err("allow_outside", f"must be true or false, got {allow!r}")
    try:
        system = ssp.load(path, allow_outside=allow)
    except ssp.SspError as exc:
        raise st.err("ssp", f"{path}: {exc}") from None
    res_t = st.table("resources", {})
    pset = st.string("parameter_set", "")
    over_t = st.table("parameters", {})
    values = dict(system.parameters)
    if pset:
        p = Path(pset)
        p = p if p.is_absolute() else (system.root / p if (system.root / p).is_file() else file.parent / p)
        try:
            chosen = ssp.read_ssv(p)
        except ssp.SspError as exc:
            raise st.err("parameter_set", str(exc)) from None
        for k, v in chosen.items():
            if "." not in k or k.split(".", 1)[0] not in system.components:
                raise st.err("parameter_set", f"{p.name}: parameter '{k}' names no component of the system")
            values[tuple(k.split(".", 1))] = v
    for k in list(over_t.data):  # "component.variable" = value, or component = { variable = value }
        v = over_t.raw(k)
        items = [(f"{k}.{var}", val) for var, val in v.items()] if isinstance(v, dict) else [(k, v)]
        for key, val in items:
            if "." not in key or key.split(".", 1)[0] not in system.components:
                raise over_t.err(k, f"names no component of the system (components: "
                                    f"{', '.join(system.components)})")
            values[tuple(key.split(".", 1))] = val
    over_t.done()
    _system_components(st, res_t, file, path, system, values, instance)
    res_t.done()
    st.done()
    return system, _system_links(st, path, system, aliases_in, aliases_out)


def _system_components(st: "_Table", res_t: "_Table", file: Path, path: Path, system, values: dict, instance) -> None:
    """Each component of an SSP as an FMU instance (its FMU from the SSP or built from fmus/), its
    connectors checked against the FMU's variables."""
    for key in list(res_t.data):
        if not any(c.source == key for c in system.components.values()):
            raise res_t.err(key, f"no component of {path.name} has the source '{key}'")
    for comp in system.components.values():
        if comp.source in res_t.data:
            spec = res_t.raw(comp.source)
            lib_t = _Table(file, res_t.field(comp.source), spec if isinstance(spec, dict) else {"fmu": spec})
            fmu_path, source = _resolve_fmu(lib_t, file)
            lib_t.done()
        elif comp.path is None:
            raise st.err("ssp", f"{path}: the FMU '{comp.source}' of component '{comp.name}' is missing from it")
        else:
            fmu_path, source = comp.path, str(comp.path)
        params = [(var, v, f"{comp.name}.{var}") for (c, var), v in values.items() if c == comp.name]

        def err(field, msg, comp=comp):
            return ScenarioError(file, "system.ssp", f"{path}: component '{comp.name}': {msg}")

        instance(comp.name, fmu_path, source, "system.ssp", params, err)
        # the SSD's connectors against the FMU's variables
        md_vars = {v.name: v for v in _model_description(fmu_path, file, "system.ssp").modelVariables}
        for conn, kind in comp.connectors.items():
            v = md_vars.get(conn)
            if v is None:
                raise st.err("ssp", f"{path}: connector '{comp.name}.{conn}' is not a variable of its FMU "
                                    f"({comp.source})")
            if kind not in ("input", "output", "parameter", "calculatedParameter") or v.causality != kind:
                raise st.err("ssp", f"{path}: connector '{comp.name}.{conn}' is declared {kind}, but the FMU's "
                                    f"variable is {'an' if v.causality[0] in 'aeiou' else 'a'} {v.causality}")


def _system_links(st: "_Table", path: Path, system, aliases_in: dict, aliases_out: dict) -> list:
    """An SSP's connections: between components, or a system connector standing for what it feeds."""
    links = []
    for se, sconn, ee, econn in system.connections:
        if se is None and ee is None:
            raise st.err("ssp", f"{path}: a connection from system connector '{sconn}' straight to '{econn}' "
                                "is not supported")
        if se is None:
            aliases_in.setdefault(sconn, []).append((ee, econn))
        elif ee is None:
            aliases_out[econn] = (se, sconn)
        else:
            links.append((se, sconn, ee, econn))
    return links


_TYPES = {"Real": (float, int), "Integer": (int,), "Boolean": (bool,), "String": (str,), "Enumeration": (int,),
          "Float64": (float, int), "Float32": (float, int), "Int8": (int,), "UInt8": (int,), "Int16": (int,),
          "UInt16": (int,), "Int32": (int,), "UInt32": (int,), "Int64": (int,), "UInt64": (int,)}


def _binary_check(md, path: Path, kind: str) -> str | None:
    """Why the FMU cannot run here (no binary for this platform), or None."""
    import zipfile

    iface = md.coSimulation if kind == "cs" else md.modelExchange
    folder = "x86_64-linux" if md.fmiVersion.startswith("3") else "linux64"
    member = f"binaries/{folder}/{iface.modelIdentifier}.so"
    from .archives import too_big

    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            why = too_big(zf, path)
    except (zipfile.BadZipFile, OSError) as exc:
        return f"{path} is not a readable FMU archive ({exc})"
    if why:
        return why
    bad = [n for n in names if n.startswith("/") or ".." in Path(n).parts]
    if bad:
        return f"{path} holds a file outside the FMU ({bad[0]}); refusing to extract it"
    if member not in names:
        have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
        return (f"{path} has no binary for this platform ({member}; it has: {', '.join(have) or 'no binaries'})")
    return None


def _outputs_feed_through(md) -> dict[str, bool]:
    """Per output name: does it depend directly on an input of its FMU (ModelStructure)?
    Without dependency information the answer is yes."""
    result = {}
    for u in md.outputs:
        deps = u.dependencies
        result[u.variable.name] = True if deps is None else any(d.causality == "input" for d in deps)
    return result


def from_dict(raw: dict, file: Path, text: str = "") -> Scenario:
    """A checked Scenario from a scenario's parsed TOML: each table read against its declaration
    (nesc_cosim/declaration.py), then checked against the FMUs by its own reader below."""
    top = _Table(file, "", raw).read(D.TOP)
    title = top["title"] if top["title"] is not None else file.stem
    settle = _Table(file, "solver", top["solver"]).read(D.SOLVER)["max_settle_time"]
    run = _read_run(_Table(file, "run", top["run"]))
    rec = _read_record(_Table(file, "record", top["record"]), run["n_steps"])
    analysis = _read_analysis(_Table(file, "analysis", top["analysis"]), run)
    ctx = _Plants(file, run["start_time"])
    if top["system"] is not None:
        ctx.read_system(_Table(file, "system", top["system"]))
    _read_fmus(ctx, _Table(file, "fmus", top["fmus"]))
    connections = ctx.ssp_connections() + _read_connections(ctx, top["connections"])
    agents, agent_sources = _read_agents(ctx, top["agents"], top["noise"])
    ctx.check_system_inputs()
    names = {a.name for a in agents}
    for t, src in agent_sources:
        chan = src.instance[len("agents."):]
        if chan not in names:
            raise t.err("from", f"no agent (or agent action) '{chan}' (agents: {', '.join(a.name for a in agents)})")
    for a in agents:            # a dither the step cannot represent aliases to another frequency
        if a.kappa >= 0.5 / run["step"]:
            key = f"agents.{a.group}.actions[{a.component}].kappa" if a.group else f"agents.{a.name}.kappa"
            raise ScenarioError(file, key, f"is {a.kappa:g} Hz, at or above the Nyquist rate 1 / (2 h) = "
                                           f"{0.5 / run['step']:g} Hz of the step h = {run['step']:g} s")
    for a in agents:            # a measurement delay is a whole number of steps, held in a ring of that length
        d = a.delay / run["step"]
        key = f"agents.{a.group or a.name}.delay"
        if abs(d - round(d)) > 1e-9 * max(1.0, d):
            raise ScenarioError(file, key, f"is {a.delay:g} s, not a whole number of communication steps "
                                           f"(h = {run['step']:g} s): e.g. {round(d) * run['step']:g} s")
        if round(d) > MAX_DELAY_STEPS:
            raise ScenarioError(file, key, f"is {round(d)} steps; a measurement delay is at most {MAX_DELAY_STEPS} "
                                           "steps (its ring holds that many measurements per member)")
    nash = _read_nash(_Table(file, "nash", top["nash"]), agents) if top["nash"] is not None else None
    scale, directions = _analysis_agents(file, analysis["scale"], analysis["nash_directions"], agents)
    order, connections = stepping_order(ctx.instances, connections, run["scheme"], ctx.feedthrough, file)
    recorded = _recorded(_Table(file, "record", {}), rec["variables"], ctx.instances, ctx.variables, ctx)
    return Scenario(file=file, text=text, title=title, start_time=run["start_time"], step=run["step"],
                    stop_time=run["stop_time"], n_steps=run["n_steps"], seed=run["seed"], scheme=run["scheme"],
                    integrator=run["integrator"], max_discard_retries=run["max_discard_retries"],
                    record=Record(Path(rec["path"]) if rec["path"] else None, rec["every"], recorded),
                    analysis_window=analysis["window"], tolerance=analysis["tolerance"], spread=analysis["spread"],
                    fmus=tuple(dataclasses.replace(f, typed=tuple(ctx.typed.get(f.name, ()))) for f in ctx.instances),
                    connections=tuple(connections), agents=tuple(agents), nash=nash,
                    order=order, solver_settle_time=settle, scale=scale, nash_directions=directions,
                    call_timeout=run["call_timeout"])


def _read_run(t: _Table) -> dict:
    """[run]: the time grid (a whole number of steps, not more than MAX_STEPS)."""
    run = t.read(D.RUN)
    start_time, step, stop_time = run["start_time"], run["step"], run["stop_time"]
    if stop_time <= start_time:
        raise t.err("stop_time", f"must be after start_time ({start_time})")
    ratio = (stop_time - start_time) / step
    if not math.isfinite(ratio) or ratio > MAX_STEPS:
        raise t.err("stop_time", f"{ratio:.3g} steps of {step:g} s is more than a run may take "
                                 f"(at most {MAX_STEPS:.0e}); shorten the run or lengthen the step")
    n_steps = int(round(ratio))
    if n_steps < 1 or abs(n_steps * step - (stop_time - start_time)) > 1e-9 * max(1.0, stop_time):
        raise t.err("stop_time", f"must be start_time plus a whole number of steps of {step}")
    run["n_steps"] = n_steps
    return run


def _read_record(t: _Table, n_steps: int) -> dict:
    """[record]: the decimation (an explicit every wins over max_rows) and the variable patterns."""
    rec = t.read(D.RECORD)
    if rec["every"] is None:
        rec["every"] = max(1, math.ceil(n_steps / (rec["max_rows"] - 1)))
    patterns = rec["variables"]
    if isinstance(patterns, str):
        patterns = [patterns]
    if not isinstance(patterns, list) or not all(isinstance(v, str) for v in patterns):
        raise t.err("variables", "must be a list of 'instance.variable' names (globs allowed, e.g. 'market.*')")
    rec["variables"] = patterns
    return rec


def _read_analysis(t: _Table, run: dict) -> dict:
    """[analysis]: the window (at most the run, at least two steps) and the verdict's bounds."""
    an = t.read(D.ANALYSIS)
    length = run["stop_time"] - run["start_time"]
    window = min(250.0, length) if an["window"] is None else an["window"]
    an["window"] = window = min(window, length)   # a shorter run (--stop-time) analyses all of it
    if window < run["step"] * 2 - 1e-12:
        raise t.err("window", f"must cover at least two steps ({2 * run['step']:g} s), got {window:g}")
    return an


def _read_fmus(ctx: "_Plants", t: _Table) -> None:
    """[fmus.NAME]: each instance's FMU (a library plant built on demand, or a file), kind and values."""
    if not t.data and ctx.system is None:
        raise t.err(None, "needs at least one FMU instance (or a [system] from an SSP)")
    for name in list(t.data):
        _check_name(t, name, "an FMU instance", "'instance.variable'")
        ft = t.table(name)
        f = ft.read(D.FMU, finish=False)
        path, source = _resolve_fmu(ft, ctx.file)
        params_t, inputs_t = ft.table("parameters", {}), ft.table("inputs", {})
        params = [(pname, params_t.raw(pname), pname) for pname in list(params_t.data)]
        inputs = [(iname, inputs_t.raw(iname), f"inputs.{iname}") for iname in list(inputs_t.data)]
        params_t.done()
        inputs_t.done()

        def err(key, msg, t=ft, pt=params_t, it=inputs_t):
            if key in pt.data:
                return pt.err(key, msg)
            if key.startswith("inputs."):
                return it.err(key[len("inputs."):], msg)
            if key == "kind":
                return t.err("kind", msg)
            return ScenarioError(ctx.file, key, msg)

        ctx.add(name, path, source, ft.field("fmu"), params, err, kind=f["kind"], kind_field="kind",
                substeps=f["substeps"], logging=f["logging"], inputs=inputs, integrator=f["integrator"],
                tolerance=f["tolerance"])
        if f["table"] is not None:
            _read_input_table(ctx, ft.table("table"), name)
        me = ctx.instances[-1].kind == "me"
        for key, default in (("substeps", 4), ("integrator", "rk4"), ("tolerance", 1e-6)):
            if f[key] != default and not me:
                raise ft.err(key, "applies to model exchange only (kind = \"me\")")
        if f["integrator"] == "cvode" and f["substeps"] != 4:
            raise ft.err("substeps", "applies to RK4 only; CVODE chooses its own steps (set tolerance)")
        if f["integrator"] == "rk4" and f["tolerance"] != 1e-6:
            raise ft.err("tolerance", "applies to CVODE only (integrator = \"cvode\"); RK4 takes substeps")
        if f["tolerance"] >= 1.0:
            raise ft.err("tolerance", f"is {f['tolerance']:g}: a relative tolerance is below 1 (1e-6 is usual)")
        ft.done()
    t.done()


def _read_input_table(ctx: "_Plants", t: _Table, name: str) -> None:
    """[fmus.NAME.table]: a CSV or Parquet file of a time column and one column per input of the
    instance (each an input driven by nothing else); their values at the start time are set
    before the FMU is initialised, like constant inputs."""
    import numpy as np

    d = t.read(D.TABLE_INPUT)
    path = Path(d["file"]) if Path(d["file"]).is_absolute() else ctx.file.parent / d["file"]
    cols = _table_columns(t, path)
    if "time" not in cols:
        raise t.err("file", f"{path} has no 'time' column (its columns: {', '.join(cols) or 'none'})")
    times = np.asarray(cols.pop("time"), dtype=float)
    if not len(times) or not np.isfinite(times).all() or (np.diff(times) < 0).any():
        raise t.err("file", f"{path}: the times must be finite and non-decreasing, with at least one row")
    if not cols:
        raise t.err("file", f"{path} has no column besides 'time': name each after an input of '{name}'")
    inputs = [v.name for v in ctx.variables[name].values() if v.causality == "input"]
    refs, values = [], []
    for col, vals in cols.items():
        if col not in inputs:
            close = difflib.get_close_matches(col, inputs, n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise t.err("file", f"{path}: column '{col}' is not an input of '{name}' ({hint}its inputs: "
                                f"{', '.join(inputs) or 'none'})")
        r = ctx.ref(t, "file", f"{name}.{col}", "input")
        ctx.claim(t, "file", r, f"the table {path.name}")
        v = np.asarray(vals, dtype=float)
        if not np.isfinite(v).all():
            raise t.err("file", f"{path}: column '{col}' holds a value that is not a finite number")
        refs.append(r)
        values.append(v)
    table = InputTable(path, tuple(refs), times, np.stack(values, axis=1), d["interpolation"])
    inst = ctx.instances[-1]
    start = table.at(np.array([ctx.start_time]))[0]
    held = tuple((r.name, r.vr, r.type, float(v)) for r, v in zip(refs, start))
    ctx.instances[-1] = dataclasses.replace(inst, inputs=inst.inputs + held, table=table)


def _table_columns(t: _Table, path: Path) -> dict:
    """The columns of a CSV (a header row of names) or Parquet file, by name."""
    if not path.is_file():
        raise t.err("file", f"no such file: {path}")
    try:
        if path.suffix.lower() == ".parquet":
            import pyarrow.parquet as pq

            tab = pq.read_table(path)
            return {n: tab.column(n).to_numpy() for n in tab.column_names}
        import csv

        with open(path, newline="") as fh:
            rows = list(csv.reader(row for row in fh if row.strip() and not row.startswith("#")))
        head, body = [h.strip() for h in rows[0]], rows[1:]
        if any(len(r) != len(head) for r in body):
            raise ValueError("its rows do not all have one value per column")
        return {h: [float(r[i]) for r in body] for i, h in enumerate(head)}
    except (ValueError, IndexError, OSError) as exc:
        raise t.err("file", f"cannot read {path} as a table ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - pyarrow raises its own kinds
        raise t.err("file", f"cannot read {path} as a table ({exc})") from None


def _read_connections(ctx: "_Plants", conn_list: Any) -> list:
    """[[connections]]: FMU output (or an agent's action) to FMU input; each input driven once."""
    file = ctx.file
    if not isinstance(conn_list, list):
        raise ScenarioError(file, "connections", "must be an array of tables ([[connections]])")
    out = []
    for i, c in enumerate(conn_list):
        t = _Table(file, f"connections[{i}]", c)
        frm = t.raw("from")
        if isinstance(frm, str) and frm.startswith("agents."):
            chan, _, sig = frm[len("agents."):].rpartition(".")
            if sig not in AGENT_SIGNALS or not chan:
                raise t.err("from", f"an agent's signal is 'agents.NAME.u' (its nominal action) or "
                                    f"'agents.NAME.applied' (with the dither), got {frm!r}")
            src = VarRef(f"agents.{chan}", sig, -1, "Real", "agent")
            ctx.agent_sources.append((t, src))
        else:
            src = ctx.ref(t, "from", frm, "output", typed_ok=True)
        dst = ctx.ref(t, "to", t.raw("to"), "input", typed_ok=True)
        _same_kind(t, "to", src, dst)
        ctx.claim(t, "to", dst, f"connections[{i}]")
        t.read(D.CONNECTION)
        out.append(Connection(src, dst))
    return out


def _kind_of(vtype: str) -> str:
    return "Real" if vtype in REAL_TYPES else "Boolean" if vtype == "Boolean" else "Integer"


def _same_kind(t: "_Table", key: str, src: VarRef, dst: VarRef) -> None:
    """A connection joins a Real to a Real, an Integer (FMI 3: any integer type, enumerations) to
    an Integer, a Boolean to a Boolean: values are not converted between kinds silently."""
    if _kind_of(src.type) != _kind_of(dst.type):
        raise t.err(key, f"connects {src} ({src.type}) to {dst} ({dst.type}): a connection joins variables of one "
                         "kind (Real, Integer or Boolean)")


def _read_agents(ctx: "_Plants", agents_raw: Any, noise_raw: Any) -> tuple[list, list]:
    """[agents.NAME] (and [noise]): every agent's controller, a vector agent's actions each an Agent."""
    file = ctx.file
    noise_t = _Table(file, "noise", noise_raw)
    noise = noise_t.read(D.NOISE)
    agents_t = _Table(file, "agents", agents_raw)
    if not agents_t.data:
        raise agents_t.err(None, "needs at least one agent")
    noise_agents = noise["agents"]
    if noise_agents is not None and (not isinstance(noise_agents, list)
                                     or any(a not in agents_t.data for a in noise_agents)):
        raise noise_t.err("agents", f"must be a list of agent names (agents: {', '.join(agents_t.data)})")
    agents: list[Agent] = []
    for name in list(agents_t.data):
        _check_name(agents_t, name, "an agent", "'agents.NAME.u'")
        t = agents_t.table(name)
        agents += _agent(ctx, t, name, noise["sigma"], noise_agents)
    agents_t.done()
    kappas = [a.kappa for a in agents if a.kind != "gradient"]
    if len(set(kappas)) != len(kappas):
        raise agents_t.err(None, "the ESC agents need distinct kappa (dither frequencies)")
    return agents, ctx.agent_sources


GRADIENT_ONLY = ("gradient", "pseudogradient")   # algorithms that only take a measured gradient


def _agent(ctx: "_Plants", t: _Table, name: str, noise_sigma: float, noise_agents) -> list:
    """One [agents.NAME] table: its controller, and its action (or actions)."""
    g = t.read(D.AGENT, finish=False)
    algorithm = g["algorithm"]
    kind = g["kind"] or ("gradient" if algorithm in GRADIENT_ONLY else "cost")
    if algorithm in GRADIENT_ONLY and kind != "gradient":
        raise t.err("kind", f"algorithm '{algorithm}' cannot use a measurement of kind '{kind}' (it takes a "
                            "gradient; the other algorithms take a cost, a payoff, or with kind = \"gradient\" "
                            "a gradient: their full-information counterparts)")
    (measures,) = ctx.refs(t, "measures", g["measures"], "output")
    esc = kind != "gradient"      # a cost or payoff, demodulated against a dither
    in_noise = (noise_agents is None and esc) or (noise_agents and name in noise_agents)
    sigma = g["noise_sigma"] if g["noise_sigma"] is not None else (noise_sigma if in_noise else 0.0)
    if g["washout"] and not esc:
        raise t.err("washout", "a gradient is measured here (kind = \"gradient\"); a washout filter is for costs")
    if algorithm == "newton" and not esc:
        raise t.err("kind", "newton estimates the Hessian from the dither (N(t) y): it needs a cost or a payoff, "
                            "not a measured gradient")
    for key in ("reg", "reg_time"):
        if t.has(key) and algorithm != "tikhonov":
            raise t.err(key, f"only the tikhonov algorithm is regularised (this agent's is {algorithm})")
    if g["cost"] is not None and g["payoff"] is not None:
        raise t.err("payoff", "an agent has a cost or a payoff, not both (cost is minimised, payoff maximised)")
    if g["cost"] is not None or g["payoff"] is not None:
        key = "cost" if g["cost"] is not None else "payoff"
        (cost,) = ctx.refs(t, key, g[key], "output")
        cost_sign = 1.0 if key == "cost" else -1.0
    else:
        cost, cost_sign = (measures, -1.0 if kind == "payoff" else 1.0) if esc else (None, 1.0)
    common = dict(algorithm=algorithm, kind=kind, measures=measures, gamma=g["gamma"], epsilon=g["epsilon"],
                  gain=g["gain"], noise_sigma=sigma, washout=g["washout"], reg=g["reg"], reg_time=g["reg_time"],
                  delay=g["delay"], cost=cost, cost_sign=cost_sign)
    out = []
    if g["actions"] is not None:   # a vector agent: several actions, each with its own dither, one J
        for key in ("drives", "kappa", "phase", "demod_phase", "u0", "z0", "xi0", "u_min", "u_max"):
            if t.has(key):
                raise t.err(key, "goes into each entry of actions = [...] for an agent with several actions")
        acts = g["actions"]
        if not isinstance(acts, list) or not acts or not all(isinstance(x, dict) for x in acts):
            raise t.err("actions", "must be a list of tables, one per action: [{ drives = ..., kappa = ... }]")
        a_default = g["a"] if g["a"] is not None else math.nan
        for j, act in enumerate(acts):
            at = _Table(ctx.file, t.field(f"actions[{j}]"), act)
            out.append(_action(at, f"{name}.{j + 1}", name, j, common, a_default, ctx, esc))
    else:
        out.append(_action(t, name, "", 0, common, math.nan, ctx, esc))
    t.done()
    return out


def _check_name(t: _Table, name: str, what: str, how: str) -> None:
    """A name that references can reach: not empty, no '.' (it separates the parts of a reference),
    no glob characters (record.variables matches names with globs)."""
    bad = next((c for c in ".*?[]" if c in name), None)
    if not name.strip() or bad is not None:
        raise t.err(name, f"{what}'s name cannot be empty or contain '{bad or ' '}': it could not be referenced "
                          f"as {how}")


def _read_nash(t: _Table, agents: list) -> tuple:
    """[nash]: per agent its NE value (a list for a vector agent), NaN where not given."""
    values = []
    for a in agents:
        if a.group:          # a vector agent: name = [v1, v2, ...]
            if t.has(a.group):
                vec = t.raw(a.group)
                if (not isinstance(vec, list) or len(vec) != sum(b.group == a.group for b in agents)
                        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vec)):
                    raise t.err(a.group, "must be a list of numbers, one per action of the agent")
                values.append(float(vec[a.component]))
            else:
                values.append(math.nan)
        else:
            values.append(t.number(a.name) if t.has(a.name) else math.nan)
    t.done()
    if all(math.isnan(v) for v in values):
        raise t.err(None, "names no agent")
    return tuple(values)


class _Plants:
    """The FMU instances of a scenario as they are read (from [system] and [fmus]): their model
    descriptions' variables, and which inputs are driven by what; resolves 'instance.variable'
    references for the tables that name them."""

    def __init__(self, file: Path, start_time: float = 0.0):
        self.file, self.start_time = file, start_time
        self.instances: list[FmuInstance] = []
        self.variables: dict[str, dict[str, Any]] = {}
        self.feedthrough: dict[str, dict[str, bool]] = {}
        self.system = None
        self.aliases_in: dict[str, list[tuple[str, str]]] = {}   # system input connector -> component inputs
        self.aliases_out: dict[str, tuple[str, str]] = {}        # system output connector -> component output
        self.ssp_links: list[tuple[str, str, str, str]] = []
        self.driven: dict[str, str] = {}
        self.agent_sources: list = []
        self.typed: dict[str, list[tuple[int, str]]] = {}   # per instance: its exchanged Integer/Boolean variables

    def read_system(self, t: _Table) -> None:
        self.system, self.ssp_links = _system(t, self.file, self.add, self.aliases_in, self.aliases_out)

    def add(self, name: str, path: Path, source: str, fmu_field: str, params: list, err, *,
            kind: str | None = None, kind_field: str = "kind", substeps: int = 4, logging: bool = False,
            inputs: list | None = None, integrator: str = "rk4", tolerance: float = 1e-6) -> None:
        """Check an FMU and its parameter values; ``params`` is [(name, value, error field)]."""
        if name in self.variables:
            raise err(fmu_field, f"a second FMU instance named '{name}'")
        md = _model_description(path, self.file, fmu_field)
        if md.fmiVersion not in ("2.0",) and not md.fmiVersion.startswith("3."):
            raise err(fmu_field, f"{path} is FMI {md.fmiVersion}; nesc-cosim runs FMI 2.0 and 3.0 FMUs")
        offered = [k for k, iface in (("cs", md.coSimulation), ("me", md.modelExchange)) if iface is not None]
        if not offered:
            raise err(fmu_field, f"{path} offers neither co-simulation nor model exchange")
        if kind is None:
            kind = offered[0]          # co-simulation when the FMU offers both
        elif kind not in offered:
            names = {"cs": "co-simulation", "me": "model exchange"}
            raise err(kind_field, f"{path} does not offer {names[kind]} (it offers: "
                                  f"{', '.join(names[k] for k in offered)})")
        why = _once(("binary", path, kind), lambda: _binary_check(md, path, kind))
        if why:
            raise err(fmu_field, why)
        from . import fmu_build

        shown = f"plant '{source}'" if path.parent == fmu_build.cache_dir() else f"FMU {path}"
        vars_by_name = {v.name: v for v in md.modelVariables}
        self.variables[name] = vars_by_name
        self.feedthrough[name] = _outputs_feed_through(md)
        checked = _values(params, "parameter", vars_by_name, shown, err)
        held = _values(inputs or [], "input", vars_by_name, shown, err)
        iface = md.coSimulation if kind == "cs" else md.modelExchange
        self.instances.append(FmuInstance(name, path, source, iface.modelIdentifier, md.guid, tuple(checked),
                                          fmi=3 if md.fmiVersion.startswith("3") else 2, kind=kind,
                                          substeps=substeps, logging=logging, inputs=tuple(held),
                                          integrator=integrator, tolerance=tolerance))
        for iname, *_ in held:   # inputs held at a constant value
            self.driven[f"{name}.{iname}"] = f"the constant inputs of [fmus.{name}]"

    def typed_ref(self, t: _Table, key: str, inst: str, var: str, v) -> VarRef | None:
        """An Integer/Boolean variable under its synthetic reference, or None for a type that
        cannot be exchanged."""
        from .plant import TYPED_BASE, TYPED_KINDS

        fmi = next(f.fmi for f in self.instances if f.name == inst)
        if v.type not in TYPED_KINDS[fmi]:
            return None
        high = [w.name for w in self.variables[inst].values() if w.type in REAL_TYPES and w.valueReference >= TYPED_BASE]
        if high:
            raise t.err(key, f"FMU instance '{inst}' has a Real variable ('{high[0]}') with a value reference at or above "
                             f"{TYPED_BASE:#x}, where this tool keeps its Integer/Boolean ones: they cannot be exchanged")
        lst = self.typed.setdefault(inst, [])
        item = (int(v.valueReference), str(v.type))
        if item not in lst:
            lst.append(item)
        return VarRef(inst, var, TYPED_BASE + lst.index(item), v.type, v.causality, _unit(v))

    def ref(self, t: _Table, key: str, text_ref: Any, want: str, typed_ok: bool = False) -> VarRef:
        """'instance.variable' as a scalar Real input or output of an instance (with ``typed_ok``,
        connections: Integer and Boolean too)."""
        if not isinstance(text_ref, str) or "." not in text_ref:
            raise t.err(key, f"must name an FMU variable as 'instance.variable', got {text_ref!r}")
        inst, var = text_ref.split(".", 1)
        if self.system is not None and inst == self.system.name:
            raise t.err(key, f"'{text_ref}' is a system connector; it cannot be used here")
        if inst not in self.variables:
            raise t.err(key, f"no FMU instance '{inst}' (instances: {', '.join(self.variables)})")
        v = self.variables[inst].get(var)
        if v is None:
            raise t.err(key, f"FMU instance '{inst}' has no variable '{var}'{_did_you_mean(var, self.variables[inst])}")
        if v.causality != want:
            raise t.err(key, f"'{text_ref}' is {'an' if v.causality[0] in 'aeiou' else 'a'} {v.causality}; "
                             f"it must be an {want}")
        if getattr(v, "dimensions", None):
            raise t.err(key, f"'{text_ref}' is an array; only scalar variables can be {want}s here")
        if v.type not in REAL_TYPES:
            typed = self.typed_ref(t, key, inst, var, v) if typed_ok else None
            if typed is None:
                what = ("Real, Integer and Boolean variables (FMI 3: also Int8..UInt64) can be connected" if typed_ok
                        else f"only Real (Float64) variables can be {want}s here")
                raise t.err(key, f"'{text_ref}' is of type {v.type}; {what}")
            return typed
        return VarRef(inst, var, v.valueReference, v.type, v.causality, _unit(v))

    def refs(self, t: _Table, key: str, text_ref: Any, want: str) -> list[VarRef]:
        """Like ref(), and a system connector of an SSP stands for what the SSD connects it to."""
        system = self.system
        if system is not None and isinstance(text_ref, str) and text_ref.startswith(system.name + "."):
            conn = text_ref[len(system.name) + 1:]
            if want == "input" and conn in self.aliases_in:
                return [self.ref(t, key, f"{i}.{v}", want) for i, v in self.aliases_in[conn]]
            if want == "output" and conn in self.aliases_out:
                i, v = self.aliases_out[conn]
                return [self.ref(t, key, f"{i}.{v}", want)]
            kinds = {"input": "an input", "output": "an output"}
            raise t.err(key, f"system '{system.name}' has no {want} connector '{conn}' connected to a component"
                             f" (it must be {kinds[want]} connector of {system.source.name})")
        return [self.ref(t, key, text_ref, want)]

    def claim(self, t: _Table, key: str, r: VarRef, by: str) -> None:
        """An input is driven by one thing only."""
        if str(r) in self.driven:
            raise t.err(key, f"input '{r}' is already driven by {self.driven[str(r)]}")
        self.driven[str(r)] = by

    def ssp_connections(self) -> list:
        out = []
        for se, sconn, ee, econn in self.ssp_links:
            t_sys = _Table(self.file, "system", {})
            src = self.ref(t_sys, "ssp", f"{se}.{sconn}", "output", typed_ok=True)
            dst = self.ref(t_sys, "ssp", f"{ee}.{econn}", "input", typed_ok=True)
            _same_kind(t_sys, "ssp", src, dst)
            self.claim(t_sys, "ssp", dst, f"the SSD connection {se}.{sconn} -> {ee}.{econn}")
            out.append(Connection(src, dst))
        return out

    def check_system_inputs(self) -> None:
        """Every input connector of the SSD must be fed by something."""
        if self.system is None:
            return
        for comp in self.system.components.values():
            for conn, kind in comp.connectors.items():
                if kind == "input" and f"{comp.name}.{conn}" not in self.driven:
                    raise ScenarioError(self.file, "system.ssp", f"{self.system.source}: input connector "
                                                                 f"'{comp.name}.{conn}' is connected to nothing "
                                                                 "and no agent drives it")


def _did_you_mean(name: str, names) -> str:
    """' (did you mean: A, B?)' for the names nearest a misspelt one ('' where none is near)."""
    close = difflib.get_close_matches(name, list(names), n=3)
    return f" (did you mean: {', '.join(close)}?)" if close else ""


def _values(items: list, what: str, vars_by_name: dict, shown: str, err) -> list:
    """Parameter or held-input values checked against the FMU's variables: (name, vr, type, value)."""
    checked = []
    for pname, value, field in items:
        v = vars_by_name.get(pname)
        if v is None:
            raise err(field, f"{shown} has no variable '{pname}'{_did_you_mean(pname, vars_by_name)}")
        if what == "parameter" and (v.causality != "parameter" or v.variability not in ("fixed", "tunable")):
            raise err(field, f"'{pname}' of {shown} is a {v.variability} {v.causality}, "
                             "not a parameter that can be set")
        if what == "input" and v.causality != "input":
            raise err(field, f"'{pname}' of {shown} is {'an' if v.causality[0] in 'aeiou' else 'a'} "
                             f"{v.causality}, not an input")
        if getattr(v, "dimensions", None):
            raise err(field, f"'{pname}' of {shown} is an array; only scalar variables can be set here")
        ok = _TYPES.get(v.type, ())
        if isinstance(value, bool) and v.type != "Boolean" or not isinstance(value, ok):
            raise err(field, f"'{pname}' of {shown} is of type {v.type}, got {value!r}")
        if v.type in ("Real", "Float64", "Float32"):
            value = float(value)
        checked.append((pname, v.valueReference, v.type, value))
    return checked


def _unit(v) -> str:
    """A variable's unit as its model description declares it (directly or by its type)."""
    unit = getattr(v, "unit", None) or getattr(getattr(v, "declaredType", None), "unit", None)
    return str(unit) if unit else ""


def _agent_vector(file: Path, field: str, raw: Any, agents) -> tuple[float, ...]:
    """A table {agent: number} (a vector agent: a list, one per action) as one value per action
    (NaN where the table does not name it)."""
    t = _Table(file, field, raw)
    out = []
    for a in agents:
        key = a.group or a.name
        if not t.has(key):
            out.append(math.nan)
            continue
        v = t.raw(key)
        if a.group:
            if not isinstance(v, list) or len(v) != sum(b.group == a.group for b in agents):
                raise t.err(key, "must be a list of numbers, one per action of the agent")
            v = v[a.component]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise t.err(key, f"must be a finite number, got {v!r}")
        out.append(float(v))
    t.done()
    return tuple(out)


def _analysis_agents(file: Path, scale_raw: Any, directions_raw: Any, agents) -> tuple:
    """``analysis.scale`` (a number, or a table per agent) and ``analysis.nash_directions`` (a list
    of tables per agent: the directions of the set of NEs, e.g. a line u* + c d)."""
    scale = None
    if scale_raw is not None:
        if isinstance(scale_raw, (int, float)) and not isinstance(scale_raw, bool):
            if not (math.isfinite(scale_raw) and scale_raw > 0):
                raise ScenarioError(file, "analysis.scale", f"must be positive, got {scale_raw!r}")
            scale = tuple(float(scale_raw) for _ in agents)
        else:
            scale = _agent_vector(file, "analysis.scale", scale_raw, agents)
            if any(not (v > 0) for v in scale if v == v):
                raise ScenarioError(file, "analysis.scale", "must be positive for every agent it names")
    if not isinstance(directions_raw, list):
        raise ScenarioError(file, "analysis.nash_directions", "must be a list of tables {agent = component}")
    dirs = []
    for i, d in enumerate(directions_raw):
        v = tuple(0.0 if x != x else x for x in _agent_vector(file, f"analysis.nash_directions[{i}]", d, agents))
        if not any(v):
            raise ScenarioError(file, f"analysis.nash_directions[{i}]", "must name at least one agent with a non-zero component")
        dirs.append(v)
    if dirs and len(dirs) >= len(agents):
        raise ScenarioError(file, "analysis.nash_directions", f"gives {len(dirs)} directions for {len(agents)} actions")
    if dirs:
        import numpy as np

        if np.linalg.matrix_rank(np.array(dirs)) < len(dirs):
            raise ScenarioError(file, "analysis.nash_directions", "the directions are not independent")
    return scale, tuple(dirs)


def _recorded(t: "_Table", patterns: list[str], instances, variables: dict, ctx: "_Plants | None" = None) -> tuple:
    """``[record] variables``: each pattern 'instance.variable' (fnmatch globs in either part)
    resolved to the scalar Real (Float64), Integer and Boolean variables it names: in the
    patterns' order, each pattern's matches in the FMU's own order, every variable once."""
    import fnmatch

    out, seen = [], set()
    for pat in patterns:
        if "." not in pat:
            raise t.err("variables", f"'{pat}' must name 'instance.variable' (globs allowed, e.g. 'market.*')")
        ipat, vpat = pat.split(".", 1)
        insts = [f.name for f in instances if fnmatch.fnmatchcase(f.name, ipat)]
        if not insts:
            raise t.err("variables", f"'{pat}': no FMU instance matches '{ipat}' (instances: "
                                     f"{', '.join(f.name for f in instances)})")
        hits = 0
        for inst in insts:
            for name, v in variables[inst].items():
                if not fnmatch.fnmatchcase(name, vpat):
                    continue
                typed = None
                if v.type not in REAL_TYPES and not getattr(v, "dimensions", None) and ctx is not None:
                    typed = ctx.typed_ref(t, "variables", inst, name, v) if (inst, name) not in seen else True
                if (v.type not in REAL_TYPES and typed is None) or getattr(v, "dimensions", None):
                    if not any(c in vpat for c in "*?["):
                        raise t.err("variables", f"'{inst}.{name}' is {'an array' if getattr(v, 'dimensions', None) else f'of type {v.type}'}; "
                                                 "only scalar Real, Integer and Boolean variables can be recorded")
                    continue
                hits += 1
                if (inst, name) not in seen:
                    seen.add((inst, name))
                    out.append(typed if isinstance(typed, VarRef) else
                               VarRef(inst, name, v.valueReference, v.type, v.causality, _unit(v)))
        if not hits:
            close = difflib.get_close_matches(vpat, [n for i in insts for n in variables[i]], n=3)
            hint = f" (did you mean: {', '.join(close)}?)" if close else ""
            raise t.err("variables", f"'{pat}' matches no Real, Integer or Boolean variable of {', '.join(insts)}{hint}")
    return tuple(out)


def _action(t: "_Table", name: str, group: str, component: int, common: dict, a_default: float, ctx: "_Plants",
            esc: bool) -> Agent:
    """One action of an agent (all of a scalar agent): what it drives, its dither and its start."""
    if group:                  # an entry of actions = [...]: its own table, read against its declaration
        t.read(D.ACTION, finish=False)
    d = t.raw("drives")
    d_list = [d] if isinstance(d, str) else d
    if not isinstance(d_list, list) or not d_list:
        raise t.err("drives", "must be an FMU input 'instance.variable' or a list of them (all get this action)")
    drives = []
    for item in d_list:
        for r in ctx.refs(t, "drives", item, "input"):
            ctx.claim(t, "drives", r, f"agent '{group or name}'")
            drives.append(r)
    if esc:
        a = t.number("a", positive=True) if (t.has("a") or math.isnan(a_default)) else a_default
    else:
        a = t.number("a", 0.0, nonneg=True)
        if a != 0.0:
            raise t.err("a", "the gradient algorithm applies no dither; leave a out")
    kappa = t.number("kappa", positive=True) if esc else t.number("kappa", 0.0, nonneg=True)
    if not esc and kappa != 0.0:
        raise t.err("kappa", "the gradient algorithm has no oscillator; leave kappa out")
    u_min = t.number("u_min", -math.inf) if t.has("u_min") else -math.inf
    u_max = t.number("u_max", math.inf) if t.has("u_max") else math.inf
    if u_min >= u_max:
        raise t.err("u_max", f"must be above u_min ({u_min:g}), got {u_max:g}")
    phase = t.number("phase", 0.0)
    if not esc and phase != 0.0:
        raise t.err("phase", "a gradient is measured here: there is no dither to shift; leave phase out")
    demod_phase = t.number("demod_phase", 0.0)
    if not esc and demod_phase != 0.0:
        raise t.err("demod_phase", "a gradient is measured here: nothing is demodulated; leave demod_phase out")
    u0 = t.number("u0", 0.0)
    if not u_min <= u0 <= u_max:
        raise t.err("u0", f"must lie within [u_min, u_max] = [{u_min:g}, {u_max:g}], got {u0:g}")
    if common["algorithm"] == "newton":   # z is the inverse-Hessian estimate Gamma: it must start positive
        z0 = t.number("z0", 1.0, positive=True)
    else:
        z0 = t.number("z0", u0)
    xi0 = t.number("xi0", 0.0)
    for key, v in (("a", a), ("u0", u0), ("z0", z0), ("xi0", xi0), ("u_min", u_min), ("u_max", u_max)):
        if math.isfinite(v) and abs(v) > MAX_VALUE:
            raise t.err(key, f"is {v:g}, beyond {MAX_VALUE:g}: the products the run forms from it (a cost, the "
                             "demodulation) overflow; rescale the plant's units")
    if group:
        t.done()
    return Agent(name=name, drives=tuple(drives), a=a, kappa=kappa, u0=u0, z0=z0, xi0=xi0, u_min=u_min, u_max=u_max,
                 group=group, component=component, phase=phase, demod_phase=demod_phase, **common)


def stepping_order(instances: list[FmuInstance], connections: list[Connection], scheme: str,
                   feedthrough: dict[str, dict[str, bool]], file: Path) -> tuple[tuple[int, ...], list[Connection]]:
    """The order in which the instances are stepped, and which connections read the value
    their source had at the start of the step.

    - ``ordered`` (default): a connection whose source output feeds through (depends directly
      on its FMU's inputs, per ModelStructure; assumed when not declared) makes its source step
      first, so that the receiver gets the value of this step; a connection from an output
      without feedthrough (a state, say) reads the value from the start of the step.
    - ``gauss-seidel``: the listed order, every connection reading the newest value.
    - ``jacobi``: the listed order, every connection reading the value from the start of the
      step (one step of delay on every connection: no loop is algebraic then).

    A cycle of feedthrough connections is an algebraic loop: nesc-cosim does not iterate it, so
    it is refused, with its members named, under ``ordered`` and ``gauss-seidel`` alike (under
    gauss-seidel it would otherwise run with a hidden one-step delay on one of its links)."""
    n = len(instances)
    if scheme == "jacobi":
        return tuple(range(n)), [dataclasses.replace(c, delayed=c.src.causality != "agent") for c in connections]
    out, edges, live = _feedthrough_graph(instances, connections, feedthrough, file)
    order = _topological(n, edges)
    if len(order) < n:
        cycle = _find_cycle({i for i in range(n) if i not in order}, edges)
        links = []
        for a, b in zip(cycle, cycle[1:] + cycle[:1]):
            links.append(str(live[(a, b)][0].src) + " -> " + str(live[(a, b)][0].dst))
        members = ", ".join(instances[i].name for i in cycle)
        raise ScenarioError(file, "connections", f"algebraic loop between {members}: {'; '.join(links)} "
                                                 "(each of these outputs feeds through to its FMU's inputs)"
                                                 + _LOOP_HINT)
    if scheme == "gauss-seidel":
        return tuple(range(n)), [dataclasses.replace(c, delayed=False) for c in connections]
    return tuple(order), out


def _feedthrough_graph(instances, connections, feedthrough, file: Path):
    """The connections as the ordered scheme reads them (delayed where the source does not feed
    through), the graph of feedthrough links between instances, and the connections of each link."""
    index = {f.name: i for i, f in enumerate(instances)}
    out, edges = [], {i: set() for i in range(len(instances))}
    live: dict[tuple[int, int], list[Connection]] = {}
    for c in connections:
        if c.src.causality == "agent":     # an agent's action exists before any FMU steps
            out.append(dataclasses.replace(c, delayed=False))
            continue
        ft = feedthrough.get(c.src.instance, {}).get(c.src.name, True)
        out.append(dataclasses.replace(c, delayed=not ft))
        a, b = index[c.src.instance], index[c.dst.instance]
        if ft:
            if a == b:
                raise ScenarioError(file, "connections", f"algebraic loop: {c.src} -> {c.dst} feeds an output of "
                                                         f"'{c.src.instance}' straight back to its own input"
                                                         + _LOOP_HINT)
            edges[a].add(b)
            live.setdefault((a, b), []).append(c)
    return out, edges, live


def _topological(n: int, edges: dict[int, set[int]]) -> list[int]:
    """The instances in an order every feedthrough link respects (the listed order where free);
    shorter than n when there is a cycle."""
    indeg = [0] * n
    for a in edges:
        for b in edges[a]:
            indeg[b] += 1
    ready = sorted(i for i in range(n) if indeg[i] == 0)
    order: list[int] = []
    while ready:
        i = ready.pop(0)          # the smallest listed index first: the listed order where free
        order.append(i)
        for b in sorted(edges[i]):
            indeg[b] -= 1
            if indeg[b] == 0:
                ready.append(b)
                ready.sort()
    return order


_LOOP_HINT = ('; nesc-cosim does not iterate algebraic loops (under run.scheme = "ordered" and '
              '"gauss-seidel" alike): break it with run.scheme = "jacobi" (every connection delayed by one '
              "step) or remove a connection")


def _find_cycle(nodes: set[int], edges: dict[int, set[int]]) -> list[int]:
    """One cycle among ``nodes``, the instances left over by the topological sort: each has a
    predecessor among them, so walking predecessors must come round."""
    preds = {b: sorted(a for a in nodes if b in edges[a]) for b in nodes}
    start = min(nodes)
    path, seen = [start], {start: 0}
    while True:
        prev = preds[path[-1]][0]
        if prev in seen:
            cycle = path[seen[prev]:][::-1]
            first = cycle.index(min(cycle))        # start at the first listed instance
            return cycle[first:] + cycle[:first]
        seen[prev] = len(path)
        path.append(prev)
