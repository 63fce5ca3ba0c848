"""The fixed-step master: an ensemble of K lockstep runs of one scenario.

Each communication step k (t_k = t0 + k h):
1. every agent emits its applied action u + a cos(2 pi kappa t_k);
2. the master sets the FMU inputs (agents' actions and, Jacobi, the outputs of
   the previous step along connections; Gauss-Seidel, the newest outputs),
   calls fmi2DoStep(t_k, h) on every instance and reads the outputs;
3. every agent receives the measurement its own applied action produced (plus
   its noise sample), demodulated with the same dither value, and advances its
   state exactly over the step (see controllers.py).

Everything is resolved before the loop: the signal row ``SIG`` of each member
holds [applied actions | outputs of every instance], instance inputs are one
``np.take`` away, and every FMI call gets raw pointers into these arrays.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass, field

import numpy as np

from . import controllers, plant
from .plant import STATUS, FMUError
from .scenario import Scenario

FIELDS = ("u", "z", "xi", "applied", "measured")
NOISE_BLOCK = 4096
FN = ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal")
HEADER = 8  # int64 words before the trace arrays: rows, step, crumb, ...


def n_rows(sc: Scenario) -> int:
    return (sc.n_steps - 1) // sc.record.every + 2


class Trace:
    """The recorded rows of a run, in one buffer (shared memory when supervised):
    a header (rows written, current step, breadcrumb), the time column and the
    data (rows, K, agents, FIELDS)."""

    def __init__(self, rows: int, K: int, n: int, buffer=None):
        self.shape = (rows, K, n, len(FIELDS))
        size = self.nbytes(rows, K, n)
        self.buf = np.zeros(size, np.uint8) if buffer is None else np.frombuffer(buffer, np.uint8, size)
        self.header = self.buf[: HEADER * 8].view(np.int64)
        self.t = self.buf[HEADER * 8: HEADER * 8 + rows * 8].view(np.float64)
        self.data = self.buf[HEADER * 8 + rows * 8:].view(np.float64).reshape(self.shape)

    @staticmethod
    def nbytes(rows: int, K: int, n: int) -> int:
        return 8 * (HEADER + rows + rows * K * n * len(FIELDS))

    @property
    def rows(self) -> int:
        return int(self.header[0])

    def column(self, name: str) -> np.ndarray:
        """(rows written, K, agents) of one field."""
        return self.data[: self.rows, :, :, FIELDS.index(name)]


class Samples:
    """u of every agent at the analysis times: every ``every`` seconds over the
    last ``window`` seconds, the last sample at the stop time (the paper's noise
    study samples the last 250 s every 1 s)."""

    def __init__(self, sc: Scenario, K: int, every: float, window: float | None = None):
        window = sc.analysis_window if window is None else window
        steps = round(every / sc.step)
        if steps < 1 or abs(steps * sc.step - every) > 1e-9 * every:
            raise ValueError(f"sampling interval {every} s is not a whole number of steps of {sc.step} s")
        count = min(int(round(window / every)), sc.n_steps // steps)
        self.steps, self.count = steps, count
        self.first = sc.n_steps - (count - 1) * steps
        self.t = sc.start_time + sc.step * (self.first + steps * np.arange(count))
        self.u = np.full((count, K, len(sc.agents)), np.nan)


@dataclass
class Result:
    status: str                       # "ok", "failed", "interrupted"
    message: str = ""
    steps: int = 0                    # communication steps completed
    time: float = 0.0                 # simulation time reached
    final: dict[str, np.ndarray] = field(default_factory=dict)   # z, u, xi: (K, agents)
    failed: list[str | None] = field(default_factory=list)       # per member: message or None


def _same_structure(members: list[Scenario]) -> None:
    a = members[0]
    for b in members[1:]:
        if ([(f.name, f.path) for f in a.fmus] != [(f.name, f.path) for f in b.fmus]
                or [(x.name, x.algorithm, x.drives, x.measures) for x in a.agents]
                != [(x.name, x.algorithm, x.drives, x.measures) for x in b.agents]
                or a.connections != b.connections
                or (a.start_time, a.step, a.n_steps, a.scheme, a.record.every)
                != (b.start_time, b.step, b.n_steps, b.scheme, b.record.every)):
            raise ValueError("the members of an ensemble must share FMUs, agents, connections, step and stop time")


class Ensemble:
    """K instances of every FMU of a scenario and K controller banks, stepped together."""

    def __init__(self, members: list[Scenario], *, strict: bool = True):
        _same_structure(members)
        self.members, self.strict = members, strict
        sc = self.sc = members[0]
        K, n = self.K, self.n = len(members), len(sc.agents)
        self.instances: list[plant.Instance] = []

        # ---- signal layout: [applied actions of the agents | outputs of each FMU instance]
        out_vars: list[list] = [[] for _ in sc.fmus]
        spec_index = {f.name: i for i, f in enumerate(sc.fmus)}
        for r in [a.measures for a in sc.agents] + [c.src for c in sc.connections]:
            lst = out_vars[spec_index[r.instance]]
            if r not in lst:
                lst.append(r)
        col, self.col_names = {}, [f"{a.name} (applied)" for a in sc.agents]
        w = n
        for i, lst in enumerate(out_vars):
            for r in lst:
                col[str(r)] = w
                self.col_names.append(str(r))
                w += 1
        self.W = w
        in_vars: list[list] = [[] for _ in sc.fmus]
        for j, a in enumerate(sc.agents):
            for r in a.drives:
                in_vars[spec_index[r.instance]].append((r, j))
        for c in sc.connections:
            in_vars[spec_index[c.dst.instance]].append((c.dst, col[str(c.src)]))

        self.SIG = np.zeros((K, w))
        self.IN = [np.zeros((K, len(v))) for v in in_vars]
        self.in_idx = [np.array([s for _, s in v], dtype=np.intp) for v in in_vars]
        self.meas_idx = np.array([col[str(a.measures)] for a in sc.agents], dtype=np.intp)
        self.out_cols = (n, w)

        # ---- FMU instances, K per scenario FMU, initialised with each member's parameters
        self.groups = []
        code = 0
        try:
            for i, f in enumerate(sc.fmus):
                lib = plant.library(f.path)
                vin = (ctypes.c_uint * max(1, len(in_vars[i])))(*[r.vr for r, _ in in_vars[i]])
                vout = (ctypes.c_uint * max(1, len(out_vars[i])))(*[r.vr for r in out_vars[i]])
                nin, nout = len(in_vars[i]), len(out_vars[i])
                col0 = col[str(out_vars[i][0])] if nout else 0
                comps = []
                for k, m in enumerate(members):
                    name = f.name if K == 1 else f"{f.name}[{k}]"
                    inst = plant.Instance(lib, name)
                    self.instances.append(inst)
                    inst.initialize(m.start_time, m.stop_time, m.fmus[i].parameters)
                    pin = self.IN[i].ctypes.data + k * nin * 8
                    pout = self.SIG.ctypes.data + (k * w + col0) * 8
                    comps.append((code, name, k, lib.set_real, lib.do_step, lib.get_real, inst.c,
                                  vin, nin, pin, vout, nout, pout))
                    code += 3
                    if nout:
                        plant._check(lib.get_real(inst.c, vout, nout, pout), name, "fmi2GetReal", m.start_time)
                self.groups.append((self.in_idx[i], self.IN[i], comps))
        except BaseException:
            self.close()
            raise
        self.codes = {c[0]: c[1] for g in self.groups for c in g[2]}

        # ---- controllers, as arrays over (member, agent)
        h, integ = sc.step, sc.integrator
        self.T = np.array([[controllers.transition(a, h, integ) for a in m.agents] for m in members])
        self.T = self.T.reshape(K, n, 3, 4)
        init = np.array([[[a.z0, a.u0, a.xi0, 0.0] for a in m.agents] for m in members]).reshape(K, n, 4, 1)
        self.S = [init.copy(), init.copy()]
        self.omega = np.array([[controllers.omega(a) for a in m.agents] for m in members])
        self.amp = np.array([[a.a for a in m.agents] for m in members])
        self.coef = np.array([[controllers.demodulation_gain(a) for a in m.agents] for m in members])
        self.sigma = np.array([[a.noise_sigma for a in m.agents] for m in members])
        self.noisy = bool(self.sigma.any())
        self.rngs = [np.random.default_rng(m.seed) for m in members]
        self.failed: list[str | None] = [None] * K

    # ------------------------------------------------------------------ run --
    def run(self, trace: Trace | None = None, samples: Samples | None = None) -> Result:
        sc, K, n = self.sc, self.K, self.n
        t0, h, N = sc.start_time, sc.step, sc.n_steps
        every = sc.record.every
        if trace is None:
            trace = Trace(n_rows(sc), K, n)
        hdr, tcol, D = trace.header, trace.t, trace.data
        SIG, groups, meas_idx = self.SIG, self.groups, self.meas_idx
        gauss_seidel = sc.scheme == "gauss-seidel"
        outs = SIG[:, self.out_cols[0]: self.out_cols[1]]
        applied = SIG[:, :n]
        Y = np.zeros((K, n))
        mu, ph, tmp = np.zeros((K, n)), np.zeros((K, n)), np.zeros((K, n))
        omega, amp, coef, sigma, T = self.omega, self.amp, self.coef, self.sigma, self.T
        Sa, Sb = self.S
        views = {id(S): (S[:, :, 0, 0], S[:, :, 1, 0], S[:, :, 2, 0], S[:, :, 3, 0], S[:, :, :3, :])
                 for S in (Sa, Sb)}
        noisy, block = self.noisy, np.zeros((NOISE_BLOCK, K, n))
        take, mul, add, cos, matmul = np.take, np.multiply, np.add, np.cos, np.matmul
        isfinite = math.isfinite
        retries = sc.max_discard_retries
        r = 0
        k = 0
        t = t0
        status, message = "ok", ""
        if samples is not None:
            next_sample, sample_steps, sample_u = samples.first, samples.steps, samples.u
        else:
            next_sample, sample_steps, sample_u = -1, 0, None
        js = 0
        try:
            for k in range(N):
                t = t0 + k * h
                hdr[1] = k
                Za, Ua, XIa, Fa, _ = views[id(Sa)]
                mul(omega, t, out=ph)
                cos(ph, out=mu)
                mul(amp, mu, out=tmp)
                add(Ua, tmp, out=applied)
                if not gauss_seidel:
                    for idx, IN, _ in groups:
                        take(SIG, idx, axis=1, out=IN)
                for idx, IN, comps in groups:
                    if gauss_seidel:
                        take(SIG, idx, axis=1, out=IN)
                    for code, name, m, set_real, do_step, get_real, c, vin, nin, pin, vout, nout, pout in comps:
                        hdr[2] = code
                        if set_real(c, vin, nin, pin) > 1:
                            self._fault(m, name, "fmi2SetReal", t, "returned an error status")
                            continue
                        hdr[2] = code + 1
                        st = do_step(c, t, h, 1)
                        if st > 1:
                            st = self._retry(st, do_step, c, t, h, retries)
                            if st > 1:
                                self._fault(m, name, "fmi2DoStep", t, self._status_text(st, retries))
                                continue
                        hdr[2] = code + 2
                        if get_real(c, vout, nout, pout) > 1:
                            self._fault(m, name, "fmi2GetReal", t, "returned an error status")
                            continue
                hdr[2] = -1
                if not isfinite(outs.sum()):
                    self._nonfinite(t)
                if self._dirty:
                    groups = self._drop_failed()
                take(SIG, meas_idx, axis=1, out=Y)
                if noisy:
                    j = k % NOISE_BLOCK
                    if j == 0:
                        for mm, rng in enumerate(self.rngs):
                            block[:, mm, :] = rng.standard_normal((NOISE_BLOCK, n))
                    mul(sigma, block[j], out=tmp)
                    add(Y, tmp, out=Y)
                mul(coef, Y, out=tmp)
                mul(tmp, mu, out=Fa)
                if k % every == 0:
                    tcol[r] = t
                    Dr = D[r]
                    Dr[:, :, 0] = Ua
                    Dr[:, :, 1] = Za
                    Dr[:, :, 2] = XIa
                    Dr[:, :, 3] = applied
                    Dr[:, :, 4] = Y
                    r += 1
                    hdr[0] = r
                if k == next_sample:
                    sample_u[js] = Ua
                    js += 1
                    next_sample += sample_steps
                matmul(T, Sa, out=views[id(Sb)][4])
                Sa, Sb = Sb, Sa
            else:
                k = N
                t = t0 + N * h
                if next_sample == N:
                    sample_u[js] = views[id(Sa)][1]
        except FMUError as exc:
            status, message = "failed", str(exc)
        except KeyboardInterrupt:
            status, message = "interrupted", f"interrupted by the user at t = {t:g} s"
        # the state reached (after the last completed update) as a final row
        Za, Ua, XIa, _, _ = views[id(Sa)]
        if status == "ok":
            tcol[r] = t
            D[r, :, :, 0], D[r, :, :, 1], D[r, :, :, 2] = Ua, Za, XIa
            D[r, :, :, 3:] = np.nan
            r += 1
            hdr[0] = r
        self.S = [Sa, Sb]
        return Result(status=status, message=message, steps=k, time=t,
                      final={"z": Za.copy(), "u": Ua.copy(), "xi": XIa.copy()}, failed=list(self.failed))

    # ------------------------------------------------------------- faults --
    _dirty = False

    @staticmethod
    def _retry(st: int, do_step, c, t: float, h: float, retries: int) -> int:
        """A discarded step is tried again, a bounded number of times."""
        n = 0
        while st == 2 and n < retries:
            st = do_step(c, t, h, 1)
            n += 1
        return st

    @staticmethod
    def _status_text(st: int, retries: int) -> str:
        name = STATUS[st] if 0 <= st < len(STATUS) else str(st)
        if st == 2:
            return f"returned Discard {retries + 1} times in a row (max_discard_retries = {retries})"
        return f"returned {name}"

    def _fault(self, member: int, name: str, function: str, t: float, detail: str) -> None:
        err = FMUError(name, function, t, detail)
        if self.strict:
            raise err
        self.failed[member] = str(err)
        self._dirty = True

    def _drop_failed(self) -> list:
        """Ensemble mode: a failed member's instances are stepped no more and its agents go quiet."""
        dead = {m for m, msg in enumerate(self.failed) if msg is not None}
        self.groups = [(idx, IN, [c for c in comps if c[2] not in dead]) for idx, IN, comps in self.groups]
        for m in dead:
            self.SIG[m, :] = 0.0
            self.coef[m, :] = 0.0
            self.amp[m, :] = 0.0
        self._dirty = False
        return self.groups

    def _nonfinite(self, t: float) -> None:
        bad = np.argwhere(~np.isfinite(self.SIG[:, self.n:]))
        for m, j in bad:
            colname = self.col_names[self.n + j]
            inst = colname.split(".", 1)[0]
            name = inst if self.K == 1 else f"{inst}[{m}]"
            applied_ok = np.isfinite(self.SIG[m, : self.n]).all()
            detail = (f"gave a non-finite output {colname} = {float(self.SIG[m, self.n + j])!r}"
                      + ("" if applied_ok else " (the applied actions were not finite: a controller diverged)"))
            self._fault(m, name, "fmi2DoStep", t, detail)

    def close(self) -> None:
        for inst in self.instances:
            try:
                inst.free()
            except Exception:  # noqa: BLE001 - freeing after a fault must not hide the fault
                pass
        self.instances = []


def simulate(members: list[Scenario] | Scenario, *, strict: bool = True,
             samples: Samples | None = None) -> tuple[Result, Trace]:
    """Run one scenario, or an ensemble of members, in this process."""
    members = [members] if isinstance(members, Scenario) else list(members)
    ens = Ensemble(members, strict=strict)
    try:
        trace = Trace(n_rows(members[0]), len(members), len(members[0].agents))
        return ens.run(trace, samples), trace
    finally:
        ens.close()
