"""Tiny dense bounded least squares, min ||A x - b||^2 s.t. lo <= x <= hi, for the handful of
actuators of an SQP step. An exact active-set method (Stark-Parker BVLS style): far cheaper than
setting up a general QP solver for a 4-12 variable problem, and exact, which the inverse needs
to drive tip errors to 1e-9 m."""

from __future__ import annotations

import math

import numpy as np


def bounded_least_squares(A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                          max_iter: int = 100) -> np.ndarray:
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    # start from the clipped unconstrained solution, then iterate active sets
    x = np.clip(np.linalg.lstsq(A, b, rcond=None)[0], lo, hi)
    free = (x > lo) & (x < hi)
    for _ in range(max_iter):
        # solve on the free set with the others fixed at their bounds
        fixed = ~free
        rhs = b - A[:, fixed] @ x[fixed]
        if np.any(free):
            z = np.linalg.lstsq(A[:, free], rhs, rcond=None)[0]
            xf = x.copy()
            xf[free] = z
        else:
            xf = x.copy()
        if np.all(xf[free] >= lo[free] - 1e-15) and np.all(xf[free] <= hi[free] + 1e-15):
            x = np.clip(xf, lo, hi)
            # check multipliers of the bound-fixed variables
            grad = A.T @ (A @ x - b)
            release = fixed & (((x <= lo) & (grad < -1e-14 * (1 + abs(grad).max()))) |
                               ((x >= hi) & (grad > 1e-14 * (1 + abs(grad).max()))))
            if not np.any(release):
                return x
            j = np.flatnonzero(release)[np.argmax(np.abs(grad[release]))]
            free[j] = True
            continue
        # step from x towards xf until the first bound is hit
        d = xf - x
        with np.errstate(divide="ignore", invalid="ignore"):
            t_lo = np.where(free & (d < 0), (lo - x) / d, np.inf)
            t_hi = np.where(free & (d > 0), (hi - x) / d, np.inf)
        t = min(1.0, float(np.min(np.minimum(t_lo, t_hi))))
        x = np.clip(x + t * d, lo, hi)
        free = free & (x > lo) & (x < hi)
    return x



