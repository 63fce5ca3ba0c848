"""A full-information Nash-equilibrium solver for the plants of any scenario.

It evaluates the **steady-state** map from the agents' actions to their
measurements: fresh instances of the scenario's FMUs (never the run's), the
actions held, stepped until every measured output settles (a geometric estimate
of the remaining change below a tolerance, at most ``max_settle_time`` of
simulated time); a static plant settles in as many steps as its connections are
long, a plant with dynamics in its settling time, which is reported. From it,
the pseudogradient F(u) = (dJ_i/du_i)_i by central differences (a payoff counts
negated; an agent that measures a gradient contributes that measurement).

Without bounds it solves F(u) = 0; with bounds (``u_min``/``u_max``) the
box-constrained NE, the variational inequality, through its natural map
u - proj(u - F(u)) = 0. Success is judged by the residual, not by the root
finder's flag. At the solution it checks monotonicity: the symmetric part of
the finite-difference Jacobian of F must be positive semidefinite. The paper's
analysis is unconstrained; bounds are ours.

``nesc-cosim run`` and ``nesc-cosim nash`` call it in the supervised child
process (supervise.py), so that an FMU that crashes while being solved is a
message, not the end of the CLI; ``header`` is the breadcrumb it leaves there.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import numpy as np

from . import plant
from .plant import FMUError
from .scenario import Scenario

SOLVING = 1   # header[3] while the solver runs (supervise.crash_message reads it)


class NashError(Exception):
    """The solver could not find a Nash equilibrium; the message (one line) says why."""


@dataclass
class NashSolution:
    u: np.ndarray                 # per agent, in agent order
    residual: float               # ||F(u)||, or of the natural map with bounds
    monotone: bool
    min_sym_eig: float            # smallest eigenvalue of the symmetric part of dF/du
    evaluations: int
    message: str
    settle_time: float = 0.0      # the longest time the outputs took to settle, s
    bounded: bool = False

    def describe(self, names: list[str]) -> str:
        vals = ", ".join(f"{n} = {v:.6g}" for n, v in zip(names, self.u))
        mono = ("monotone at the solution" if self.monotone else
                f"NOT monotone at the solution (smallest eigenvalue of the symmetric part of dF/du: "
                f"{self.min_sym_eig:.3g})")
        settle = f"; steady state after at most {self.settle_time:.3g} s" if self.settle_time > 0 else ""
        kind = "box-constrained NE" if self.bounded else "NE"
        return f"{kind} solved from the FMUs: {vals} (|F| = {self.residual:.2g}; {mono}{settle})"


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class SteadyStateEvaluator:
    """Fresh instances of the scenario's FMUs, evaluated at held actions until their outputs settle."""

    def __init__(self, sc: Scenario, *, header=None, settle_tol: float = 1e-12,
                 max_settle_time: float | None = None):
        self.sc, self.header = sc, header
        self.instances: list[tuple] = []
        self.t = sc.start_time
        self.calls = 0
        self.settle_tol = settle_tol
        self.max_steps = max(2, int(round((max_settle_time if max_settle_time is not None
                                           else sc.stop_time - sc.start_time) / sc.step)))
        self.longest = 0      # steps the slowest evaluation needed
        self.dynamic = False  # whether any output took longer than the connections need
        try:
            for i, f in enumerate(sc.fmus):
                self._crumb(3 * i)
                inst = plant.open_slave(f.path, f"{f.name}#nash", kind=f.kind, substeps=f.substeps,
                                        integrator=f.integrator, tolerance=f.tolerance, typed=f.typed)
                self.instances.append((f, inst))
                inst.initialize(sc.start_time, None, f.parameters, f.inputs)
        except BaseException:
            self.close()
            raise
        # with FMU state, the difference quotients of a dynamic plant start from one settled base
        self.can_save = all(inst.can_save() for _, inst in self.instances)
        self.index = {f.name: i for i, f in enumerate(sc.fmus)}
        self.by_name = {f.name: inst for f, inst in self.instances}
        self.steppers = [_stepper(inst) for _, inst in self.instances]
        self._buf = (ctypes.c_double * 1)()        # one value in transit along a connection
        self._ptr = ctypes.addressof(self._buf)
        self.moves = self._transfers()
        self._settle = None            # the settle loop's steps in C (_slaves.c nesc_settle), where it is built
        # every Real output of every FMU is watched for settling (a cost at its optimum barely moves
        # while the state still does), each relative to the largest magnitude it has shown; an
        # output that is not measured, at least to its declared nominal (FMI's scale for error
        # tolerances, 1 by default): a plant started at rest shows a velocity only as large as the
        # probe's push, and its rounding floor (the ulps of the position, fed back through a stiff
        # spring) would stay above 1e-12 of that for ever. They are read after every step with one
        # call per instance into one buffer W: the agents' measurements on it, then its outputs.
        from .scenario import REAL_TYPES, _model_description

        floors, vrs_of, self.yidx = [], [], np.empty(len(sc.agents), np.intp)
        for i, (f, _) in enumerate(self.instances):
            md = _model_description(f.path, sc.file, "fmus")
            outs = [v for v in md.modelVariables if v.causality == "output" and v.type in REAL_TYPES
                    and not getattr(v, "dimensions", None)]
            mine = [j for j, a in enumerate(sc.agents) if a.measures.instance == f.name]
            self.yidx[mine] = np.arange(len(floors), len(floors) + len(mine))
            vrs_of.append((len(floors), [sc.agents[j].measures.vr for j in mine] + [v.valueReference for v in outs]))
            floors += [1e-300] * len(mine) + [_nominal(v) for v in outs]
        self.wfloor = np.array(floors, float)
        n = len(floors)
        self.W, self.prev, self.D = np.empty(n), np.empty(n), np.empty(n)
        self.reads = [(i, self.instances[i][1], *self.instances[i][1].plain()[2:4], (ctypes.c_uint * len(vrs))(*vrs),
                       len(vrs), self.W[off:off + len(vrs)].ctypes.data) for i, (off, vrs) in enumerate(vrs_of) if vrs]
        self.wscale = None
        self.order = list(sc.order) if sc.order else list(range(len(self.instances)))
        # along connections, outputs need up to one pass per FMU to reach every input
        self.passes = len(sc.fmus) + 1 if sc.connections else 1
        self._settle = _settle_ctx(self)

    def _crumb(self, code: int) -> None:
        if self.header is not None:
            self.header[3] = SOLVING
            self.header[2] = code
            self.header[6] += 1    # master.H_CALLS: progress, for the parent's watchdog

    def _set(self, ref, value: float) -> None:
        self._crumb(3 * self.index[ref.instance])
        self.by_name[ref.instance].set([ref.vr], [value], self.t)

    def _get(self, ref) -> float:
        self._crumb(3 * self.index[ref.instance] + 2)
        return self.by_name[ref.instance].get([ref.vr], self.t)[0]

    def _transfers(self) -> list[tuple]:
        """Each connection resolved once into the raw calls that carry it (the same FMI calls, in
        the same order, as an instance's get and set: 3-5x cheaper per step than through them):
        (agent index or -1, source instance index, its get_real, handle, value reference array,
        destination instance index, its set_real, handle, value reference array)."""
        sc, out = self.sc, []
        for c in sc.connections:
            di, (set_real, _, _, hd, _) = self.index[c.dst.instance], self.by_name[c.dst.instance].plain()
            dst = (di, set_real, hd, (ctypes.c_uint * 1)(c.dst.vr))
            if c.src.causality == "agent":
                out.append((sc.agent_names.index(c.src.instance[len("agents."):]), -1, None, None, None) + dst)
            else:
                si, (_, _, get_real, hs, _) = self.index[c.src.instance], self.by_name[c.src.instance].plain()
                out.append((-1, si, get_real, hs, (ctypes.c_uint * 1)(c.src.vr)) + dst)
        return out

    def _step_all(self, u: np.ndarray) -> None:
        sc, t, buf, ptr = self.sc, self.t, self._buf, self._ptr
        header = self.header
        for j, si, get_real, hs, svr, di, set_real, hd, dvr in self.moves:
            if j >= 0:
                buf[0] = float(u[j])
            else:
                if header is not None:
                    self._crumb(3 * si + 2)
                st = get_real(hs, svr, 1, ptr)
                if st > 1:
                    inst = self.instances[si][1]
                    plant._check(st, inst.name, inst.fn_names[2], t)
            if header is not None:
                self._crumb(3 * di)
            st = set_real(hd, dvr, 1, ptr)
            if st > 1:
                inst = self.instances[di][1]
                plant._check(st, inst.name, inst.fn_names[0], t)
        for i in self.order:
            if header is not None:
                self._crumb(3 * i + 1)
            self.steppers[i](t, sc.step)
        self.t = t + sc.step

    def measure(self, u: np.ndarray) -> np.ndarray:
        """Every agent's steady-state measurement at actions u (no dither, no noise)."""
        self.calls += 1
        sc = self.sc
        u = np.asarray(u, float)
        for a, value in zip(sc.agents, u):
            for r in a.drives:
                self._set(r, float(value))
        if self._settle is not None:
            return self._measure_compiled(u)
        # settled: three steps without any change (a static plant), or, for a plant with dynamics,
        # a geometric estimate of the change still to come below the tolerance in two windows of
        # WINDOW steps running. The estimate follows the largest change per step in a window (an
        # oscillating decay shrinks window by window, not step by step) and, for each output that
        # drifts (moved over the window by more than 4 of its largest steps), its net change over
        # the window: near the rounding floor a slow decay's change per step is quantised into equal
        # windows and then a drop by one quantum, which alone looks like a fast decay (a room plant
        # with tau = 200 s at h = 0.1 s was taken as settled with 1.7e-11 of its cost still to come).
        # Two windows at the rounding floor where nothing drifts are settled too: ulps come and go
        # (the ulps of a position, fed back through a stiff spring, keep a cost jittering by 3e-16)
        zeros, win, last_win, settled = 0, 0.0, None, 0
        W, prev, D = self.W, self.prev, self.D
        winv, w0 = np.zeros_like(W), np.zeros_like(W)    # each output's largest step, its value, this window
        last_net = None
        for k in range(1, self.max_steps + 1):
            self._step_all(u)
            self._read()
            if k == 1:
                w0[:] = W                    # the first window's net change is from here
            elif k >= self.passes:
                np.subtract(W, prev, out=D)
                np.abs(D, out=D)
                np.divide(D, self.wscale, out=D)
                delta = float(D.max())
                zeros = zeros + 1 if delta == 0.0 else 0
                if zeros >= 3:
                    return self._settled(k)
                win = max(win, delta) if delta == delta else np.inf
                np.maximum(winv, D, out=winv)
                if k % WINDOW == 0:
                    net = np.abs(W - w0) / self.wscale
                    remaining = _window_rest(win, last_win, net, winv, last_net)
                    settled = settled + 1 if remaining <= self.settle_tol else 0
                    last_win, win, last_net = win, 0.0, net
                    winv[:] = 0.0
                    w0[:] = W
                    if settled >= 2:
                        return self._settled(k)
            prev[:] = W
        raise self._unsettled(u)

    def _measure_compiled(self, u: np.ndarray) -> np.ndarray:
        """measure's loop with its steps in C (nesc_settle: each step as _step_all, _read and the
        per-step part of the test take it, the same operations in the same order); the windows are
        judged here, as in the loop above."""
        ctx, lib = self._settle
        c, arrays = ctx
        arrays["u"][:] = u
        W, prev, winv, w0, ws = (arrays[k] for k in ("W", "prev", "winv", "w0", "wscale"))
        winv[:] = 0.0
        w0[:] = 0.0
        c.zeros, c.win, c.t = 0, 0.0, self.t
        k = ctypes.c_int64(0)
        settled, last_win, last_net = 0, None, None
        while True:
            code = lib.nesc_settle(ctypes.byref(c), ctypes.byref(k), self.max_steps)
            self.t = c.t
            if c.wscaled:
                self.wscale = ws
            if code == SETTLE_FAILED:
                inst = self.instances[c.err_inst][1]
                plant._check(int(c.err_status), inst.name, inst.function_name(1) if c.err_fn == 1
                             else inst.fn_names[int(c.err_fn)], c.err_t)
            if code == SETTLE_ZEROS:
                return self._settled(k.value)
            if code == SETTLE_END:
                break
            win = c.win
            net = np.abs(W - w0) / ws
            remaining = _window_rest(win, last_win, net, winv, last_net)
            settled = settled + 1 if remaining <= self.settle_tol else 0
            last_win, last_net = win, net
            c.win = 0.0
            winv[:] = 0.0
            w0[:] = W
            if settled >= 2:
                return self._settled(k.value)
            prev[:] = W
        raise self._unsettled(u)

    def _unsettled(self, u: np.ndarray) -> "NashError":
        return NashError(f"the measured outputs did not settle within {self.max_steps * self.sc.step:g} s of "
                         f"simulated time at u = {np.array2string(u, precision=4)} (no steady state there; raise "
                         "solver.max_settle_time if the plant is slow)")

    def _read(self) -> None:
        """The measurements and every FMU output now, into W; their scales grow with what they have shown."""
        t, header = self.t, self.header
        for i, inst, get_real, h, arr, n, ptr in self.reads:
            if header is not None:
                self._crumb(3 * i + 2)
            st = get_real(h, arr, n, ptr)
            if st > 1:
                plant._check(st, inst.name, inst.fn_names[2], t)
        if self.wscale is None:
            self.wscale = np.maximum(np.abs(self.W), self.wfloor)
        else:
            np.maximum(self.wscale, np.abs(self.W), out=self.wscale)

    def _settled(self, k: int) -> np.ndarray:
        self.longest = max(self.longest, k)
        if k > self.passes + 3:
            self.dynamic = True
        return self.W[self.yidx]

    def probe(self, u: np.ndarray) -> None:
        """Whether the plants have dynamics, found by a step in each action from u (a plant that
        starts at its steady state looks static at u itself)."""
        self.measure(u)
        for i in range(len(u)):
            v = u.copy()
            v[i] += 1e-3 * max(1.0, abs(u[i]))
            self.measure(v)

    def save(self):
        """Every instance's state and the time, where every FMU offers FMU state (else None)."""
        if not self.can_save:
            return None
        return self.t, [inst.save(self.t) for _, inst in self.instances]

    def restore(self, snap) -> None:
        self.t = snap[0]
        for (_, inst), s in zip(self.instances, snap[1]):
            inst.restore(s, self.t)

    def release(self, snap) -> None:
        for (_, inst), s in zip(self.instances, snap[1]):
            inst.release(s)

    @property
    def settle_time(self) -> float:
        return self.longest * self.sc.step if self.dynamic else 0.0

    def close(self) -> None:
        for _, inst in self.instances:
            inst.free()
        self.instances = []


