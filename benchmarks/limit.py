"""The limit row: benchmarks/limit_loop.c (built here with gcc, not shipped) run over FMU
instances and controller arrays set up exactly as nesc-cosim's master sets them up (an Ensemble
that is built but not run), so that both start from the same state and must end bit-identical."""

from __future__ import annotations

import ctypes
import subprocess
import tempfile
from ctypes import POINTER, c_double, c_int64, c_void_p
from pathlib import Path

import numpy as np

from nesc_cosim import fastpath, master

_lib = None


class Limit(ctypes.Structure):
    _fields_ = [("K", c_int64), ("N", c_int64), ("t0", c_double), ("h", c_double),
                ("prod", c_void_p), ("market", c_void_p),
                ("p_set", c_void_p), ("m_set", c_void_p), ("p_step", c_void_p), ("m_step", c_void_p),
                ("p_get", c_void_p), ("m_get", c_void_p),
                ("p_vin", c_void_p), ("p_vout", c_void_p), ("m_vin", c_void_p), ("m_vout", c_void_p),
                ("X", c_void_p), ("Xn", c_void_p), ("T", c_void_p), ("mc", c_void_p), ("ms", c_void_p),
                ("rc", c_void_p), ("rs", c_void_p), ("amp", c_void_p), ("coef", c_void_p), ("sigma", c_void_p),
                ("bg", c_void_p), ("buf", c_void_p),
                ("kw", c_int64), ("band", c_int64), ("tol", c_double),
                ("ring", c_void_p), ("psum", c_void_p), ("avg", c_void_p), ("rpos", c_void_p),
                ("rbeg", c_void_p), ("rend", c_void_p), ("mlen", c_void_p),
                ("Mmax", c_void_p), ("f", c_void_p), ("inv_p", c_void_p), ("ne", c_void_p), ("inv_scale", c_void_p),
                ("last_out", c_void_p), ("ierr", c_void_p), ("dmax", c_void_p), ("dlast", c_void_p),
                ("ref", c_void_p), ("Ws", c_void_p), ("Ws2", c_void_p), ("As", c_void_p), ("Rs2", c_void_p),
                ("Rmax", c_void_p), ("Rmin", c_void_p), ("L", c_int64), ("csum", c_void_p)]

METRIC_ARRAYS = ("ring", "psum", "avg", "rpos", "rbeg", "rend", "mlen", "Mmax", "f", "inv_p", "ne", "inv_scale", "last_out", "ierr",
                 "dmax", "dlast", "ref", "Ws", "Ws2", "As", "Rs2", "Rmax", "Rmin", "csum")


def library():
    global _lib
    if _lib is None:
        cflags, libs = fastpath._numpy_random()
        tmp = Path(tempfile.mkdtemp(prefix="nesc-limit-"))
        so = tmp / "limit_loop.so"
        subprocess.run(["gcc", "-std=gnu11", "-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math",
                        *cflags, "-o", str(so), str(Path(__file__).with_name("limit_loop.c")), *libs, "-lm"],
                       check=True)
        _lib = ctypes.CDLL(str(so))
        _lib.limit_run.argtypes = [POINTER(Limit), c_int64]
        _lib.limit_run.restype = c_double
    return _lib


def market(members, metrics_out: list | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """Runs the members (the fixed-demand market family: fmus producer1..N and market, agents
    producer1..N and a regulator) through the limit loop. Returns (seconds, final u (K x n),
    final z); with ``metrics_out`` (a list), appends the analysis' state (metrics.Metrics)."""
    lib = library()
    ens = master.Ensemble(members, engine="compiled")
    try:
        sc, K, n = ens.sc, ens.K, ens.n
        N = n - 1
        groups = {sc.fmus[i].name: comps for i, (_, _, comps) in zip(sc.order, ens.groups)}
        prods = [groups[f"producer{i + 1}"] for i in range(N)]
        mkt = groups["market"]
        addr = [[c[14].compiled(fastpath.library()) for c in g] for g in prods]     # (handle, set, step, get, _)
        maddr = [c[14].compiled(fastpath.library()) for c in mkt]
        prod = (c_void_p * (K * N))(*[addr[i][m][0] for m in range(K) for i in range(N)])
        mark = (c_void_p * K)(*[a[0] for a in maddr])
        X = np.ascontiguousarray(ens.X[0].copy())
        Xn = np.zeros_like(X)
        mc, ms = ens.mu[0].copy(), ens.mu[1].copy()
        buf = np.zeros((K, N + 2))
        bg = (c_void_p * K)(*fastpath.bitgen_pointers(ens.rngs)) if ens.noisy else None
        keep = [prod, mark, X, Xn, mc, ms, buf, bg, ens.rngs]
        L = Limit()
        L.K, L.N, L.t0, L.h = K, N, sc.start_time, sc.step
        L.prod, L.market = ctypes.addressof(prod), ctypes.addressof(mark)
        L.p_set, L.p_step, L.p_get = addr[0][0][1], addr[0][0][2], addr[0][0][3]
        L.m_set, L.m_step, L.m_get = maddr[0][1], maddr[0][2], maddr[0][3]
        p0, m0 = prods[0][0], mkt[0]
        assert p0[8] == 2 and p0[11] == 1 and m0[8] == n and m0[11] == 1, "not the fixed-demand market's wiring"
        L.p_vin, L.p_vout = ctypes.addressof(p0[7]), ctypes.addressof(p0[10])
        L.m_vin, L.m_vout = ctypes.addressof(m0[7]), ctypes.addressof(m0[10])
        L.X, L.Xn, L.T = X.ctypes.data, Xn.ctypes.data, ens.T.ctypes.data
        L.mc, L.ms, L.rc, L.rs = mc.ctypes.data, ms.ctypes.data, ens.rot[0].ctypes.data, ens.rot[1].ctypes.data
        L.amp, L.coef, L.sigma = ens.amp.ctypes.data, ens.coef.ctypes.data, ens.sigma.ctypes.data
        L.bg = ctypes.addressof(bg) if bg is not None else None
        L.buf = buf.ctypes.data
        mt = ens.metrics                   # fresh: the Ensemble was built, not run
        assert mt.d == 0, "the limit knows no NE sets"
        L.kw, L.band, L.tol, L.L = mt.kw, int(mt.band), mt.tol, mt.L
        for name in METRIC_ARRAYS:
            setattr(L, name, getattr(mt, name).ctypes.data)
        dt = lib.limit_run(ctypes.byref(L), sc.n_steps)
        if dt < 0:
            raise RuntimeError(f"the limit loop's FMU call failed at step {int(-dt) - 1}")
        cur = X if L.X == X.ctypes.data else Xn
        if metrics_out is not None:
            metrics_out.append(mt)
        del keep
        return dt, cur[1].copy(), cur[0].copy()
    finally:
        ens.close()
