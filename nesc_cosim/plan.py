"""The plan of an ensemble: everything both engines read that follows from the members alone,
built once and never changed (its arrays are read-only): the signal layout, the index tables of
every exchange, the agent groups and flags, and the controllers' constant arrays.

The signal row ``SIG`` of each member is [applied actions of the agents | outputs of each FMU
instance | agents' nominal actions used as sources | copies of delayed connections' sources].
An FMU instance's inputs are one ``np.take(SIG, in_idx[i])`` away, its outputs land at
``col0[i]`` onwards. The compiled engine's specialisation (fastpath.spec_header) keys off this
plan's content.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import controllers
from .scenario import Scenario


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
    sc: Scenario                  # the first member (the structure all share)
    K: int
    n: int
    W: int                        # columns of a signal row
    col_names: tuple              # what each column holds (fault messages name it)
    out_vars: tuple               # per FMU (scenario order): the VarRefs read after its step
    in_vars: tuple                # per FMU: (VarRef, SIG column) of each input set before its step
    col0: tuple                   # per FMU: the SIG column of its first output
    in_idx: tuple                 # per FMU: SIG columns of its inputs
    meas_idx: np.ndarray          # per agent: the SIG column it measures
    chk_cols: np.ndarray          # the exchanged outputs (measured, connected): checked for finiteness
    rec_cols: np.ndarray          # [record] variables
    cost_cols: np.ndarray         # per agent: the SIG column of its cost (for its regret; metrics.Metrics.costed)
    u_src: np.ndarray             # agents' nominal actions as sources: agent -> SIG column
    u_dst: np.ndarray
    held_src: np.ndarray          # delayed connections: SIG columns copied at the start of a step
    held_dst: np.ndarray
    tab_dst: np.ndarray           # inputs fed from tables: their SIG columns ...
    tables: tuple                 # ... and, per FMU with a table, (its InputTable, its first column's index)
    T: np.ndarray                 # 3 x 4 x K x n: the controllers' exact one-step transitions
    rot: tuple                    # (cos, sin) of one step of each oscillator, K x n
    init: np.ndarray              # K x n x 4: z0, u0, xi0, 0
    amp0: np.ndarray              # K x n dither amplitudes
    coef0: np.ndarray             # K x n demodulation gains
    sigma: np.ndarray             # K x n noise standard deviations
    noise_slot: np.ndarray        # agent -> its noise slot (a vector agent's actions share one)
    n_slots: int
    draw: np.ndarray              # K x slots: a normal is drawn (sigma != 0)
    lo: np.ndarray                # K x n bounds
    hi: np.ndarray
    wc: np.ndarray                # K x n washout filter coefficients (0: none)
    demod: tuple                  # (cos, sin) of each agent's demodulation phase, K x n
    noisy: bool
    bounded: bool
    washed: bool
    demodulated: bool             # some agent demodulates with a phase (F = c y (dc mu_1 + ds mu_2))
    law: np.ndarray               # K x n: each agent's nonlinear part (controllers.LINEAR: none)
    nl_q: np.ndarray              # K x n: controllers.nonlinear_constants, one array each
    nl_r: np.ndarray
    nl_w: np.ndarray
    nl_c: np.ndarray
    nl_itau: np.ndarray
    anchor: np.ndarray            # K x n: u0, tikhonov's anchor
    nonlinear: bool               # some agent has a nonlinear part (fixed-time, newton, tikhonov)
    dsteps: np.ndarray            # K x n: each agent's measurement delay in steps (0: none)
    delayed: bool                 # some agent's measurement is delayed
    DL: int                       # the delay ring's length: the longest delay + 1 steps

    @property
    def R(self) -> int:
        return len(self.rec_cols)


def _frozen(a) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _layout(sc: Scenario) -> dict:
    """The signal layout and the index tables of every exchange."""
    n = len(sc.agents)
    out_vars: list[list] = [[] for _ in sc.fmus]
    spec_index = {f.name: i for i, f in enumerate(sc.fmus)}
    exchanged = [a.measures for a in sc.agents] + [c.src for c in sc.connections if c.src.causality != "agent"]
    costs = [a.cost for a in sc.agents if a.cost is not None]
    for r in exchanged + list(sc.record.variables) + costs:   # recorded variables, costs are read with the outputs
        lst = out_vars[spec_index[r.instance]]
        if r not in lst:
            lst.append(r)
    col, names = {}, [f"{a.name} (applied)" for a in sc.agents]
    chan = {a.name: j for j, a in enumerate(sc.agents)}
    for c in sc.connections:          # agents' applied actions are the first n columns
        if c.src.causality == "agent" and c.src.name == "applied":
            col[str(c.src)] = chan[c.src.instance[len("agents."):]]
    w = n
    for lst in out_vars:
        for r in lst:
            col[str(r)] = w
            names.append(str(r))
            w += 1
    u_src, u_dst = [], []             # agents' nominal actions as sources: a column each
    for c in sc.connections:
        if c.src.causality == "agent" and c.src.name == "u" and str(c.src) not in col:
            col[str(c.src)] = w
            u_src.append(chan[c.src.instance[len("agents."):]])
            u_dst.append(w)
            names.append(f"{c.src} (nominal action)")
            w += 1
    held_src, held_dst, held_col = [], [], {}   # delayed connections read a copy made at the step's start
    for c in sc.connections:
        if c.delayed and str(c.src) not in held_col:
            held_col[str(c.src)] = w
            held_src.append(col[str(c.src)])
            held_dst.append(w)
            names.append(f"{c.src} (start of step)")
            w += 1
    in_vars: list[list] = [[] for _ in sc.fmus]
    tab_dst, tables = [], []      # inputs fed from tables: a column each, written at the start of every step
    for i, f in enumerate(sc.fmus):
        if f.table is not None:
            tables.append((f.table, len(tab_dst)))
            for r in f.table.refs:
                in_vars[i].append((r, w))
                tab_dst.append(w)
                names.append(f"{r} (table)")
                w += 1
    for j, a in enumerate(sc.agents):
        for r in a.drives:
            in_vars[spec_index[r.instance]].append((r, j))
    for c in sc.connections:
        in_vars[spec_index[c.dst.instance]].append((c.dst, held_col[str(c.src)] if c.delayed else col[str(c.src)]))
    idx = lambda v: _frozen(np.array(v, dtype=np.intp))  # noqa: E731
    return dict(W=w, col_names=tuple(names), out_vars=tuple(tuple(v) for v in out_vars),
                in_vars=tuple(tuple(v) for v in in_vars),
                col0=tuple(col[str(v[0])] if v else 0 for v in out_vars),
                in_idx=tuple(idx([s for _, s in v]) for v in in_vars),
                meas_idx=idx([col[str(a.measures)] for a in sc.agents]),
                # the column each agent's regret integrates (its measured column, unused, where it has no cost)
                cost_cols=idx([col[str(a.cost if a.cost is not None else a.measures)] for a in sc.agents]),
                chk_cols=idx(sorted({col[str(r)] for r in exchanged})),
                rec_cols=idx([col[str(r)] for r in sc.record.variables]),
                u_src=idx(u_src), u_dst=idx(u_dst), held_src=idx(held_src), held_dst=idx(held_dst),
                tab_dst=idx(tab_dst), tables=tuple(tables))


def table_values(plan: "Plan", k0: int, k1: int, out: np.ndarray) -> None:
    """The table inputs' values at the steps k0 .. k1-1 into out[: k1 - k0] (rows: steps, columns:
    plan.tab_dst): the same numbers for both engines."""
    sc = plan.sc
    t = sc.start_time + np.arange(k0, k1) * sc.step
    for table, first in plan.tables:
        out[: k1 - k0, first: first + len(table.refs)] = table.at(t)


def _controllers(members: list[Scenario]) -> dict:
    """The controllers' constant arrays over (member, agent)."""
    sc = members[0]
    h, K = sc.step, len(members)
    T = controllers.transitions(members, h, sc.integrator)                                 # K n 3 4
    w = np.array([[controllers.omega(a) * h for a in m.agents] for m in members])
    sigma = np.array([[a.noise_sigma for a in m.agents] for m in members])
    owners = list(dict.fromkeys(a.owner for a in sc.agents))
    slot = np.array([owners.index(a.owner) for a in sc.agents], dtype=np.intp)
    # nothing is drawn for a slot whose sigma is 0: per member, per step, one standard normal for
    # each noisy slot in order (the stream both engines draw; master.NOISE_STREAM names it)
    draw = np.zeros((K, len(owners)), dtype=bool)
    for s in range(len(owners)):
        draw[:, s] = (sigma[:, slot == s] != 0.0).any(axis=1)
    lo = np.array([[a.u_min for a in m.agents] for m in members])
    hi = np.array([[a.u_max for a in m.agents] for m in members])
    # washout (high-pass) on the measurement: eta += wc (y - eta), the agent demodulates y - eta
    wc = np.array([[-math.expm1(-2.0 * math.pi * a.washout * h) if a.washout else 0.0 for a in m.agents]
                   for m in members])
    # a measurement delay: each element's measurement goes through a ring of DL = longest delay + 1 steps
    dsteps = np.array([[int(round(a.delay / h)) for a in m.agents] for m in members], dtype=np.int64).reshape(K, -1)
    dphi = np.array([[a.demod_phase for a in m.agents] for m in members], dtype=float).reshape(K, -1)
    law = np.array([[controllers.law(a) for a in m.agents] for m in members], dtype=np.int64).reshape(K, -1)
    nl = np.array([[controllers.nonlinear_constants(a, h) for a in m.agents] for m in members],
                  dtype=float).reshape(K, -1, 5)
    return dict(T=_frozen(T.transpose(2, 3, 0, 1)), rot=(_frozen(np.cos(w)), _frozen(np.sin(w))),
                demod=(_frozen(np.cos(dphi)), _frozen(np.sin(dphi))), demodulated=bool(dphi.any()),
                law=_frozen(law), nonlinear=bool(law.any()),
                anchor=_frozen(np.array([[a.u0 for a in m.agents] for m in members], dtype=float).reshape(K, -1)),
                **{f"nl_{x}": _frozen(nl[:, :, j]) for j, x in enumerate(("q", "r", "w", "c", "itau"))},
                init=_frozen(np.array([[[a.z0, a.u0, a.xi0, 0.0] for a in m.agents] for m in members])),
                amp0=_frozen(np.array([[a.a for a in m.agents] for m in members])),
                coef0=_frozen(np.array([[controllers.demodulation_gain(a) for a in m.agents] for m in members])),
                sigma=_frozen(sigma), noise_slot=_frozen(slot), n_slots=len(owners), draw=_frozen(draw),
                lo=_frozen(lo), hi=_frozen(hi), wc=_frozen(wc), noisy=bool(sigma.any()),
                bounded=bool(np.isfinite(lo).any() or np.isfinite(hi).any()), washed=bool(wc.any()),
                dsteps=_frozen(dsteps), delayed=bool(dsteps.any()), DL=int(dsteps.max(initial=0)) + 1)


def build(members: list[Scenario]) -> Plan:
    """The plan of an ensemble of members that share one structure."""
    sc = members[0]
    return Plan(sc=sc, K=len(members), n=len(sc.agents), **_layout(sc), **_controllers(members))
