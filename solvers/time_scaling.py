"""Time parametrisation of a geometric path in actuator space with TOPPRA.

The path is q(s), s in [0, 1], given at grid points (any coordinates: tendon displacements,
tensions, pressures). :func:`time_parametrize` finds the time law under per-coordinate velocity
and acceleration limits with toppra's ``ParametrizeConstAccel`` (its default spline parametriser
overshoots limits by a few per cent), then samples it at the control rate and checks every
sample against every limit, refining the TOPPRA grid until the check holds.

When a duration is requested, the path speed is capped (an extra path coordinate carrying s with a
velocity limit) and the cap found by bisection, so that the motion is as uniform as the limits
allow and lasts the requested time; a duration shorter than the time-optimal one is infeasible and
the error reports the fastest feasible duration.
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


def time_parametrize(grid_s, q_grid, vel_limits, acc_limits, *, duration: float | None = None,
                     rate: float = 100.0, tolerance: float = 1e-6, max_refinements: int = 5,
                     names: list[str] | None = None) -> TimeLaw:
    """Time law for the path through ``q_grid`` (shape (M, n)) at ``grid_s`` (increasing, 0..1)."""
    import toppra

    grid_s = np.asarray(grid_s, dtype=float)
    q_grid = np.asarray(q_grid, dtype=float)
    if q_grid.ndim == 1:
        q_grid = q_grid[:, None]
    n = q_grid.shape[1]
    names = names or [f"q{i + 1}" for i in range(n)]
    vlim, alim = _limits(vel_limits, n), _limits(acc_limits, n)
    # the path parameter as an extra coordinate lets one velocity limit cap the path speed
    aug = np.column_stack([q_grid, grid_s])
    path = toppra.SplineInterpolator(grid_s, aug)
    points = max(200, 4 * len(grid_s))
    for refinement in range(max_refinements + 1):
        gridpoints = np.linspace(grid_s[0], grid_s[-1], points)
        traj = _solve(path, np.append(vlim, _BIG), np.append(alim, _BIG), gridpoints)
        if traj is None:
            raise InfeasibleError(
                "TOPPRA found no feasible time law: the path needs an actuator rate or acceleration "
                "beyond its limits even at rest-to-rest minimum speed", constraint="velocity/acceleration")
        optimal = float(traj.duration)
        if duration is not None:
            if duration < optimal * (1 - 1e-9):
                raise InfeasibleError(
                    f"requested duration {duration:.4g} s is shorter than the fastest feasible {optimal:.4g} s "
                    "under the actuator velocity/acceleration limits",
                    constraint="duration", where="whole path", closest={"duration_s": optimal})
            traj = _match_duration(path, vlim, alim, gridpoints, duration, optimal, traj)
        law = _sample(traj, duration or optimal, rate, n, optimal, points)
        violation = _worst_violation(law, vlim, alim)
        if violation is None or violation[0] <= tolerance:
            return law
        points *= 2
    ratio, kind, i, t = violation
    raise InfeasibleError(
        f"timed trajectory exceeds the {kind} limit of {names[i]} by {ratio * 100:.3g}% at t = {t:.3f} s "
        f"after {max_refinements} grid refinements", constraint=f"{kind} of {names[i]}", where=f"t = {t:.3f} s")


def _match_duration(path, vlim, alim, gridpoints, duration, optimal, fastest):
    """Bisection on the path-speed cap so the capped time-optimal law lasts ``duration``."""
    if duration <= optimal * (1 + 1e-6):
        return fastest
    lo, hi = 1e-6, 2.0 / duration  # path-speed cap in 1/s; raise hi until it is fast enough
    for _ in range(60):
        traj_hi = _solve(path, np.append(vlim, hi), np.append(alim, _BIG), gridpoints)
        if traj_hi is not None and traj_hi.duration <= duration:
            break
        hi *= 2.0
    best = traj_hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        traj = _solve(path, np.append(vlim, mid), np.append(alim, _BIG), gridpoints)
        if traj is None or traj.duration > duration:
            lo = mid
        else:
            hi, best = mid, traj
        if best is not None and abs(best.duration - duration) <= 1e-4 * duration:
            break
    return best


class _Scaled:
    """A toppra trajectory slowed uniformly by ``factor`` >= 1 (stays within limits)."""

    def __init__(self, traj, factor: float):
        self.traj, self.factor = traj, factor
        self.duration = traj.duration * factor

    def __call__(self, t, order: int = 0):
        return self.traj(np.asarray(t) / self.factor, order) / self.factor**order


def _sample(traj, duration, rate, n, optimal, points) -> TimeLaw:
    factor = duration / traj.duration
    timed = _Scaled(traj, factor) if factor > 1 + 1e-12 else traj
    T = float(timed.duration)
    count = max(2, int(np.ceil(T * rate - 1e-6)) + 1)
    t = np.linspace(0.0, T, count)
    q = np.asarray(timed(t, 0))
    qd = np.asarray(timed(t, 1))
    qdd = np.asarray(timed(t, 2))
    return TimeLaw(t=t, s=q[:, n], q=q[:, :n], qd=qd[:, :n], qdd=qdd[:, :n], duration=T,
                   optimal_duration=optimal, grid_points=points)


def _worst_violation(law: TimeLaw, vlim, alim):
    """Largest relative excess over any limit, checked on analytic derivatives at the samples and
    on finite differences of the samples (what an executor interpolating them would see)."""
    worst = None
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
    return worst if worst[0] > 0 else None
