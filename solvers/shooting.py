"""Single shooting for the same boundary-value problems :mod:`solvers.collocation` transcribes:
an independent numerical path (adaptive ODE integration + root finding on the unknown initial
states) used to cross-check collocation and as the baseline in benchmarks.

The problem is given numerically: ``f(y, z, s, k) -> y'`` and ``g(y, z, s, k) -> (residual,
d residual / dz)`` on interval k, the algebraic variables found by Newton at every evaluation
(warm-started from the previous one), ``jump(k, y) -> y`` at interior mesh boundaries and
``bc(y0, yK) -> residual``; ``free`` marks the components of y0 the root finder adjusts,
``rows`` the boundary-condition rows it zeroes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root

from solvers.errors import SolverError


@dataclass
class ShootingProblem:
    mesh: np.ndarray
    f: Callable[[np.ndarray, np.ndarray, float, int], np.ndarray]
    g: Callable[[np.ndarray, np.ndarray, float, int], tuple[np.ndarray, np.ndarray]]
    jump: Callable[[int, np.ndarray], np.ndarray]
    bc: Callable[[np.ndarray, np.ndarray], np.ndarray]
    y0: np.ndarray          # initial state with the known components filled in
    free: np.ndarray        # indices of y0 the root finder adjusts
    rows: np.ndarray        # indices of bc rows it zeroes (len(rows) == len(free))
    z0: np.ndarray          # starting guess for the algebraic variables


@dataclass
class ShootingResult:
    y0: np.ndarray
    s: np.ndarray           # dense output stations
    y: np.ndarray           # states at s
    residual: float
    integrations: int
    success: bool
    message: str


class _AlgebraicState:
    """Newton on g(y, z) = 0 for z, warm-started from the last z it found."""

    def __init__(self, problem: ShootingProblem, tol: float):
        self.p = problem
        self.z = problem.z0.copy()
        self.tol = tol

    def solve(self, y, s, k):
        z = self.z.copy()
        for _ in range(30):
            r, J = self.p.g(y, z, s, k)
            if np.max(np.abs(r)) < self.tol:
                break
            z = z - np.linalg.solve(J, r)
        else:
            raise SolverError("shooting: algebraic equations did not converge inside the integrator")
        self.z = z
        return z


def integrate(problem: ShootingProblem, y0: np.ndarray, rtol: float, atol: float, dense: np.ndarray | None = None,
              method: str = "DOP853"):
    """Integrate from the base through every interval; returns (y at the end, samples at ``dense``)."""
    alg = _AlgebraicState(problem, tol=1e-13)
    y = y0.copy()
    samples = []
    for k in range(len(problem.mesh) - 1):
        if k > 0:
            y = problem.jump(k, y)
        a, b = problem.mesh[k], problem.mesh[k + 1]

        def rhs(s, yy, k=k):
            return problem.f(yy, alg.solve(yy, s, k), s, k)

        last = k == len(problem.mesh) - 2
        wanted = np.zeros(0) if dense is None else dense[(dense >= a) & ((dense < b) | (last & (dense <= b)))]
        t_eval = np.unique(np.append(wanted, b))
        sol = solve_ivp(rhs, (a, b), y, method=method, rtol=rtol, atol=atol, t_eval=t_eval)
        if not sol.success:
            raise SolverError(f"shooting: integration failed on [{a:.4g}, {b:.4g}]: {sol.message}")
        keep = np.isin(sol.t, wanted)
        if np.any(keep):
            samples.append((sol.t[keep], sol.y.T[keep]))
        y = sol.y[:, -1]
    return y, samples


def shoot(problem: ShootingProblem, x0: np.ndarray, rtol: float = 1e-11, atol: float = 1e-13,
          xtol: float = 1e-12, dense: np.ndarray | None = None) -> ShootingResult:
    """Root-find the free initial states so that the selected boundary conditions hold."""
    count = [0]

    def residual(x):
        y0 = problem.y0.copy()
        y0[problem.free] = x
        count[0] += 1
        yK, _ = integrate(problem, y0, rtol, atol)
        return problem.bc(y0, yK)[problem.rows]

    sol = root(residual, x0, method="hybr", options={"xtol": xtol})
    y0 = problem.y0.copy()
    y0[problem.free] = sol.x
    yK, samples = integrate(problem, y0, rtol, atol, dense=dense)
    res = float(np.max(np.abs(problem.bc(y0, yK)[problem.rows])))
    s = np.concatenate([t for t, _ in samples]) if samples else np.zeros(0)
    y = np.vstack([v for _, v in samples]) if samples else np.zeros((0, y0.size))
    return ShootingResult(y0, s, y, res, count[0], bool(sol.success) or res < 1e-9, str(sol.message))
