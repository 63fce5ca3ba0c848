"""The fixed-step master: an ensemble of K lockstep runs of one scenario.

Each communication step k (t_k = t0 + k h):
1. every agent emits its applied action u + a cos(2 pi kappa t_k);
2. the master steps the FMU instances in the scenario's order (see
   scenario.stepping_order): for each it sets the inputs (agents' actions, and
   along connections either the source's newest output or, for a delayed
   connection, the value it had at the start of the step), steps it over
   [t_k, t_k + h] and reads its outputs. Every FMU, whatever its standard and
   kind, is stepped in one shape (plant.Slave: set_real, do_step, get_real);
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
from .metrics import Metrics
from .plant import FMUError
from .scenario import FIELDS, Scenario, n_rows  # noqa: F401 - FIELDS and n_rows are used through master too

NOISE_BLOCK = 4096
# The noise stream, by name: version 2 draws, per member and step, one standard normal per noise
# slot whose sigma is non-zero (version 1 drew one for every agent, sigma = 0 included). Part of
# what keys a sweep's stored chunks.
NOISE_STREAM = 2
HEADER = 8  # int64 words before the trace arrays: rows written, step, crumb, phase, rows drained, capacity
H_ROWS, H_STEP, H_CRUMB, H_PHASE, H_DRAINED, H_CAP = range(6)


class Trace:
    """The recorded rows of a run, in one buffer (shared memory when supervised):
    a header (rows written, current step, breadcrumb, phase, rows drained,
    capacity), the time column and the data (capacity, K, agents, FIELDS).

    With a capacity below the run's rows the buffer is a ring: row r lives at
    r % capacity, a consumer (the supervising parent, which streams the rows to
    the recording) marks the rows it has taken in header[H_DRAINED], and the
    engines wait before overwriting a row not yet taken. So a run's memory does
    not grow with its length."""

    def __init__(self, rows: int, K: int, n: int, buffer=None, capacity: int | None = None, R: int = 0):
        cap = rows if capacity is None else max(2, min(rows, capacity))
        self.shape = (cap, K, n, len(FIELDS))
        size = self.nbytes(cap, K, n, R)
        self.buf = np.zeros(size, np.uint8) if buffer is None else np.frombuffer(buffer, np.uint8, size)
        self.header = self.buf[: HEADER * 8].view(np.int64)
        self.t = self.buf[HEADER * 8: HEADER * 8 + cap * 8].view(np.float64)
        d0 = HEADER * 8 + cap * 8
        d1 = d0 + cap * K * n * len(FIELDS) * 8
        self.data = self.buf[d0:d1].view(np.float64).reshape(self.shape)
        # the recorded FMU variables ([record] variables), R per member and row
        self.vars = self.buf[d1: d1 + cap * K * R * 8].view(np.float64).reshape(cap, K, R)
        self.capacity, self.total = cap, rows
        self.ring = cap < rows
        self.reset()

    def reset(self) -> None:
        self.header[:] = 0
        self.header[H_CAP] = self.capacity

    @staticmethod
    def nbytes(rows: int, K: int, n: int, R: int = 0) -> int:
        return 8 * (HEADER + rows + rows * K * n * len(FIELDS) + rows * K * R)

    @classmethod
    def of(cls, sc: Scenario, K: int = 1, **kw) -> "Trace":
        """The whole trace of a run of ``sc`` (K members), with room for its recorded variables."""
        return cls(n_rows(sc), K, len(sc.agents), R=len(sc.record.variables), **kw)

    @property
    def rows(self) -> int:
        return int(self.header[H_ROWS])

    def column(self, name: str) -> np.ndarray:
        """(rows written, K, agents) of one field (a whole trace, not a ring)."""
        assert not self.ring, "a ring trace is read with take()"
        return self.data[: self.rows, :, :, FIELDS.index(name)]

    def take(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of rows a .. b-1 (times, data, recorded variables), wherever they sit in the ring."""
        idx = np.arange(a, b) % self.capacity
        return self.t[idx].copy(), self.data[idx].copy(), self.vars[idx].copy()

    def wait_for_room(self, r: int) -> None:
        """Block the writer until row r may be written (ring mode: the consumer has taken r - capacity)."""
        import time

        while r - int(self.header[H_DRAINED]) >= self.capacity:
            time.sleep(0.001)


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
        self.next, self.js = self.first, 0    # the next step to sample, samples taken

    @classmethod
    def none(cls, K: int, n: int) -> "Samples":
        s = cls.__new__(cls)
        s.steps, s.count, s.first, s.next, s.js = 0, 0, -1, -1, 0
        s.t, s.u = np.zeros(0), np.zeros((1, K, n))
        return s


