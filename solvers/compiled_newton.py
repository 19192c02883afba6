"""The forward Newton solve of a collocation transcription with its loop in compiled code.

A warm solve is a few chord steps w <- w - J^-1 G(w) with a factorisation from an earlier, nearby
point. In the CasADi VM the residual costs ~200 us and the Python back-substitution of
:class:`solvers.collocation.CondensedSolver` ~180 us per step. Here the steps run in one C call
(``solvers/chord.c``: condensed back-substitution, update, residual, max-norm test) against the
residual CasADi generated to C into the same library; the Jacobian is generated too.

The factorisation itself (on a fresh Jacobian: rare when warm) is LAPACK on the Jacobian's
nonzeros (:class:`CondensedSolver`), flattened by :class:`CondensedLayout` for the C code:
CasADi's generated inverse of one 57 x 57 interval block alone costs ~1 ms. :class:`CompiledNewton`
reports non-convergence rather than trying harder; the caller then falls back to
:class:`solvers.newton.NewtonSolver` (damped Newton) for that call.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np
import scipy.linalg as sl
from scipy.linalg.lapack import dgetri

from solvers import codegen
from solvers.collocation import CondensedSolver, Transcription

CHORD_SOURCE = Path(__file__).with_name("chord.c")   # package data: pyproject must ship solvers/*.c
_P = ctypes.c_void_p


class CondensedLayout:
    """Where each block of the condensed factor F sits (each block column-major), and the index
    arrays chord.c reads (``dims``, ``idx``: see its header)."""

    def __init__(self, tr: Transcription):
        K, ny = tr.intervals, tr.ny
        cols_X = tr.y_index[:, 0, :]
        cols_I = np.array([np.concatenate([tr.y_index[k, 1:, :].reshape(-1), tr.z_index[k].reshape(-1)])
                           for k in range(K)])
        mI = cols_I.shape[1]
        self.ny = ny
        self.shapes = [("Binv", K), ("M", K), ("Phi", K - 1), ("CI", K - 1), ("T", K), ("BXI", 1), ("BI", 1),
                       ("Sinv", 1)]
        sizes = {"Binv": mI * mI, "M": mI * ny, "Phi": ny * ny, "CI": ny * mI, "T": ny * ny, "BXI": ny * ny,
                 "BI": ny * mI, "Sinv": ny * ny}
        self.size = sum(n * sizes[name] for name, n in self.shapes)
        self.dims = np.array([tr.size, K, ny, mI], dtype=np.int64)
        self.idx = np.concatenate([tr.rows_interval.reshape(-1), tr.rows_continuity.reshape(-1), tr.rows_bc,
                                   cols_X.reshape(-1), cols_I.reshape(-1)]).astype(np.int64)

    def pack(self, blocks: dict[str, np.ndarray]) -> np.ndarray:
        """F from (n, r, c) arrays of the blocks."""
        return np.concatenate([np.swapaxes(blocks[name][:n], 1, 2).reshape(-1) for name, n in self.shapes])


def build_functions(tr: Transcription, n_params: int, name: str) -> list[ca.Function]:
    """``{name}_residual`` (w, p) -> (G, max|G|) and ``{name}_jacobian`` (w, p) -> dG/dw."""
    w, p = ca.MX.sym("w", tr.size), ca.MX.sym("p", n_params)
    G = tr.residual(w, p)
    return [ca.Function(f"{name}_residual", [w, p], [G, ca.mmax(ca.fabs(G))]),
            ca.Function(f"{name}_jacobian", [w, p], [tr.jacobian(w, p)[1]])]


def build(functions: list[ca.Function], tag: str, compiler: str,
          note: Callable[[str], None] = lambda message: None) -> Path:
    """The library of ``functions`` (the first one the residual) with chord.c bound to it."""
    residual = functions[0].name()
    return codegen.build_library(functions, tag, compiler, note, (CHORD_SOURCE,),
                                 (f"RESIDUAL={residual}", f"RESIDUAL_WORK={residual}_work"))


@dataclass
class CompiledResult:
    w: np.ndarray
    converged: bool
    iterations: int
    residual: float
    factor: np.ndarray | None   # the condensed factor the last step used (warm start of the next solve)


class CompiledNewton:
    """Chord-Newton with the loop in C. ``residual`` and ``jacobian`` as :func:`build_functions`
    makes them (the residual loaded from ``library``, which also holds chord.c; the Jacobian
    compiled or not), called through fixed numpy buffers. The factor last copied into its buffer is
    not copied again, so a warm solve that keeps its factor costs one C call."""

    def __init__(self, tr: Transcription, residual: ca.Function, jacobian: ca.Function, library: Path):
        self.layout = CondensedLayout(tr)
        self.jacobian = jacobian
        self.condensed = CondensedSolver(tr, jacobian.sparsity_out(0))
        n = tr.size
        self.w, self.G, self.p = np.zeros(n), np.zeros(n), np.zeros(residual.nnz_in(1))
        self.F, self.norm, self.Jnz = np.zeros(self.layout.size), np.zeros(1), np.zeros(jacobian.nnz_out(0))
        self.status = np.zeros(1, dtype=np.int32)
        self._buffers: list = []   # each trigger needs its buffer alive
        self._residual = self._bind(residual, (self.w, self.p), (self.G, self.norm))
        self._jacobian = self._bind(jacobian, (self.w, self.p), (self.Jnz,))
        chord = ctypes.CDLL(str(library)).crp_chord
        chord.argtypes = [_P, _P, _P, _P, _P, _P, _P, ctypes.c_double, ctypes.c_int, _P]
        chord.restype = ctypes.c_int
        self._chord = chord
        self._pointers = [a.ctypes.data for a in (self.p, self.w, self.G, self.norm, self.F, self.layout.dims,
                                                   self.layout.idx)]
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
        iterations, fresh = 0, False
        while iterations < max_iter and np.isfinite(self.norm[0]):
            if self.norm[0] <= tol:
                return CompiledResult(self.w.copy(), True, iterations, float(self.norm[0]), factor)
            if factor is None:
                factor, fresh = self.factor_here(), True
                if factor is None:
                    break
            if factor is not self._loaded:
                self.F[:] = factor
                self._loaded = factor
            steps = self._chord(*self._pointers, tol, max_iter - iterations, self.status.ctypes.data)
            if steps < 0:
                break
            iterations += steps
            status = int(self.status[0])
            if status == 0:
                return CompiledResult(self.w.copy(), True, iterations, float(self.norm[0]), factor)
            if status == 3 or (status == 1 and steps == 0 and fresh):
                break
            factor, fresh = None, False
        return CompiledResult(self.w.copy(), False, iterations, float(self.norm[0]), None)


def load_compiled(tr: Transcription, n_params: int, key: str, required: bool,
                  note: Callable[[str], None] = lambda message: None) -> CompiledNewton | None:
    """The compiled solver of ``tr`` from the library cached under ``key``, generated and compiled
    first when absent (a minute for a rod; ``note`` is told before). None when that is not
    possible (no compiler, a failed build); with ``required`` a :class:`SolverError` instead."""
    tag = f"newton_{codegen.cache_key(key, codegen.source_digest(CHORD_SOURCE))}"
    residual, jacobian = f"{tag}_residual", f"{tag}_jacobian"
    return codegen.load_cached(
        tag, [residual, jacobian], lambda compiler: build(build_functions(tr, n_params, tag), tag, compiler, note),
        lambda functions: CompiledNewton(tr, functions[residual], functions[jacobian], codegen.library_path(tag)),
        "the compiled solver", required)
