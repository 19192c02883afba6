"""The planning pipeline: path -> inverse model along the path -> actuator path -> TOPPRA time law
-> trajectory with model predictions.

Every step checks what it can and fails with a :class:`~planner.errors.PlanningError` that names
the constraint and where along the path (normalised arc length u, or time t) it binds.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from planner.errors import PlanningError, RequestError
from planner.paths import build_path
from planner.progress import null_progress
from planner.request import PlanRequest
from planner.trajectory import Trajectory
from robots.description import load_robot
from robots.errors import DescriptionError, ModelInputError
from robots.models import get_model
from robots.models.base import TipTarget
from solvers.errors import InfeasibleError
from solvers.time_scaling import time_parametrize


def _limit_vector(request: PlanRequest, key: str, default: np.ndarray) -> np.ndarray:
    """A per-request override (scalar or one value per actuator) of a description limit."""
    if key not in request.limits:
        return default
    value = np.asarray(request.limits[key], dtype=float).reshape(-1)
    if value.size == 1:
        return np.full(default.shape, float(value[0]))
    if value.size != default.size:
        raise RequestError(f"limits.{key}: got {value.size} values, expected 1 or {default.size}")
    return value


def _tendon_attr(robot, attr: str) -> np.ndarray:
    return np.array([np.inf if getattr(t, attr) is None else getattr(t, attr) for t in robot.tendons], dtype=float)


def actuator_rate_limits(model, robot, request: PlanRequest) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration limits of the commanded actuator coordinates."""
    if model.actuation == "displacement":
        v = _limit_vector(request, "max_velocity", _tendon_attr(robot, "max_velocity"))
        a = _limit_vector(request, "max_acceleration", _tendon_attr(robot, "max_acceleration"))
    elif model.actuation == "tension":
        v = _limit_vector(request, "max_tension_rate", _tendon_attr(robot, "max_tension_rate"))
        a = np.full(v.shape, np.inf)
    else:
        v = np.full(model.n_actuators, np.inf)
        a = np.full(model.n_actuators, np.inf)
    return v, a


def load_for_request(request: PlanRequest):
    try:
        robot = load_robot(request.robot)
    except DescriptionError as exc:
        raise RequestError(str(exc)) from None
    try:
        model = get_model(request.model, robot, **request.model_options)
    except (ModelInputError, TypeError) as exc:
        raise RequestError(f"model: {exc}") from None
    return robot, model


def solve_along_path(model, points: np.ndarray, u: np.ndarray, free_axes, progress=None) -> np.ndarray:
    """Inverse solutions at every path point, each warm-started from the previous one."""
    progress = progress or null_progress()
    q = np.zeros((len(points), model.n_actuators))
    guess = None
    for k, point in enumerate(points):
        target = TipTarget(np.nan_to_num(point), free_axes=free_axes)
        result = model.inverse(target, guess=guess)
        if result.status != "ok":
            reach = float(u[k - 1]) if k > 0 else 0.0
            raise PlanningError(
                f"tip target {np.round(point * 1e3, 2).tolist()} mm at path fraction u = {u[k]:.3f} is "
                f"unreachable with model '{model.name}': {result.message}",
                details={"constraint": "workspace", "where": {"u": float(u[k])},
                         "closest": {"reachable_until_u": reach}, "tip_error_m": result.tip_error})
        q[k] = result.actuation
        guess = result.actuation
        progress.update(1, f"u={u[k]:.2f}")
    return q


def actuator_range(model, request: PlanRequest) -> tuple[np.ndarray, np.ndarray]:
    """The model's actuator bounds, tightened or moved by the request's limit overrides."""
    lo, hi = model.actuator_bounds()
    keys = {"displacement": ("min_displacement", "max_displacement"),
            "tension": ("min_tension", "max_tension")}.get(model.actuation)
    if keys:
        lo = _limit_vector(request, keys[0], lo)
        hi = _limit_vector(request, keys[1], hi)
    return lo, hi


def check_actuator_range(model, q: np.ndarray, u: np.ndarray, bounds) -> None:
    lo, hi = bounds
    names = model.actuator_names()
    for i, name in enumerate(names):
        for bound, bad in ((lo[i], q[:, i] < lo[i] - 1e-12), (hi[i], q[:, i] > hi[i] + 1e-12)):
            if np.any(bad):
                k = int(np.flatnonzero(bad)[0])
                which = "minimum" if bound == lo[i] else "maximum"
                raise PlanningError(
                    f"{name} would need {q[k, i]:.6g} {model.unit} at path fraction u = {u[k]:.3f}, beyond its "
                    f"{which} {bound:.6g} {model.unit}",
                    details={"constraint": f"{which} {model.actuation} of {name}", "where": {"u": float(u[k])},
                             "closest": {"feasible_until_u": float(u[k - 1]) if k else 0.0}})


def plan(request: PlanRequest, progress_factory: Callable | None = None) -> Trajectory:
    """Plan a request into a time-parametrised trajectory."""
    timings: dict[str, float] = {}
    start = time.perf_counter()
    robot, model = load_for_request(request)
    path = build_path(request.path)
    u, points = path.sample(request.waypoints)
    factory = progress_factory or (lambda total, label: null_progress(total, label))

    t0 = time.perf_counter()
    with factory(len(points), "inverse along path") as progress:
        q = solve_along_path(model, points, u, path.free_axes, progress)
    timings["inverse_s"] = time.perf_counter() - t0
    bounds = actuator_range(model, request)
    check_actuator_range(model, q, u, bounds)

    t0 = time.perf_counter()
    vmax, amax = actuator_rate_limits(model, robot, request)
    try:
        law = time_parametrize(u, q, vmax, amax, duration=request.duration, rate=request.rate,
                               names=model.actuator_names())
    except InfeasibleError as exc:
        raise PlanningError(str(exc), details={"constraint": exc.constraint, "where": exc.where,
                                               "closest": exc.closest}) from None
    timings["time_law_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    planned = path.at(law.s)
    predicted = np.array([model.tip(qk) for qk in law.q])
    snaps = []
    if request.snapshots:
        for t in np.linspace(0.0, law.duration, request.snapshots):
            k = int(np.argmin(np.abs(law.t - t)))
            shape = model.forward(law.q[k])
            snaps.append({"time": float(law.t[k]), "s": shape.s.tolist(), "positions": shape.positions.tolist()})
    timings["prediction_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - start

    is_tension = model.actuation == "tension"
    lo, hi = bounds
    return Trajectory(
        robot=robot.name, model=model.name, actuation=model.actuation, joint_names=model.actuator_names(),
        time=law.t,
        positions=None if is_tension else law.q, velocities=None if is_tension else law.qd,
        accelerations=None if is_tension else law.qdd,
        efforts=law.q if is_tension else None, effort_rates=law.qd if is_tension else None,
        tip_planned=planned, tip_predicted=predicted, shapes=snaps,
        limits={"actuator_min": lo.tolist(), "actuator_max": hi.tolist(),
                "velocity_max": [None if not np.isfinite(v) else float(v) for v in vmax],
                "acceleration_max": [None if not np.isfinite(a) else float(a) for a in amax]},
        meta={"request": request.to_dict(), "timings": timings, "optimal_duration_s": law.optimal_duration,
              "tracking_error_max_m": float(np.nanmax(np.linalg.norm(
                  np.nan_to_num(planned - predicted) * np.array([1, 1, 0 if 2 in path.free_axes else 1]), axis=1)))},
    )
