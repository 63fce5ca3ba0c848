"""A full-information Nash-equilibrium solver for the plants of any scenario.

It treats the scenario's FMUs as static maps from the agents' actions to their
measurements, estimates the pseudogradient F(u) = (dJ_i/du_i)_i by central
differences of the cost outputs (a payoff counts negated; an agent that
measures a gradient contributes that measurement itself), and solves F(u) = 0
with scipy.optimize.root. At the solution it checks monotonicity: the symmetric
part of the finite-difference Jacobian of F must be positive semidefinite.

The FMUs must be static (outputs a function of the inputs), as the paper's
plants are; each evaluation steps the instances once more at the same inputs,
repeated along connections until the outputs settle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

from . import plant
from .plant import FMUError
from .scenario import Scenario


class NashError(Exception):
    """The solver could not find a Nash equilibrium; the message says why."""


@dataclass
class NashSolution:
    u: np.ndarray                 # per agent, in agent order
    residual: float               # ||F(u)||
    monotone: bool
    min_sym_eig: float            # smallest eigenvalue of the symmetric part of dF/du
    evaluations: int
    message: str

    def describe(self, names: list[str]) -> str:
        vals = ", ".join(f"{n} = {v:.6g}" for n, v in zip(names, self.u))
        mono = ("monotone at the solution" if self.monotone else
                f"NOT monotone at the solution (smallest eigenvalue of the symmetric part of dF/du: "
                f"{self.min_sym_eig:.3g})")
        return f"NE solved from the FMUs: {vals} (|F| = {self.residual:.2g}; {mono})"


class StaticEvaluator:
    """The scenario's FMUs, one instance each, evaluated at given actions."""

    def __init__(self, sc: Scenario):
        self.sc = sc
        self.instances: list[tuple] = []
        self.t = sc.start_time
        self.calls = 0
        try:
            for f in sc.fmus:
                inst = plant.open_slave(f.path, f"{f.name}#nash", kind=f.kind, substeps=f.substeps)
                self.instances.append((f, inst))
                inst.initialize(sc.start_time, sc.stop_time, f.parameters, f.inputs)
        except BaseException:
            self.close()
            raise
        self.by_name = {f.name: inst for f, inst in self.instances}
        # along connections, outputs need up to one pass per FMU to reach every input
        self.passes = len(sc.fmus) + 1 if sc.connections else 1

    def _set(self, ref, value: float) -> None:
        self.by_name[ref.instance].set([ref.vr], [value], self.t)

    def _get(self, ref) -> float:
        return self.by_name[ref.instance].get([ref.vr], self.t)[0]

    def measure(self, u: np.ndarray) -> np.ndarray:
        """Every agent's measurement at actions u (no dither, no noise)."""
        self.calls += 1
        sc = self.sc
        for a, value in zip(sc.agents, u):
            for r in a.drives:
                self._set(r, float(value))
        for _ in range(self.passes):
            for c in sc.connections:
                self._set(c.dst, self._get(c.src))
            for i in sc.order or range(len(self.instances)):
                self.instances[i][1].step(self.t, sc.step)
            self.t += sc.step
        return np.array([self._get(a.measures) for a in sc.agents])

    def close(self) -> None:
        for _, inst in self.instances:
            inst.free()
        self.instances = []


def pseudogradient(ev: StaticEvaluator, u: np.ndarray, rel_step: float = 1e-5) -> np.ndarray:
    sc = ev.sc
    F = np.empty(len(u))
    base = None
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
        g = (ev.measure(up)[i] - ev.measure(dn)[i]) / (2 * d)
        F[i] = -g if a.kind == "payoff" else g
    return F


def solve(sc: Scenario, u0: np.ndarray | None = None, *, tol: float = 1e-10) -> NashSolution:
    """Solve F(u) = 0 for the scenario's agents; raises NashError when it cannot."""
    ev = StaticEvaluator(sc)
    try:
        x0 = np.array([a.u0 for a in sc.agents], float) if u0 is None else np.asarray(u0, float)
        try:
            sol = root(lambda u: pseudogradient(ev, u), x0, method="hybr", tol=tol)
        except FMUError as exc:
            raise NashError(f"an FMU failed while the solver evaluated it: {exc}") from None
        u = sol.x
        F = pseudogradient(ev, u)
        residual = float(np.linalg.norm(F))
        scale = max(1.0, float(np.linalg.norm(pseudogradient(ev, x0))))
        if not sol.success or not np.all(np.isfinite(u)) or residual > 1e-6 * scale:
            raise NashError(f"the root solve of the pseudogradient did not converge ({sol.message.strip()}; "
                            f"|F| = {residual:.3g} at u = {np.array2string(u, precision=4)})")
        # monotonicity at the solution: the symmetric part of dF/du
        n = len(u)
        Jf = np.empty((n, n))
        for j in range(n):
            d = 1e-4 * max(1.0, abs(u[j]))
            up, dn = u.copy(), u.copy()
            up[j] += d
            dn[j] -= d
            Jf[:, j] = (pseudogradient(ev, up) - pseudogradient(ev, dn)) / (2 * d)
        sym = (Jf + Jf.T) / 2
        min_eig = float(np.linalg.eigvalsh(sym).min())
        monotone = min_eig >= -1e-6 * max(1.0, float(np.abs(sym).max()))
        return NashSolution(u=u, residual=residual, monotone=monotone, min_sym_eig=min_eig, evaluations=ev.calls,
                            message=sol.message.strip())
    finally:
        ev.close()
