"""The forward Newton solve of a collocation transcription with its hot loop in compiled code.

A warm solve is a few chord steps w <- w - J^-1 G(w) with a factorisation from an earlier, nearby
point. In the CasADi VM the residual costs ~200 us and the Python back-substitution of
:class:`solvers.collocation.CondensedSolver` ~180 us per step; compiled, a whole step (residual,
condensed back-substitution, update, max|G|) is one C call of a few tens of microseconds.

Generated to C together (:mod:`solvers.codegen`): ``residual(w, p) -> G``, ``jacobian(w, p) ->
(G, J)`` and ``step(w, G, p, F) -> (w - J(F)^-1 G, G there, its max-norm)``, where F is the
condensed factor flattened (:class:`CondensedLayout`). The factor itself is LAPACK on the compiled
Jacobian's nonzeros (:class:`CondensedSolver`): CasADi's generated dense inverse of a 57 x 57
interval block costs ~1 ms, twelve of them more than a whole warm solve. Refactoring is rare
when warm. :class:`CompiledNewton` reports non-convergence rather than trying harder; the caller
then falls back to :class:`solvers.newton.NewtonSolver` (damped Newton) for that call.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np
import scipy.linalg as sl
from scipy.linalg.lapack import dgetri

from solvers import codegen
from solvers.collocation import CondensedSolver, Transcription
from solvers.errors import SolverError


PARTS = ("residual", "jacobian", "step")


class CondensedLayout:
    """Where each block of the condensed factor F sits (column-major, as CasADi reshapes)."""

    def __init__(self, tr: Transcription):
        self.K, self.ny = tr.intervals, tr.ny
        self.cols_X = tr.y_index[:, 0, :]
        self.cols_I = np.array([np.concatenate([tr.y_index[k, 1:, :].reshape(-1), tr.z_index[k].reshape(-1)])
                                for k in range(self.K)])
        self.mI = self.cols_I.shape[1]
        K, ny, mI = self.K, self.ny, self.mI
        self.shapes = [("Binv", K, mI, mI), ("M", K, mI, ny), ("Phi", K - 1, ny, ny), ("CI", K - 1, ny, mI),
                       ("T", K, ny, ny), ("BXI", 1, ny, ny), ("BI", 1, ny, mI), ("Sinv", 1, ny, ny)]
        self.size = sum(n * r * c for _, n, r, c in self.shapes)
        # w = order[...] of the stacked (X_0, XI_0, X_1, XI_1, ...) vector
        stacked = np.concatenate([np.concatenate([self.cols_X[k], self.cols_I[k]]) for k in range(K)])
        self.order = np.argsort(stacked)

    def pack(self, blocks: dict[str, np.ndarray]) -> np.ndarray:
        """F from (n, r, c) arrays of the blocks (each block column-major)."""
        return np.concatenate([np.swapaxes(blocks[name][:n], 1, 2).reshape(-1) for name, n, *_ in self.shapes])

    def symbols(self) -> dict[str, list]:
        """One MX matrix input per block: the step reads F in place, no slicing copies."""
        return {name: [ca.MX.sym(f"{name}{i}", r, c) for i in range(n)] for name, n, r, c in self.shapes}

    def views(self, F: np.ndarray) -> list[np.ndarray]:
        """The slices of F that back those inputs, in the same order."""
        out, k = [], 0
        for _, n, r, c in self.shapes:
            out += [F[k + i * r * c:k + (i + 1) * r * c] for i in range(n)]
            k += n * r * c
        return out


def _condensed_solve(tr: Transcription, lay: CondensedLayout, b: dict[str, list], R: ca.MX) -> ca.MX:
    """J^-1 R from the condensed factor (the back-substitution of CondensedFactor.solve)."""
    K = lay.K
    a = [b["Binv"][k] @ R[tr.rows_interval[k].tolist()] for k in range(K)]
    t = [ca.MX.zeros(lay.ny)]
    for k in range(K - 1):
        t.append(b["Phi"][k] @ t[k] + R[tr.rows_continuity[k].tolist()] - b["CI"][k] @ a[k])
    x0 = b["Sinv"][0] @ (R[tr.rows_bc.tolist()] - b["BXI"][0] @ t[K - 1] - b["BI"][0] @ a[K - 1])
    parts = []
    for k in range(K):
        X = b["T"][k] @ x0 + t[k]
        parts += [X, b["M"][k] @ X + a[k]]
    return ca.vertcat(*parts)[lay.order.tolist()]


def build_functions(tr: Transcription, n_params: int, name: str) -> list[ca.Function]:
    """``{name}_residual``, ``{name}_jacobian`` and ``{name}_step`` (see the module docstring)."""
    lay = CondensedLayout(tr)
    w, G, p = ca.MX.sym("w", tr.size), ca.MX.sym("G", tr.size), ca.MX.sym("p", n_params)
    blocks = lay.symbols()
    F = [b for name, *_ in lay.shapes for b in blocks[name]]
    G0 = tr.residual(w, p)
    w_new = w - _condensed_solve(tr, lay, blocks, G)
    G_new = tr.residual(w_new, p)
    return [ca.Function(f"{name}_residual", [w, p], [G0, ca.mmax(ca.fabs(G0))]),
            ca.Function(f"{name}_jacobian", [w, p], [tr.jacobian(w, p)[1]]),
            ca.Function(f"{name}_step", [w, G, p, *F], [w_new, G_new, ca.mmax(ca.fabs(G_new))])]


@dataclass
class CompiledResult:
    w: np.ndarray
    converged: bool
    iterations: int
    residual: float
    factor: np.ndarray | None   # the condensed factor the last step used (warm start of the next solve)


class CompiledNewton:
    """Chord-Newton on the compiled functions of :func:`build_functions` (usually loaded from a
    compiled library), called through fixed numpy buffers. The factor last copied into the step's
    input is not copied again, so a warm solve that keeps its factor moves only w and G."""

    def __init__(self, tr: Transcription, residual: ca.Function, jacobian: ca.Function, step: ca.Function):
        self.layout = CondensedLayout(tr)
        self.condensed = CondensedSolver(tr, jacobian.sparsity_out(0))
        n = tr.size
        self.w, self.G, self.p = np.zeros(n), np.zeros(n), np.zeros(residual.nnz_in(1))
        self.F = np.zeros(self.layout.size)
        self.norm, self.Jnz = np.zeros(1), np.zeros(jacobian.nnz_out(0))
        self.w_new, self.G_new, self.norm_new = np.zeros(n), np.zeros(n), np.zeros(1)
        self._buffers: list = []   # each trigger needs its buffer alive
        self._residual = self._bind(residual, (self.w, self.p), (self.G, self.norm))
        self._jacobian = self._bind(jacobian, (self.w, self.p), (self.Jnz,))
        self._step = self._bind(step, (self.w, self.G, self.p, *self.layout.views(self.F)), (self.w_new, self.G_new, self.norm_new))
        self._loaded: np.ndarray | None = None

    def _bind(self, fun: ca.Function, args: tuple, outs: tuple):
        buf, trigger = fun.buffer()
        for i, a in enumerate(args):
            buf.set_arg(i, memoryview(a))
        for i, o in enumerate(outs):
            buf.set_res(i, memoryview(o))
        self._buffers.append(buf)
        return trigger

    def factor_here(self) -> np.ndarray | None:
        """The condensed factor F at the point in the buffers; None when an interval block or the
        boundary system is singular."""
        self._jacobian()
        try:
            fac = self.condensed.factor(self.Jnz)
        except np.linalg.LinAlgError:
            return None
        blocks = {"Binv": np.array([dgetri(lu, piv)[0] for lu, piv, _ in fac.B_lu]), "M": fac.M, "Phi": fac.Phi,
                  "CI": fac.b["CI"], "T": fac.T_arr, "BXI": fac.BXI[None], "BI": fac.b["BI"][None],
                  "Sinv": sl.lu_solve(fac.S_lu, np.eye(self.layout.ny))[None]}
        F = self.layout.pack(blocks)
        return F if np.all(np.isfinite(F)) else None

    def solve(self, w0: np.ndarray, p: np.ndarray, tol: float, factor: np.ndarray | None = None,
              max_iter: int = 50) -> CompiledResult:
        """Chord steps from ``w0``, with ``factor`` from a nearby point when given. As in
        :meth:`solvers.newton.NewtonSolver.solve`, a factor serves while it contracts max|G| by 4x
        per step and is refreshed at the current point otherwise; a step that does not decrease
        max|G| from a fresh factor ends the solve unconverged (damped Newton's job)."""
        self.w[:] = w0
        self.p[:] = p
        self._residual()
        norm, fresh = float(self.norm[0]), False
        for it in range(max_iter + 1):
            if norm <= tol:
                return CompiledResult(self.w.copy(), True, it, norm, factor)
            if not np.isfinite(norm) or it == max_iter:
                break
            if factor is None:
                factor, fresh = self.factor_here(), True
                if factor is None:
                    break
            if factor is not self._loaded:
                self.F[:] = factor
                self._loaded = factor
            self._step()
            norm_new = float(self.norm_new[0])
            if norm_new < norm:
                self.w[:] = self.w_new
                self.G[:] = self.G_new
                if not norm_new < 0.25 * norm:
                    factor = None
                norm, fresh = norm_new, False
            elif fresh:
                break
            else:
                factor = None
        return CompiledResult(self.w.copy(), False, max_iter, norm, None)


def load_compiled(tr: Transcription, n_params: int, key: str, required: bool,
                  note: Callable[[str], None] = lambda message: None) -> CompiledNewton | None:
    """The compiled solver of ``tr`` from the library cached under ``key``, generated and compiled
    first when absent (a minute for a rod; ``note`` is told before). None when that is not
    possible (no compiler, a failed build); with ``required`` a :class:`SolverError` instead."""
    tag = f"newton_{key}"
    path = codegen.library_path(tag)
    try:
        if not path.is_file():
            compiler = codegen.find_compiler()
            if compiler is None:
                if required:
                    raise SolverError("the compiled solver needs a C compiler ($CC, cc or gcc); none found")
                return None
            codegen.build_library(build_functions(tr, n_params, tag), tag, compiler, note)
        functions = codegen.load_library(path, [f"{tag}_{part}" for part in PARTS])
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        if required:
            raise SolverError(f"the compiled solver could not be built or loaded: {str(exc).splitlines()[0]}") from None
        return None
    return CompiledNewton(tr, *(functions[f"{tag}_{part}"] for part in PARTS))