def closest_step(A: np.ndarray, b: np.ndarray, effort_weight: float, span: np.ndarray, above_lower: np.ndarray,
                 lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The step toward the closest reachable tip when the tip rows ``A du = b`` cannot be met
    within the step bounds [lo, hi]: least squares on the tip error plus the effort (the actuation
    ``above_lower`` its minimum, scaled by ``span``, weighted by ``effort_weight``)."""
    mu = math.sqrt(effort_weight)
    return bounded_least_squares(np.vstack([A, mu * np.diag(1.0 / span)]),
                                 np.concatenate([b, -mu * above_lower / span]), lo, hi)

def equality_bounded_qp(h: np.ndarray, ref: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray,
                        hi: np.ndarray, tol: float = 1e-12, max_iter: int = 100) -> tuple[np.ndarray, bool]:
    """min 1/2 sum h_i (x_i - ref_i)^2 s.t. A x = b, lo <= x <= hi, exactly (primal active set).

    Phase 1 finds a feasible point by bounded least squares on A x = b; if none exists within
    ``tol`` the least-squares point is returned with ``feasible = False`` (the caller decides what
    an infeasible step means, e.g. an unreachable target)."""
    A = np.atleast_2d(np.asarray(A, dtype=float))
    b = np.asarray(b, dtype=float).reshape(-1)
    h = np.asarray(h, dtype=float)
    x = bounded_least_squares(np.vstack([A, 1e-9 * np.diag(np.sqrt(h))]),
                              np.concatenate([b, 1e-9 * np.sqrt(h) * ref]), lo, hi)
    scale = 1.0 + float(np.max(np.abs(b))) if b.size else 1.0
    if b.size and float(np.max(np.abs(A @ x - b))) > tol * scale * 1e3:
        return x, False
    fixed = (x <= lo + 1e-15) | (x >= hi - 1e-15)
    for _ in range(max_iter):
        F = np.flatnonzero(~fixed)
        rhs_b = b - A[:, fixed] @ x[fixed]
        # KKT on the free variables: [H_F A_F^T; A_F 0] [x_F; lam] = [H_F ref_F; rhs_b]
        m = A.shape[0]
        K = np.zeros((F.size + m, F.size + m))
        K[:F.size, :F.size] = np.diag(h[F])
        K[:F.size, F.size:] = A[:, F].T
        K[F.size:, :F.size] = A[:, F]
        rhs = np.concatenate([h[F] * ref[F], rhs_b])
        sol, *_ = np.linalg.lstsq(K, rhs, rcond=None)
        xF, lam = sol[:F.size], sol[F.size:]
        d = xF - x[F]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_lo = np.where(d < 0, (lo[F] - x[F]) / d, np.inf)
            t_hi = np.where(d > 0, (hi[F] - x[F]) / d, np.inf)
        steps = np.minimum(t_lo, t_hi)
        t = min(1.0, float(np.min(steps))) if F.size else 1.0
        x[F] = x[F] + t * d
        if t < 1.0:
            j = F[int(np.argmin(steps))]
            x[j] = lo[j] if d[F == j][0] < 0 else hi[j]
            fixed[j] = True
            continue
        # multipliers of the bound constraints
        grad = h * (x - ref) + A.T @ lam  # zero on the free variables by the KKT solve
        at_lo = fixed & (x <= lo + 1e-15)
        at_hi = fixed & (x >= hi - 1e-15)
        wrong = np.where(at_lo, -grad, 0.0) + np.where(at_hi, grad, 0.0)
        j = int(np.argmax(wrong))
        if wrong[j] <= 1e-14 * (1.0 + float(np.max(np.abs(grad)))):
            return np.clip(x, lo, hi), True
        fixed[j] = False
    return np.clip(x, lo, hi), True


def warm_qp(h: np.ndarray, ref: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
            fixed: np.ndarray | None, cache: dict | None = None) -> tuple[np.ndarray, bool, np.ndarray]:
    """min 1/2 sum h_i (x_i - ref_i)^2 s.t. A x = b, lo <= x <= hi, trying the active set of the
    last solve first: one KKT solve when it is still optimal (the usual case from one time step to
    the next), the exact active-set QP of :mod:`solvers.small_qp` otherwise. ``cache`` keeps the
    inverse KKT matrix per active set while h and A stay the same (a chord factorisation keeps
    A fixed over many steps). Returns (x, feasible, fixed)."""
    n, m = h.size, A.shape[0]
    if fixed is not None and n - int(fixed.sum()) >= m:
        F = np.flatnonzero(~fixed)
        k = F.size
        key = fixed.tobytes()
        Kinv = None if cache is None else cache.get(key)
        if Kinv is None:
            KKT = np.zeros((k + m, k + m))
            KKT[:k, :k] = np.diag(h[F])
            KKT[:k, k:] = A[:, F].T
            KKT[k:, :k] = A[:, F]
            try:
                Kinv = np.linalg.inv(KKT)
            except np.linalg.LinAlgError:
                Kinv = None
            if cache is not None and Kinv is not None:
                cache[key] = Kinv
        if Kinv is not None:
            at_hi = fixed & (np.abs(hi) < np.abs(lo))
            x = np.where(at_hi, hi, lo) * fixed
            sol = Kinv @ np.concatenate([h[F] * ref[F], b - A[:, fixed] @ x[fixed]])
            x[F] = sol[:k]
            lam = sol[k:]
            span = 1e-12 * (1.0 + np.max(np.abs(hi - lo)))
            inside = np.all(x[F] >= lo[F] - span) and np.all(x[F] <= hi[F] + span)
            if inside:
                grad = h * (x - ref) + A.T @ lam
                wrong = np.where(fixed & ~at_hi, -grad, 0.0) + np.where(at_hi, grad, 0.0)
                if np.max(wrong, initial=0.0) <= 1e-12 * (1.0 + np.max(np.abs(grad))):
                    return np.clip(x, lo, hi), True, fixed
    x, feasible = equality_bounded_qp(h, ref, A, b, lo, hi)
    tol = 1e-12 * (1.0 + np.max(np.abs(hi - lo)))
    return x, feasible, (x <= lo + tol) | (x >= hi - tol)
