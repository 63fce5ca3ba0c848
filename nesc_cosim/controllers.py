"""The extremum-seeking controllers, one per agent, as linear systems.

Every algorithm has the state x = (z, u, xi) and one scalar input F, held
constant over a communication step (zero-order hold on the measurement):

    x' = A x + b F

- ``nesc`` (Krilasevic & Grammatico, eq. "single agent dynamics"):
  z' = g e (-z + u),  u' = g e (-u + z - xi),  xi' = g (-xi + F)
- ``frihauf`` (Frihauf, Krstic & Basar 2012, as the paper uses it): u' = -g e F,
  no filter. In their notation u_i = u^_i + a_i sin(w_i t), u^_i' = -k_i a_i sin(w_i t) J_i;
  with our F = (2/a) J cos(2 pi kappa t) that is k_i = 2 g e / a_i^2 (and cos for sin,
  a phase shift of the dither).
- ``frihauf-filtered`` (the paper's modified version): u' = -g e xi, xi' = g (-xi + F)
- ``gradient``: the nesc dynamics driven by a measured gradient (the market regulator).
- ``pseudogradient``: plain pseudogradient play u' = -g F on a measured gradient, the
  full-information scheme the paper's introduction argues against (on a merely monotone game,
  e.g. its bilinear example, its orbit keeps its radius about the NE; with F held over each
  step it spirals slowly outwards): the benchmark's negative control.

Every ESC algorithm has its full-information counterpart: the same dynamics with
kind = "gradient", F = gain y on a measured gradient y = dJ_i/du_i, no dither (``gradient``
is nesc's).

For the ESC algorithms F = gain (2/a) s y cos(2 pi kappa t_k), where y is the
measurement produced by the applied action u + a cos(2 pi kappa t_k) and s = +1
for a cost, -1 for a payoff; where a gradient is measured (kind = "gradient"), F = gain y. Because F is held over
the step, the exact discretisation is x_{k+1} = Phi x_k + Gamma F_k with
[Phi Gamma] the top rows of expm([[A, b], [0, 0]] h), computed once per agent
(Van Loan). ``rk4`` uses the RK4 step of the same linear system instead, as a
cross-check.
"""

from __future__ import annotations

import math

import numpy as np

from .scenario import Agent

STATE = ("z", "u", "xi")


def continuous(agent: Agent) -> tuple[np.ndarray, np.ndarray]:
    """A (3x3) and b (3) of the agent's controller."""
    g, e = agent.gamma, agent.epsilon
    A = np.zeros((3, 3))
    b = np.zeros(3)
    if agent.algorithm in ("nesc", "gradient"):
        A[0, 0], A[0, 1] = -g * e, g * e
        A[1, 0], A[1, 1], A[1, 2] = g * e, -g * e, -g * e
        A[2, 2], b[2] = -g, g
    elif agent.algorithm == "frihauf":
        b[1] = -g * e
    elif agent.algorithm == "frihauf-filtered":
        A[1, 2] = -g * e
        A[2, 2], b[2] = -g, g
    elif agent.algorithm == "pseudogradient":
        b[1] = -g
    else:  # pragma: no cover - the scenario loader admits only the names above
        raise ValueError(agent.algorithm)
    return A, b


def expm4(M: np.ndarray) -> np.ndarray:
    """exp of each matrix in a stack (..., 4, 4): scaling and squaring with a Taylor polynomial
    of degree 18 on matrices of norm <= 1/2 (truncation below 1e-21, far under one rounding).
    Plain numpy (einsum), no BLAS and no scipy: building an ensemble's controllers imports
    nothing heavy and wakes no BLAS threads (OpenBLAS's workers used to spin for ~0.1 s of CPU
    after scipy's expm). Agrees with scipy.linalg.expm to a few ulps (tests/test_master.py)."""
    M = np.asarray(M, dtype=float)
    norm = np.abs(M).sum(axis=-2).max(axis=-1)                  # the 1-norm of each matrix
    s = np.maximum(0, np.ceil(np.log2(np.maximum(norm, 1e-300) / 0.5))).astype(int)
    A = M / np.ldexp(1.0, s)[..., None, None]
    E = np.broadcast_to(np.eye(4), M.shape).copy()
    term = E.copy()
    for j in range(18, 0, -1):                                  # Horner: I + A/1 (I + A/2 (I + ...))
        term = E + np.einsum("...ij,...jk->...ik", A, term) / j
    for _ in range(int(s.max(initial=0))):                      # square each matrix its own s times
        sq = np.einsum("...ij,...jk->...ik", term, term)
        more = (s > 0)[..., None, None]
        term = np.where(more, sq, term)
        s = s - 1
    return term


def transition(agent: Agent, h: float, integrator: str = "exact") -> np.ndarray:
    """[Phi | Gamma] (3x4): one communication step of the agent's controller."""
    A, b = continuous(agent)
    if integrator == "exact":
        M = np.zeros((4, 4))
        M[:3, :3], M[:3, 3] = A, b
        return expm4(M * h)[:3, :]
    Ah = A * h
    I = np.eye(3)
    Ah2 = Ah @ Ah
    Ah3 = Ah2 @ Ah
    phi = I + Ah + Ah2 / 2 + Ah3 / 6 + Ah3 @ Ah / 24
    gam = h * (I + Ah / 2 + Ah2 / 6 + Ah3 / 24) @ b
    return np.column_stack([phi, gam])


def transitions(members, h: float, integrator: str = "exact") -> np.ndarray:
    """(K, n, 3, 4): every member's agents' transitions, the exponentials in one batch; agents
    with the same controller (most of an ensemble) share one computation."""
    if integrator != "exact":
        return np.array([[transition(a, h, integrator) for a in m.agents] for m in members])
    K, n = len(members), len(members[0].agents)
    Ms, index, where = [], {}, np.zeros((K, n), dtype=np.intp)
    for k, m in enumerate(members):
        for i, a in enumerate(m.agents):
            A, b = continuous(a)
            key = (A * h).tobytes() + (b * h).tobytes()
            if key not in index:
                M = np.zeros((4, 4))
                M[:3, :3], M[:3, 3] = A * h, b * h
                index[key] = len(Ms)
                Ms.append(M)
            where[k, i] = index[key]
    return expm4(np.array(Ms))[:, :3, :][where]


def demodulation_gain(agent: Agent) -> float:
    """The factor c in F = c y mu_1 (mu_1 = 1 where a gradient is measured)."""
    if agent.kind == "gradient":
        return agent.gain
    sign = -1.0 if agent.kind == "payoff" else 1.0
    return agent.gain * sign * 2.0 / agent.a


def omega(agent: Agent) -> float:
    """Angular dither frequency, rad/s (0 where a gradient is measured: mu_1 = 1)."""
    return 2.0 * math.pi * agent.kappa
