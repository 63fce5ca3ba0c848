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
from .plan import Plan, build as build_plan, table_values
from .plant import FMUError
from .scenario import FIELDS, Scenario, n_rows  # noqa: F401 - FIELDS and n_rows are used through master too

NOISE_BLOCK = 4096
# The noise stream, by name: version 2 draws, per member and step, one standard normal per noise
# slot whose sigma is non-zero (version 1 drew one for every agent, sigma = 0 included). Part of
# what keys a sweep's stored chunks.
NOISE_STREAM = 2

# Bounds without bias: near a bound the dither's amplitude shrinks to the room left (never below
# this fraction of a), so that the applied action's average stays u and the others' estimates are
# not biased by a clipped dither; the demodulation gain grows by a / a_eff, so the estimate stays
# the gradient's (both engines; _stepper.c reads it from its Ctx).
BOUND_DITHER_FLOOR = 0.05


def bounded_applied(U, amp, mc, lo, hi, applied, ratio) -> None:
    """The applied actions of bounded agents, and their demodulation ratios a / a_eff (the
    operations of _stepper.c's bounded branch, in its order)."""
    with np.errstate(all="ignore"):
        r = U - lo
        s = hi - U
        room = np.where(r < s, r, s)
        floor = amp * BOUND_DITHER_FLOOR
        ae = np.where(room > floor, room, floor)
        ae = np.where(ae > amp, amp, ae)
        np.multiply(ae, mc, out=applied)
        np.add(U, applied, out=applied)
        np.clip(applied, lo, hi, out=applied)
        np.copyto(ratio, np.where(amp > 0.0, amp / ae, 1.0))


HEADER = 8  # int64 words before the trace arrays: rows written, step, crumb, phase, rows drained, capacity,
#            the NE solver's count of FMU calls (the watchdog's sign of progress while it solves)
H_ROWS, H_STEP, H_CRUMB, H_PHASE, H_DRAINED, H_CAP, H_CALLS = range(7)
PHASE_INIT = -2  # breadcrumb while the FMUs are instantiated and initialised (-1: between FMI calls)


