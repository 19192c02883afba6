"""The QP fast path: small linearised corrections solved by one OSQP object kept alive.

A nonlinear model is linearised around an actuation ``u`` (tip Jacobian ``J = d tip / d u``) and
the correction ``du`` that brings the tip towards a target is the bounded least-squares problem

    min_du  || W (J du - e) ||^2 + reg * s^2 || du ||^2
    s.t.    max(lower - u, du_lower) <= du <= min(upper - u, du_upper)

where ``e = target - tip(u)``, ``W`` weights the tip axes (zero on free axes), ``s^2`` is the mean
squared column norm of ``W J`` (so ``reg`` is dimensionless) and the bounds are the actuator range
and the rate bounds over one correction step. Its size is fixed per robot (n actuators, n
constraints), so :class:`CorrectionQP` sets OSQP up once and afterwards only updates the values of
P, q, l and u: qpsolvers rebuilds its solver on every call, which costs more than the solve.
That kept-alive object (``qp_solver="osqp"``, the default) is the executor's hot path; any other
``qp_solver`` names a qpsolvers backend (``"qpsolvers:osqp"`` for qpsolvers' own OSQP) and solves
the same scaled QP through :func:`qpsolvers.solve_qp`, one set-up per solve: for comparing solvers
offline, never for the control loop.

This module knows no robots: :func:`correct` takes any object with ``tip(u)`` and
``tip_jacobian(u)`` (the :class:`robots.models.base.Model` interface).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from solvers.errors import SolverError


@dataclass
class QPBounds:
    """Absolute actuator range and the bounds on one correction step (relative, ``du``).

    ``du_lower``/``du_upper`` default to no step bound; :meth:`from_rate` builds symmetric step
    bounds from a rate limit and the correction period."""

    lower: np.ndarray
    upper: np.ndarray
    du_lower: np.ndarray | None = None
    du_upper: np.ndarray | None = None

    @classmethod
    def from_rate(cls, lower, upper, rate, dt: float) -> "QPBounds":
        step = np.asarray(rate, dtype=float) * float(dt)
        return cls(np.asarray(lower, dtype=float), np.asarray(upper, dtype=float), -step, step)

    def relative(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on du around u: the tighter of the range and the step bound."""
        n = u.size
        lo = np.broadcast_to(np.asarray(self.lower, dtype=float), (n,)) - u
        hi = np.broadcast_to(np.asarray(self.upper, dtype=float), (n,)) - u
        if self.du_lower is not None:
            lo = np.maximum(lo, np.broadcast_to(np.asarray(self.du_lower, dtype=float), (n,)))
        if self.du_upper is not None:
            hi = np.minimum(hi, np.broadcast_to(np.asarray(self.du_upper, dtype=float), (n,)))
        # u already outside its range (should not happen): allow only moves back towards it.
        lo = np.minimum(lo, np.maximum(hi, 0.0))
        hi = np.maximum(hi, lo)
        return lo, hi


@dataclass
class QPResult:
    du: np.ndarray
    status: str
    iterations: int
    solve_time_s: float
    residual: float           # || W (J du - e) ||, the linearised tip error after the step
    info: dict = field(default_factory=dict)


