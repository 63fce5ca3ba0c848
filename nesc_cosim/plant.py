"""FMU instances as the master steps them, whatever their standard and kind.

The master knows one shape, a *slave*: ``set_real(h, vrs, n, values)``,
``do_step(h, t, dt, flag)`` and ``get_real(h, vrs, n, values)`` with FMI 2.0
co-simulation's signatures and statuses, plus an optional ``terminated(h)``
asked after a Discard. Each standard implements that shape once:

- FMI 2.0 co-simulation: the FMU's own entry points, called directly;
- FMI 3.0 co-simulation: ``fmi3SetFloat64`` / ``fmi3DoStep`` (its out-arguments
  turned into statuses) / ``fmi3GetFloat64``;
- model exchange, FMI 2.0 and 3.0: the step integrates the FMU's continuous
  states over the communication step with inputs held (RK4, ``substeps`` per
  step), handling step, time and state events at sub-step boundaries.

Each has a plain form (Python over ctypes, for the plain engine) and a
compiled form (``_slaves.c``, function pointers for the compiled engine); the
two perform the same floating-point operations in the same order.

fmpy extracts the FMU and reads its model description; the shared library is
loaded with ctypes and its entry points bound once. The FMI logger callbacks
are created once per process and never released (a collected callback crashes
the process); they keep the last messages of each instance for fault reports,
and print every message of instances whose scenario asks for ``logging``.
"""

from __future__ import annotations

import atexit
import os
import collections
import ctypes
import fcntl
import shutil
import sys
import tempfile
from ctypes import (POINTER, byref, c_bool, c_char_p, c_double, c_int, c_int64, c_size_t, c_uint, c_void_p)
from pathlib import Path

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE)

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending", "Terminated", "EventHandlingNeeded")
TERMINATED, EVENT_NEEDED, CVODE_FAILED = 6, 7, 8   # the last two: this project's, not FMI's
PLATFORM = {2: "linux64", 3: "x86_64-linux"}

# --- process-wide loggers: kept alive for the life of the process -------------
_LOG: dict[str, collections.deque] = collections.defaultdict(lambda: collections.deque(maxlen=8))
_ECHO: set[str] = set()           # instances whose every message is printed (scenario: logging = true)
_ENV_NAMES: dict[int, str] = {}   # FMI 3 instance environment -> instance name


def _record(name: str, status: int, category: str, text: str) -> None:
    _LOG[name].append((int(status), text))
    if name in _ECHO:
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        print(f"[{name}] [{label}] {category}: {text}", file=sys.stderr, flush=True)


def _logger2(env, instance, status, category, message):  # noqa: ANN001 - ctypes callback
    _record(instance.decode("utf-8", "replace") if instance else "?", status,
            category.decode("utf-8", "replace") if category else "", message.decode("utf-8", "replace") if message else "")


def _logger3(env, status, category, message):  # noqa: ANN001 - ctypes callback
    _record(_ENV_NAMES.get(env or 0, "?"), status, category.decode("utf-8", "replace") if category else "",
            message.decode("utf-8", "replace") if message else "")


_CALLBACKS = fmi2CallbackFunctions()
_CALLBACKS.logger = fmi2CallbackLoggerTYPE(_logger2)
_CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
_CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
try:  # fmpy's native proxy formats the variadic message before it reaches Python
    from fmpy.logging import addLoggerProxy

    addLoggerProxy(byref(_CALLBACKS))
except Exception:  # pragma: no cover - without it messages arrive unformatted
    pass
_LOG3 = ctypes.CFUNCTYPE(None, c_void_p, c_int, c_char_p, c_char_p)(_logger3)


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


def status_text(st: int, retries: int = 0) -> str:
    if st == 2:
        return f"returned Discard {retries + 1} times in a row (max_discard_retries = {retries})"
    if st == TERMINATED:
        return "terminated the simulation (the FMU asked to end it)"
    if st == EVENT_NEEDED:
        return "asked for event handling (eventHandlingNeeded), which co-simulation here does not do"
    if st == CVODE_FAILED:
        return "failed"
    return f"returned {STATUS[st] if 0 <= st < len(STATUS) else st}"


def _check(status: int, instance: str, function: str, time: float) -> None:
    if status > 1:
        raise FMUError(instance, function, time, status_text(status))


# --- one FMU file: extracted once, its library loaded once --------------------

class FmuLibrary:
    """One extracted FMU and its loaded shared library, for one interface (CS or ME)."""

    def __init__(self, path: Path, kind: str):
        self.path, self.kind = Path(path), kind
        self.pid = os.getpid()          # the process that extracted it removes it
        self._addresses: dict[str, int] = {}
        self.md = read_model_description(str(self.path), validate=False)
        self.fmi = 3 if self.md.fmiVersion.startswith("3") else 2
        iface = self.md.coSimulation if kind == "cs" else self.md.modelExchange
        self.model_identifier = iface.modelIdentifier
        reclaim_orphans()
        unzip = tempfile.mkdtemp(prefix=EXTRACT_PREFIX)
        # a lock held for this process's life (and its forks'): a folder whose lock is free was left by
        # a process that died without cleaning up (SIGKILL), and the next start removes it; the lock
        # file gets its name only once locked, so that no one finds it free in between
        self.lock = -1
        try:
            self.lock = os.open(os.path.join(unzip, ".lock"), os.O_CREAT | os.O_EXCL | os.O_WRONLY | os.O_CLOEXEC, 0o600)
            fcntl.flock(self.lock, fcntl.LOCK_EX)
            os.rename(os.path.join(unzip, ".lock"), os.path.join(unzip, LOCK_NAME))
            self.unzip_dir = extract(str(self.path), unzipdir=unzip)
        except BaseException as exc:      # a full TMPDIR, say: no half-extracted folder is left
            shutil.rmtree(unzip, ignore_errors=True)
            if self.lock >= 0:
                os.close(self.lock)
            if isinstance(exc, OSError):
                raise FMUError(self.path.name, "extraction", 0.0, f"failed: the FMU could not be extracted into "
                               f"{tempfile.gettempdir()} ({exc.strerror})") from None
            raise
        so = Path(self.unzip_dir, "binaries", PLATFORM[self.fmi], self.model_identifier + ".so")
        self.dll = ctypes.CDLL(str(so))
        self.token = (self.md.guid or "").encode()
        if self.fmi == 2:
            self.resource = Path(self.unzip_dir, "resources").as_uri().encode()
        else:
            self.resource = (str(Path(self.unzip_dir, "resources")) + "/").encode()
        self.nx = len(self.md.derivatives)
        self.nz = int(self.md.numberOfEventIndicators or 0)

    def bind(self, name: str, argtypes: list, restype=c_int):
        f = self.dll[name]  # a fresh function object each time: fmpy's own bindings stay untouched
        f.argtypes, f.restype = argtypes, restype
        return f

    def address(self, name: str) -> int:
        """A function's address, looked up once per library (an ensemble asks for it per instance)."""
        if name not in self._addresses:
            self._addresses[name] = ctypes.cast(self.dll[name], c_void_p).value
        return self._addresses[name]

    def close(self) -> None:
        shutil.rmtree(self.unzip_dir, ignore_errors=True)
        if self.lock >= 0:
            os.close(self.lock)
            self.lock = -1