SETTLE_WINDOW, SETTLE_ZEROS, SETTLE_END, SETTLE_FAILED = 0, 1, 2, 3     # _slaves.c nesc_settle's returns


class _SettleInst(ctypes.Structure):
    _fields_ = [("c", ctypes.c_void_p), ("set", ctypes.c_void_p), ("step", ctypes.c_void_p),
                ("get", ctypes.c_void_p), ("terminated", ctypes.c_void_p), ("vr", ctypes.c_void_p),
                ("n", ctypes.c_int64), ("w", ctypes.c_void_p)]


class _Settle(ctypes.Structure):
    _fields_ = ([(n, ctypes.c_int64) for n in ("ninst", "norder", "nmoves", "nw", "passes", "window", "wscaled",
                                               "zeros")]
                + [(n, ctypes.c_void_p) for n in ("inst", "order", "mv_agent", "mv_src", "mv_dst", "mv_svr",
                                                  "mv_dvr", "u", "W", "prev", "D", "wscale", "winv", "w0",
                                                  "wfloor", "header")]
                + [("t", ctypes.c_double), ("h", ctypes.c_double), ("win", ctypes.c_double),
                   ("err_inst", ctypes.c_int64), ("err_fn", ctypes.c_int64), ("err_status", ctypes.c_int64),
                   ("err_t", ctypes.c_double)])


