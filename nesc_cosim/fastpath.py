"""The compiled engine: ``_stepper.c`` built with gcc on first use into the
cache (keyed by its content and flags), loaded with ctypes, and handed every
pointer the plain path uses. Without a compiler the master falls back to the
plain path with a one-line warning."""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from ctypes import POINTER, c_double, c_int64, c_void_p
from pathlib import Path

import numpy as np

from .fmu_build import cache_dir

SOURCE = Path(__file__).with_name("_stepper.c")
SOURCES = (SOURCE, Path(__file__).with_name("_slaves.c"))   # the step loop and the slaves' compiled forms
# -O3: measured 1.19x -> 1.10x the hand-written limit on the market (the limit is fastest at -O2);
# -ffp-contract=off and no fast-math keep every rounding the plain path makes (bit-identical)
CFLAGS = ("-std=gnu11", "-O3", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-Wall")


def _numpy_random() -> tuple[list[str], list[str]]:
    """Compiler and linker flags for numpy's C random API (its bitgen.h and libnpyrandom.a): the
    compiled engine draws noise from the members' own numpy Generators, the same stream as
    ``Generator.standard_normal``."""
    inc = np.get_include()
    lib = Path(np.__file__).parent / "random" / "lib"
    if not (Path(inc) / "numpy" / "random" / "bitgen.h").is_file() or not (lib / "libnpyrandom.a").is_file():
        raise RuntimeError(f"numpy {np.__version__} has no C random API here ({inc}, {lib})")
    return [f"-I{inc}"], [f"-L{lib}", "-lnpyrandom"]

_lib = None
_why: str | None = None


class Comp(ctypes.Structure):
    _fields_ = [("c", c_void_p), ("set_real", c_void_p), ("do_step", c_void_p), ("get_real", c_void_p),
                ("vin", c_void_p), ("nin", c_int64), ("pin", c_void_p), ("in_src", c_void_p),
                ("vout", c_void_p), ("nout", c_int64), ("pout", c_void_p), ("member", c_int64), ("group", c_int64),
                ("terminated", c_void_p)]


class Ctx(ctypes.Structure):
    _fields_ = [("K", c_int64), ("n", c_int64), ("W", c_int64), ("ncomp", c_int64), ("nheld", c_int64),
                ("strict", c_int64), ("retries", c_int64), ("held_src", c_void_p), ("held_dst", c_void_p), ("t0", c_double), ("h", c_double),
                ("comps", c_void_p), ("SIG", c_void_p), ("meas_idx", c_void_p), ("X", c_void_p * 2),
                ("T", c_void_p), ("mc", c_void_p), ("ms", c_void_p), ("rc", c_void_p), ("rs", c_void_p),
                ("amp", c_void_p), ("coef", c_void_p), ("sigma", c_void_p), ("Y", c_void_p),
                ("noisy", c_int64), ("S", c_int64), ("bg", c_void_p), ("slot", c_void_p), ("draw", c_void_p),
                ("zs", c_void_p),
                ("every", c_int64), ("trace_t", c_void_p), ("trace_data", c_void_p), ("header", c_void_p),
                ("next_sample", c_int64), ("sample_steps", c_int64), ("js", c_int64), ("sample_u", c_void_p),
                ("failed", c_void_p), ("nfaults", c_int64), ("faults", c_void_p), ("cur", c_int64),
                ("tmp", c_void_p), ("tmp3", c_void_p), ("bounded", c_int64), ("lo", c_void_p), ("hi", c_void_p),
                ("nusrc", c_int64), ("u_src", c_void_p), ("u_dst", c_void_p), ("washed", c_int64), ("wc", c_void_p),
                ("eta", c_void_p), ("Yw", c_void_p),
                ("nchk", c_int64), ("chk", c_void_p), ("nrec", c_int64), ("rec_cols", c_void_p),
                ("trace_vars", c_void_p),
                ("band", c_int64), ("nd", c_int64), ("kw", c_int64),
                ("L", c_int64), ("ring", c_void_p), ("psum", c_void_p), ("avg", c_void_p),
                ("rpos", c_void_p), ("mlen", c_void_p), ("Mmax", c_void_p), ("f", c_void_p), ("inv_p", c_void_p),
                ("ne", c_void_p), ("inv_scale", c_void_p), ("Q", c_void_p), ("tol", c_double), ("r", c_void_p),
                ("last_out", c_void_p), ("ierr", c_void_p), ("dmax", c_void_p),
                ("dlast", c_void_p), ("ref", c_void_p), ("Ws", c_void_p), ("Ws2", c_void_p), ("As", c_void_p),
                ("Rs2", c_void_p), ("Rmax", c_void_p), ("Rmin", c_void_p),
                ("gwatch", c_int64), ("glim", c_void_p), ("alim", c_void_p), ("gstep", c_void_p), ("gcol", c_void_p),
                ("gok", c_void_p), ("gval", c_void_p),
                ("ntab", c_int64), ("tab_k0", c_int64), ("tab_dst", c_void_p), ("tab_block", c_void_p),
                ("amin", c_double), ("coefb", c_void_p), ("demod", c_int64), ("dc", c_void_p), ("ds", c_void_p),
                ("nonlinear", c_int64), ("law", c_void_p), ("nl_q", c_void_p), ("nl_r", c_void_p),
                ("nl_w", c_void_p), ("nl_c", c_void_p), ("nl_itau", c_void_p), ("anchor", c_void_p),
                ("H", c_void_p), ("sample_avg", c_void_p), ("hlim", c_void_p), ("hstep", c_void_p),
                ("rbeg", c_void_p), ("rend", c_void_p), ("hu", c_void_p), ("mlim", c_void_p),
                ("pu", c_void_p), ("jump", c_void_p), ("jrun", c_void_p), ("jstill", c_void_p),
                ("jlim", c_void_p), ("po", c_void_p), ("delayed", c_int64), ("DL", c_int64), ("dsteps", c_void_p),
                ("dbuf", c_void_p), ("costed", c_int64), ("cost_idx", c_void_p), ("csum", c_void_p)]


def _build(header: str | None = None) -> Path:
    """The generic library (the step loop and the slaves' compiled forms), or with ``header`` a
    loop specialised to one ensemble structure (the step loop alone); cached by content."""
    sources = SOURCES if header is None else (SOURCE,)
    src = b"\0".join(p.read_bytes() for p in sources) + (header or "").encode()
    cflags, libs = _numpy_random()
    key = hashlib.sha256(src + repr((CFLAGS, cflags, libs, np.__version__)).encode()).hexdigest()[:16]
    target = cache_dir() / (f"stepper-{key}.so" if header is None else f"stepper-spec-{key}.so")
    if target.is_file():
        return target
    cc = shutil.which(os.environ.get("CC", "gcc"))
    if not cc:
        raise RuntimeError(f"no C compiler ('{os.environ.get('CC', 'gcc')}' is not on PATH)")
    target.parent.mkdir(parents=True, exist_ok=True)
    with open(target.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if target.is_file():
            return target
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "stepper.so"
            spec = []
            if header is not None:
                h = Path(tmp) / "nesc_spec.h"
                h.write_text(header)
                spec = ["-DNESC_SPEC", "-include", str(h)]
            proc = subprocess.run([cc, *CFLAGS, *cflags, *spec, "-o", str(out), *map(str, sources), *libs, "-lm"],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"compiling {', '.join(p.name for p in sources)} failed: {proc.stderr.strip()}")
            part = target.with_suffix(".part")
            shutil.copyfile(out, part)
            os.replace(part, target)
    return target


def spec_header(ens) -> str:
    """The ensemble's structure as C constants (what _stepper.c's SPEC macros read): the plan's
    content (and the analysis' flags), so that one compiled loop serves every ensemble of a plan."""
    def table(name: str, values) -> str:
        vals = [int(v) for v in values] or [0]           # C has no empty arrays; the count is 0 then
        return f"static const int64_t spec_{name}[{len(vals)}] = {{{', '.join(map(str, vals))}}};"

    consts = {"N": ens.n, "W": ens.W, "S": ens.n_slots, "NHELD": len(ens.held_src), "NUSRC": len(ens.u_src),
              "BOUNDED": int(ens.bounded), "WASHED": int(ens.washed), "NOISY": int(ens.noisy),
              "NCHK": len(ens.chk_cols), "NREC": len(ens.rec_cols), "BAND": int(ens.metrics.band),
              "ND": ens.metrics.d}
    lines = ["#include <stdint.h>"] + [f"#define SPEC_{k} {v}" for k, v in consts.items()]
    lines += [table("held_src", ens.held_src), table("held_dst", ens.held_dst), table("u_src", ens.u_src),
              table("u_dst", ens.u_dst), table("meas", ens.meas_idx), table("slot", ens.noise_slot),
              table("chk", ens.chk_cols), table("rec", ens.rec_cols)]
    return "\n".join(lines) + "\n"


_specs: dict[str, object] = {}


def specialized(ens):
    """The step loop built for this ensemble's structure (compiled once per structure, then
    cached), or None: then the generic loop runs (NESC_COSIM_SPECIALIZE=0 asks for that)."""
    if os.environ.get("NESC_COSIM_SPECIALIZE", "1") == "0" or not available():
        return None
    header = spec_header(ens)
    lib = _specs.get(header)
    if lib is None:
        try:
            lib = _load(_build(header))
        except Exception as exc:  # noqa: BLE001 - the generic loop does the same, a little slower
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            print(f"nesc-cosim: note: no specialised step loop ({first}); the generic one runs", file=sys.stderr)
            lib = False
        _specs[header] = lib
    return lib or None


def _load(path: Path):
    lib = ctypes.CDLL(str(path))
    lib.nesc_run.argtypes = [POINTER(Ctx), c_int64, c_int64]
    lib.nesc_run.restype = c_int64
    return lib


def available() -> bool:
    global _lib, _why
    if _lib is None and _why is None:
        try:
            _lib = _load(_build())
        except Exception as exc:  # noqa: BLE001 - any failure means: use the plain path
            _why = str(exc)
            print(f"nesc-cosim: warning: compiled engine unavailable ({_why}); using the plain Python path",
                  file=sys.stderr)
    return _lib is not None


def library():
    """The loaded library (its slave adapters are handed to the FMU slaves), or None."""
    return _lib if available() else None


def why_not() -> str:
    return _why or ""


def run(ctx: Ctx, k0: int, k1: int, lib=None) -> int:
    return (lib or _lib).nesc_run(ctypes.byref(ctx), k0, k1)


_capsule_pointer = ctypes.pythonapi.PyCapsule_GetPointer
_capsule_pointer.restype, _capsule_pointer.argtypes = c_void_p, [ctypes.py_object, ctypes.c_char_p]


def bitgen_pointers(rngs) -> list[int]:
    """Each Generator's bitgen_t * (what numpy's C random API draws from), read from the bit
    generator's capsule: its .ctypes view builds ctypes callbacks first (7 us a Generator)."""
    return [_capsule_pointer(r.bit_generator.capsule, b"BitGenerator") for r in rngs]


def _p(a: np.ndarray) -> int:
    assert a.flags.c_contiguous or a.ndim == 0, "compiled engine needs contiguous arrays"
    return a.ctypes.data


# Comp's layout as a numpy record (every field 8 bytes, no padding): the table of a large ensemble
# is made from plain tuples in one call (a ctypes Comp per instance cost 5 us each: 20 ms at K = 1000)
COMP = np.dtype([(name, np.int64 if t is c_int64 else np.uint64) for name, t in Comp._fields_])
assert COMP.itemsize == ctypes.sizeof(Comp)


def _comp_table(ens, keep: list) -> np.ndarray:
    """One Comp per instance in stepping order (group-major, member-minor)."""
    rows = []
    for g, (idx, _, comps) in enumerate(ens.groups):
        if not comps:
            continue
        src = np.ascontiguousarray(idx, dtype=np.int64)
        keep.append(src)
        _, _, _, _, _, _, _, vin, nin, _, vout, nout, _, _, _ = comps[0]   # a group shares its variables
        vin, src, vout = ctypes.addressof(vin), src.ctypes.data, ctypes.addressof(vout)
        addr = [c[14].compiled(_lib) for c in comps]
        rows += [(h, set_real, do_step, get_real, vin, nin, c[9], src, vout, nout, c[12], c[2], g, term or 0)
                 for c, (h, set_real, do_step, get_real, term) in zip(comps, addr)]
    table = np.array(rows or [(0,) * len(COMP.names)], dtype=COMP)
    keep.append(table)
    return table


def context(ens, trace, samples) -> tuple[Ctx, list]:
    """A Ctx over the ensemble's arrays; the list keeps every buffer alive."""
    sc, K, n = ens.sc, ens.K, ens.n
    keep: list = []
    flat = [c for _, _, comps in ens.groups for c in comps]
    comps = _comp_table(ens, keep)
    ens._comp_list = flat
    meas = np.ascontiguousarray(ens.meas_idx, dtype=np.int64)
    Y, tmp, tmp3 = ens.Y, np.zeros((K, n)), np.zeros((3, K, n))
    failed = np.zeros(K, np.int64)
    ens._fault_buf = np.zeros((K, 5), np.int64)
    keep += [comps, meas, Y, tmp, tmp3, failed]
    ctx = Ctx()
    ctx.K, ctx.n, ctx.W, ctx.ncomp = K, n, ens.W, len(flat)
    held_src = np.ascontiguousarray(ens.held_src, dtype=np.int64)
    held_dst = np.ascontiguousarray(ens.held_dst, dtype=np.int64)
    keep += [held_src, held_dst]
    ctx.nheld, ctx.held_src, ctx.held_dst = len(held_src), _p(held_src), _p(held_dst)
    ctx.strict, ctx.retries = int(ens.strict), sc.max_discard_retries
    ctx.t0, ctx.h = sc.start_time, sc.step
    ctx.comps, ctx.SIG, ctx.meas_idx = comps.ctypes.data, _p(ens.SIG), _p(meas)
    ctx.X[0], ctx.X[1] = _p(ens.X[0]), _p(ens.X[1])
    ctx.T = _p(ens.T)
    ctx.mc, ctx.ms = _p(ens.mu[0]), _p(ens.mu[1])
    ctx.rc, ctx.rs = _p(ens.rot[0]), _p(ens.rot[1])
    ctx.amp, ctx.coef, ctx.sigma = _p(ens.amp), _p(ens.coef), _p(ens.sigma)
    ctx.Y = _p(Y)
    ctx.noisy, ctx.S = int(ens.noisy), ens.n_slots
    bg = (c_void_p * K)(*bitgen_pointers(ens.rngs))
    slot = np.ascontiguousarray(ens.noise_slot, dtype=np.int64)
    draw = np.ascontiguousarray(ens.draw, dtype=np.int64)
    zs = np.zeros((K, ens.n_slots))
    keep += [bg, slot, draw, zs, ens.rngs]   # the Generators own the states C draws from
    ctx.bg, ctx.slot, ctx.draw, ctx.zs = ctypes.addressof(bg), _p(slot), _p(draw), _p(zs)
    ctx.every = sc.record.every
    ctx.trace_t, ctx.trace_data, ctx.header = trace.t.ctypes.data, trace.data.ctypes.data, trace.header.ctypes.data
    ctx.next_sample, ctx.sample_steps, ctx.js = samples.next, samples.steps, samples.js
    ctx.sample_u, ctx.sample_avg = _p(samples.u), _p(samples.avg)
    ctx.failed, ctx.nfaults, ctx.faults = _p(failed), 0, _p(ens._fault_buf)
    ctx.cur, ctx.tmp, ctx.tmp3 = 0, _p(tmp), _p(tmp3)
    u_src = np.ascontiguousarray(ens.u_src, dtype=np.int64)
    u_dst = np.ascontiguousarray(ens.u_dst, dtype=np.int64)
    Yw = np.zeros((K, n))
    keep += [u_src, u_dst, Yw]
    ctx.bounded, ctx.lo, ctx.hi = int(ens.bounded), _p(ens.lo), _p(ens.hi)
    ctx.nusrc, ctx.u_src, ctx.u_dst = len(u_src), _p(u_src), _p(u_dst)
    ctx.washed, ctx.wc, ctx.eta, ctx.Yw = int(ens.washed), _p(ens.wc), _p(ens.eta), _p(Yw)
    chk = np.ascontiguousarray(ens.chk_cols, dtype=np.int64)
    rec = np.ascontiguousarray(ens.rec_cols, dtype=np.int64)
    keep += [chk, rec]
    ctx.nchk, ctx.chk, ctx.nrec, ctx.rec_cols = len(chk), _p(chk), len(rec), _p(rec)
    ctx.trace_vars = trace.vars.ctypes.data
    _metrics(ctx, ens.metrics)
    from .master import BOUND_DITHER_FLOOR, NOISE_BLOCK

    tab_dst = np.ascontiguousarray(ens.plan.tab_dst, dtype=np.int64)
    ens._tab_block = np.zeros((NOISE_BLOCK, max(1, len(tab_dst))))
    keep += [tab_dst]
    ctx.ntab, ctx.tab_k0, ctx.tab_dst, ctx.tab_block = len(tab_dst), 0, _p(tab_dst), _p(ens._tab_block)
    ens._coefb = np.zeros((K, n))
    ctx.amin, ctx.coefb = BOUND_DITHER_FLOOR, _p(ens._coefb)
    ctx.demod, ctx.dc, ctx.ds = int(ens.plan.demodulated), _p(ens.plan.demod[0]), _p(ens.plan.demod[1])
    pl = ens.plan
    ctx.nonlinear, ctx.law, ctx.anchor, ctx.H = int(pl.nonlinear), _p(pl.law), _p(pl.anchor), _p(ens.H)
    for name in ("nl_q", "nl_r", "nl_w", "nl_c", "nl_itau"):
        setattr(ctx, name, _p(getattr(pl, name)))
    ctx.delayed, ctx.DL, ctx.dsteps, ctx.dbuf = int(pl.delayed), pl.DL, _p(pl.dsteps), _p(ens.dbuf)
    cost_idx = np.ascontiguousarray(pl.cost_cols, dtype=np.int64)
    ctx.costed, ctx.cost_idx, ctx.csum = int(ens.metrics.costed.any()), _p(cost_idx), _p(ens.metrics.csum)
    keep.append(cost_idx)
    ctx.gwatch = int(bool((ens.gstep < 0).any()) and len(chk) > 0)
    for name in ("glim", "alim", "gstep", "gcol", "gok", "gval", "hlim", "hstep", "hu", "mlim", "pu", "jump", "jrun",
                 "jstill", "jlim", "po"):
        setattr(ctx, name, _p(getattr(ens, name)))
    return ctx, keep


def _metrics(ctx: Ctx, mt) -> None:
    """The full-rate analysis' arrays (metrics.Metrics owns them; the loop updates them in place)."""
    ctx.band, ctx.nd, ctx.kw, ctx.L = int(mt.band), mt.d, mt.kw, mt.L
    ctx.tol = mt.tol
    for name in ("ring", "psum", "avg", "rpos", "rbeg", "rend", "mlen", "Mmax", "f", "inv_p", "ne", "inv_scale", "Q", "r", "last_out", "ierr", "dmax", "dlast", "ref", "Ws", "Ws2", "As", "Rs2", "Rmax", "Rmin"):
        setattr(ctx, name, _p(getattr(mt, name)))


def run_compiled(plan, st, trace, samples):
    """The compiled engine (nesc_cosim/_stepper.c): the plain engine's step, in slices of
    master.NOISE_BLOCK steps (between slices Python words faults and notices an interrupt); noise
    is drawn inside, in C. Advances the state ``st`` (an Ensemble's) by the plan; returns (steps
    done, the time reached, status, message)."""
    from .master import run_through

    return run_through(compiled_steps(plan, st, trace, samples))


def compiled_steps(plan, st, trace, samples, pause: int = -1):
    """The compiled engine as a generator, as master.plain_steps is the plain one: before step
    ``pause`` it yields (step, which state buffer is current) and takes the next step to pause
    before (stepping.Simulation). A slice ends at a pause, so the C loop runs the same steps in the
    same order: the numbers are those of an unbroken run."""
    from .master import NOISE_BLOCK
    from .plan import table_values
    from .plant import FMUError

    sc = plan.sc
    N = sc.n_steps
    ctx, keep = context(st, trace, samples)
    lib = specialized(st)         # the loop built for this structure, or None: the generic one
    k, status, message = 0, "ok", ""
    try:
        while k < N:
            if k == pause:
                pause = yield k, int(ctx.cur)
            k1 = min(N, k + NOISE_BLOCK, pause if pause > k else N)
            if ctx.ntab:           # the table inputs over this slice, as the plain engine fills them
                table_values(plan, k, k1, st._tab_block)
                ctx.tab_k0 = k
            done = run(ctx, k, k1, lib)
            stopped = k + done < k1      # a strict fault stopped the slice
            k = k + done
            st.faults.word_compiled(ctx.nfaults, st._fault_buf, st._comp_list)   # raises for a strict fault
            if stopped or (k < N and k % NOISE_BLOCK == 0 and st.faults.all_failed()):
                break
    except FMUError as exc:
        status, message = "failed", str(exc)
    except KeyboardInterrupt:
        k = int(trace.header[1])
        status, message = "interrupted", f"interrupted by the user at t = {sc.start_time + k * sc.step:g} s"
    finally:
        if ctx.cur:                # keep the current state first, as the plain engine does
            st.X.reverse()
            ctx.cur = 0
        samples.next, samples.js = ctx.next_sample, ctx.js
    del keep
    return k, sc.start_time + k * sc.step, status, message