class CorrectionQP:
    """min ||W (J du - e)||^2 + reg s^2 ||du||^2, l <= du <= u, for a fixed size n.

    With ``qp_solver="osqp"`` one OSQP object lives as long as this object; each :meth:`solve`
    updates P, q, l, u in place and warm-starts from the previous solution. ``setups`` counts OSQP
    set-ups (stays 1). Any other ``qp_solver`` is a qpsolvers backend, set up on every solve."""

    def __init__(self, n: int, reg: float = 1e-6, eps: float = 1e-10, max_iter: int = 4000,
                 qp_solver: str = "osqp") -> None:
        if n < 1:
            raise SolverError(f"CorrectionQP: n = {n}, expected at least one variable")
        self.n = n
        self.reg = float(reg)
        self.qp_solver = qp_solver
        self.solves = 0
        self._lock = threading.Lock()
        if qp_solver != "osqp":
            # imported here, not at the top: the control loop's first correction never waits on it
            import qpsolvers

            self._backend = qp_solver.removeprefix("qpsolvers:")
            if self._backend not in qpsolvers.available_solvers:
                raise SolverError(f"CorrectionQP: qp_solver {qp_solver!r}: not a qpsolvers backend installed here; "
                                  f"available: osqp (kept alive), {', '.join(qpsolvers.available_solvers)}")
            # the kept-alive object's settings where the backend is OSQP too (same answer to tolerance)
            self._options = ({"eps_abs": eps, "eps_rel": eps, "polishing": False, "max_iter": max_iter,
                              "raise_error": False}
                             if self._backend == "osqp" else {})
            self._solver = None
            self.setups = 0
            return
        rows, cols = np.triu_indices(n)
        pattern = sp.csc_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
        pattern.sort_indices()
        # Positions of the upper-triangular entries in CSC data order (column-major).
        self._p_rows = pattern.indices.copy()
        self._p_cols = np.repeat(np.arange(n), np.diff(pattern.indptr))
        self._solver = osqp.OSQP()
        self._solver.setup(pattern * 1.0 + sp.identity(n, format="csc"), np.zeros(n),
                           sp.identity(n, format="csc"), -np.ones(n), np.ones(n), verbose=False,
                           eps_abs=eps, eps_rel=eps, polishing=False, warm_starting=True,
                           max_iter=max_iter, adaptive_rho=True)
        self.setups = 1

    def solve(self, J, e, lower, upper, weights=None) -> QPResult:
        """Correction du for Jacobian J (m, n), tip error e (m,), bounds on du (n,)."""
        J = np.asarray(J, dtype=float)
        e = np.asarray(e, dtype=float).reshape(-1)
        if J.ndim != 2 or J.shape[1] != self.n or J.shape[0] != e.size:
            raise SolverError(f"CorrectionQP: J has shape {J.shape}, e has {e.size} rows; expected (m, {self.n}) and m")
        w = np.ones(e.size) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
        e = np.where(w > 0, e, 0.0)
        lower = np.asarray(lower, dtype=float).reshape(self.n)
        upper = np.asarray(upper, dtype=float).reshape(self.n)
        if not (np.all(np.isfinite(J)) and np.all(np.isfinite(e))):
            raise SolverError("CorrectionQP: J or e holds NaN/inf; the linearisation failed")
        if np.any(lower > upper):
            i = int(np.flatnonzero(lower > upper)[0])
            raise SolverError(f"CorrectionQP: bounds of variable {i} are empty [{lower[i]:.6g}, {upper[i]:.6g}]")
        WJ = J * w[:, None]
        We = e * w
        # Column scaling du = d * x makes the problem well conditioned whatever the units.
        norms = np.linalg.norm(WJ, axis=0)
        typical = float(np.sqrt(np.mean(norms**2))) if np.any(norms > 0) else 1.0
        d = 1.0 / np.where(norms > 1e-12 * max(typical, 1e-300), norms, typical)
        JD = WJ * d[None, :]
        # Scale the objective so the right-hand side is O(1): OSQP tolerances are absolute.
        scale = float(np.linalg.norm(We))
        if scale == 0.0:
            return QPResult(np.clip(np.zeros(self.n), lower, upper), "solved", 0, 0.0, 0.0)
        H = JD.T @ JD + self.reg * (typical**2) * np.diag(d**2)
        P = 2.0 * H
        q = -2.0 * JD.T @ (We / scale)
        lx = lower / (d * scale)
        ux = upper / (d * scale)
        if self._solver is None:
            return self._solve_qpsolvers(P, q, lx, ux, d, scale, lower, upper, WJ, We)
        t0 = time.perf_counter()
        with self._lock:
            self._solver.update(Px=P[self._p_rows, self._p_cols], q=q, l=lx, u=ux)
            res = self._solver.solve(raise_error=False)
            self.solves += 1
        elapsed = time.perf_counter() - t0
        status = str(res.info.status)
        if res.x is None or not np.all(np.isfinite(res.x)) or "solved" not in status:
            raise SolverError(f"CorrectionQP: OSQP status '{status}' after {res.info.iter} iterations")
        du = np.clip(res.x * d * scale, lower, upper)
        residual = float(np.linalg.norm(WJ @ du - We))
        return QPResult(du, "solved", int(res.info.iter), elapsed, residual,
                        {"osqp_run_time_s": float(res.info.run_time), "osqp_status": status})

    def _solve_qpsolvers(self, P, q, lx, ux, d, scale, lower, upper, WJ, We) -> QPResult:
        """The same scaled QP through qpsolvers.solve_qp (a fresh set-up each call)."""
        import qpsolvers

        t0 = time.perf_counter()
        x = qpsolvers.solve_qp(sp.csc_matrix(P), q, lb=lx, ub=ux, solver=self._backend, **self._options)
        elapsed = time.perf_counter() - t0
        with self._lock:
            self.setups += 1
            self.solves += 1
        if x is None or not np.all(np.isfinite(x)):
            raise SolverError(f"CorrectionQP: qpsolvers backend '{self._backend}' found no solution")
        du = np.clip(x * d * scale, lower, upper)
        return QPResult(du, "solved", 0, elapsed, float(np.linalg.norm(WJ @ du - We)),
                        {"qpsolvers_solver": self._backend})