def _settle_ctx(ev: "SteadyStateEvaluator"):
    """The C settle loop's context for the evaluator ((struct, its arrays), library), or None
    where the compiled library is not built (the Python loop then steps)."""
    from . import fastpath

    clib = fastpath.library()
    if clib is None:
        return None
    if not hasattr(clib, "_settle_typed"):
        clib.nesc_settle.argtypes = [ctypes.POINTER(_Settle), ctypes.POINTER(ctypes.c_int64), ctypes.c_int64]
        clib.nesc_settle.restype = ctypes.c_int64
        clib._settle_typed = True
    n = len(ev.W)
    arrays = {"W": ev.W, "prev": ev.prev, "D": ev.D, "wscale": np.empty(n), "winv": np.zeros(n), "w0": np.zeros(n),
              "wfloor": np.ascontiguousarray(ev.wfloor), "u": np.zeros(len(ev.sc.agents))}
    insts = (_SettleInst * len(ev.instances))()
    reads = {r[0]: r for r in ev.reads}
    for i, (_, inst) in enumerate(ev.instances):
        c, set_, step, get, term = inst.compiled(clib)
        p = insts[i]
        p.c, p.set, p.step, p.get, p.terminated = c, set_, step, get, term or None
        if i in reads:
            _, _, _, _, vrs, nv, ptr = reads[i]
            p.vr, p.n, p.w = ctypes.addressof(vrs), nv, ptr
    order = np.array(ev.order, np.int64)
    mv = ev.moves
    agent = np.array([m[0] for m in mv], np.int64)
    src = np.array([m[1] for m in mv], np.int64)
    dst = np.array([m[5] for m in mv], np.int64)
    svr = (ctypes.c_uint * max(1, len(mv)))(*[m[4][0] if m[4] is not None else 0 for m in mv])
    dvr = (ctypes.c_uint * max(1, len(mv)))(*[m[8][0] for m in mv])
    keep = [insts, order, agent, src, dst, svr, dvr]
    c = _Settle(ninst=len(ev.instances), norder=len(order), nmoves=len(mv), nw=n, passes=ev.passes, window=WINDOW,
                wscaled=0, zeros=0, inst=ctypes.addressof(insts), order=order.ctypes.data,
                mv_agent=agent.ctypes.data, mv_src=src.ctypes.data, mv_dst=dst.ctypes.data,
                mv_svr=ctypes.addressof(svr), mv_dvr=ctypes.addressof(dvr),
                header=ev.header.ctypes.data if ev.header is not None else None, h=ev.sc.step)
    for name, arr in arrays.items():
        setattr(c, name, arr.ctypes.data)
    arrays["keep"] = keep
    return (c, arrays), clib