@dataclass
class Result:
    status: str                       # "ok", "failed", "interrupted"
    message: str = ""
    steps: int = 0                    # communication steps completed
    time: float = 0.0                 # simulation time reached
    final: dict[str, np.ndarray] = field(default_factory=dict)   # z, u, xi: (K, agents)
    failed: list[str | None] = field(default_factory=list)       # per member: message or None
    metrics: dict[str, np.ndarray] | None = None   # the full-rate analysis (metrics.Metrics.finish), members first


def _same_structure(members: list[Scenario]) -> None:
    a = members[0]
    for b in members[1:]:
        if ([(f.name, f.path) for f in a.fmus] != [(f.name, f.path) for f in b.fmus]
                or [(x.name, x.algorithm, x.drives, x.measures) for x in a.agents]
                != [(x.name, x.algorithm, x.drives, x.measures) for x in b.agents]
                or [(f.kind, f.substeps) for f in a.fmus] != [(f.kind, f.substeps) for f in b.fmus]
                or a.connections != b.connections or a.order != b.order
                or (a.start_time, a.step, a.n_steps, a.scheme, a.record.every)
                != (b.start_time, b.step, b.n_steps, b.scheme, b.record.every)):
            raise ValueError("the members of an ensemble must share FMUs, agents, connections, step and stop time")


