"""Plant systems from SSP (System Structure and Parameterization) files.

A scenario's ``[system]`` table names an ``.ssp`` archive or a folder holding
a ``SystemStructure.ssd``; its components become the scenario's FMU
instances, its connections between components become connections, its
parameter bindings (``.ssv`` parameter sets, inline values) give parameter
values, and its system connectors become names the agents can use: an agent
that drives ``<system>.u1`` drives every component input the SSD connects to
``u1``; one that measures ``<system>.J1`` measures the component output the
SSD connects to ``J1``.

The SSD and the parameter sets are validated against the SSP 1.0 schemas that
fmpy ships. fmpy's own SSD reader is not used: it needs an archive and does
not check for unconnected inputs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import tempfile
import zipfile
from pathlib import Path

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")


class SspError(Exception):
    """A mistake in an SSP; the scenario loader adds the file and field."""


@dataclasses.dataclass
class Component:
    name: str
    source: str                          # as the SSD says, e.g. resources/Producer.fmu
    path: Path | None                    # the FMU file, where it exists
    connectors: dict[str, str]           # name -> kind


@dataclasses.dataclass
class System:
    source: Path                         # the .ssp or the folder
    root: Path                           # the folder holding SystemStructure.ssd (extracted)
    name: str
    connectors: dict[str, str]           # system connectors: name -> kind
    components: dict[str, Component]
    connections: list[tuple[str | None, str, str | None, str]]  # (start el, start conn, end el, end conn)
    parameters: dict[tuple[str, str], object]                   # (component, variable) -> value
    start_time: float | None
    stop_time: float | None


def _schema(name: str):
    import fmpy
    from lxml import etree

    return etree.XMLSchema(file=os.path.join(os.path.dirname(fmpy.__file__), "ssp", "schema", name))


def _parse(path: Path, schema: str):
    from lxml import etree

    try:
        tree = etree.parse(str(path))
    except etree.XMLSyntaxError as exc:
        raise SspError(f"{path.name} is not well-formed XML: {exc}") from None
    xsd = _schema(schema)
    if not xsd.validate(tree):
        e = xsd.error_log[0]
        raise SspError(f"{path.name} violates the SSP schema ({schema}), line {e.line}: {e.message}")
    return tree.getroot()


def _extract(ssp: Path) -> Path:
    """An .ssp archive, extracted once into the cache (keyed by its content)."""
    from .fmu_build import cache_dir

    digest = hashlib.sha256(ssp.read_bytes()).hexdigest()[:16]
    target = cache_dir() / f"ssp-{digest}"
    if target.is_dir():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    from . import archives

    try:
        with zipfile.ZipFile(ssp) as zf:
            why = archives.too_big(zf, ssp)
            if why:
                raise SspError(why)
            tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=".ssp-"))
            try:
                archives.extract(zf, ssp, tmp)
            except OSError as exc:
                raise SspError(f"cannot extract it into {target.parent} ({exc.strerror}); nothing was left there") \
                    from None
    except zipfile.BadZipFile:
        raise SspError("not an SSP archive (not a zip file)") from None
    try:
        os.rename(tmp, target)
    except OSError:  # another process extracted it first
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def _value(p):
    for t in TYPES:
        e = p.find(f"ssv:{t}", NS)
        if e is not None:
            v = e.get("value")
            if t == "Real":
                return float(v)
            if t in ("Integer", "Enumeration"):
                return int(v)
            if t == "Boolean":
                return v in ("true", "1")
            return v
    raise SspError(f"parameter {p.get('name')} has no value")


def read_ssv(path: Path) -> dict[str, object]:
    if not path.is_file():
        raise SspError(f"no parameter set {path.name}")
    root = _parse(path, "SystemStructureParameterValues.xsd")
    return {p.get("name"): _value(p) for p in root.findall("ssv:Parameters/ssv:Parameter", NS)}


def _bindings(element, root: Path, allow_outside: bool = False) -> dict[str, object]:
    values: dict[str, object] = {}
    for b in element.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        prefix = b.get("prefix", "")
        if b.find("ssd:ParameterMapping", NS) is not None:
            raise SspError("parameter mappings (.ssm) are not supported")
        if b.get("source"):
            src = b.get("source")
            for k, v in read_ssv(_inside(root, src, "the parameter set", allow_outside)).items():
                values[prefix + k] = v
        for ps in b.findall("ssd:ParameterValues/ssv:ParameterSet", NS):
            for p in ps.findall("ssv:Parameters/ssv:Parameter", NS):
                values[prefix + p.get("name")] = _value(p)
    return values


def _inside(root: Path, src: str, what: str, allow_outside: bool) -> Path:
    """root / src, refused when it leaves the system's folder (an absolute path, ..) unless allowed:
    an FMU is native code that will be loaded, and an SSP should not point at files anywhere."""
    path = root / src
    if not allow_outside:
        try:
            path.resolve().relative_to(root.resolve())
        except ValueError:
            raise SspError(f"{what} '{src}' lies outside the system ({root}); set system.allow_outside = true "
                           "to load it anyway") from None
    return path


def load(source: Path, allow_outside: bool = False) -> System:
    """Read and validate an SSP (archive or folder); FMUs are located, not loaded."""
    if not source.exists():
        raise SspError("no such SSP archive or folder")
    root = source if source.is_dir() else _extract(source)
    ssd = root / "SystemStructure.ssd"
    if not ssd.is_file():
        raise SspError("holds no SystemStructure.ssd")
    top = _parse(ssd, "SystemStructureDescription.xsd")
    system = top.find("ssd:System", NS)
    if system.find("ssd:Elements/ssd:System", NS) is not None:
        raise SspError("nested systems are not supported; flatten the system")
    connectors = {c.get("name"): c.get("kind") for c in system.findall("ssd:Connectors/ssd:Connector", NS)}
    components: dict[str, Component] = {}
    params: dict[tuple[str, str], object] = {}
    for c in system.findall("ssd:Elements/ssd:Component", NS):
        name, src = c.get("name"), c.get("source")
        kind = c.get("type", "application/x-fmu-sharedlibrary")
        if kind != "application/x-fmu-sharedlibrary":
            raise SspError(f"component '{name}' is of type {kind}; only FMUs are supported")
        path = _inside(root, src, f"the FMU of component '{name}'", allow_outside)
        comp = Component(name, src, path if path.is_file() else None,
                         {k.get("name"): k.get("kind") for k in c.findall("ssd:Connectors/ssd:Connector", NS)})
        components[name] = comp
        for k, v in _bindings(c, root, allow_outside).items():
            params[(name, k)] = v
    for k, v in _bindings(system, root, allow_outside).items():
        if "." not in k:
            raise SspError(f"system parameter '{k}' names no component (expected component.variable)")
        comp, var = k.split(".", 1)
        if comp not in components:
            raise SspError(f"parameter '{k}': the system has no component '{comp}'")
        params[(comp, var)] = v
    connections = []
    for c in system.findall("ssd:Connections/ssd:Connection", NS):
        if c.find("ssd:LinearTransformation", NS) is not None or c.find("ssd:BooleanMappingTransformation", NS) \
                is not None or c.find("ssd:IntegerMappingTransformation", NS) is not None:
            raise SspError("connections with transformations are not supported")
        connections.append((c.get("startElement"), c.get("startConnector"), c.get("endElement"),
                            c.get("endConnector")))
    for se, sc, ee, ec in connections:
        for el, conn in ((se, sc), (ee, ec)):
            owner = connectors if el is None else components.get(el)
            if owner is None:
                raise SspError(f"connection {se or system.get('name')}.{sc} -> {ee or system.get('name')}.{ec}: "
                               f"no component '{el}'")
            names = owner if el is None else owner.connectors
            if conn not in names:
                raise SspError(f"connection names connector '{conn}', which {el or 'the system'} does not declare")
    de = top.find("ssd:DefaultExperiment", NS)
    start = float(de.get("startTime")) if de is not None and de.get("startTime") else None
    stop = float(de.get("stopTime")) if de is not None and de.get("stopTime") else None
    return System(source=source, root=root, name=system.get("name"), connectors=connectors, components=components,
                  connections=connections, parameters=params, start_time=start, stop_time=stop)


def pack(folder: Path, out: Path, fmus: dict[str, Path] | None = None) -> Path:
    """Zip an SSD folder into an .ssp archive, adding FMU files at the given archive paths."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(folder.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(folder).as_posix())
        for arc, path in (fmus or {}).items():
            zf.write(path, arc)
    return out