WINDOW = 20       # steps per window of the settling test
# the rounding floor: a window whose largest change per step is at most 64 ulps of each output's scale
ROUNDING = 64 * np.finfo(float).eps


def _window_rest(win: float, last_win, net: np.ndarray, winv: np.ndarray, last_net) -> float:
    """The settling test's judgement of one window: the change still to come, from the window's
    largest change per step ``win`` (the window before: ``last_win``) and, for each output that
    drifted (its net change ``net`` over the window beyond 4 of its largest steps ``winv``), its
    net change against the window before's ``last_net``; 0 at the rounding floor with nothing drifting."""
    if win == 0.0:
        return 0.0
    remaining = _geometric(win, last_win)
    drift = net > 4.0 * winv
    if drift.any():
        return max(remaining, _geometric(net[drift], last_net[drift])) if last_net is not None else np.inf
    return 0.0 if win <= ROUNDING else remaining


def _geometric(change, last) -> float:
    """The change still to come after a window whose change is ``change`` (the one before: ``last``),
    were the decay geometric; inf where it did not shrink (the largest, for arrays)."""
    if last is None:
        return np.inf
    change, last = np.asarray(change, float), np.asarray(last, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = change / last
        rest = np.where(change == 0.0, 0.0, np.where(change < last, change * rho / (1.0 - rho), np.inf))
    return float(rest.max()) if rest.size else 0.0


def _nominal(v) -> float:
    """A variable's declared nominal magnitude (FMI: 1 where none is declared)."""
    try:
        n = abs(float(v.nominal)) if v.nominal is not None else 1.0
    except ValueError:
        n = 1.0
    return n if n > 0.0 and n == n and n != float("inf") else 1.0


def _stepper(inst):
    """The instance's step: for model exchange the compiled adapter's (``_slaves.c``'s me_step,
    the same RK4 and event handling as the plain Python one, statement for statement) where the
    compiled engine is built, else the plain step."""
    import ctypes

    from . import fastpath

    clib = fastpath.library() if inst.kind == "me" else None
    if clib is None:
        return inst.step
    handle, _, address, _, _ = inst.compiled(clib)
    fn = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)(address)

    def step(t: float, h: float) -> None:
        plant._check(fn(handle, t, h, 1), inst.name, inst.function_name(1), t)

    step.keep = fn            # the ctypes callable lives as long as the stepper
    return step