_CACHE = threading.local()


def shared_qp(n: int, reg: float = 1e-6, qp_solver: str = "osqp") -> CorrectionQP:
    """A per-thread CorrectionQP of size n (one OSQP object per thread and size)."""
    cache = getattr(_CACHE, "qps", None)
    if cache is None:
        cache = _CACHE.qps = {}
    key = (n, reg, qp_solver)
    if key not in cache:
        cache[key] = CorrectionQP(n, reg=reg, qp_solver=qp_solver)
    return cache[key]


@dataclass
class Correction:
    """What :func:`correct` returns: the corrected actuation and how far the tip is from the
    target before and after (model-evaluated, not linearised)."""

    u: np.ndarray
    du: np.ndarray
    error_before: float
    error_after: float
    iterations: int
    solve_time_s: float
    steps: list = field(default_factory=list)


def tip_weights(target_tip, weights=None) -> tuple[np.ndarray, np.ndarray]:
    """Target with NaN (free axes) replaced by 0 and the matching axis weights."""
    target = np.asarray(target_tip, dtype=float).reshape(-1)
    free = ~np.isfinite(target)
    w = np.ones(target.size) if weights is None else np.asarray(weights, dtype=float).reshape(-1).copy()
    w[free] = 0.0
    return np.where(free, 0.0, target), w


def correct(model: Any, u, target_tip, bounds: QPBounds, *, weights=None, reg: float = 1e-6,
            iterations: int = 1, qp: CorrectionQP | None = None, jacobian=None, tip=None,
            qp_solver: str = "osqp") -> Correction:
    """Move actuation ``u`` so that ``model``'s tip approaches ``target_tip`` within ``bounds``.

    Each iteration linearises with ``model.tip_jacobian(u)`` and solves the bounded QP (one
    Gauss-Newton step); ``iterations > 1`` re-linearises, for targets a few mm away. NaN entries of
    ``target_tip`` are free axes. ``jacobian``/``tip`` give a precomputed J and tip(u) for the first
    iteration (the executor passes the measured tip as ``tip``). ``qp_solver``: see the module doc
    (ignored when ``qp`` is given)."""
    u0 = np.asarray(u, dtype=float).reshape(-1).copy()
    target, w = tip_weights(target_tip, weights)
    qp = qp or shared_qp(u0.size, reg, qp_solver)
    cur = u0.copy()
    total_time = 0.0
    steps = []
    tip_now = np.asarray(tip if tip is not None else model.tip(cur), dtype=float)
    before = float(np.linalg.norm((tip_now - target) * w))
    for k in range(max(1, int(iterations))):
        J = np.asarray(jacobian if (k == 0 and jacobian is not None) else model.tip_jacobian(cur), dtype=float)
        lo, hi = bounds.relative(cur)
        if k > 0 and bounds.du_lower is not None:
            # the step bound limits the whole correction, not each iteration
            lo = np.maximum(lo, np.asarray(bounds.du_lower, dtype=float) - (cur - u0))
            hi = np.minimum(hi, np.asarray(bounds.du_upper, dtype=float) - (cur - u0))
            hi = np.maximum(hi, lo)
        res = qp.solve(J, target - tip_now, lo, hi, w)
        total_time += res.solve_time_s
        cur = cur + res.du
        steps.append({"residual_linear": res.residual, "iterations": res.iterations})
        if k + 1 < iterations:
            tip_now = np.asarray(model.tip(cur), dtype=float)
    after_tip = np.asarray(model.tip(cur), dtype=float) if iterations > 1 or tip is None else None
    after = float(np.linalg.norm((after_tip - target) * w)) if after_tip is not None else steps[-1]["residual_linear"]
    return Correction(cur, cur - u0, before, after, len(steps), total_time, steps)