def crumb_call(sc: Scenario, crumb: int, K: int = 1) -> tuple:
    """The FMI call a breadcrumb (>= 0) names, as Ensemble._open_instances numbers them (three
    codes per comp: set, step, get; comps in stepping order, member-minor): (the FMU instance,
    the member, the function's name)."""
    c = crumb // 3
    f = sc.fmus[sc.order[c // K]] if sc.order else sc.fmus[c // K]
    return f, c % K, plant.function_names(f.fmi, f.kind)[crumb % 3]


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
        self.avg = np.full((count, K, len(sc.agents)), np.nan)   # the metrics' period averages there
        self.next, self.js = self.first, 0    # the next step to sample, samples taken

    @classmethod
    def none(cls, K: int, n: int) -> "Samples":
        s = cls.__new__(cls)
        s.steps, s.count, s.first, s.next, s.js = 0, 0, -1, -1, 0
        s.t, s.u, s.avg = np.zeros(0), np.zeros((1, K, n)), np.zeros((1, K, n))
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
    regret_note: str = ""             # why the regrets are not known, where an NE is


def _same_structure(members: list[Scenario]) -> None:
    a = members[0]
    for b in members[1:]:
        if ([(f.name, f.path) for f in a.fmus] != [(f.name, f.path) for f in b.fmus]
                or [(x.name, x.algorithm, x.drives, x.measures, x.cost) for x in a.agents]
                != [(x.name, x.algorithm, x.drives, x.measures, x.cost) for x in b.agents]
                or [(f.kind, f.substeps, f.integrator, f.tolerance) for f in a.fmus]
                != [(f.kind, f.substeps, f.integrator, f.tolerance) for f in b.fmus]
                or a.connections != b.connections or a.order != b.order
                or (a.start_time, a.step, a.n_steps, a.scheme, a.record.every)
                != (b.start_time, b.step, b.n_steps, b.scheme, b.record.every)):
            raise ValueError("the members of an ensemble must share FMUs, agents, connections, step and stop time")


class Ensemble:
    """K instances of every FMU of a scenario and K controller banks, stepped together: the plan
    (plan.Plan: what follows from the members, read-only), the state both engines advance (the
    signal rows, the controllers' states, the oscillators, the filters, the noise Generators, the
    full-rate metrics) and the FMU instances. Faults are kept by ``faults`` (Faults)."""

    def __init__(self, members: list[Scenario], *, strict: bool = True, engine: str = "auto"):
        _same_structure(members)
        self.members, self.strict = members, strict
        self.regret_note = ""
        plan = self.plan = build_plan(members)
        sc, K, n = self.sc, self.K, self.n = plan.sc, plan.K, plan.n
        self.instances: list[plant.Slave] = []
        self.SIG = np.zeros((K, plan.W))
        self.IN = [np.zeros((K, len(v))) for v in plan.in_vars]
        self.groups = self._open_instances(members)
        # ---- the controllers' state X = (z, u, xi, F) x K x n, the oscillators mu(0) = (cos, sin)(phase)
        self.X = [np.ascontiguousarray(plan.init.transpose(2, 0, 1)).copy(), np.zeros((4, K, n))]
        phase = np.array([[a.phase for a in m.agents] for m in members], dtype=float).reshape(K, n)
        self.mu = (np.cos(phase), np.sin(phase))     # mu(0): the dither a cos(2 pi kappa t + phase)
        self.amp, self.coef = plan.amp0.copy(), plan.coef0.copy()     # a failed member's go quiet
        self.eta = np.zeros((K, n))
        # newton's Hessian estimate H, started at 1 / z0 (its Riccati filter at rest); 0 for the others
        z0 = plan.init[:, :, 0]
        self.H = np.where(plan.law == controllers.NEWTON, 1.0 / np.where(z0 != 0.0, z0, 1.0), 0.0)
        # the measurement of the last step (the outputs after initialisation before the first): what a
        # row at t_k records as measured, a value at t_k like every FMU output read at the end of a step
        self.Y = np.ascontiguousarray(self.SIG[:, plan.meas_idx])
        # the measurement delay's ring: step k's measurement (at t_(k+1)) goes to slot k % DL, and the one
        # d steps older is fed; every slot starts with the first measurement (at t_0), what is fed until
        # t_0 + d h
        self.dbuf = np.empty((plan.DL if plan.delayed else 1, K, n))
        self.dbuf[:] = self.Y
        self.metrics = Metrics(members)
        self.rngs = [np.random.default_rng(m.seed) for m in members]
        self._growth_watch(members)
        self.faults = Faults(self)
        self.engine = _choose_engine(engine)

    def __getattr__(self, name: str):
        """The plan's fields read as the ensemble's own (ens.T, ens.meas_idx, ...)."""
        plan = self.__dict__.get("plan")
        if plan is not None and hasattr(plan, name):
            return getattr(plan, name)
        raise AttributeError(name)

    @property
    def failed(self) -> list:
        return self.faults.failed

    def _open_instances(self, members: list[Scenario]) -> list:
        """K instances per scenario FMU, initialised with each member's parameters, in stepping
        order; a comp is one member's instance of one FMU, with raw pointers into IN and SIG."""
        plan, sc, K, W = self.plan, self.plan.sc, self.plan.K, self.plan.W
        groups, code = [], 0
        try:
            for i in sc.order:
                f, in_vars, out_vars = sc.fmus[i], plan.in_vars[i], plan.out_vars[i]
                vin = (ctypes.c_uint * max(1, len(in_vars)))(*[r.vr for r, _ in in_vars])
                vout = (ctypes.c_uint * max(1, len(out_vars)))(*[r.vr for r in out_vars])
                nin, nout = len(in_vars), len(out_vars)
                comps = []
                for k, m in enumerate(members):
                    name = f.name if K == 1 else f"{f.name}[{k}]"
                    inst = plant.open_slave(f.path, name, kind=f.kind, logging=f.logging, substeps=f.substeps,
                                            integrator=f.integrator, tolerance=f.tolerance, typed=f.typed)
                    self.instances.append(inst)
                    inst.initialize(m.start_time, m.stop_time, m.fmus[i].parameters, m.fmus[i].inputs)
                    pin = self.IN[i].ctypes.data + k * nin * 8
                    pout = self.SIG.ctypes.data + (k * W + plan.col0[i]) * 8
                    set_real, do_step, get_real, handle, term = inst.plain()
                    comps.append((code, name, k, set_real, do_step, get_real, handle,
                                  vin, nin, pin, vout, nout, pout, term, inst))
                    code += 3
                    if nout:
                        plant._check(get_real(handle, vout, nout, pout), name, inst.fn_names[2], m.start_time)
                groups.append((plan.in_idx[i], self.IN[i], comps))
        except BaseException:
            self.close()
            raise
        return groups

    # An output beyond GROWTH times its start, with every action within ACTION_RANGE times its own
    # scale, grew by itself. ACTION_RANGE is about GROWTH^0.45: a cost quadratic in a diverging
    # action reaches GROWTH when the action has grown by GROWTH^0.5 (3e4), and is the controller's;
    # an FMU whose own integrator blew up (FaultInjector mode 8) had the actions at ~5e3 there.
    # A cost of higher degree in a diverging action would be blamed on the FMU (a limit of this rule).
    # And the growth must be sudden: from GROWTH^0.5 to GROWTH times its start within FAST seconds.
    # An FMU whose integrator blew up grows geometrically per step (mode 8: x100 a step, three steps
    # there); a cost that follows a diverging controller grows at the controller's pace (NESC at 8x its
    # gain on the market: measured below) and its rise from the one bound to the other is slow.
    # And the output must have blown up by itself first: JUMPS (2) steps in a row on which some output
    # grew JUMP-fold (beyond JUMP times its start), on the first of them no action moving more than
    # MOVE times its dither's move in a step plus STILL of its scale. An FMU that blows up by itself does so
    # geometrically, before the controller answers (mode 8: J 1.1 -> 100 -> 1e4 -> 1e6, the action
    # still on the first step, running away two steps later). A cost that explodes behind a diverging
    # controller follows the actions, which run first (the exponential game's exp(u) at 8 and 16 times
    # its gain on the 9-point tuning grid: 114 of 9220 members were the FMU's fault before); a cost
    # that starts at 0 may jump JUMP-fold once, smoothly, as its actions start to move, not twice;
    # a controller exploding threefold a step moves its actions far more than its dither does (newton at
    # 16x on the congested market, blamed on its FMU while "still" meant a dither amplitude, 20 kW). The
    # stiff mass-damper under RK4 (tests/test_cvode.py) jumps 2e9-fold in one step while its action
    # moves 0.02 of its scale of 1, then passes both bounds on the next: its FMU's (three steps in a
    # row came too late there: the bound was passed on the second).
    GROWTH, ACTION_RANGE, FAST, MOVE, STILL, JUMP, JUMPS = 1e9, 1e4, 1.0, 2.0, 0.05, 10.0, 2   # JUMP(S): _stepper.c's too

    def _growth_watch(self, members: list[Scenario]) -> None:
        """Where an FMU output grows without bound: an exchanged output beyond GROWTH times its
        size after initialisation (at least 1) is recorded once per member (step, column, value),
        with whether every applied action was still within ACTION_RANGE times its own scale (u0,
        a, u*, finite bounds). A fault after that blames the FMU, not a controller (Faults)."""
        plan, K = self.plan, self.plan.K
        start = np.maximum(1.0, np.abs(self.SIG[:, plan.chk_cols]))
        self.glim = np.ascontiguousarray(self.GROWTH * start)
        self.hlim = np.ascontiguousarray(math.sqrt(self.GROWTH) * start)
        scale = np.ones((K, plan.n))
        for k, m in enumerate(members):
            for j, a in enumerate(m.agents):
                vals = [abs(a.u0), a.a] + [abs(b) for b in (a.u_min, a.u_max) if math.isfinite(b)]
                if m.nash is not None and m.nash[j] == m.nash[j]:
                    vals.append(abs(m.nash[j]))
                scale[k, j] = max([1.0] + vals)
        self.alim = self.ACTION_RANGE * scale
        # how far an action moves in a step and counts as still: MOVE times its dither's own move in a
        # step (a 2 pi kappa h) plus STILL of its scale
        dstep = np.array([[a.a * 2.0 * math.pi * a.kappa * m.step for a in m.agents] for m in members],
                         dtype=float).reshape(K, plan.n)
        self.mlim = np.ascontiguousarray(self.MOVE * dstep + self.STILL * scale)
        self.jlim = np.ascontiguousarray(self.JUMP * start)
        self.po = np.ascontiguousarray(np.abs(self.SIG[:, plan.chk_cols]))   # the previous step's |outputs|
        self.jump = np.zeros(K, np.int64)          # an output blew up by itself (JUMPS JUMP-fold steps)
        self.jrun, self.jstill = np.zeros(K, np.int64), np.zeros(K, np.int64)   # the current run of them
        self.gstep = np.full(K, -1, np.int64)
        self.hstep = np.full(K, -1, np.int64)     # the first step beyond hlim (GROWTH^0.5 times the start)
        self.hu = np.zeros((K, plan.n))           # the applied actions on the step before it
        self.pu = np.ascontiguousarray(self.X[0][1], dtype=float).copy()   # the previous step's (u0 at first)
        self.gcol, self.gval, self.gok = np.zeros(K, np.int64), np.zeros(K), np.zeros(K, np.int64)

    def _growth(self, k: int, over: np.ndarray, half: np.ndarray) -> bool:
        """The plain engine's record of outputs beyond their growth bound (``over``: K x checked)
        and beyond its square root (``half``); returns whether any member is still watched."""
        plan, SIG = self.plan, self.SIG
        for m in np.nonzero(half.any(axis=1) & (self.hstep < 0))[0]:
            self.hstep[m] = k
            self.hu[m] = self.pu[m]
        for m in np.nonzero(over.any(axis=1) & (self.gstep < 0))[0]:
            q = int(np.argmax(over[m]))
            col = int(plan.chk_cols[q])
            self.gstep[m], self.gcol[m], self.gval[m] = k, col, SIG[m, col]
            self.gok[m] = int(bool((np.abs(SIG[m, : plan.n]) <= self.alim[m]).all()) and self.jump[m])
        return bool((self.gstep < 0).any())

    def _jumps(self, absout: np.ndarray, beyond: np.ndarray, applied: np.ndarray) -> None:
        """The plain engine's record of an output's own blow-up (``beyond``: K x checked, beyond
        jlim): runs of steps on which some output grew JUMP-fold, and whether every action of the
        member stood still on a run's first step."""
        jumped = (beyond & (absout > self.JUMP * self.po)).any(axis=1) & (self.gstep < 0)
        for m in np.nonzero(jumped & (self.jrun == 0))[0]:
            self.jstill[m] = int(bool((np.abs(applied[m] - self.pu[m]) <= self.mlim[m]).all()))
        self.jrun[jumped] += 1
        self.jrun[~jumped] = 0
        self.jump[(self.jrun >= self.JUMPS) & (self.jstill == 1)] = 1

    def _noise_block(self, block: np.ndarray, steps: int) -> None:
        """The plain engine's noise for the next ``steps`` steps: the draws the compiled engine makes
        one at a time, made in blocks (the same numbers, the same Generator states after)."""
        plan = self.plan
        slots = np.zeros((steps, plan.n_slots))
        for m, rng in enumerate(self.rngs):
            on = plan.draw[m]
            slots[:, on] = rng.standard_normal((steps, int(on.sum())))
            slots[:, ~on] = 0.0
            block[:steps, m, :] = slots[:, plan.noise_slot]

    # ------------------------------------------------------------------ run --
    def run(self, trace: Trace | None = None, samples: Samples | None = None) -> Result:
        sc = self.sc
        if trace is None:
            trace = Trace.of(sc, self.K)
        if samples is None:
            samples = Samples.none(self.K, self.n)
        if self.engine == "compiled":
            from . import fastpath

            k, t, status, message = fastpath.run_compiled(self.plan, self, trace, samples)
        else:
            k, t, status, message = run_plain(self.plan, self, trace, samples)
        return self.finish(trace, samples, k, t, status, message)

    def finish(self, trace: Trace, samples: Samples, k: int, t: float, status: str, message: str) -> Result:
        """The end of a run: the final row (at the stop time) and the metrics."""
        sc = self.sc
        cur = self.X[0]
        Za, Ua, XIa = cur[0], cur[1], cur[2]
        if status == "ok":     # the final row: the state at the stop time, and what it would apply there
            applied = self.SIG[:, : self.n]
            if self.bounded:
                bounded_applied(Ua, self.amp, self.mu[0], self.lo, self.hi, applied, np.ones_like(Ua))
            else:
                np.multiply(self.amp, self.mu[0], out=applied)
                np.add(Ua, applied, out=applied)
            self._trace_row(trace, t, Za, Ua, XIa)
            with np.errstate(all="ignore"):
                self.metrics.step(k, Ua)
            if samples.next == sc.n_steps:
                samples.u[samples.js] = Ua
                samples.avg[samples.js] = self.metrics.avg
        metrics = self.metrics.finish(k, self.ne_costs())
        return Result(status=status, message=message, steps=k, time=t,
                      final={"z": Za.copy(), "u": Ua.copy(), "xi": XIa.copy()}, failed=list(self.failed),
                      metrics=metrics, regret_note=self.regret_note)

    def ne_costs(self) -> np.ndarray | None:
        """Each member's and agent's cost at the NE (K x n; nan where no NE or no cost is known),
        for the regrets: the plant settled at the NE point, once per distinct plant and NE (a
        bench cell's members share one). Why one could not be had is kept in ``regret_note``."""
        if not self.metrics.costed.any():
            return None
        from .nash import NashError, costs_at

        out = np.full((self.K, self.n), np.nan)
        seen: dict = {}
        for k, m in enumerate(self.members):
            if m.nash is None or any(v != v for v in m.nash):
                continue
            key = (repr([(f.name, f.parameters, f.inputs) for f in m.fmus]), tuple(m.nash))
            if key not in seen:
                try:
                    seen[key] = costs_at(m, m.nash)
                except (NashError, FMUError) as exc:
                    seen[key] = None
                    self.regret_note = f"no regret: the cost at the NE could not be had ({exc})"
            if seen[key] is not None:
                out[k] = seen[key]
        return out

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
        if self.plan.R:
            np.take(self.SIG, self.plan.rec_cols, axis=1, out=trace.vars[r_at])
        trace.header[0] = r + 1

    def close(self) -> None:
        for inst in self.instances:
            try:
                inst.free()
            except Exception:  # noqa: BLE001 - freeing after a fault must not hide the fault
                pass
        self.instances = []


def _retry(fst: int, do_step, c, t: float, h: float, retries: int) -> int:
    """A discarded step is tried again, a bounded number of times."""
    n = 0
    while fst == 2 and n < retries:
        fst = do_step(c, t, h, 1)
        n += 1
    return fst


class Faults:
    """The fault bookkeeping of an ensemble, for both engines: a strict run raises the first fault
    (an FMUError naming the instance, the function and the time); an ensemble keeps each member's
    first fault as its message, steps its instances no more and quiets its agents. A non-finite
    output is blamed on the controller when the member's applied actions had diverged first."""

    def __init__(self, ens: "Ensemble"):
        self.ens, self.plan, self.strict = ens, ens.plan, ens.strict
        self.failed: list[str | None] = [None] * ens.plan.K
        self.dirty = False            # a member failed since the last drop_failed
        self.dropped: set = set()
        self.seen = 0                 # faults of the compiled loop already worded

    def all_failed(self) -> bool:
        """Every member of an ensemble has failed: nothing is left to step. Both engines stop there,
        at the same block boundary (a failed member's results are its message; its metrics and
        samples are not read), instead of stepping quiet members to the stop time (a bench's
        diverging tuning points were 9 % of its compute)."""
        return not self.strict and all(msg is not None for msg in self.failed)

    def fault(self, member: int, name: str, function: str, t: float, detail: str, err=None,
              blamed: bool = False) -> None:
        """An FMU call failed: the FMU's fault, or the controller's when its state u had left its
        range before (an ME integrator failing on an input of 1e150 did not fail by itself);
        ``blamed``: the caller has weighed that already (nonfinite_fault)."""
        if err is None:
            err = (None if blamed else self._diverged(member, t, f"so {name}'s {function} failed"
                                                      + (f" ({detail})" if detail != "failed" else ""))) \
                or FMUError(name, function, t, detail)
        if self.strict:
            raise err
        if self.failed[member] is None:   # a member's first fault is its message (as in _stepper.c)
            self.failed[member] = str(err)
            self.dirty = True

    @staticmethod
    def _plausible(a: np.ndarray) -> bool:
        """Finite numbers of a sane size (a diverging controller's are not)."""
        with np.errstate(all="ignore"):
            return bool(np.isfinite(a).all() and (np.abs(a) < 1e100).all())

    def applied_ok(self, m: int) -> bool:
        """Whether member m's applied actions are plausible numbers."""
        return self._plausible(self.ens.SIG[m, : self.plan.n])

    def _who(self, m: int, j: int) -> str:
        """How a controller message names agent j of member m."""
        return f"agent '{self.plan.sc.agents[j].name}'" + ("" if self.plan.K == 1 else f" of member {m}")

    def _diverged(self, m: int, t: float, then: str):
        """The error naming member m's agent whose u is beyond its action range (ACTION_RANGE times
        its scale) or not finite, in either state buffer; None when every u is in range."""
        ens = self.ens
        with np.errstate(all="ignore"):
            out = np.zeros(self.plan.n, dtype=bool)
            for X in ens.X:
                out |= ~(np.abs(X[1, m]) <= ens.alim[m])      # (nan compares False: out)
        if not out.any():
            return None
        j = int(np.argmax(out))
        who = self._who(m, j)
        err = FMUError("", "", t, "")
        err.args = (f"{who}: its controller diverged (u = {float(ens.X[0][1, m, j]):.4g}, beyond 1e4 times its "
                    f"scale) by t = {t:g} s, {then}; a smaller gamma or epsilon, or nesc-cosim tune, may help",)
        return err

    def controller_ok(self, m: int) -> bool:
        """Whether member m's controller states u are plausible numbers in both state buffers."""
        return self._plausible(np.concatenate([X[1, m] for X in self.ens.X]))

    def nonfinite_fault(self, m: int, c: int, value: float, t: float, applied_ok: bool) -> None:
        """Member m's output in SIG column c was not finite after the step at t: the FMU's fault when
        one of its outputs grew without bound while the actions stayed in range (or when the
        actions are fine now), else the controller's."""
        plan, SIG, ens = self.plan, self.ens.SIG, self.ens
        colname = plan.col_names[c]
        inst = colname.split(".", 1)[0]
        k_fault = round((t - plan.sc.start_time) / plan.sc.step)
        fast = 0 <= ens.hstep[m] and (ens.gstep[m] - ens.hstep[m]) * plan.sc.step <= ens.FAST
        if 0 <= ens.gstep[m] < k_fault and ens.gok[m] and fast:
            # an output blew up first, suddenly, the actions in range
            gname = plan.col_names[int(ens.gcol[m])]
            ginst = gname.split(".", 1)[0]
            tg = plan.sc.start_time + (int(ens.gstep[m]) + 1) * plan.sc.step
            start = float(ens.glim[m, list(plan.chk_cols).index(int(ens.gcol[m]))]) / ens.GROWTH
            detail = (f"gave an output that grew without bound: {gname} went from |{gname}| <= {start:.3g} after "
                      f"initialisation to {float(ens.gval[m]):.3g} at t = {tg:g} s while the agents' actions stayed in "
                      f"their range, then {colname} = {value!r}" + self._remedy(ginst))
            self.fault(m, ginst if plan.K == 1 else f"{ginst}[{m}]", self._step_function(ginst), t, detail, blamed=True)
            return
        if not applied_ok:      # the cause is a controller, not the FMU: name the agent and its state
            j = int(np.argmax(~np.isfinite(SIG[m, : plan.n])))
            who = self._who(m, j)
            err = FMUError(inst, "fmi2DoStep", t, "")
            err.args = (f"{who}: its controller diverged (the applied action u + a mu = {float(SIG[m, j]):.4g}) "
                        f"at t = {t:g} s, so {colname} = {value!r}; a smaller gamma or epsilon, or "
                        "nesc-cosim tune, may help",)
            self.fault(m, inst, "", t, "", err=err)
            return
        with np.errstate(all="ignore"):
            moved = np.abs(SIG[m, : plan.n] - ens.hu[m]) / ens.mlim[m]
        if (0 <= ens.gstep[m] < k_fault and not ens.gok[m]) or (ens.gstep[m] == k_fault and not (moved <= 1.0).all()):
            # an output grew past its bound as the actions ran away, or went to inf at once as they
            # moved: the controller drove it there (inf at once with the actions still is the FMU's)
            j = int(np.argmax(np.where(np.isfinite(moved), moved, np.inf)))
            who = self._who(m, j)
            gname = plan.col_names[int(ens.gcol[m])]
            err = FMUError(inst, "fmi2DoStep", t, "")
            err.args = (f"{who}: its controller diverged (the applied action u + a mu ran from "
                        f"{float(ens.hu[m, j]):.4g} to {float(SIG[m, j]):.4g} while {gname} grew past 1e9 times its "
                        f"start) at t = {t:g} s, so {colname} = {value!r}; a smaller gamma or epsilon, or "
                        "nesc-cosim tune, may help",)
            self.fault(m, inst, "", t, "", err=err)
            return
        detail = f"gave a non-finite output {colname} = {value!r}" + self._remedy(inst)
        self.fault(m, inst if plan.K == 1 else f"{inst}[{m}]", self._step_function(inst), t, detail, blamed=True)

    def _remedy(self, inst: str) -> str:
        """What may help when an FMU's own numbers run away: a co-simulation FMU integrates with
        its own solver over each communication step (an exported explicit Euler, say)."""
        f = next((f for f in self.plan.sc.fmus if f.name == inst), None)
        if f is None or (f.kind == "me" and f.integrator == "cvode"):
            return ""
        if f.kind == "me":
            return (f"; the master integrates it by RK4 in {f.substeps} sub-steps per step, which a stiff model "
                    'outruns: integrator = "cvode" (BDF, adaptive steps) or more substeps')
        return ("; a co-simulation FMU integrates with its own solver over each communication step: run it "
                'as model exchange (kind = "me", integrator = "cvode") if it offers it, or with a smaller run.step')

    def _step_function(self, inst: str) -> str:
        """The name of the step a fault report gives for an instance (its kind's and integrator's)."""
        f = next((f for f in self.plan.sc.fmus if f.name == inst), None)
        if f is None or f.kind == "cs":
            return "fmi3DoStep" if f is not None and f.fmi == 3 else "fmi2DoStep"
        if f.integrator == "cvode":
            return f"the model-exchange step (CVODE, tolerance {f.tolerance:g})"
        return f"the model-exchange step (RK4, {f.substeps} sub-steps)"

    def nonfinite(self, t: float) -> None:
        """The plain engine's test of the exchanged outputs after the step at t."""
        SIG, chk = self.ens.SIG, self.plan.chk_cols
        for m, j in np.argwhere(~np.isfinite(SIG[:, chk])):
            c = int(chk[j])
            self.nonfinite_fault(int(m), c, float(SIG[m, c]), t, self.applied_ok(int(m)))

    def drop_failed(self) -> list:
        """Ensemble mode: a failed member's instances are stepped no more and its agents go quiet."""
        ens = self.ens
        dead = {m for m, msg in enumerate(self.failed) if msg is not None}
        ens.groups = [(idx, IN, [c for c in comps if c[2] not in dead]) for idx, IN, comps in ens.groups]
        new, self.dropped = dead - self.dropped, dead
        for m in new:
            ens.SIG[m, :] = 0.0
            ens.coef[m, :] = 0.0
            ens.amp[m, :] = 0.0
        self.dirty = False
        return ens.groups

    def word_compiled(self, nfaults: int, buf: np.ndarray, comp_list: list) -> None:
        """Word the faults the compiled loop reported (``buf``: step, comp, function, status, column),
        as the plain engine does; a strict one raises."""
        sc = self.plan.sc
        for i in range(self.seen, nfaults):
            k, j, fn, fst, col = (int(v) for v in buf[i])
            t = sc.start_time + k * sc.step
            if fn == 3:                # fst holds the bits of the non-finite value
                m, c = divmod(col, self.plan.W)
                # a strict run's row is as the loop left it; a quieted member's row is zeros, so its
                # controller's state (which quiet leaves alone) says whether it had diverged
                applied_ok = self.applied_ok(m) if self.strict else self.controller_ok(m)
                self.nonfinite_fault(m, c, float(np.array([fst], np.int64).view(np.float64)[0]), t, applied_ok)
            else:
                code, name, m = comp_list[j][:3]
                inst = comp_list[j][14]
                self.fault(m, name, inst.function_name(fn), t, plant.status_text(fst, sc.max_discard_retries))
        self.seen = nfaults
        self.dirty = False


def run_plain(plan: Plan, st: Ensemble, trace: Trace, samples: Samples):
    """The plain engine, the reference: numpy over (member, agent), one ctypes call per FMI call.
    Advances the state ``st`` (an Ensemble's) by the plan over every step; returns (steps done,
    the time reached, status, message)."""
    return run_through(plain_steps(plan, st, trace, samples))


def run_through(steps):
    """An engine's generator (plain_steps, fastpath.compiled_steps) that never pauses, run to its
    end: what it returns."""
    try:
        while True:
            next(steps)          # (never pauses: pause = -1)
    except StopIteration as end:
        return end.value


def plain_steps(plan: Plan, st: Ensemble, trace: Trace, samples: Samples, pause: int = -1):
    """The plain engine as a generator: before step ``pause`` it yields (step, which state buffer
    is current) and takes the next step to pause before (stepping.Simulation; the numbers are
    those of an unbroken run); returns what run_plain returns."""
    sc, K, n = plan.sc, plan.K, plan.n
    faults = st.faults
    t0, h, N = sc.start_time, sc.step, sc.n_steps
    every = sc.record.every
    hdr = trace.header
    SIG, groups, meas_idx = st.SIG, st.groups, plan.meas_idx
    held_src, held_dst = plan.held_src, plan.held_dst
    held = len(held_src) > 0
    tab_dst = plan.tab_dst
    tabled = len(tab_dst) > 0
    tblock = np.zeros((NOISE_BLOCK, len(tab_dst)))
    u_src, u_dst = plan.u_src, plan.u_dst
    u_sources = len(u_src) > 0
    bounded, lo, hi, clip = plan.bounded, plan.lo, plan.hi, np.clip
    washed, wc, eta = plan.washed, plan.wc, st.eta
    on = wc > 0.0
    delayed, DL, dsteps, dflat = plan.delayed, plan.DL, plan.dsteps, st.dbuf.reshape(-1)
    didx = np.zeros((K, n), dtype=np.intp)
    dbase = np.arange(K * n, dtype=np.intp).reshape(K, n)
    Yw, dw = np.zeros((K, n)), np.zeros((K, n))
    chk_cols, outs = plan.chk_cols, np.zeros((K, len(plan.chk_cols)))
    absout, over, glim = np.zeros_like(outs), np.zeros(outs.shape, dtype=bool), st.glim
    half, hlim, jlim = np.zeros(outs.shape, dtype=bool), st.hlim, st.jlim
    watch = bool((st.gstep < 0).any()) and outs.size > 0
    applied = SIG[:, :n]
    Y, tmp = st.Y, np.zeros((K, n))
    metrics_step = st.metrics.step
    costed, cost_cols, csum, cbuf = bool(st.metrics.costed.any()), plan.cost_cols, st.metrics.csum, np.zeros((K, n))
    t1, t2, t3, t4 = (np.zeros((K, n)) for _ in range(4))
    tmp3 = np.zeros((3, K, n))
    amp, coef, sigma = st.amp, st.coef, plan.sigma
    ratio = np.ones((K, n))
    coefb = np.zeros((K, n)) if plan.bounded else coef      # the demodulation gains this step
    T0, T1, T2, T3 = (plan.T[:, j] for j in range(4))   # each 3 x K x n
    # views of both state buffers, made once: (z, u, xi, F, the first three rows)
    V = [(X[0], X[1], X[2], X[3], X[:3]) for X in st.X]
    cur = 0
    mc, ms = st.mu
    rc, rs = plan.rot
    demodulated, (dc, ds) = plan.demodulated, plan.demod
    nonlinear = plan.nonlinear
    nonlinear_step = controllers.NonlinearStep(plan, st.H) if nonlinear else None
    noisy, block = plan.noisy, np.zeros((NOISE_BLOCK, K, n))
    take, mul, add, sub = np.take, np.multiply, np.add, np.subtract
    isfinite = math.isfinite
    retries = sc.max_discard_retries
    next_sample, sample_steps, sample_u, js = samples.next, samples.steps, samples.u, samples.js
    sample_avg, period_avg = samples.avg, st.metrics.avg
    k, t = 0, t0
    status, message = "ok", ""
    errstate = np.errstate(all="ignore")   # a diverging controller is reported as such, not warned about
    errstate.__enter__()
    try:
        for k in range(N):
            if k == pause:
                errstate.__exit__(None, None, None)      # the caller's numpy settings while paused
                try:
                    pause = yield k, cur
                finally:                                  # (also when closed while paused)
                    errstate = np.errstate(all="ignore")
                    errstate.__enter__()
            t = t0 + k * h
            if k and k % NOISE_BLOCK == 0 and faults.all_failed():
                break                    # (the compiled engine stops at the same step: its slices end here)
            hdr[1] = k
            Za, Ua, XIa, Fa, _ = V[cur]
            if bounded:
                bounded_applied(Ua, amp, mc, lo, hi, applied, ratio)
                mul(coef, ratio, out=coefb)
            else:
                mul(amp, mc, out=tmp)
                add(Ua, tmp, out=applied)
            if u_sources:
                SIG[:, u_dst] = Ua[:, u_src]
            if held:
                SIG[:, held_dst] = SIG[:, held_src]
            if tabled:
                j = k % NOISE_BLOCK
                if j == 0:
                    table_values(plan, k, min(N, k + NOISE_BLOCK), tblock)
                SIG[:, tab_dst] = tblock[j]
            # the row of t_k: the state, the applied action, and the outputs and measurement as they
            # are at t_k (read at the end of the previous step, or after initialisation)
            if k % every == 0:
                st._trace_row(trace, t, Za, Ua, XIa)
            metrics_step(k, Ua)
            for idx, IN, comps in groups:
                take(SIG, idx, axis=1, out=IN)
                for (code, name, m, set_real, do_step, get_real, c, vin, nin, pin, vout, nout, pout, term,
                     inst) in comps:
                    hdr[2] = code
                    fst = set_real(c, vin, nin, pin)
                    if fst > 1:
                        faults.fault(m, name, inst.function_name(0), t, plant.status_text(fst, retries))
                        continue
                    hdr[2] = code + 1
                    fst = do_step(c, t, h, 1)
                    if fst > 1:
                        if fst == 2 and term is not None and term(c):
                            fst = plant.TERMINATED
                        fst = _retry(fst, do_step, c, t, h, retries)
                        if fst > 1:
                            faults.fault(m, name, inst.function_name(1), t, plant.status_text(fst, retries))
                            continue
                    hdr[2] = code + 2
                    fst = get_real(c, vout, nout, pout)
                    if fst > 1:
                        faults.fault(m, name, inst.function_name(2), t, plant.status_text(fst, retries))
                        continue
            hdr[2] = -1
            take(SIG, chk_cols, axis=1, out=outs)
            if watch:
                np.abs(outs, out=absout)
                np.greater(absout, jlim, out=half)
                beyond = half.any()      # (jlim < hlim < glim: nothing beyond these unless beyond jlim)
                if beyond or st.jrun.any():
                    st._jumps(absout, half, applied)
                if beyond:
                    np.greater(absout, hlim, out=half)
                    if half.any():
                        np.greater(absout, glim, out=over)
                        watch = st._growth(k, over, half)
                np.copyto(st.po, absout)
                np.copyto(st.pu, applied)    # what the next step's jump is set against
            if not isfinite(outs.sum()):
                faults.nonfinite(t)
            if faults.dirty:
                groups = faults.drop_failed()
            take(SIG, meas_idx, axis=1, out=Y)
            if costed:                  # the costs after the step, noise-free: the regrets' integrals
                take(SIG, cost_cols, axis=1, out=cbuf)
                add(csum, cbuf, out=csum)
            if noisy:
                j = k % NOISE_BLOCK
                if j == 0:
                    st._noise_block(block, min(NOISE_BLOCK, N - k))
                mul(sigma, block[j], out=tmp)
                add(Y, tmp, out=Y)
            if delayed:                 # store this step's y, feed the one d steps older (slot (k - d) mod DL)
                st.dbuf[k % DL] = Y
                np.subtract(k, dsteps, out=didx)
                np.remainder(didx, DL, out=didx)
                np.multiply(didx, K * n, out=didx)
                add(didx, dbase, out=didx)
                take(dflat, didx, out=Y)
            if washed:
                if k == 0:
                    np.copyto(eta, Y, where=on)
                sub(Y, eta, out=Yw)
                mul(wc, Yw, out=dw)
                add(eta, dw, out=eta)
                mul(coefb, Yw, out=tmp)
            else:
                mul(coefb, Y, out=tmp)
            if demodulated:             # F = c y cos(theta - delta) = c y (cos delta mu_1 + sin delta mu_2)
                mul(dc, mc, out=t1)
                mul(ds, ms, out=t2)
                add(t1, t2, out=t1)
                mul(tmp, t1, out=Fa)
            else:
                mul(tmp, mc, out=Fa)
            if k == next_sample:
                sample_u[js] = Ua
                sample_avg[js] = period_avg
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
            if nonlinear:               # tmp holds d = c y (or c (y - eta)), the demodulated factor
                nonlinear_step(t, Za, Ua, XIa, tmp, mc, Xn[0], Xn[1])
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
        st.X.reverse()
    samples.next, samples.js = next_sample, js
    return k, t, status, message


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
