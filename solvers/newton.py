"""Damped Newton's method for square sparse systems G(w, p) = 0 built with CasADi.

IPOPT costs several milliseconds per call whatever the problem; a square system only needs
Newton steps. This solver evaluates compiled CasADi functions through zero-copy buffers, factors
the sparse Jacobian with SuperLU, and backtracks on ||G|| when a full step does not decrease it.
The last factorisation is kept so callers can compute sensitivities dw/dp = -J^-1 dG/dp cheaply.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu


class BufferedFunction:
    """A CasADi function called through preallocated numpy buffers (no per-call allocation)."""

    def __init__(self, fun: ca.Function):
        self.fun = fun
        self.buf, self._trigger = fun.buffer()
        self.args = [np.zeros(fun.sparsity_in(i).nnz()) for i in range(fun.n_in())]
        self.outs = [np.zeros(fun.sparsity_out(i).nnz()) for i in range(fun.n_out())]
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, memoryview(a))
        for i, o in enumerate(self.outs):
            self.buf.set_res(i, memoryview(o))

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        for a, x in zip(self.args, inputs):
            a[:] = x
        self._trigger()
        return self.outs


class SparsePattern:
    """Turns the nonzeros of a CasADi sparse output into a scipy CSC matrix without copying the
    pattern each time."""

    def __init__(self, sparsity: ca.Sparsity):
        self.shape = (sparsity.size1(), sparsity.size2())
        self.indptr = np.array(sparsity.colind(), dtype=np.int32)
        self.indices = np.array(sparsity.row(), dtype=np.int32)

    def matrix(self, data: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)


@dataclass
class NewtonResult:
    w: np.ndarray
    converged: bool
    iterations: int
    residual: float
    lu: object = None
    message: str = ""
    jac_nonzeros: np.ndarray | None = None


class NewtonSolver:
    """Newton on G(w, p) = 0 with residual ``G`` and ``(G, J)`` functions."""

    def __init__(self, jacobian: ca.Function, tol: float = 1e-10, max_iter: int = 50, linear_solver=None,
                 residual: ca.Function | None = None):
        """``jacobian``: (w, p) -> (G, dG/dw); ``residual`` (optional): (w, p) -> G alone, used for
        chord steps, which need no Jacobian. ``linear_solver``: an object with
        ``factor(nonzeros) -> obj.solve(rhs)`` exploiting the Jacobian's structure (e.g.
        :class:`solvers.collocation.CondensedSolver`); default SuperLU on the sparse matrix."""
        self.fj = BufferedFunction(jacobian)
        self.fr = BufferedFunction(residual) if residual is not None else None
        self.pattern = SparsePattern(jacobian.sparsity_out(1))
        self.linear_solver = linear_solver
        self.tol = tol
        self.max_iter = max_iter
        self.evaluations = 0

    def evaluate(self, w: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residual and the Jacobian's nonzeros (in the CasADi column-compressed pattern)."""
        G, Jnz = self.fj(w, p)
        self.evaluations += 1
        return G.copy(), Jnz.copy()

    def residual(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        if self.fr is None:
            return self.evaluate(w, p)[0]
        self.evaluations += 1
        return self.fr(w, p)[0].copy()

    def matrix(self, nonzeros: np.ndarray) -> sp.csc_matrix:
        return self.pattern.matrix(nonzeros)

    def solve(self, w0: np.ndarray, p: np.ndarray, tol: float | None = None,
              max_iter: int | None = None, factor=None) -> NewtonResult:
        """Newton from ``w0``.

        Every factorisation is reused for chord steps (residual evaluations and back-substitutions
        only) while it contracts the residual by at least 4x per step, and refreshed otherwise;
        ``factor`` passes one in from a previous, nearby solve, so warm-started solves rarely
        factor at all. Fresh Newton steps backtrack on the max-norm of the residual. The Jacobian
        at the solution is not evaluated here (``jac_nonzeros`` is None): callers needing exact
        sensitivities evaluate it once."""
        tol = self.tol if tol is None else tol
        max_iter = self.max_iter if max_iter is None else max_iter
        w = np.array(w0, dtype=float)
        G = self.residual(w, p)
        norm = float(np.max(np.abs(G)))
        lu = factor
        for it in range(max_iter + 1):
            if not np.isfinite(norm):
                return NewtonResult(w, False, it, norm, None, "residual is not finite")
            if norm <= tol:
                return NewtonResult(w, True, it, norm, lu)
            if it == max_iter:
                break
            fresh = lu is None
            if fresh:
                lu = self._factor(self.evaluate(w, p)[1])
                if lu is None:
                    return NewtonResult(w, False, it, norm, None, "singular Jacobian")
            step = lu.solve(-G)
            alpha = 1.0
            w_try = w + step
            G_try = self.residual(w_try, p)
            norm_try = float(np.max(np.abs(G_try)))
            if not fresh:  # chord step with an older factorisation
                if np.isfinite(norm_try) and norm_try < norm:
                    w, G = w_try, G_try
                    if not norm_try < 0.25 * norm:
                        lu = None  # contracting too slowly: refactor at the new point
                    norm = norm_try
                else:
                    lu = None
                continue
            while not (np.isfinite(norm_try) and (norm_try < (1 - 1e-4 * alpha) * norm or norm_try <= tol)):
                alpha *= 0.5
                if alpha < 1e-4:
                    if norm <= 1e3 * tol:  # stagnating at the rounding floor just above tol
                        return NewtonResult(w, True, it, norm, lu, "converged to rounding level")
                    return NewtonResult(w, False, it, norm, lu, "line search failed (no decrease of the residual)")
                w_try = w + alpha * step
                G_try = self.residual(w_try, p)
                norm_try = float(np.max(np.abs(G_try)))
            w, G, norm = w_try, G_try, norm_try
            if alpha < 1.0:
                lu = None
        return NewtonResult(w, False, max_iter, norm, lu, f"no convergence in {max_iter} iterations")

    def factor_at(self, jac_nonzeros: np.ndarray):
        """Factorisation of the Jacobian with these nonzeros (for sensitivities at a solution)."""
        return self._factor(jac_nonzeros)

    def _factor(self, nonzeros: np.ndarray):
        try:
            if self.linear_solver is not None:
                return self.linear_solver.factor(nonzeros)
            return splu(self.pattern.matrix(nonzeros), permc_spec="COLAMD")
        except (RuntimeError, np.linalg.LinAlgError):
            return None