class Ensemble:
    """K instances of every FMU of a scenario and K controller banks, stepped together."""

    def __init__(self, members: list[Scenario], *, strict: bool = True, engine: str = "auto"):
        _same_structure(members)
        self.members, self.strict = members, strict
        sc = self.sc = members[0]
        K, n = self.K, self.n = len(members), len(sc.agents)
        self.instances: list[plant.Slave] = []

        # ---- signal layout: [applied actions of the agents | outputs of each FMU instance]
        out_vars: list[list] = [[] for _ in sc.fmus]
        spec_index = {f.name: i for i, f in enumerate(sc.fmus)}
        exchanged = [a.measures for a in sc.agents] + [c.src for c in sc.connections if c.src.causality != "agent"]
        for r in exchanged + list(sc.record.variables):      # recorded variables are read with the outputs
            lst = out_vars[spec_index[r.instance]]
            if r not in lst:
                lst.append(r)
        col, self.col_names = {}, [f"{a.name} (applied)" for a in sc.agents]
        chan = {a.name: j for j, a in enumerate(sc.agents)}
        for c in sc.connections:          # agents' applied actions are the first n columns
            if c.src.causality == "agent" and c.src.name == "applied":
                col[str(c.src)] = chan[c.src.instance[len("agents."):]]
        w = n
        for i, lst in enumerate(out_vars):
            for r in lst:
                col[str(r)] = w
                self.col_names.append(str(r))
                w += 1
        # agents' nominal actions as sources: a column each, written at the start of every step
        u_src, u_dst = [], []
        for c in sc.connections:
            if c.src.causality == "agent" and c.src.name == "u" and str(c.src) not in col:
                col[str(c.src)] = w
                u_src.append(chan[c.src.instance[len("agents."):]])
                u_dst.append(w)
                self.col_names.append(f"{c.src} (nominal action)")
                w += 1
        self.u_src, self.u_dst = np.array(u_src, dtype=np.intp), np.array(u_dst, dtype=np.intp)
        # delayed connections read a copy of their source column made at the start of each step
        held_src, held_dst, held_col = [], [], {}
        for c in sc.connections:
            if c.delayed and str(c.src) not in held_col:
                held_col[str(c.src)] = w
                held_src.append(col[str(c.src)])
                held_dst.append(w)
                self.col_names.append(f"{c.src} (start of step)")
                w += 1
        self.held_src = np.array(held_src, dtype=np.intp)
        self.held_dst = np.array(held_dst, dtype=np.intp)
        self.W = w
        in_vars: list[list] = [[] for _ in sc.fmus]
        for j, a in enumerate(sc.agents):
            for r in a.drives:
                in_vars[spec_index[r.instance]].append((r, j))
        for c in sc.connections:
            in_vars[spec_index[c.dst.instance]].append((c.dst, held_col[str(c.src)] if c.delayed else col[str(c.src)]))

        self.SIG = np.zeros((K, w))
        self.IN = [np.zeros((K, len(v))) for v in in_vars]
        self.in_idx = [np.array([s for _, s in v], dtype=np.intp) for v in in_vars]
        self.meas_idx = np.array([col[str(a.measures)] for a in sc.agents], dtype=np.intp)
        # the exchanged outputs (measured, connected) are checked for finiteness each step; a variable
        # that is only recorded may be what it likes
        self.chk_cols = np.array(sorted({col[str(r)] for r in exchanged}), dtype=np.intp)
        self.rec_cols = np.array([col[str(r)] for r in sc.record.variables], dtype=np.intp)
        self.R = len(self.rec_cols)

        # ---- FMU instances, K per scenario FMU, initialised with each member's parameters
        # groups in stepping order; a comp is one member's instance of one scenario FMU
        self.groups = []
        code = 0
        try:
            for i in sc.order:
                f = sc.fmus[i]
                vin = (ctypes.c_uint * max(1, len(in_vars[i])))(*[r.vr for r, _ in in_vars[i]])
                vout = (ctypes.c_uint * max(1, len(out_vars[i])))(*[r.vr for r in out_vars[i]])
                nin, nout = len(in_vars[i]), len(out_vars[i])
                col0 = col[str(out_vars[i][0])] if nout else 0
                comps = []
                for k, m in enumerate(members):
                    name = f.name if K == 1 else f"{f.name}[{k}]"
                    inst = plant.open_slave(f.path, name, kind=f.kind, logging=f.logging, substeps=f.substeps)
                    self.instances.append(inst)
                    inst.initialize(m.start_time, m.stop_time, m.fmus[i].parameters, m.fmus[i].inputs)
                    pin = self.IN[i].ctypes.data + k * nin * 8
                    pout = self.SIG.ctypes.data + (k * w + col0) * 8
                    set_real, do_step, get_real, handle, term = inst.plain()
                    comps.append((code, name, k, set_real, do_step, get_real, handle,
                                  vin, nin, pin, vout, nout, pout, term, inst))
                    code += 3
                    if nout:
                        plant._check(get_real(handle, vout, nout, pout), name, inst.fn_names[2], m.start_time)
                self.groups.append((self.in_idx[i], self.IN[i], comps))
        except BaseException:
            self.close()
            raise

        # ---- controllers, as arrays over (member, agent); state X = (z, u, xi, F) x K x n
        h, integ = sc.step, sc.integrator
        T = controllers.transitions(members, h, integ)                                          # K n 3 4
        self.T = np.ascontiguousarray(T.transpose(2, 3, 0, 1))                                  # 3 4 K n
        init = np.array([[[a.z0, a.u0, a.xi0, 0.0] for a in m.agents] for m in members])         # K n 4
        self.X = [np.ascontiguousarray(init.transpose(2, 0, 1)), np.zeros((4, K, n))]
        w = np.array([[controllers.omega(a) * h for a in m.agents] for m in members])
        self.rot = (np.cos(w), np.sin(w))              # one step of the oscillator's rotation
        self.mu = (np.ones((K, n)), np.zeros((K, n)))  # mu(0) = (1, 0)
        self.amp = np.array([[a.a for a in m.agents] for m in members])
        self.coef = np.array([[controllers.demodulation_gain(a) for a in m.agents] for m in members])
        self.sigma = np.array([[a.noise_sigma for a in m.agents] for m in members])
        self.noisy = bool(self.sigma.any())
        # a vector agent's actions share one measurement, and so one noise sample per step
        owners = list(dict.fromkeys(a.owner for a in sc.agents))
        self.noise_slot = np.array([owners.index(a.owner) for a in sc.agents], dtype=np.intp)
        self.n_slots = len(owners)
        # nothing is drawn for a slot whose sigma is 0: per member, per step, one standard normal
        # for each noisy slot in order (the stream both engines draw; NOISE_STREAM names it)
        self.draw = np.zeros((K, self.n_slots), dtype=bool)
        for s in range(self.n_slots):
            self.draw[:, s] = (self.sigma[:, self.noise_slot == s] != 0.0).any(axis=1)
        # bounds on the actions (applied action and u kept inside); none: the loop skips the clipping
        self.lo = np.array([[a.u_min for a in m.agents] for m in members])
        self.hi = np.array([[a.u_max for a in m.agents] for m in members])
        self.bounded = bool(np.isfinite(self.lo).any() or np.isfinite(self.hi).any())
        # washout (high-pass) on the measurement: eta += wc (y - eta), the agent demodulates y - eta
        self.wc = np.array([[-math.expm1(-2.0 * math.pi * a.washout * h) if a.washout else 0.0 for a in m.agents]
                            for m in members])
        self.washed = bool(self.wc.any())
        self.eta = np.zeros((K, n))
        # the measurement of the last step (the outputs after initialisation before the first): what a
        # row at t_k records as measured, a value at t_k like every FMU output read at the end of a step
        self.Y = np.ascontiguousarray(self.SIG[:, self.meas_idx])
        self.metrics = Metrics(members)
        self.rngs = [np.random.default_rng(m.seed) for m in members]
        self.failed: list[str | None] = [None] * K
        self.engine = _choose_engine(engine)

    def _noise_block(self, block: np.ndarray, steps: int) -> None:
        """The plain engine's noise for the next ``steps`` steps: the draws the compiled engine makes
        one at a time, made in blocks (the same numbers, the same Generator states after)."""
        slots = np.zeros((steps, self.n_slots))
        for m, rng in enumerate(self.rngs):
            on = self.draw[m]
            slots[:, on] = rng.standard_normal((steps, int(on.sum())))
            slots[:, ~on] = 0.0
            block[:steps, m, :] = slots[:, self.noise_slot]

    # ------------------------------------------------------------------ run --
    def run(self, trace: Trace | None = None, samples: Samples | None = None) -> Result:
        sc = self.sc
        if trace is None:
            trace = Trace.of(sc, self.K)
        if samples is None:
            samples = Samples.none(self.K, self.n)
        k, t, status, message = (self._run_compiled if self.engine == "compiled" else self._run_plain)(trace, samples)
        cur = self.X[0]
        Za, Ua, XIa = cur[0], cur[1], cur[2]
        if status == "ok":     # the final row: the state at the stop time, and what it would apply there
            applied = self.SIG[:, : self.n]
            np.multiply(self.amp, self.mu[0], out=applied)
            np.add(Ua, applied, out=applied)
            if self.bounded:
                np.clip(applied, self.lo, self.hi, out=applied)
            self._trace_row(trace, t, Za, Ua, XIa)
            with np.errstate(all="ignore"):
                self.metrics.step(k, Ua)
            if samples.next == sc.n_steps:
                samples.u[samples.js] = Ua
        metrics = self.metrics.finish(k)
        return Result(status=status, message=message, steps=k, time=t,
                      final={"z": Za.copy(), "u": Ua.copy(), "xi": XIa.copy()}, failed=list(self.failed),
                      metrics=metrics)

    def _trace_row(self, trace: Trace, t: float, Za, Ua, XIa) -> None:
        """One row: the state at t, the applied action at t, the last measurement and the FMU
        outputs as they are at t (read at the end of the step that ended at t)."""
        r = trace.rows
        if trace.ring:
            trace.wait_for_room(r)
        r_at = r % trace.capacity
        trace.t[r_at] = t
        Dr = trace.data[r_at]
        Dr[:, :, 0], Dr[:, :, 1], Dr[:, :, 2] = Ua, Za, XIa
        Dr[:, :, 3] = self.SIG[:, : self.n]
        Dr[:, :, 4] = self.Y
        if self.R:
            np.take(self.SIG, self.rec_cols, axis=1, out=trace.vars[r_at])
        trace.header[0] = r + 1

    def _run_plain(self, trace: Trace, samples: Samples):
        """The reference path: numpy over (member, agent), one ctypes call per FMI call."""
        sc, K, n = self.sc, self.K, self.n
        t0, h, N = sc.start_time, sc.step, sc.n_steps
        every = sc.record.every
        hdr, tcol, D = trace.header, trace.t, trace.data
        ring, cap = trace.ring, trace.capacity
        SIG, groups, meas_idx = self.SIG, self.groups, self.meas_idx
        held_src, held_dst = self.held_src, self.held_dst
        held = len(held_src) > 0
        u_src, u_dst = self.u_src, self.u_dst
        u_sources = len(u_src) > 0
        bounded, lo, hi, clip = self.bounded, self.lo, self.hi, np.clip
        washed, wc, eta = self.washed, self.wc, self.eta
        on = wc > 0.0
        Yw, dw = np.zeros((K, n)), np.zeros((K, n))
        chk_cols, outs = self.chk_cols, np.zeros((K, len(self.chk_cols)))
        R, rec_cols, VR = self.R, self.rec_cols, trace.vars
        applied = SIG[:, :n]
        Y, tmp = self.Y, np.zeros((K, n))
        metrics_step = self.metrics.step
        t1, t2, t3, t4 = (np.zeros((K, n)) for _ in range(4))
        tmp3 = np.zeros((3, K, n))
        amp, coef, sigma = self.amp, self.coef, self.sigma
        T0, T1, T2, T3 = (self.T[:, j] for j in range(4))   # each 3 x K x n
        # views of both state buffers, made once: (z, u, xi, F, the first three rows)
        V = [(X[0], X[1], X[2], X[3], X[:3]) for X in self.X]
        cur = 0
        mc, ms = self.mu
        rc, rs = self.rot
        noisy, block = self.noisy, np.zeros((NOISE_BLOCK, K, n))
        take, mul, add, sub = np.take, np.multiply, np.add, np.subtract
        isfinite = math.isfinite
        retries = sc.max_discard_retries
        r = int(hdr[0])
        next_sample, sample_steps, sample_u, js = samples.next, samples.steps, samples.u, samples.js
        k, t = 0, t0
        status, message = "ok", ""
        errstate = np.errstate(all="ignore")   # a diverging controller is reported as such, not warned about
        errstate.__enter__()
        try:
            for k in range(N):
                t = t0 + k * h
                hdr[1] = k
                Za, Ua, XIa, Fa, _ = V[cur]
                mul(amp, mc, out=tmp)
                add(Ua, tmp, out=applied)
                if bounded:
                    clip(applied, lo, hi, out=applied)
                if u_sources:
                    SIG[:, u_dst] = Ua[:, u_src]
                if held:
                    SIG[:, held_dst] = SIG[:, held_src]
                # the row of t_k: the state, the applied action, and the outputs and measurement as they
                # are at t_k (read at the end of the previous step, or after initialisation)
                if k % every == 0:
                    if ring:
                        trace.wait_for_room(r)
                    tcol[r % cap] = t
                    Dr = D[r % cap]
                    Dr[:, :, 0] = Ua
                    Dr[:, :, 1] = Za
                    Dr[:, :, 2] = XIa
                    Dr[:, :, 3] = applied
                    Dr[:, :, 4] = Y
                    if R:
                        take(SIG, rec_cols, axis=1, out=VR[r % cap])
                    r += 1
                    hdr[0] = r
                metrics_step(k, Ua)
                for idx, IN, comps in groups:
                    take(SIG, idx, axis=1, out=IN)
                    for (code, name, m, set_real, do_step, get_real, c, vin, nin, pin, vout, nout, pout, term,
                         inst) in comps:
                        hdr[2] = code
                        st = set_real(c, vin, nin, pin)
                        if st > 1:
                            self._fault(m, name, inst.function_name(0), t, self._status_text(st, retries))
                            continue
                        hdr[2] = code + 1
                        st = do_step(c, t, h, 1)
                        if st > 1:
                            if st == 2 and term is not None and term(c):
                                st = plant.TERMINATED
                            st = self._retry(st, do_step, c, t, h, retries)
                            if st > 1:
                                self._fault(m, name, inst.function_name(1), t, self._status_text(st, retries))
                                continue
                        hdr[2] = code + 2
                        st = get_real(c, vout, nout, pout)
                        if st > 1:
                            self._fault(m, name, inst.function_name(2), t, self._status_text(st, retries))
                            continue
                hdr[2] = -1
                take(SIG, chk_cols, axis=1, out=outs)
                if not isfinite(outs.sum()):
                    self._nonfinite(t)
                if self._dirty:
                    groups = self._drop_failed()
                take(SIG, meas_idx, axis=1, out=Y)
                if noisy:
                    j = k % NOISE_BLOCK
                    if j == 0:
                        self._noise_block(block, min(NOISE_BLOCK, N - k))
                    mul(sigma, block[j], out=tmp)
                    add(Y, tmp, out=Y)
                if washed:
                    if k == 0:
                        np.copyto(eta, Y, where=on)
                    sub(Y, eta, out=Yw)
                    mul(wc, Yw, out=dw)
                    add(eta, dw, out=eta)
                    mul(coef, Yw, out=tmp)
                else:
                    mul(coef, Y, out=tmp)
                mul(tmp, mc, out=Fa)
                if k == next_sample:
                    sample_u[js] = Ua
                    js += 1
                    next_sample += sample_steps
                # Xn = ((T0 z + T1 u) + T2 xi) + T3 F, the order of the compiled path
                Xn = V[1 - cur][4]
                mul(T0, Za, out=Xn)
                mul(T1, Ua, out=tmp3)
                add(Xn, tmp3, out=Xn)
                mul(T2, XIa, out=tmp3)
                add(Xn, tmp3, out=Xn)
                mul(T3, Fa, out=tmp3)
                add(Xn, tmp3, out=Xn)
                if bounded:
                    clip(Xn[1], lo, hi, out=Xn[1])
                mul(mc, rc, out=t1)
                mul(ms, rs, out=t2)
                mul(ms, rc, out=t3)
                mul(mc, rs, out=t4)
                sub(t1, t2, out=mc)
                add(t3, t4, out=ms)
                cur = 1 - cur
            else:
                k = N
                t = t0 + N * h
        except FMUError as exc:
            status, message = "failed", str(exc)
        except KeyboardInterrupt:
            status, message = "interrupted", f"interrupted by the user at t = {t:g} s"
        finally:
            errstate.__exit__(None, None, None)
        if cur:                        # keep the current state first
            self.X.reverse()
        samples.next, samples.js = next_sample, js
        return k, t, status, message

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
        return plant.status_text(st, retries)

    def _fault(self, member: int, name: str, function: str, t: float, detail: str, err=None) -> None:
        err = err or FMUError(name, function, t, detail)
        if self.strict:
            raise err
        if self.failed[member] is None:   # a member's first fault is its message (as in _stepper.c)
            self.failed[member] = str(err)
            self._dirty = True

    def _applied_ok(self, m: int) -> bool:
        """Whether member m's applied actions are plausible numbers (a diverging controller's are not)."""
        with np.errstate(all="ignore"):
            a = self.SIG[m, : self.n]
            return bool(np.isfinite(a).all() and (np.abs(a) < 1e100).all())

    def _nonfinite_fault(self, m: int, c: int, value: float, t: float, applied_ok: bool) -> None:
        """Member m's output in SIG column c was not finite after the step at t."""
        colname = self.col_names[c]
        inst = colname.split(".", 1)[0]
        if not applied_ok:      # the cause is a controller, not the FMU: name the agent and its state
            j = int(np.argmax(~np.isfinite(self.SIG[m, : self.n])))
            a = self.sc.agents[j]
            who = f"agent '{a.name}'" + ("" if self.K == 1 else f" of member {m}")
            err = FMUError(inst, "fmi2DoStep", t, "")
            err.args = (f"{who}: its controller diverged (the applied action u + a mu = {float(self.SIG[m, j]):.4g}) "
                        f"at t = {t:g} s, so {colname} = {value!r}; a smaller gamma or epsilon, or "
                        "nesc-cosim tune, may help",)
            self._fault(m, inst, "", t, "", err=err)
            return
        detail = f"gave a non-finite output {colname} = {value!r}"
        self._fault(m, inst if self.K == 1 else f"{inst}[{m}]", "fmi2DoStep", t, detail)

    def _drop_failed(self) -> list:
        """Ensemble mode: a failed member's instances are stepped no more and its agents go quiet."""
        dead = {m for m, msg in enumerate(self.failed) if msg is not None}
        self.groups = [(idx, IN, [c for c in comps if c[2] not in dead]) for idx, IN, comps in self.groups]
        new, self._dropped = dead - getattr(self, "_dropped", set()), dead
        for m in new:
            self.SIG[m, :] = 0.0
            self.coef[m, :] = 0.0
            self.amp[m, :] = 0.0
        self._dirty = False
        return self.groups

    def _nonfinite(self, t: float) -> None:
        for m, j in np.argwhere(~np.isfinite(self.SIG[:, self.chk_cols])):
            c = int(self.chk_cols[j])
            self._nonfinite_fault(int(m), c, float(self.SIG[m, c]), t, self._applied_ok(int(m)))

    def _run_compiled(self, trace: Trace, samples: Samples):
        """The same step, compiled (nesc_cosim/_stepper.c), in slices of NOISE_BLOCK steps (between
        slices Python words faults and notices an interrupt); noise is drawn inside, in C."""
        from . import fastpath

        sc = self.sc
        N = sc.n_steps
        ctx, keep = fastpath.context(self, trace, samples)
        lib = fastpath.specialized(self)      # the loop built for this structure, or None: the generic one
        k, status, message = 0, "ok", ""
        try:
            while k < N:
                k1 = min(N, k + NOISE_BLOCK)
                done = fastpath.run(ctx, k, k1, lib)
                stopped = k + done < k1      # a strict fault stopped the slice
                k = k + done
                self._compiled_faults(ctx)   # raises FMUError for a strict fault
                if stopped:
                    break
        except FMUError as exc:
            status, message = "failed", str(exc)
        except KeyboardInterrupt:
            k = int(trace.header[1])
            status, message = "interrupted", f"interrupted by the user at t = {sc.start_time + k * sc.step:g} s"
        if ctx.cur:                    # keep the current state first, as the plain path does
            self.X.reverse()
        samples.next, samples.js = ctx.next_sample, ctx.js
        self.metrics.wpos = ctx.wpos
        del keep
        t = sc.start_time + k * sc.step
        return k, t, status, message

    def _compiled_faults(self, ctx) -> None:
        """Word the faults the compiled loop reported, as the plain path does."""
        done = getattr(self, "_faults_seen", 0)
        for i in range(done, ctx.nfaults):
            k, j, fn, st, col = (int(v) for v in self._fault_buf[i])
            t = self.sc.start_time + k * self.sc.step
            if fn == 3:                # st holds the bits of the non-finite value
                m, c = divmod(col, self.W)
                applied_ok = self._applied_ok(m) if self.strict else True
                self._nonfinite_fault(m, c, float(np.array([st], np.int64).view(np.float64)[0]), t, applied_ok)
            else:
                code, name, m = self._comp_list[j][:3]
                inst = self._comp_list[j][14]
                self._fault(m, name, inst.function_name(fn), t, self._status_text(st, self.sc.max_discard_retries))
        self._faults_seen = ctx.nfaults
        self._dirty = False

    def close(self) -> None:
        for inst in self.instances:
            try:
                inst.free()
            except Exception:  # noqa: BLE001 - freeing after a fault must not hide the fault
                pass
        self.instances = []


def _choose_engine(engine: str) -> str:
    """"compiled" when the C stepper builds (or is cached), else "plain" (with one warning)."""
    import os

    engine = os.environ.get("NESC_COSIM_ENGINE", engine) if engine == "auto" else engine
    if engine == "plain":
        return "plain"
    from . import fastpath

    if fastpath.available():
        return "compiled"
    if engine == "compiled":
        raise RuntimeError(f"the compiled engine is not available: {fastpath.why_not()}")
    return "plain"


def simulate(members: list[Scenario] | Scenario, *, strict: bool = True, samples: Samples | None = None,
             engine: str = "auto") -> tuple[Result, Trace]:
    """Run one scenario, or an ensemble of members, in this process."""
    members = [members] if isinstance(members, Scenario) else list(members)
    ens = Ensemble(members, strict=strict, engine=engine)
    try:
        trace = Trace.of(members[0], len(members))
        return ens.run(trace, samples), trace
    finally:
        ens.close()