def central_jacobian(f, u: np.ndarray, rel: float, cols=None) -> np.ndarray:
    """df/du at u by central differences, a step of rel * max(1, |u_k|) in each action k (only in
    ``cols``, where given: the other columns nan), the points in order (u_k up, then down): the
    solver's monotonicity check, and tune's probes of the measurements and the pseudogradient."""
    u = np.asarray(u, float)
    J = None
    for k in range(len(u)) if cols is None else cols:
        d = rel * max(1.0, abs(u[k]))
        up, dn = u.copy(), u.copy()
        up[k] += d
        dn[k] -= d
        col = (np.asarray(f(up)) - np.asarray(f(dn))) / (2 * d)
        if J is None:
            J = np.full((len(col), len(u)), np.nan)
        J[:, k] = col
    return J if J is not None else np.full((0, len(u)), np.nan)


def pseudogradient(ev: SteadyStateEvaluator, u: np.ndarray, rel_step: float = 1e-5) -> np.ndarray:
    """F(u) by central differences. A dynamic plant whose FMUs offer FMU state is settled at u
    first and each evaluation starts from that state (F then is a function of u, not of the
    order of the evaluations); otherwise each goes on from where the last one settled."""
    sc = ev.sc
    F = np.empty(len(u))
    base = None
    snap = None
    if ev.dynamic and ev.can_save:
        base = ev.measure(u)
        snap = ev.save()
    try:
        for i, a in enumerate(sc.agents):
            if a.kind == "gradient":
                if base is None:
                    base = ev.measure(u)
                F[i] = base[i]
                continue
            d = rel_step * max(1.0, abs(u[i]))
            up, dn = u.copy(), u.copy()
            up[i] += d
            dn[i] -= d
            hi = ev.measure(up)[i]
            if snap is not None:
                ev.restore(snap)
            lo = ev.measure(dn)[i]
            if snap is not None:
                ev.restore(snap)
            g = (hi - lo) / (2 * d)
            F[i] = -g if a.kind == "payoff" else g
    finally:
        if snap is not None:
            ev.release(snap)
    return F


