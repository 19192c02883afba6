"""The iterations of the inverse statics' reduced-space SQP in compiled code (``solvers/sqp.c``).

In Python each SQP iteration pays for a VM residual, a VM dG/d act, the condensed
back-substitution of 1 + n_t columns and the small QP in numpy: ~10 ms per point of a circle, most
of it per-call overhead. Here one C call runs the iterations of a whole point, with 1 + m condensed
columns per iteration (adjoint rows of the m constrained tip axes, then one update column; 15-20 %
faster than all 1 + n_t columns in one pass, measured on both robots); it returns to the
caller only for what is rare (a fresh factorisation: LAPACK as in :class:`CompiledNewton`, a QP
whose active set changed: :func:`solvers.small_qp.warm_qp`, a projection onto equilibrium: the
caller's forward solve) and resumes after it. The algorithm, tests and tolerances are those of
``CosseratModel.inverse``'s Python loop, which stays the fallback.

The library holds the generated residual and dG/d act only (seconds to compile, unlike the
Jacobian); the Jacobian comes from the forward solver's library when loaded, else the VM.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

from solvers import codegen
from solvers.collocation import Transcription
from solvers.compiled_newton import CHORD_SOURCE, CompiledNewton
from solvers.errors import SolverError
from solvers.small_qp import closest_step, warm_qp

SQP_SOURCE = Path(__file__).with_name("sqp.c")   # includes chord.c
_P = ctypes.c_void_p
_NEEDS_FACTOR, _NEEDS_QP, _NEEDS_PROJECTION = 1, 2, 3


@dataclass
class SQPProblem:
    """One inverse solve: the tip target on the constrained ``axes`` (with ``weights``), actuator
    bounds, their ``span`` (the QP's scaling), the effort weight and tolerances."""

    target: np.ndarray
    weights: np.ndarray
    axes: tuple[int, ...]
    lo: np.ndarray
    hi: np.ndarray
    span: np.ndarray
    effort_weight: float
    tol: float
    max_iter: int


@dataclass
class SQPResult:
    w: np.ndarray
    u: np.ndarray
    iterations: int
    residual: float      # max|G| at the final (w, u)


class CompiledSQP:
    """The SQP iterations for one transcription, with the factor, the active set and the
    buffers kept from one solve to the next (a path's points warm-start each other).
    ``E``: the 3 x n tip rows (tip = L E w); ``act``: the actuation's slice of p."""

    def __init__(self, tr: Transcription, residual: ca.Function, jacobian: ca.Function, library: Path,
                 E: np.ndarray, act: slice, length: float):
        self.core = CompiledNewton(tr, residual, jacobian, library)
        self.n_t = act.stop - act.start
        n = tr.size
        self.E = np.ascontiguousarray(E, dtype=float)
        self.D = np.zeros(n * self.n_t)   # dG/d act, between the calls of one iteration
        self.st = np.zeros(7)
        self.si = np.zeros(10, dtype=np.int32)
        self.si[0], self.si[2] = self.n_t, act.start
        self.st[0] = length
        self.vec = {name: np.zeros(self.n_t) for name in ("lo", "hi", "span", "du", "h", "ref", "qlo", "qhi")}
        self.target, self.weights = np.zeros(3), np.ones(3)
        self.axes, self.fixed = np.zeros(3, dtype=np.int32), np.zeros(self.n_t, dtype=np.int32)
        self.A, self.b = np.zeros(3 * self.n_t), np.zeros(3)
        self.active: np.ndarray | None = None   # active set of the last QP (bool per actuator)
        self.factor: np.ndarray | None = None
        sqp = ctypes.CDLL(str(library)).crp_sqp
        sqp.restype = ctypes.c_int
        c, v = self.core, self.vec
        arrays = [self.st, self.si, c.p, c.w, c.G, self.D, c.F, c.layout.dims, c.layout.idx, self.E, self.target,
                  self.weights, self.axes, v["lo"], v["hi"], v["span"], self.fixed, v["du"], self.A, self.b, v["h"],
                  v["ref"], v["qlo"], v["qhi"]]
        sqp.argtypes = [_P] * len(arrays)
        pointers = [a.ctypes.data for a in arrays]
        self._arrays = arrays   # the pointers' owners
        self._call = lambda: sqp(*pointers)

    def forget(self) -> None:
        """Drop the factor and the active set (the next solve starts afresh)."""
        self.factor, self.active = None, None

    def solve(self, w: np.ndarray, p: np.ndarray, problem: SQPProblem,
              project: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> SQPResult:
        """Iterate from (w, p); ``project(u, w)`` returns the unknowns of the forward solve at
        actuation ``u`` started from ``w`` (when a step leaves equilibrium by more than 1e-3)."""
        c, st, si, v = self.core, self.st, self.si, self.vec
        m = len(problem.axes)
        c.w[:], c.p[:] = w, p
        self.target[:], self.weights[:] = problem.target, problem.weights
        self.axes[:m] = problem.axes
        v["lo"][:], v["hi"][:], v["span"][:] = problem.lo, problem.hi, problem.span
        st[1:] = (problem.tol, math.inf, math.inf, 0.0, 0.0, 0.0)
        si[1], si[3:] = m, (problem.max_iter, 0, 0, 0, self.factor is not None, 0, 0)
        c._residual()
        if self.factor is not None and c._loaded is not self.factor:
            c.F[:], c._loaded = self.factor, self.factor
        while True:
            si[9] = self.active is not None
            if self.active is not None:
                self.fixed[:] = self.active
            outcome = self._call()
            if outcome == 0:
                break
            if outcome == _NEEDS_FACTOR:
                self.factor = c.factor_here()
                if self.factor is None:
                    raise SolverError("inverse statics hit a singular Jacobian")
                c.F[:], c._loaded = self.factor, self.factor
                si[5], si[7], si[8] = 1, 1, 0
            elif outcome == _NEEDS_QP:
                self._qp(problem, m)
                si[8] = 1
            elif outcome == _NEEDS_PROJECTION:
                c.w[:] = project(c.p[si[2]:si[2] + self.n_t].copy(), c.w.copy())
                si[8] = 2
            else:
                raise SolverError("the compiled inverse statics ran out of memory")
        if not si[7]:
            self.factor = None
        return SQPResult(c.w.copy(), c.p[si[2]:si[2] + self.n_t].copy(), int(si[4]), float(st[6]))

    def _qp(self, problem: SQPProblem, m: int) -> None:
        """The step's QP when the last active set is no longer optimal (as the Python loop does)."""
        v, n_t = self.vec, self.n_t
        A, b = self.A[:m * n_t].reshape(m, n_t), self.b[:m]
        du, feasible, self.active = warm_qp(v["h"], v["ref"], A, b, v["qlo"], v["qhi"], self.active)
        if not feasible:  # not reachable within this step: move to the closest tip instead
            du = closest_step(A, b, problem.effort_weight, problem.span, -v["ref"], v["qlo"], v["qhi"])
        v["du"][:] = du


def build_functions(tr: Transcription, dgdact: ca.Function, n_params: int, name: str) -> list[ca.Function]:
    """``{name}_residual`` (w, p) -> (G, max|G|) and ``{name}_dgdact`` (w, p) -> dense dG/d act."""
    w, p = ca.MX.sym("w", tr.size), ca.MX.sym("p", n_params)
    G = tr.residual(w, p)
    return [ca.Function(f"{name}_residual", [w, p], [G, ca.mmax(ca.fabs(G))]),
            ca.Function(f"{name}_dgdact", [w, p], [dgdact(w, p)])]


def load_compiled_sqp(tr: Transcription, dgdact: ca.Function, jacobian: ca.Function, n_params: int, key: str,
                      E: np.ndarray, act: slice, length: float, required: bool,
                      note: Callable[[str], None] = lambda message: None) -> CompiledSQP | None:
    """The compiled SQP of ``tr`` from the library cached under ``key`` (residual + ``dgdact``,
    the n x n_t sensitivity of the residual to the actuation), built first when absent (seconds);
    ``jacobian`` (w, p) -> dG/dw serves the factorisations. None when that is not possible;
    with ``required`` a :class:`SolverError` instead."""
    tag = f"sqp_{codegen.cache_key(key, codegen.source_digest(SQP_SOURCE, CHORD_SOURCE))}"
    residual = f"{tag}_residual"

    def build(compiler: str) -> None:
        codegen.build_library(build_functions(tr, dgdact, n_params, tag), tag, compiler, note, (SQP_SOURCE,),
                              (f"RESIDUAL={residual}", f"RESIDUAL_WORK={residual}_work",
                               f"DGDACT={tag}_dgdact", f"DGDACT_WORK={tag}_dgdact_work"))

    return codegen.load_cached(
        tag, [residual], build,
        lambda functions: CompiledSQP(tr, functions[residual], jacobian, codegen.library_path(tag), E, act, length),
        "the compiled inverse statics", required)
