"""FMU instances as the master steps them: fmpy extracts, loads and describes
an FMU; the stepping goes through the library's raw fmi2 entry points, bound
once with plain ctypes signatures, so that a communication step costs three
foreign calls per instance and nothing else.

The FMI logger callback is created once per process and never released:
fmpy's loader and the FMUs keep pointers to it (a collected callback crashes
the process). It keeps the last messages of each instance for fault reports.
"""

from __future__ import annotations

import atexit
import collections
import ctypes
import shutil
import tempfile
from ctypes import byref, c_double, c_int, c_size_t, c_uint, c_void_p
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

from fmpy import calloc, free

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")

# --- process-wide logger: kept alive for the life of the process -------------
_LOG: dict[str, collections.deque] = collections.defaultdict(lambda: collections.deque(maxlen=8))


def _logger(env, instance, status, category, message):  # noqa: ANN001 - ctypes callback
    name = instance.decode("utf-8", "replace") if instance else "?"
    text = message.decode("utf-8", "replace") if message else ""
    _LOG[name].append((int(status), text))


_CALLBACKS = fmi2CallbackFunctions()
_CALLBACKS.logger = fmi2CallbackLoggerTYPE(_logger)
_CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
_CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
try:  # fmpy's native proxy formats the variadic message before it reaches Python
    from fmpy.logging import addLoggerProxy

    addLoggerProxy(byref(_CALLBACKS))
except Exception:  # pragma: no cover - without it messages arrive unformatted
    pass


def last_messages(instance: str) -> str:
    msgs = _LOG.get(instance)
    if not msgs:
        return ""
    return "; ".join(f"[{STATUS[s] if 0 <= s < len(STATUS) else s}] {t}" for s, t in msgs)


def clear_messages() -> None:
    _LOG.clear()


class FMUError(Exception):
    """An FMI call failed; the message names the instance, the function and the time."""

    def __init__(self, instance: str, function: str, time: float, detail: str):
        self.instance, self.function, self.time, self.detail = instance, function, time, detail
        msgs = last_messages(instance)
        super().__init__(f"FMU instance '{instance}': {function} {detail} at t = {time:g} s"
                         + (f" (FMU log: {msgs})" if msgs else ""))


class Fmi2Library:
    """One extracted FMU and its loaded shared library, with raw entry points."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.md = read_model_description(str(self.path), validate=False)
        self.unzip_dir = extract(str(self.path), unzipdir=tempfile.mkdtemp(prefix="nesc-fmu-"))
        self._slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                                modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="loader")
        dll = self._slave.dll

        def bind(name: str, argtypes: list, restype=c_int):
            f = dll[name]  # a fresh function object: fmpy's own bindings stay untouched
            f.argtypes, f.restype = argtypes, restype
            return f

        self.instantiate = bind("fmi2Instantiate", [ctypes.c_char_p, c_int, ctypes.c_char_p, ctypes.c_char_p,
                                                    c_void_p, c_int, c_int], c_void_p)
        self.free_instance = bind("fmi2FreeInstance", [c_void_p], None)
        self.setup_experiment = bind("fmi2SetupExperiment", [c_void_p, c_int, c_double, c_double, c_int, c_double])
        self.enter_init = bind("fmi2EnterInitializationMode", [c_void_p])
        self.exit_init = bind("fmi2ExitInitializationMode", [c_void_p])
        self.terminate = bind("fmi2Terminate", [c_void_p])
        self.set_real = bind("fmi2SetReal", [c_void_p, c_void_p, c_size_t, c_void_p])
        self.get_real = bind("fmi2GetReal", [c_void_p, c_void_p, c_size_t, c_void_p])
        self.set_integer = bind("fmi2SetInteger", [c_void_p, c_void_p, c_size_t, c_void_p])
        self.set_boolean = bind("fmi2SetBoolean", [c_void_p, c_void_p, c_size_t, c_void_p])
        self.set_string = bind("fmi2SetString", [c_void_p, c_void_p, c_size_t, c_void_p])
        self.do_step = bind("fmi2DoStep", [c_void_p, c_double, c_double, c_int])
        self.resource_uri = Path(self.unzip_dir, "resources").as_uri().encode()

    def close(self) -> None:
        shutil.rmtree(self.unzip_dir, ignore_errors=True)


_LIBS: dict[Path, Fmi2Library] = {}


def library(path: Path) -> Fmi2Library:
    """Load each FMU file once per process; instances share its library."""
    key = Path(path).resolve()
    lib = _LIBS.get(key)
    if lib is None:
        lib = _LIBS[key] = Fmi2Library(key)
    return lib


def _check(status: int, instance: str, function: str, time: float) -> None:
    if status > 1:
        raise FMUError(instance, function, time, f"returned {STATUS[status] if status < len(STATUS) else status}")


class Instance:
    """One FMU instance (one member of one scenario FMU)."""

    def __init__(self, lib: Fmi2Library, name: str):
        self.lib, self.name = lib, name
        _LOG.pop(name, None)  # messages of an earlier instance of the same name are not this one's
        c = lib.instantiate(name.encode(), 1, lib.md.guid.encode(), lib.resource_uri,
                            ctypes.addressof(_CALLBACKS), 0, 0)
        if not c:
            raise FMUError(name, "fmi2Instantiate", 0.0, "failed (returned NULL)")
        self.c = c
        self.alive = True

    def initialize(self, start_time: float, stop_time: float, parameters) -> None:
        lib, c, name = self.lib, self.c, self.name
        _check(lib.setup_experiment(c, 0, 0.0, start_time, 1, stop_time), name, "fmi2SetupExperiment", start_time)
        for pname, vr, vtype, value in parameters:
            vrs = (c_uint * 1)(vr)
            if vtype == "Real":
                st, fn = lib.set_real(c, vrs, 1, (c_double * 1)(value)), "fmi2SetReal"
            elif vtype in ("Integer", "Enumeration"):
                st, fn = lib.set_integer(c, vrs, 1, (c_int * 1)(value)), "fmi2SetInteger"
            elif vtype == "Boolean":
                st, fn = lib.set_boolean(c, vrs, 1, (c_int * 1)(int(value))), "fmi2SetBoolean"
            else:
                st, fn = lib.set_string(c, vrs, 1, (ctypes.c_char_p * 1)(value.encode())), "fmi2SetString"
            _check(st, name, f"{fn} (parameter {pname})", start_time)
        _check(lib.enter_init(c), name, "fmi2EnterInitializationMode", start_time)
        _check(lib.exit_init(c), name, "fmi2ExitInitializationMode", start_time)

    def free(self) -> None:
        if self.alive:
            self.alive = False
            try:
                self.lib.terminate(self.c)
            finally:
                self.lib.free_instance(self.c)


@atexit.register
def _remove_extracted() -> None:
    for lib in _LIBS.values():
        lib.close()