class _Reached(Exception):
    """The residual is at its target: (u, G) where it was."""


@dataclass
class _Ended:
    """A root solve ended by the residual's target, in the shape of scipy's result."""
    x: np.ndarray
    message: str


def solve(sc: Scenario, u0: np.ndarray | None = None, *, tol: float = 1e-10, header=None) -> NashSolution:
    """Solve for the scenario's NE (box-constrained with bounds); raises NashError when it cannot."""
    from scipy.optimize import root    # here: a run imports this module for costs_at, not scipy

    lo = np.array([a.u_min for a in sc.agents])
    hi = np.array([a.u_max for a in sc.agents])
    bounded = bool(np.isfinite(lo).any() or np.isfinite(hi).any())
    try:
        ev = SteadyStateEvaluator(sc, header=header, max_settle_time=sc.solver_settle_time)
    except FMUError as exc:
        raise NashError(f"an FMU failed while the solver set it up: {_one_line(exc)}") from None
    try:
        x0 = np.array([a.u0 for a in sc.agents], float) if u0 is None else np.asarray(u0, float)
        x0 = np.clip(x0, lo, hi)

        stop = [-1.0]    # |G| at which a dynamic plant's solve ends: F's noise floor there (below)

        def residual_map(u: np.ndarray) -> np.ndarray:
            F = pseudogradient(ev, u, rel_step)
            G = u - np.clip(u - F, lo, hi) if bounded else F
            if float(np.linalg.norm(G)) <= stop[0] and (not bounded or bool(np.all((u >= lo) & (u <= hi)))):
                raise _Reached(np.array(u, float), G)
            return G

        rel_step = 1e-5
        try:
            ev.probe(x0)                       # settles the plants and steps each action: are they dynamic?
            if ev.dynamic:
                rel_step = 1e-4                # settled values carry ~1e-12 relative error: larger differences
            G0 = residual_map(x0)
            # success is a residual a millionth of the plant's own size: the larger of the residual at
            # u0 and at u0 moved by a thousandth (u0 may be the NE itself); never an absolute 1 (a stiff
            # mass-damper's cost moves by 1e-7 per newton: at u0 = 0 its |F| is 2e-7)
            nudge = x0 + 1e-3 * np.maximum(1.0, np.abs(x0))
            scale = max(float(np.linalg.norm(G0)), float(np.linalg.norm(residual_map(np.clip(nudge, lo, hi)))), 1e-300)
            if ev.dynamic:
                # a settled plant's F carries ~1e-12 / rel_step of noise: hybr, asked for xtol 1e-10, goes on
                # differencing that noise (a 2-agent linear room plant: one Newton step to |F| = 1e-7 of its
                # size, 4e-13 the next, then 12 more evaluations of F at 2e-13); it ends at 1e-10 of the size
                stop[0] = 1e-10 * scale
            # hybr from u0; where it stalls (a kink of the plant, e.g. a generator that cannot produce
            # below zero, makes its Jacobian singular) again from one and a tenth of a step of the
            # natural map, x - G(x), from u0 and from the best point so far
            starts = [x0, x0 - G0, x0 - 0.1 * G0]
            best = None
            for i in range(len(starts) + 1):
                start = starts[i] if i < len(starts) else best[1] - best[2]   # best: (|G|, u, G, sol)
                try:
                    sol = root(residual_map, np.clip(start, lo, hi), method="hybr", tol=tol)
                    u = np.clip(sol.x, lo, hi) if bounded else sol.x
                    G = residual_map(u)
                except _Reached as reached:
                    u, G = reached.args
                    sol = _Ended(u, "the residual reached 1e-10 of its size (the settled plant's noise floor)")
                residual = float(np.linalg.norm(G)) if np.all(np.isfinite(u)) else math.inf
                if best is None or residual < best[0]:
                    best = (residual, u, G, sol)
                if residual <= 1e-6 * scale:       # judged by the residual, not by the root finder's flag
                    break
            residual, u, G, sol = best
        except FMUError as exc:
            raise NashError(f"an FMU failed while the solver evaluated it: {_one_line(exc)}") from None
        if not residual <= 1e-6 * scale:
            raise NashError(f"the root solve of the {'natural map' if bounded else 'pseudogradient'} did not "
                            f"converge from u0 nor from {len(starts)} restarts (best |F| = {residual:.3g} at u = "
                            f"{np.array2string(u, precision=4)}; the root finder said: {_one_line(sol.message)})")
        # monotonicity at the solution: the symmetric part of dF/du
        Jf = central_jacobian(lambda x: pseudogradient(ev, x, rel_step), u, 1e-4)
        sym = (Jf + Jf.T) / 2
        min_eig = float(np.linalg.eigvalsh(sym).min())
        monotone = min_eig >= -1e-6 * max(1.0, float(np.abs(sym).max()))
        return NashSolution(u=u, residual=residual, monotone=monotone, min_sym_eig=min_eig, evaluations=ev.calls,
                            message=_one_line(sol.message), settle_time=ev.settle_time, bounded=bounded)
    finally:
        ev.close()
        if header is not None:
            header[3] = 0


