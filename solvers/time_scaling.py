"""Time parametrisation of a geometric path in actuator space with TOPPRA.

The path is q(s), s in [0, 1], given at grid points (any coordinates: tendon displacements,
tensions, pressures). :func:`time_parametrize` finds the time law under per-coordinate velocity
and acceleration limits with toppra's ``ParametrizeConstAccel`` (its default spline parametriser
overshoots limits by a few per cent), then samples it at the control rate and checks every
sample against every limit, refining the TOPPRA grid until the check holds.

When a duration is requested, the path speed is capped (an extra path coordinate carrying s with a
velocity limit) and the cap found by a secant search in log space, so that the motion is as uniform
as the limits allow and lasts the requested time; a duration shorter than the time-optimal one is
infeasible and the error reports the fastest feasible duration.

Coordinates with position bounds (tension >= preload) are interpolated with a shape-preserving
PCHIP where a waypoint sits on a bound: a cubic spline would dip below the preload between two
waypoints, PCHIP cannot leave the range of neighbouring waypoints.

A path with corners (``breaks``: path parameters where the tip path turns sharply, e.g. a
square's vertices) is interpolated piece by piece, each piece with its own splines, and timed
rest-to-rest from corner to corner: the actuator path has a kink there, which a finite
acceleration can only pass at standstill (a spline across it would cut the corner).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from solvers.errors import InfeasibleError

logging.getLogger("toppra").setLevel(logging.WARNING)

_BIG = 1e9  # stands in for "no limit": toppra needs finite bounds


@dataclass
class TimeLaw:
    """Samples of a timed path at a fixed rate."""

    t: np.ndarray      # (N,) s
    s: np.ndarray      # (N,) path parameter in [0, 1]
    q: np.ndarray      # (N, n)
    qd: np.ndarray     # (N, n)
    qdd: np.ndarray    # (N, n)
    duration: float
    optimal_duration: float
    grid_points: int
    path: object = None  # the geometric path q(s) (callable, scaled coordinates)
    scale: np.ndarray | None = None

    def path_at(self, s) -> np.ndarray:
        """The coordinates on the geometric path at path parameters ``s`` (no time law)."""
        n = self.q.shape[1]
        values = np.asarray(self.path(np.asarray(s, dtype=float)))[..., :n]
        return values * self.scale if self.scale is not None else values

    @property
    def rate(self) -> float:
        return (len(self.t) - 1) / self.duration if self.duration > 0 else 0.0


def _limits(values, n: int) -> np.ndarray:
    v = np.broadcast_to(np.asarray(values, dtype=float), (n,)).copy()
    v[~np.isfinite(v)] = _BIG
    if np.any(v <= 0):
        raise InfeasibleError(f"limits must be positive, got {v.tolist()}", constraint="limits")
    return v


def _solve(path, vlim, alim, gridpoints):
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    constraints = [
        constraint.JointVelocityConstraint(np.column_stack([-vlim, vlim])),
        constraint.JointAccelerationConstraint(np.column_stack([-alim, alim])),
    ]
    inst = algo.TOPPRA(constraints, path, gridpoints=gridpoints, parametrizer="ParametrizeConstAccel")
    return inst.compute_trajectory(0.0, 0.0)


class BoundedPath:
    """A geometric path q(s) for toppra: cubic spline per coordinate, PCHIP for coordinates that
    touch their bounds at some waypoint (so they never cross them in between)."""

    def __init__(self, grid_s: np.ndarray, q_grid: np.ndarray, lower=None, upper=None):
        from scipy.interpolate import CubicSpline, PchipInterpolator

        self.s = grid_s
        self.q = q_grid
        n = q_grid.shape[1]
        lo = np.full(n, -np.inf) if lower is None else np.broadcast_to(np.asarray(lower, float), (n,))
        hi = np.full(n, np.inf) if upper is None else np.broadcast_to(np.asarray(upper, float), (n,))
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        touches = np.any((q_grid <= lo + 1e-9 * span) | (q_grid >= hi - 1e-9 * span), axis=0)
        self.pchip = touches
        self.parts = [PchipInterpolator(grid_s, q_grid[:, i]) if touches[i] else CubicSpline(grid_s, q_grid[:, i])
                      for i in range(n)]

    def __call__(self, path_positions, order: int = 0):
        x = np.asarray(path_positions, dtype=float)
        out = np.stack([part(x, order) if order else part(x) for part in self.parts], axis=-1)
        return out

    @property
    def dof(self) -> int:
        return len(self.parts)

    @property
    def path_interval(self):
        return np.array([self.s[0], self.s[-1]])

    @property
    def waypoints(self):
        return self.s, self.q

    def eval(self, s):
        return self(s, 0)

    def evald(self, s):
        return self(s, 1)

    def evaldd(self, s):
        return self(s, 2)


class PiecewisePath:
    """A geometric path made of :class:`BoundedPath` pieces joined (C0 only) at corners."""

    def __init__(self, pieces: list[BoundedPath]):
        self.pieces = pieces
        self.edges = np.array([p.s[0] for p in pieces] + [pieces[-1].s[-1]])

    def __call__(self, path_positions, order: int = 0):
        x = np.asarray(path_positions, dtype=float)
        flat = np.atleast_1d(x)
        which = np.clip(np.searchsorted(self.edges, flat, side="right") - 1, 0, len(self.pieces) - 1)
        out = np.empty(flat.shape + (self.pieces[0].dof,))
        for k, piece in enumerate(self.pieces):
            sel = which == k
            if np.any(sel):
                out[sel] = piece(flat[sel], order)
        return out.reshape(x.shape + (self.pieces[0].dof,))


def piecewise_spline(grid_s, values, breaks=(), lower=None, upper=None) -> "BoundedPath | PiecewisePath":
    """Interpolant of ``values`` (M, n) at ``grid_s`` with its own splines between corners
    ``breaks`` (grid values; C0 only across them); ``lower``/``upper`` as for :class:`BoundedPath`."""
    pieces = _pieces(np.asarray(grid_s, dtype=float), np.asarray(values, dtype=float), breaks, lower, upper)
    return pieces[0] if len(pieces) == 1 else PiecewisePath(pieces)


def _pieces(grid_s: np.ndarray, aug: np.ndarray, breaks, lo_aug, hi_aug) -> list[BoundedPath]:
    """The path split at ``breaks`` (each must be a grid value), one BoundedPath per piece."""
    edges = [float(grid_s[0])]
    for b in sorted(float(b) for b in breaks):
        if grid_s[0] < b < grid_s[-1]:
            if np.min(np.abs(grid_s - b)) > 1e-12:
                raise ValueError(f"break {b} is not a grid point of the path")
            edges.append(b)
    edges.append(float(grid_s[-1]))
    pieces = []
    for a, b in zip(edges[:-1], edges[1:]):
        idx = (grid_s >= a - 1e-12) & (grid_s <= b + 1e-12)
        pieces.append(BoundedPath(grid_s[idx], aug[idx], lo_aug, hi_aug))
    return pieces


def time_parametrize(grid_s, q_grid, vel_limits, acc_limits, *, duration: float | None = None,
                     rate: float = 100.0, tolerance: float = 1e-6, max_refinements: int = 5,
                     names: list[str] | None = None, lower=None, upper=None, breaks=()) -> TimeLaw:
    """Time law for the path through ``q_grid`` (shape (M, n)) at ``grid_s`` (increasing, 0..1).

    ``lower``/``upper`` are position bounds per coordinate (checked on every sample, and used to
    choose bound-safe interpolation). ``breaks``: grid values where the path has a corner; the law
    comes to rest there (pieces timed rest-to-rest, a requested duration shared in proportion to
    the pieces' fastest times)."""
    grid_s = np.asarray(grid_s, dtype=float)
    q_grid = np.asarray(q_grid, dtype=float)
    if q_grid.ndim == 1:
        q_grid = q_grid[:, None]
    n = q_grid.shape[1]
    names = names or [f"q{i + 1}" for i in range(n)]
    vlim, alim = _limits(vel_limits, n), _limits(acc_limits, n)
    # toppra's LPs lose the path when coordinates span very different ranges (seen: a 0.7 mm
    # tendon stroke next to 1e-16 noise found no time law at all): solve in coordinates scaled to
    # O(1) by their range, with the limits scaled alike, and scale the samples back
    span = np.ptp(q_grid, axis=0)
    scale = np.maximum(span, max(float(span.max()), 1e-12) * 1e-6)
    vlim_s, alim_s = np.minimum(vlim / scale, _BIG), np.minimum(alim / scale, _BIG)
    # the path parameter as an extra coordinate lets one velocity limit cap the path speed
    aug = np.column_stack([q_grid / scale, grid_s])
    lo_aug = None if lower is None else np.append(np.broadcast_to(lower, (n,)) / scale, -np.inf)
    hi_aug = None if upper is None else np.append(np.broadcast_to(upper, (n,)) / scale, np.inf)
    pieces = _pieces(grid_s, aug, breaks, lo_aug, hi_aug)
    path = pieces[0] if len(pieces) == 1 else PiecewisePath(pieces)
    total_s = float(grid_s[-1] - grid_s[0])
    points = max(200, 2 * len(grid_s))
    # toppra enforces the limits at its grid points only; between them a time-optimal law (at a
    # limit by construction) can exceed it slightly. A sample over a limit makes the next round
    # both refine the grid and plan to limits shrunk by twice the excess seen: the law stays
    # within the true limits at every sample, at the cost of that share of speed
    margin = {"velocity": 1.0, "acceleration": 1.0}
    for refinement in range(max_refinements + 1):
        vplan, aplan = vlim_s / margin["velocity"], alim_s / margin["acceleration"]
        solved = []
        for k, piece in enumerate(pieces):
            share = float(piece.s[-1] - piece.s[0]) / total_s
            gridpoints = np.linspace(piece.s[0], piece.s[-1], max(50, int(np.ceil(points * share))))
            traj = _solve(piece, np.append(vplan, _BIG), np.append(aplan, _BIG), gridpoints)
            if traj is None:
                where = "" if len(pieces) == 1 else f" (piece {k + 1} of {len(pieces)}, from s = {piece.s[0]:.4g})"
                raise InfeasibleError(
                    "TOPPRA found no feasible time law: the path needs an actuator rate or acceleration "
                    f"beyond its limits even at rest-to-rest minimum speed{where}", constraint="velocity/acceleration",
                    where=where.strip(" ()") or "whole path")
            solved.append((piece, gridpoints, traj, float(traj.duration)))
        optimal = sum(item[3] for item in solved)
        if duration is not None:
            if duration < optimal * (1 - 1e-9):
                # the fastest law that holds at every sample may need a finer grid or a margin
                fastest_law = time_parametrize(grid_s, q_grid, vel_limits, acc_limits, rate=rate, tolerance=tolerance,
                                               max_refinements=max_refinements, names=names, lower=lower,
                                               upper=upper, breaks=breaks)
                fastest = max(optimal, fastest_law.duration)
                raise InfeasibleError(
                    f"requested duration {duration:.4g} s is shorter than the fastest feasible {fastest:.4g} s "
                    "under the actuator velocity/acceleration limits",
                    constraint="duration", where="whole path", closest={"duration_s": fastest})
            shares = [duration * fastest / optimal for *_, fastest in solved]
            timed = [(_match_duration(piece, vplan, aplan, gp, d, fastest, traj), d)
                     for (piece, gp, traj, fastest), d in zip(solved, shares)]
        else:
            timed = [(traj, fastest) for _, _, traj, fastest in solved]
        law = _sample(timed, rate, n, optimal, points)
        law.q, law.qd, law.qdd = law.q * scale, law.qd * scale, law.qdd * scale
        law.path, law.scale = path, scale
        violation = _worst_violation(law, vlim, alim, lower, upper)
        if violation is None or violation[0] <= tolerance:
            return law
        points *= 2
        if violation[1] in margin:
            margin[violation[1]] *= 1.0 + 2.0 * violation[0]
    ratio, kind, i, t = violation
    raise InfeasibleError(
        f"timed trajectory exceeds the {kind} limit of {names[i]} by {ratio * 100:.3g}% at t = {t:.3f} s "
        f"after {max_refinements} grid refinements", constraint=f"{kind} of {names[i]}", where=f"t = {t:.3f} s")


def _match_duration(path, vlim, alim, gridpoints, duration, optimal, fastest):
    """Secant search (in log space) for the path-speed cap whose capped time-optimal law lasts
    just under ``duration``; the caller then slows it uniformly to the exact duration."""
    if duration <= optimal * (1 + 1e-6):
        return fastest

    def timed(cap):
        traj = _solve(path, np.append(vlim, cap), np.append(alim, _BIG), gridpoints)
        return traj, (np.inf if traj is None else float(traj.duration))

    best, best_T = fastest, optimal
    c0 = 1.0 / duration
    traj0, T0 = timed(c0)
    if traj0 is not None and T0 <= duration:
        best, best_T = traj0, T0
    c1 = c0 * max(T0, duration) / duration * 1.02
    traj1, T1 = timed(c1)
    if traj1 is not None and T1 <= duration and T1 > best_T:
        best, best_T = traj1, T1
    x0, f0 = np.log(c0), np.log(T0 / duration)
    x1, f1 = np.log(c1), np.log(T1 / duration)
    for _ in range(12):
        if best_T >= duration * (1 - 2e-3):
            break
        if not np.isfinite(f1) or f1 == f0:
            x2 = x1 + 0.05
        else:
            x2 = x1 - f1 * (x1 - x0) / (f1 - f0)
            x2 = min(max(x2, x1 - 1.0), x1 + 1.0)
        traj2, T2 = timed(np.exp(x2))
        if traj2 is not None and T2 <= duration and T2 > best_T:
            best, best_T = traj2, T2
        x0, f0, x1, f1 = x1, f1, x2, np.log(T2 / duration) if np.isfinite(T2) else np.inf
    return best


class _Scaled:
    """A toppra trajectory slowed uniformly by ``factor`` >= 1 (stays within limits)."""

    def __init__(self, traj, factor: float):
        self.traj, self.factor = traj, factor
        self.duration = traj.duration * factor

    def __call__(self, t, order: int = 0):
        return self.traj(np.asarray(t) / self.factor, order) / self.factor**order


def _sample(pieces: list[tuple], rate, n, optimal, points) -> TimeLaw:
    """Samples at ``rate`` of the pieces (toppra trajectory, duration to last) played one after
    the other; each is slowed uniformly to its duration."""
    timed = []
    for traj, duration in pieces:
        factor = duration / traj.duration
        timed.append(_Scaled(traj, factor) if factor > 1 + 1e-12 else traj)
    ends = np.cumsum([float(tr.duration) for tr in timed])
    T = float(ends[-1])
    count = max(2, int(np.ceil(T * rate - 1e-6)) + 1)
    t = np.linspace(0.0, T, count)
    which = np.minimum(np.searchsorted(ends, t, side="right"), len(timed) - 1)
    starts = np.r_[0.0, ends[:-1]]
    dim = n + 1
    q, qd, qdd = (np.empty((count, dim)) for _ in range(3))
    for k, tr in enumerate(timed):
        sel = which == k
        if np.any(sel):
            local = np.clip(t[sel] - starts[k], 0.0, float(tr.duration))
            q[sel], qd[sel], qdd[sel] = (np.asarray(tr(local, order)).reshape(-1, dim) for order in (0, 1, 2))
    return TimeLaw(t=t, s=q[:, n], q=q[:, :n], qd=qd[:, :n], qdd=qdd[:, :n], duration=T,
                   optimal_duration=optimal, grid_points=points)


def _worst_violation(law: TimeLaw, vlim, alim, lower=None, upper=None):
    """Largest relative excess over any limit, checked on analytic derivatives at the samples and
    on finite differences of the samples (what an executor interpolating them would see), and on
    the position bounds."""
    worst = None
    n = law.q.shape[1]
    for kind, bound, sign in (("lower bound", lower, -1.0), ("upper bound", upper, 1.0)):
        if bound is None:
            continue
        b = np.broadcast_to(np.asarray(bound, dtype=float), (n,))
        scale = np.where(np.isfinite(b), np.maximum(np.abs(b), 1e-9), 1.0)
        excess = np.where(np.isfinite(b)[None, :], sign * (law.q - b[None, :]) / scale[None, :], -np.inf)
        k = np.unravel_index(int(np.argmax(excess)), excess.shape)
        if excess[k] > 1e-9 and (worst is None or excess[k] > worst[0]):
            worst = (float(excess[k]), kind, int(k[1]), float(law.t[k[0]]))
    dt = np.diff(law.t)
    fd_v = np.diff(law.q, axis=0) / dt[:, None]
    for kind, values, lim, times in (
        ("velocity", law.qd, vlim, law.t),
        ("acceleration", law.qdd, alim, law.t),
        ("velocity", fd_v, vlim, law.t[1:]),
    ):
        excess = np.abs(values) / lim[None, :] - 1.0
        k = np.unravel_index(int(np.argmax(excess)), excess.shape)
        if worst is None or excess[k] > worst[0]:
            worst = (float(excess[k]), kind, int(k[1]), float(times[k[0]]))
    return worst if worst is not None and worst[0] > 0 else None
