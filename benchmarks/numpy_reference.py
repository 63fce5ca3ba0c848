"""The reference of target 2: the paper's noise study written as vectorised
numpy over all runs at once, with the plants' equations in numpy (no FMUs),
the same controllers (exact discretisation, zero-order hold) and the same
noise draws per step."""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg import expm


def controller(g: float, e: float, h: float, gradient: bool) -> np.ndarray:
    A = np.zeros((4, 4))
    A[0, 0], A[0, 1] = -g * e, g * e
    A[1, 0], A[1, 1], A[1, 2] = g * e, -g * e, -g * e
    A[2, 2], A[2, 3] = -g, g
    return expm(A * h)[:3, :]


def study(sigmas=(250.0, 500.0, 1000.0), runs: int = 200, stop_time: float = 3000.0, h: float = 0.01,
          seed: int = 0) -> tuple[float, np.ndarray]:
    """All runs of all sigmas in one vectorised loop; returns (seconds, lambda samples)."""
    U = np.array([172.0, 47.0, 66.0])
    Ud, a, g, e = 350.0, 20.0, 0.02, 1.0 / 3.0
    kappa = np.array([0.1778, 0.1238, 0.1824])
    R = len(sigmas) * runs
    sigma = np.repeat(np.asarray(sigmas, float), runs)[:, None]
    Tp = controller(g, e, h, False)
    Tr = controller(g, e, h, True)
    x = np.zeros((3, R, 3))              # producers: z, u, xi for each run and producer
    lam = np.zeros((3, R))               # regulator: z, lambda, xi
    rng = np.random.default_rng(seed)
    n = int(round(stop_time / h))
    rot_c, rot_s = np.cos(2 * np.pi * kappa * h), np.sin(2 * np.pi * kappa * h)
    mc, ms = np.ones((R, 3)), np.zeros((R, 3))
    samples = []
    sample_every = int(round(1.0 / h))
    first = n - 249 * sample_every
    t0 = time.perf_counter()
    for k in range(n):
        u = x[1] + a * mc                                 # applied production
        J = u * (u - 2 * U) - lam[1][:, None] * u          # producers' costs
        J += sigma * rng.standard_normal((R, 3))           # measurement noise
        grad = u.sum(axis=1) - Ud                          # the regulator's gradient
        F = (2 / a) * J * mc
        if k >= first and (k - first) % sample_every == 0:
            samples.append(lam[1].copy())
        x = np.einsum("ij,jrp->irp", Tp[:, :3], x) + Tp[:, 3][:, None, None] * F
        lam = Tr[:, :3] @ lam + Tr[:, 3][:, None] * grad
        mc, ms = mc * rot_c - ms * rot_s, ms * rot_c + mc * rot_s
    samples.append(lam[1].copy())
    return time.perf_counter() - t0, np.array(samples[-250:])