def costs_at(sc: Scenario, u) -> np.ndarray:
    """Each agent's cost (``Agent.cost``, a payoff as the plant gives it; nan for an agent without
    one) with the actions held at u until the plant settles, no dither, no noise: J_i(u*) for the
    regrets. It waits at most ``solver.max_settle_time``, else a quarter of the run; raises
    NashError (it did not settle) or FMUError."""
    settle = sc.solver_settle_time if sc.solver_settle_time is not None else 0.25 * (sc.stop_time - sc.start_time)
    ev = SteadyStateEvaluator(sc, max_settle_time=settle)
    try:
        ev.measure(np.asarray(u, dtype=float))
        return np.array([ev._get(a.cost) if a.cost is not None else math.nan for a in sc.agents])
    finally:
        ev.close()


def with_nash(sc: Scenario) -> tuple[Scenario, str]:
    """A scenario without a known NE gets the one the solver finds in its FMUs (in this process),
    with a line about it; one whose NE the solver cannot find keeps none, and the line says why."""
    if sc.nash is not None:
        return sc, ""
    import dataclasses

    try:
        sol = solve(sc)
    except NashError as exc:
        return sc, f"NE: not known, and the solver found none: {exc}"
    return dataclasses.replace(sc, nash=tuple(float(v) for v in sol.u)), sol.describe(sc.agent_names)