_LIBS: dict[tuple, FmuLibrary] = {}
EXTRACT_PREFIX, LOCK_NAME = "nesc-fmu-", ".nesc-cosim.lock"


def reclaim_orphans(folder: str | None = None) -> int:
    """Remove extraction folders whose owner died without removing them (a killed run or child):
    their lock is free. A folder without a lock (being created, or not ours) is left alone."""
    folder = folder or tempfile.gettempdir()
    removed = 0
    try:
        entries = [e for e in os.scandir(folder) if e.name.startswith(EXTRACT_PREFIX) and e.is_dir()]
    except OSError:
        return 0
    for entry in entries:
        try:
            fd = os.open(os.path.join(entry.path, LOCK_NAME), os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            continue                      # its owner is alive
        finally:
            os.close(fd)                  # (closing drops the lock we may have taken)
        shutil.rmtree(entry.path, ignore_errors=True)
        removed += 1
    return removed


def library(path: Path, kind: str = "cs") -> FmuLibrary:
    """Load each FMU file once per process and interface; instances share its library."""
    key = (Path(path).resolve(), kind)
    lib = _LIBS.get(key)
    if lib is None:
        lib = _LIBS[key] = FmuLibrary(key[0], kind)
    return lib


@atexit.register
def _remove_extracted() -> None:
    for lib in _LIBS.values():
        if lib.pid == os.getpid():
            lib.close()


def release_own() -> None:
    """Remove the FMUs this process extracted (a forked worker ends with os._exit: no atexit;
    the libraries it inherited belong to its parent)."""
    for key, lib in list(_LIBS.items()):
        if lib.pid == os.getpid():
            lib.close()
            del _LIBS[key]


# --- parameters of any type -------------------------------------------------------

_CTYPE2 = {"Real": ("fmi2SetReal", c_double), "Integer": ("fmi2SetInteger", c_int),
           "Enumeration": ("fmi2SetInteger", c_int), "Boolean": ("fmi2SetBoolean", c_int),
           "String": ("fmi2SetString", c_char_p)}
_CTYPE3 = {"Float64": c_double, "Float32": ctypes.c_float, "Int8": ctypes.c_int8, "UInt8": ctypes.c_uint8,
           "Int16": ctypes.c_int16, "UInt16": ctypes.c_uint16, "Int32": ctypes.c_int32, "UInt32": ctypes.c_uint32,
           "Int64": ctypes.c_int64, "UInt64": ctypes.c_uint64, "Boolean": c_bool, "String": c_char_p,
           "Enumeration": ctypes.c_int64}


def _setter(lib: FmuLibrary, vtype: str):
    """(FMI function name, ctypes type, callable(inst, vrs, value array)) for one variable type."""
    if lib.fmi == 2:
        fname, ct = _CTYPE2[vtype]
        f = lib.bind(fname, [c_void_p, c_void_p, c_size_t, c_void_p])
        return fname, ct, lambda inst, vrs, vals: f(inst, vrs, 1, vals)
    ct = _CTYPE3[vtype]
    fname = "fmi3Set" + ("Int64" if vtype == "Enumeration" else vtype)
    f = lib.bind(fname, [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t])
    return fname, ct, lambda inst, vrs, vals: f(inst, vrs, 1, vals, 1)


def _value(ct, value):
    if ct is c_char_p:
        return value.encode()
    if ct in (c_bool,):
        return bool(value)
    return value


# --- the compiled adapters' shared state: mirrors struct Slave in _slaves.c -----------

class SlaveStruct(ctypes.Structure):
    _fields_ = [("inst", c_void_p), ("fmi", c_int64), ("nx", c_int64), ("nz", c_int64), ("nsub", c_int64),
                ("set", c_void_p), ("get", c_void_p), ("do_step", c_void_p),
                ("set_time", c_void_p), ("set_x", c_void_p), ("get_dx", c_void_p), ("get_x", c_void_p),
                ("get_z", c_void_p), ("completed", c_void_p), ("enter_event", c_void_p),
                ("update", c_void_p), ("enter_cont", c_void_p),
                ("x", c_void_p), ("k", c_void_p), ("y", c_void_p), ("z", c_void_p), ("zprev", c_void_p),
                ("next_event", c_double), ("has_next_event", c_int64), ("events", c_int64), ("last_fn", c_int64),
                ("cv", c_void_p)]


class TypedStruct(ctypes.Structure):
    """Mirrors struct Typed in _slaves.c: a slave with Integer/Boolean variables, wrapped."""
    _fields_ = [("inner", c_void_p), ("set", c_void_p), ("step", c_void_p), ("get", c_void_p),
                ("terminated", c_void_p), ("raw", c_void_p), ("fmi", c_int64), ("ntyped", c_int64),
                ("nbuf", c_int64), ("tvr", c_void_p), ("tkind", c_void_p), ("tget", c_void_p), ("tset", c_void_p),
                ("vr_buf", c_void_p), ("dbuf", c_void_p)]


TYPED_BASE = 0xFFFFFF00   # synthetic references of Integer/Boolean variables: TYPED_BASE + j
# the types a connection or the recording may carry besides Real: (TY_* of _slaves.c, FMI function suffix)
TYPED_KINDS = {2: {"Integer": (1, "Integer"), "Enumeration": (1, "Integer"), "Boolean": (2, "Boolean")},
               3: {"Int32": (1, "Int32"), "Boolean": (3, "Boolean"), "Int8": (4, "Int8"), "UInt8": (5, "UInt8"),
                   "Int16": (6, "Int16"), "UInt16": (7, "UInt16"), "UInt32": (8, "UInt32"), "Int64": (9, "Int64"),
                   "UInt64": (10, "UInt64"), "Enumeration": (9, "Int64")}}


class CvStruct(ctypes.Structure):
    """Mirrors struct Cv in _slaves.c: one instance's CVODE memory and its settings."""
    _fields_ = [("api", c_void_p), ("mem", c_void_p), ("ctx", c_void_p), ("x", c_void_p), ("tol", c_void_p),
                ("A", c_void_p), ("LS", c_void_p), ("abstol", c_void_p), ("rtol", c_double), ("max_step", c_double),
                ("flag", c_int64), ("cb_status", c_int64), ("cb_fn", c_int64), ("steps", c_int64),
                ("scratch", c_void_p), ("scratch_vr", c_void_p), ("nscratch", c_int64), ("nlast", c_int64),
                ("restart", c_int64)]


# struct CvApi of _slaves.c: SUNDIALS 7 entry points, in its order (library, symbol)
_CV_API = (("core", "SUNContext_Create"), ("core", "SUNContext_ClearErrHandlers"), ("core", "SUNContext_Free"),
           ("nvecserial", "N_VMake_Serial"), ("core", "N_VGetArrayPointer"), ("core", "N_VDestroy"),
           ("cvode", "CVodeCreate"), ("cvode", "CVodeInit"), ("cvode", "CVodeReInit"), ("cvode", "CVodeSVtolerances"),
           ("cvode", "CVodeRootInit"), ("cvode", "CVodeSetUserData"), ("cvode", "CVodeSetMaxNumSteps"),
           ("cvode", "CVodeSetNoInactiveRootWarn"), ("cvode", "CVodeSetStopTime"), ("cvode", "CVode"),
           ("cvode", "CVodeFree"), ("sunmatrixdense", "SUNDenseMatrix"), ("sunlinsoldense", "SUNLinSol_Dense"),
           ("cvode", "CVodeSetLinearSolver"), ("core", "SUNLinSolFree"), ("core", "SUNMatDestroy"),
           ("cvode", "CVodeSetMaxStep"))
CvApiStruct = type("CvApiStruct", (ctypes.Structure,), {"_fields_": [(n, c_void_p) for _, n in _CV_API]})
_cv_api: list = []

# CVODE's return flags (cvode.h), for messages
CV_FLAGS = {-1: "CV_TOO_MUCH_WORK: 100000 internal steps did not reach the step's end",
            -2: "CV_TOO_MUCH_ACC: the tolerance asked for is below what the arithmetic allows",
            -3: "CV_ERR_FAILURE: the error test failed repeatedly, at a discontinuity or a state that blew up",
            -4: "CV_CONV_FAILURE: the Newton iteration failed repeatedly, in a model that blew up or a tolerance too tight",
            -5: "CV_LINIT_FAIL", -6: "CV_LSETUP_FAIL: the Jacobian could not be factored",
            -7: "CV_LSOLVE_FAIL", -8: "CV_RHSFUNC_FAIL", -9: "CV_FIRST_RHSFUNC_ERR",
            -10: "CV_REPTD_RHSFUNC_ERR", -11: "CV_UNREC_RHSFUNC_ERR", -12: "CV_RTFUNC_FAIL",
            -20: "CV_MEM_FAIL: out of memory", -22: "CV_ILL_INPUT", -27: "CV_TOO_CLOSE: the step is too short"}


def cvode_api() -> int:
    """The address of a filled CvApi table: the SUNDIALS libraries fmpy ships (loaded once)."""
    if not _cv_api:
        from fmpy.sundials import libraries as L
        api = CvApiStruct(*(ctypes.cast(getattr(getattr(L, "sundials_" + lib), sym), c_void_p).value
                            for lib, sym in _CV_API))
        _cv_api.append(api)
    return ctypes.addressof(_cv_api[0])


ME_FN = {2: ("fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives", "fmi2CompletedIntegratorStep",
             "fmi2NewDiscreteStates", "fmi2GetEventIndicators", "fmi2GetContinuousStates",
             "fmi2EnterEventMode", "fmi2EnterContinuousTimeMode"),
         3: ("fmi3SetTime", "fmi3SetContinuousStates", "fmi3GetContinuousStateDerivatives",
             "fmi3CompletedIntegratorStep", "fmi3UpdateDiscreteStates", "fmi3GetEventIndicators",
             "fmi3GetContinuousStates", "fmi3EnterEventMode", "fmi3EnterContinuousTimeMode")}
FN_SET_TIME, FN_SET_X, FN_GET_DX, FN_COMPLETED, FN_UPDATE, FN_GET_Z, FN_GET_X, FN_ENTER_EVENT, FN_ENTER_CONT = range(9)
FN_CVODE = 9  # a failure of CVODE itself (its flag in Cv.flag)


class Slave:
    """One FMU instance (one member of one scenario FMU), in the shape the master steps."""

    kind = "cs"
    fn_names = ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal")

    def __init__(self, lib: FmuLibrary, name: str, *, logging: bool = False):
        self.lib, self.name = lib, name
        self.alive = False
        _LOG.pop(name, None)  # messages of an earlier instance of the same name are not this one's
        if logging:
            _ECHO.add(name)
        else:
            _ECHO.discard(name)
        self.logging = logging
        self._instantiate()
        self.alive = True

    typed: tuple = ()      # Integer/Boolean variables under synthetic references (enable_typed)

    # the master's shape: set_real, do_step, get_real, handle, terminated (plain engine)
    def plain(self) -> tuple:
        if self.typed:
            return self._typed_plain()
        return self._plain_shape()

    def compiled(self, clib) -> tuple[int, int, int, int, int]:
        """(handle, set_real, do_step, get_real, terminated) as addresses, for _stepper.c."""
        if self.typed:
            return self._typed_compiled(clib)
        return self._compiled_shape(clib)

    def _plain_shape(self) -> tuple:
        raise NotImplementedError

    def _compiled_shape(self, clib) -> tuple[int, int, int, int, int]:
        raise NotImplementedError

    # ---- Integer and Boolean variables: _slaves.c's Typed wraps the slave's compiled shape
    def enable_typed(self, typed) -> None:
        """Give the instance's Integer/Boolean variables ``typed`` ((own reference, type) each) the
        synthetic references TYPED_BASE + j; the master and the solver then see doubles."""
        from . import fastpath

        if not typed:
            return
        clib = fastpath.library()
        if clib is None:
            raise FMUError(self.name, "Integer/Boolean connections", 0.0, "need the compiled engine, which is "
                           f"unavailable here ({fastpath.why_not() or 'NESC_COSIM_PLAIN is set'})")
        fmi = self.lib.fmi
        kinds, gets, sets = [], [], []
        for _, vtype in typed:
            kind, suffix = TYPED_KINDS[fmi][vtype]
            kinds.append(kind)
            gets.append(self.lib.address(f"fmi{fmi}Get{suffix}"))
            sets.append(self.lib.address(f"fmi{fmi}Set{suffix}"))
        n = max(1, len(self.lib.md.modelVariables))
        self._typed_keep = keep = (np.array([vr for vr, _ in typed], np.uint32), np.array(kinds, np.int64),
                                   (c_void_p * len(typed))(*gets), (c_void_p * len(typed))(*sets),
                                   np.zeros(n, np.uint32), np.zeros(n))
        inner = self._compiled_shape(clib)
        T = self._typed_struct = TypedStruct()
        T.inner, T.set, T.step, T.get, T.terminated = inner
        T.raw, T.fmi, T.ntyped, T.nbuf = self.c, fmi, len(typed), n
        T.tvr, T.tkind = keep[0].ctypes.data, keep[1].ctypes.data
        T.tget, T.tset = ctypes.addressof(keep[2]), ctypes.addressof(keep[3])
        T.vr_buf, T.dbuf = keep[4].ctypes.data, keep[5].ctypes.data
        for fn, args in (("typed_set", [c_void_p, c_void_p, c_size_t, c_void_p]),
                         ("typed_get", [c_void_p, c_void_p, c_size_t, c_void_p]),
                         ("typed_step", [c_void_p, c_double, c_double, c_int]),
                         ("typed_terminated", [c_void_p, c_int, POINTER(c_int)])):
            getattr(clib, fn).argtypes = args
        self._tclib = clib
        self.typed = tuple(typed)

    def _typed_compiled(self, clib) -> tuple[int, int, int, int, int]:
        T = self._typed_struct
        return (ctypes.addressof(T), _addr(clib.typed_set), _addr(clib.typed_step), _addr(clib.typed_get),
                _addr(clib.typed_terminated) if T.terminated else 0)

    def _typed_plain(self) -> tuple:
        p = getattr(self, "_tplain", None)
        if p is None:
            c, h = self._tclib, ctypes.addressof(self._typed_struct)
            term = None
            if self._typed_struct.terminated:
                flag = c_int(0)

                def term(_h) -> bool:   # fmi2Terminated = 3, through the wrapper
                    flag.value = 0
                    return c.typed_terminated(h, 3, byref(flag)) == 0 and bool(flag.value)
            p = self._tplain = (c.typed_set, c.typed_step, c.typed_get, h, term)
        return p

    def function_name(self, which: int) -> str:
        return self.fn_names[which]

    def _set_values(self, values, what: str, t: float) -> None:
        """Parameters or constant inputs of any scalar type, before initialization."""
        for pname, vr, vtype, value in values:
            fname, ct, f = _setter(self.lib, vtype)
            _check(f(self.c, (c_uint * 1)(vr), (ct * 1)(_value(ct, value))), self.name, f"{fname} ({what} {pname})", t)

    def _after_init(self, t: float) -> None:
        """What a kind does once initialization has ended (model exchange: event iteration)."""

    # FMU state (fmi2GetFMUstate / fmi3GetFMUState), where the FMU offers it: the NE solver's
    # evaluations start from one settled base
    def can_save(self) -> bool:
        iface = self.lib.md.coSimulation if self.kind == "cs" else self.lib.md.modelExchange
        return bool(iface is not None and iface.canGetAndSetFMUstate)

    def _state_fns(self):
        fns = getattr(self, "_sfns", None)
        if fns is None:
            names = (("fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate") if self.lib.fmi == 2 else
                     ("fmi3GetFMUState", "fmi3SetFMUState", "fmi3FreeFMUState"))
            b = self.lib.bind
            fns = self._sfns = (names, b(names[0], [c_void_p, POINTER(c_void_p)]), b(names[1], [c_void_p, c_void_p]),
                                b(names[2], [c_void_p, POINTER(c_void_p)]))
        return fns

    def save(self, t: float) -> list:
        """The instance's state now: the FMU's (and, for model exchange, the master's copy of it)."""
        names, get, _, _ = self._state_fns()
        p = c_void_p()
        _check(get(self.c, byref(p)), self.name, names[0], t)
        return [p] + self._save_own()

    def restore(self, snap: list, t: float) -> None:
        names, _, set_, _ = self._state_fns()
        _check(set_(self.c, snap[0]), self.name, names[1], t)
        self._restore_own(snap)

    def release(self, snap: list) -> None:
        names, _, _, free_ = self._state_fns()
        if snap[0]:
            free_(self.c, byref(snap[0]))

    def _save_own(self) -> list:
        return []

    def _restore_own(self, snap: list) -> None:
        """What the master keeps of an instance besides the FMU (model exchange: its states)."""

    # convenience for the solver and tests (not the hot loop)
    def set(self, vrs: list[int], values: list[float], t: float = 0.0) -> None:
        set_real, _, _, h, _ = self.plain()
        n = len(vrs)
        # the values' array is held by a name through the call: ctypes.addressof of a temporary let it be
        # freed before the FMU read it (a Dask worker's solver and regret read the inputs of another
        # allocation: a producer stepped at u = lambda = 0, its cost 0 or 1e301)
        vals = (c_double * max(1, n))(*values)
        _check(set_real(h, (c_uint * max(1, n))(*vrs), n, ctypes.addressof(vals)) if n else 0,
               self.name, self.fn_names[0], t)

    def get(self, vrs: list[int], t: float = 0.0) -> list[float]:
        _, _, get_real, h, _ = self.plain()
        n = len(vrs)
        out = (c_double * max(1, n))()
        if n:
            _check(get_real(h, (c_uint * n)(*vrs), n, ctypes.addressof(out)), self.name, self.fn_names[2], t)
        return list(out[:n])

    def step(self, t: float, h: float) -> None:
        _, do_step, _, hd, term = self.plain()
        st = do_step(hd, t, h, 1)
        if st == 2 and term is not None and term(hd):
            st = TERMINATED
        _check(st, self.name, self.function_name(1), t)


class Fmi2Slave(Slave):
    """FMI 2.0: co-simulation straight through the FMU's entry points; the base of
    the FMI 2.0 model-exchange slave."""

    fmi_type = 1  # fmi2CoSimulation

    def _instantiate(self) -> None:
        lib = self.lib
        inst = lib.bind("fmi2Instantiate", [c_char_p, c_int, c_char_p, c_char_p, c_void_p, c_int, c_int], c_void_p)
        c = inst(self.name.encode(), self.fmi_type, lib.token, lib.resource, ctypes.addressof(_CALLBACKS), 0,
                 int(self.logging))
        if not c:
            raise FMUError(self.name, "fmi2Instantiate", 0.0, "failed (returned NULL)")
        self.c = c
        if self.logging:
            lib.bind("fmi2SetDebugLogging", [c_void_p, c_int, c_size_t, c_void_p])(c, 1, 0, None)
        self.set_real = lib.bind("fmi2SetReal", [c_void_p, c_void_p, c_size_t, c_void_p])
        self.get_real = lib.bind("fmi2GetReal", [c_void_p, c_void_p, c_size_t, c_void_p])

    def initialize(self, start_time: float, stop_time: float, parameters, inputs=()) -> None:
        lib, c, name = self.lib, self.c, self.name
        setup = lib.bind("fmi2SetupExperiment", [c_void_p, c_int, c_double, c_double, c_int, c_double])
        defined = stop_time is not None   # the NE solver steps past any stop time: it sets none
        _check(setup(c, 0, 0.0, start_time, int(defined), stop_time if defined else 0.0), name, "fmi2SetupExperiment",
               start_time)
        self._set_values(parameters, "parameter", start_time)
        self._set_values(inputs, "input", start_time)
        _check(lib.bind("fmi2EnterInitializationMode", [c_void_p])(c), name, "fmi2EnterInitializationMode",
               start_time)
        _check(lib.bind("fmi2ExitInitializationMode", [c_void_p])(c), name, "fmi2ExitInitializationMode",
               start_time)
        self._after_init(start_time)

    def _plain_shape(self) -> tuple:
        p = getattr(self, "_plain", None)
        if p is None:
            lib = self.lib
            do_step = lib.bind("fmi2DoStep", [c_void_p, c_double, c_double, c_int])
            status = lib.bind("fmi2GetBooleanStatus", [c_void_p, c_int, POINTER(c_int)])
            flag = c_int(0)

            def terminated(c) -> bool:   # fmi2Terminated = 3
                flag.value = 0
                return status(c, 3, byref(flag)) == 0 and bool(flag.value)

            p = self._plain = (self.set_real, do_step, self.get_real, self.c, terminated)
        return p

    def _compiled_shape(self, clib) -> tuple[int, int, int, int, int]:
        lib = self.lib
        return (self.c, lib.address("fmi2SetReal"), lib.address("fmi2DoStep"), lib.address("fmi2GetReal"),
                lib.address("fmi2GetBooleanStatus"))

    def free(self) -> None:
        if self.alive:
            self.alive = False
            try:
                self.lib.bind("fmi2Terminate", [c_void_p])(self.c)
            finally:
                self.lib.bind("fmi2FreeInstance", [c_void_p], None)(self.c)


class Fmi3Slave(Slave):
    """FMI 3.0 co-simulation: fmi3DoStep's out-arguments become statuses
    (terminateSimulation -> Terminated, eventHandlingNeeded -> an error); the base
    of the FMI 3.0 model-exchange slave."""

    fn_names = ("fmi3SetFloat64", "fmi3DoStep", "fmi3GetFloat64")
    _env_counter = [0]

    def _instantiate(self) -> None:
        lib = self.lib
        Fmi3Slave._env_counter[0] += 1
        self.env = Fmi3Slave._env_counter[0]
        _ENV_NAMES[self.env] = self.name
        inst = self._instantiate3()
        if not inst:
            raise FMUError(self.name, self._inst_fn, 0.0, "failed (returned NULL)")
        self.inst = self.c = inst
        if self.logging:
            lib.bind("fmi3SetDebugLogging", [c_void_p, c_bool, c_size_t, c_void_p])(inst, True, 0, None)
        self.set_f64 = lib.bind("fmi3SetFloat64", [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t])
        self.get_f64 = lib.bind("fmi3GetFloat64", [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t])
        self.st = SlaveStruct()
        self.st.inst, self.st.fmi = inst, 3

    _inst_fn = "fmi3InstantiateCoSimulation"

    def _instantiate3(self):
        lib = self.lib
        f = lib.bind("fmi3InstantiateCoSimulation", [c_char_p, c_char_p, c_char_p, c_bool, c_bool, c_bool, c_bool,
                                                     c_void_p, c_size_t, c_void_p, c_void_p, c_void_p], c_void_p)
        return f(self.name.encode(), lib.token, lib.resource, False, self.logging, False, False, None, 0,
                 self.env, ctypes.cast(_LOG3, c_void_p), None)

    def initialize(self, start_time: float, stop_time: float, parameters, inputs=()) -> None:
        lib, inst, name = self.lib, self.inst, self.name
        self._set_values(parameters, "parameter", start_time)
        self._set_values(inputs, "input", start_time)
        enter = lib.bind("fmi3EnterInitializationMode", [c_void_p, c_bool, c_double, c_double, c_bool, c_double])
        defined = stop_time is not None
        _check(enter(inst, False, 0.0, start_time, defined, stop_time if defined else 0.0), name,
               "fmi3EnterInitializationMode", start_time)
        _check(lib.bind("fmi3ExitInitializationMode", [c_void_p])(inst), name, "fmi3ExitInitializationMode",
               start_time)
        self._after_init(start_time)

    # plain forms: the same calls as _slaves.c's cs3_*
    def _set(self, h, vrs, n, values) -> int:
        return self.set_f64(self.inst, vrs, n, values, n)

    def _get(self, h, vrs, n, values) -> int:
        return self.get_f64(self.inst, vrs, n, values, n)

    def _plain_shape(self) -> tuple:
        p = getattr(self, "_plain", None)
        if p is None:
            do_step = self.lib.bind("fmi3DoStep", [c_void_p, c_double, c_double, c_bool, POINTER(c_bool),
                                                   POINTER(c_bool), POINTER(c_bool), POINTER(c_double)])
            ehn, term, early, last = c_bool(), c_bool(), c_bool(), c_double()
            refs = (byref(ehn), byref(term), byref(early), byref(last))
            inst = self.inst

            def step(h, t, dt, flag) -> int:
                st = do_step(inst, t, dt, True, *refs)
                if st > 1:
                    return st
                if term.value:
                    return TERMINATED
                if ehn.value:
                    return EVENT_NEEDED
                return st

            p = self._plain = (self._set, step, self._get, None, None)
        return p

    def _compiled_shape(self, clib) -> tuple[int, int, int, int, int]:
        lib, st = self.lib, self.st
        st.set, st.get, st.do_step = lib.address("fmi3SetFloat64"), lib.address("fmi3GetFloat64"), lib.address("fmi3DoStep")
        return (ctypes.addressof(st), _addr(clib.slave_set), _addr(clib.cs3_step), _addr(clib.slave_get), 0)

    def free(self) -> None:
        if self.alive:
            self.alive = False
            try:
                self.lib.bind("fmi3Terminate", [c_void_p])(self.inst)
            finally:
                self.lib.bind("fmi3FreeInstance", [c_void_p], None)(self.inst)
                _ENV_NAMES.pop(self.env, None)


def _addr(f) -> int:
    return ctypes.cast(f, c_void_p).value


class _ModelExchange:
    """Model exchange, either standard: the master's step integrates the FMU's
    continuous states over [t, t + h] with the inputs held, by RK4 in ``substeps``
    equal sub-steps, and handles events at sub-step boundaries: the FMU's own
    request (completedIntegratorStep), a time event reached (nextEventTime), or a
    sign change of an event indicator; each by event iteration, as fmpy's own
    model-exchange loop does. ``_slaves.c`` (me_step) does exactly the same."""

    kind = "me"

    def _setup_me(self, substeps: int, integrator: str = "rk4", tolerance: float = 1e-6) -> None:
        lib, fmi = self.lib, self.lib.fmi
        nx, nz = lib.nx, lib.nz
        self.nsub = substeps
        self.integrator, self.tolerance, self.cv = integrator, tolerance, None
        self.x = np.zeros(max(1, nx))
        self.k = np.zeros((4, max(1, nx)))
        self.y = np.zeros(max(1, nx))
        self.acc = np.zeros(max(1, nx))
        self.z, self.zprev = np.zeros(max(1, nz)), np.zeros(max(1, nz))
        names = ME_FN[fmi]
        b = lib.bind
        h = self.c
        self.f_set_time = b(names[FN_SET_TIME], [c_void_p, c_double])
        self.f_set_x = b(names[FN_SET_X], [c_void_p, c_void_p, c_size_t])
        self.f_get_dx = b(names[FN_GET_DX], [c_void_p, c_void_p, c_size_t])
        self.f_get_x = b(names[FN_GET_X], [c_void_p, c_void_p, c_size_t])
        self.f_get_z = b(names[FN_GET_Z], [c_void_p, c_void_p, c_size_t])
        self.f_enter_event = b(names[FN_ENTER_EVENT], [c_void_p])
        self.f_enter_cont = b(names[FN_ENTER_CONT], [c_void_p])
        B = c_bool if fmi == 3 else c_int
        self.f_completed = b(names[FN_COMPLETED], [c_void_p, B, POINTER(B), POINTER(B)])
        self._flags = (B(), B())
        if fmi == 2:
            self.f_update = b(names[FN_UPDATE], [c_void_p, c_void_p])
            self._info_buf = ctypes.create_string_buffer(64)   # fmi2EventInfo: 5 fmi2Booleans, the next event time
        else:
            self.f_update = b(names[FN_UPDATE], [c_void_p] + [POINTER(c_bool)] * 5 + [POINTER(c_double)])
            self._upd = tuple(c_bool() for _ in range(5)) + (c_double(),)
        self.h = h
        self.events = 0
        self.has_next_event, self.next_event = False, 0.0
        st = self.st
        st.inst, st.fmi, st.nx, st.nz, st.nsub = h, fmi, nx, nz, substeps
        st.x, st.k, st.y = self.x.ctypes.data, self.k.ctypes.data, self.y.ctypes.data
        st.z, st.zprev = self.z.ctypes.data, self.zprev.ctypes.data
        if integrator == "cvode":
            self._setup_cvode()

    def _setup_cvode(self) -> None:
        """CVODE's settings for this instance; its memory is made once initialization has ended.
        Both engines step it through _slaves.c's me_cvode_step (one code: bit-identical)."""
        from . import fastpath
        clib = fastpath.library()
        if clib is None:
            raise FMUError(self.name, "CVODE", 0.0, "integrator = \"cvode\" needs the compiled engine, which is "
                           f"unavailable here ({fastpath.why_not() or 'NESC_COSIM_PLAIN is set'})")
        lib = self.lib
        self._fill_pointers()
        self.abstol = np.full(max(1, lib.nx), self.tolerance)
        cv = self.cv = CvStruct()
        cv.api, cv.abstol, cv.rtol, cv.max_step = cvode_api(), self.abstol.ctypes.data, self.tolerance, 0.0
        n = max(1, len(lib.md.modelVariables))
        self.scratch, self.scratch_vr = np.zeros(n), np.zeros(n, np.uint32)
        cv.scratch, cv.scratch_vr, cv.nscratch, cv.nlast = self.scratch.ctypes.data, self.scratch_vr.ctypes.data, n, 0
        self.st.cv = ctypes.addressof(cv)
        self._clib = clib
        for fn, args in (("me_cvode_init", [c_void_p, c_double]), ("me_cvode_free", [c_void_p]),
                         ("me_cvode_step", [c_void_p, c_double, c_double, c_int]),
                         ("slave_set", [c_void_p, c_void_p, c_size_t, c_void_p]),
                         ("slave_get", [c_void_p, c_void_p, c_size_t, c_void_p])):
            getattr(clib, fn).argtypes = args
        clib.me_cvode_free.restype = None

    def _after_init(self, t: float) -> None:
        """Initialization ends in event mode: event iteration, then continuous time (and, for
        CVODE, its memory: absolute tolerances = tolerance x each state's nominal, as fmpy sets)."""
        st = self._event_iteration(t, entered=True)
        if st > 1:
            raise FMUError(self.name, self.function_name(1), t, status_text(st))
        if self.cv is not None:
            nx = self.lib.nx
            if nx:
                f = "fmi2GetNominalsOfContinuousStates" if self.lib.fmi == 2 else "fmi3GetNominalsOfContinuousStates"
                nom = np.ones(nx)
                if self.lib.bind(f, [c_void_p, c_void_p, c_size_t])(self.h, nom.ctypes.data, nx) <= 1:
                    self.abstol[:nx] = self.tolerance * np.where(np.isfinite(nom) & (nom > 0), np.abs(nom), 1.0)
            r = self._clib.me_cvode_init(ctypes.addressof(self.st), t)
            if r != 0:
                raise FMUError(self.name, "CVodeInit", t, CV_FLAGS.get(r, f"flag {r}"))

    def _save_own(self) -> list:
        return [self.x.copy(), self.zprev.copy(), self.has_next_event, self.next_event]

    def _restore_own(self, snap: list) -> None:
        self.x[:], self.zprev[:] = snap[1], snap[2]
        self.has_next_event, self.next_event = snap[3], snap[4]
        self.st.has_next_event, self.st.next_event = int(snap[3]), snap[4]
        if self.cv is not None:
            self.cv.restart = 1          # CVODE starts again from the restored states and time

    def _cvode_plain(self) -> tuple:
        c, a = self._clib, ctypes.addressof(self.st)
        return (c.slave_set, c.me_cvode_step, c.slave_get, a, None)

    def free(self) -> None:
        if self.cv is not None and self.cv.mem:
            self._clib.me_cvode_free(ctypes.addressof(self.st))
        super().free()

    # ---- the step (plain form); _slaves.c me_step is the same, statement for statement
    def _fail(self, fn: int, st: int) -> int:
        self.st.last_fn = fn     # where _slaves.c's me_step keeps it too: function_name reads one place
        return st

    def _event_iteration(self, t: float, entered: bool = False) -> int:
        h = self.h
        if not entered:
            st = self.f_enter_event(h)
            if st > 1:
                return self._fail(FN_ENTER_EVENT, st)
        while True:
            if self.lib.fmi == 2:
                buf = self._info_buf
                st = self.f_update(h, buf)
                if st > 1:
                    return self._fail(FN_UPDATE, st)
                flags = np.frombuffer(buf, np.int32, 5)
                need, term, _, changed, has_next = (bool(v) for v in flags)
                nxt = float(np.frombuffer(buf, np.float64, 1, 24)[0])
            else:
                u = self._upd
                st = self.f_update(h, *(byref(v) for v in u))
                if st > 1:
                    return self._fail(FN_UPDATE, st)
                need, term, _, changed, has_next = (v.value for v in u[:5])
                nxt = u[5].value
            if term:
                return self._fail(FN_UPDATE, TERMINATED)
            if not need:
                break
        st = self.f_enter_cont(h)
        if st > 1:
            return self._fail(FN_ENTER_CONT, st)
        nx, nz = self.lib.nx, self.lib.nz
        if nx and (changed or entered):
            st = self.f_get_x(h, self.x.ctypes.data, nx)
            if st > 1:
                return self._fail(FN_GET_X, st)
        self.has_next_event, self.next_event = bool(has_next), nxt
        self.st.has_next_event, self.st.next_event = int(bool(has_next)), nxt
        if nz:
            st = self.f_get_z(h, self.zprev.ctypes.data, nz)
            if st > 1:
                return self._fail(FN_GET_Z, st)
        if not entered:
            self.events += 1
        return 0

    def _me_step(self, hd, t: float, dt: float, flag) -> int:
        h, nx, nz, nsub = self.h, self.lib.nx, self.lib.nz, self.nsub
        x, y, k, acc = self.x, self.y, self.k, self.acc
        px, py = x.ctypes.data, y.ctypes.data
        set_time, set_x, get_dx = self.f_set_time, self.f_set_x, self.f_get_dx
        mul, add = np.multiply, np.add
        fl = self._flags
        for i in range(nsub):
            t0 = t + i * (dt / nsub)
            t1 = t + dt if i == nsub - 1 else t + (i + 1) * (dt / nsub)
            hh = t1 - t0
            if nx:
                half = 0.5 * hh
                sixth = hh / 6.0
                if (st := set_time(h, t0)) > 1:
                    return self._fail(FN_SET_TIME, st)
                if (st := set_x(h, px, nx)) > 1:
                    return self._fail(FN_SET_X, st)
                if (st := get_dx(h, k[0].ctypes.data, nx)) > 1:
                    return self._fail(FN_GET_DX, st)
                mul(k[0, :nx], half, out=acc[:nx]); add(x[:nx], acc[:nx], out=y[:nx])
                if (st := set_time(h, t0 + half)) > 1:
                    return self._fail(FN_SET_TIME, st)
                if (st := set_x(h, py, nx)) > 1:
                    return self._fail(FN_SET_X, st)
                if (st := get_dx(h, k[1].ctypes.data, nx)) > 1:
                    return self._fail(FN_GET_DX, st)
                mul(k[1, :nx], half, out=acc[:nx]); add(x[:nx], acc[:nx], out=y[:nx])
                if (st := set_x(h, py, nx)) > 1:
                    return self._fail(FN_SET_X, st)
                if (st := get_dx(h, k[2].ctypes.data, nx)) > 1:
                    return self._fail(FN_GET_DX, st)
                mul(k[2, :nx], hh, out=acc[:nx]); add(x[:nx], acc[:nx], out=y[:nx])
                if (st := set_time(h, t1)) > 1:
                    return self._fail(FN_SET_TIME, st)
                if (st := set_x(h, py, nx)) > 1:
                    return self._fail(FN_SET_X, st)
                if (st := get_dx(h, k[3].ctypes.data, nx)) > 1:
                    return self._fail(FN_GET_DX, st)
                # x = x + sixth * (((k1 + 2 k2) + 2 k3) + k4)
                mul(k[1, :nx], 2.0, out=acc[:nx]); add(k[0, :nx], acc[:nx], out=acc[:nx])
                mul(k[2, :nx], 2.0, out=y[:nx]); add(acc[:nx], y[:nx], out=acc[:nx])
                add(acc[:nx], k[3, :nx], out=acc[:nx]); mul(acc[:nx], sixth, out=acc[:nx])
                add(x[:nx], acc[:nx], out=x[:nx])
                if (st := set_x(h, px, nx)) > 1:
                    return self._fail(FN_SET_X, st)
            else:
                if (st := set_time(h, t1)) > 1:
                    return self._fail(FN_SET_TIME, st)
            st = self.f_completed(h, 1, byref(fl[0]), byref(fl[1]))
            if st > 1:
                return self._fail(FN_COMPLETED, st)
            if fl[1].value:
                return self._fail(FN_COMPLETED, TERMINATED)
            event = bool(fl[0].value) or (self.has_next_event and self.next_event <= t1)
            if nz:
                if (st := self.f_get_z(h, self.z.ctypes.data, nz)) > 1:
                    return self._fail(FN_GET_Z, st)
                z, zp = self.z[:nz], self.zprev[:nz]
                if not event and bool(np.any((z > 0.0) != (zp > 0.0))):
                    event = True
                zp[:] = z
            if event:
                st = self._event_iteration(t1)
                if st > 1:
                    return st
        return 0

    def function_name(self, which: int) -> str:
        if which != 1:
            return self.fn_names[which]
        fn = int(self.st.last_fn)
        if self.cv is not None:
            where = f"model exchange, CVODE tolerance {self.tolerance:g}"
            if fn == FN_CVODE:
                return f"CVode ({where}; {CV_FLAGS.get(int(self.cv.flag), f'flag {int(self.cv.flag)}')})"
            return ME_FN[self.lib.fmi][fn] + f" ({where})"
        return ME_FN[self.lib.fmi][fn] + f" (model exchange, {self.nsub} RK4 sub-steps per step)"

    def _fill_pointers(self) -> None:
        """The FMU's entry points into the Slave struct, for _slaves.c."""
        lib, st = self.lib, self.st
        names = ME_FN[lib.fmi]
        st.set_time, st.set_x, st.get_dx = (lib.address(names[i]) for i in (FN_SET_TIME, FN_SET_X, FN_GET_DX))
        st.get_x, st.get_z, st.completed = (lib.address(names[i]) for i in (FN_GET_X, FN_GET_Z, FN_COMPLETED))
        st.enter_event, st.update, st.enter_cont = (lib.address(names[i])
                                                    for i in (FN_ENTER_EVENT, FN_UPDATE, FN_ENTER_CONT))
        st.set = lib.address("fmi2SetReal" if lib.fmi == 2 else "fmi3SetFloat64")
        st.get = lib.address("fmi2GetReal" if lib.fmi == 2 else "fmi3GetFloat64")

    def _compiled_shape(self, clib) -> tuple[int, int, int, int, int]:
        st = self.st
        self._fill_pointers()
        step = clib.me_cvode_step if self.cv is not None else clib.me_step
        return (ctypes.addressof(st), _addr(clib.slave_set), _addr(step), _addr(clib.slave_get), 0)


class Me2Slave(_ModelExchange, Fmi2Slave):
    fmi_type = 0  # fmi2ModelExchange

    def __init__(self, lib, name, *, logging=False, substeps=1, integrator="rk4", tolerance=1e-6):
        self.st = SlaveStruct()
        Fmi2Slave.__init__(self, lib, name, logging=logging)
        self._setup_me(substeps, integrator, tolerance)

    def _plain_shape(self) -> tuple:
        p = getattr(self, "_plain", None)
        if p is None:
            p = self._plain = (self._cvode_plain() if self.cv is not None else
                               (self.set_real, self._me_step, self.get_real, self.c, None))
        return p



class Me3Slave(_ModelExchange, Fmi3Slave):
    _inst_fn = "fmi3InstantiateModelExchange"

    def __init__(self, lib, name, *, logging=False, substeps=1, integrator="rk4", tolerance=1e-6):
        Fmi3Slave.__init__(self, lib, name, logging=logging)
        self._setup_me(substeps, integrator, tolerance)

    def _instantiate3(self):
        lib = self.lib
        f = lib.bind("fmi3InstantiateModelExchange", [c_char_p, c_char_p, c_char_p, c_bool, c_bool, c_void_p,
                                                      c_void_p], c_void_p)
        return f(self.name.encode(), lib.token, lib.resource, False, self.logging, self.env,
                 ctypes.cast(_LOG3, c_void_p))

    def _plain_shape(self) -> tuple:
        p = getattr(self, "_plain", None)
        if p is None:
            p = self._plain = (self._cvode_plain() if self.cv is not None else
                               (self._set, self._me_step, self._get, None, None))
        return p


def function_names(fmi: int, kind: str) -> tuple[str, str, str]:
    """The FMI functions behind set_real, do_step and get_real of a slave, for messages."""
    if kind == "me":
        return (("fmi2SetReal", "fmi3SetFloat64")[fmi == 3],
                f"the model-exchange step ({', '.join(ME_FN[fmi][:3])})", ("fmi2GetReal", "fmi3GetFloat64")[fmi == 3])
    return Fmi3Slave.fn_names if fmi == 3 else Slave.fn_names


def open_slave(path: Path, name: str, *, kind: str = "cs", logging: bool = False, substeps: int = 1,
               integrator: str = "rk4", tolerance: float = 1e-6, typed: tuple = ()) -> Slave:
    """An instance of the FMU at ``path`` in the master's shape, for its standard and the kind asked
    (model exchange: RK4 in ``substeps`` per step, or CVODE to ``tolerance``)."""
    lib = library(path, kind)
    if kind == "me":
        s = (Me3Slave if lib.fmi == 3 else Me2Slave)(lib, name, logging=logging, substeps=substeps,
                                                     integrator=integrator, tolerance=tolerance)
    else:
        s = (Fmi3Slave if lib.fmi == 3 else Fmi2Slave)(lib, name, logging=logging)
    if typed:
        try:
            s.enable_typed(typed)
        except BaseException:
            s.free()
            raise
    return s


