"""The planning pipeline: path -> inverse statics along the path (warm-started point to point)
-> actuator path (tensions and displacements) -> TOPPRA time law under every rate limit -> check
every sample against every limit -> model predictions -> trajectory.

The mechanics model is chosen per request (``cosserat`` by default for tendon robots; ``cc``,
``ec`` and the others registered in :mod:`robots.models`). A tension model plans in tensions and
derives the tendon displacements from the solved shape (plus tendon compliance when the
description gives it), so both channels are planned and limited whatever the motors command.

The Cosserat model's compiled solvers (issue 18: forward Newton and the inverse statics' SQP in
C, :mod:`solvers.compiled_sqp`) are opt-in per request, ``model_options: {"compiled": "auto"}``
(or ``"on"``: an error without a C compiler); the default stays the Python path, whose results the
recorded trajectories pin. ``meta["inverse_statics_path"]`` says which path the inverse ran.

Every failure is a :class:`~planner.errors.PlanningError` naming the constraint, where along the
path (normalised arc length u) or in time it binds, and the closest feasible variant.
"""

from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict
from typing import Callable

import numpy as np

from planner.errors import PlanningError, RequestError
from planner.limits import ChannelLimits, displacement_limits, model_limits
from planner.paths import build_path
from planner.progress import null_progress
from planner.request import PlanRequest
from planner.trajectory import Trajectory
from robots.description import load_robot
from robots.errors import DescriptionError, ModelInputError
from robots.models import get_model, model_class, model_names
from robots.models.base import TipTarget
from solvers.errors import InfeasibleError, SolverError
from solvers.time_scaling import piecewise_spline, time_parametrize

DEFAULT_MODEL = "cosserat"


_MODELS = threading.local()
_CACHE_SIZE = 8


def _cached_model(robot, name: str, options: dict):
    """Models are expensive to build (symbolic functions) and cheap to reuse: keep the last few per
    thread (a model carries warm-start state, so threads do not share one). The key includes the
    description file's modification time, so an edited file is rebuilt."""
    cache = getattr(_MODELS, "lru", None)
    if cache is None:
        cache = _MODELS.lru = OrderedDict()
    source = robot.raw.get("__file__", "")
    key = (robot.name, robot.kind, json.dumps(robot.raw, sort_keys=True, default=str), name,
           json.dumps(options, sort_keys=True, default=str), source)
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    model = get_model(name, robot, **options)
    cache[key] = model
    while len(cache) > _CACHE_SIZE:
        cache.popitem(last=False)
    return model


def load_for_request(request: PlanRequest):
    """Robot and model of a request (clear request errors for unknown names/options)."""
    try:
        robot = load_robot(request.robot)
    except DescriptionError as exc:
        raise RequestError(str(exc)) from None
    try:
        cls = model_class(request.model)
        if cls.applies_to(robot) and not cls.capabilities.inverse:
            raise RequestError(f"model: '{request.model}' cannot plan (it has no inverse); models that can plan for "
                               f"robot '{robot.name}' (kind {robot.kind}): {', '.join(planning_models(robot))}")
        options = {**cls.plan_options, **request.model_options}
        model = _cached_model(robot, request.model, options)
    except (ModelInputError, TypeError) as exc:
        raise RequestError(f"model: {exc}") from None
    return robot, model


def planning_models(robot) -> list[str]:
    """The models ``crp plan`` can use for ``robot``: they apply to its kind and have an inverse."""
    return [name for name in model_names()
            if model_class(name).applies_to(robot) and model_class(name).capabilities.inverse]


def _bound_report(model, u: np.ndarray, limits: ChannelLimits) -> list[str]:
    names = model.actuator_names()
    out = []
    for i, name in enumerate(names):
        if u[i] >= limits.upper[i] - 1e-9 * max(1.0, abs(limits.upper[i])):
            out.append(f"{name} at its maximum {limits.name} {limits.upper[i]:.4g} {limits.unit}")
    return out


def solve_along_path(model, points: np.ndarray, u: np.ndarray, free_axes, limits: ChannelLimits,
                     progress=None, displacement=None, guess=None,
                     paths: set | None = None) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Inverse solutions at every path point, each warm-started from the previous one:
    (actuation, displacement or None, model tip) per point. ``displacement(u)`` (optional) is
    evaluated right after each solve, while the model's warm state is exactly that solution.
    ``paths`` collects which solver path each inverse reported (``stats["path"]``, where given)."""
    progress = progress or null_progress()
    q = np.zeros((len(points), model.n_actuators))
    disp = np.zeros_like(q) if displacement else None
    tips = np.zeros((len(points), 3))
    kwargs = {"bounds": (limits.lower, limits.upper)} if model.actuation == "tension" else {}
    for k, point in enumerate(points):
        target = TipTarget(np.nan_to_num(point), free_axes=free_axes)
        try:
            result = model.inverse(target, guess=guess, **kwargs)
        except SolverError as exc:
            raise PlanningError(f"inverse statics failed at path fraction u = {u[k]:.3f}: {exc}",
                                details={"constraint": "solver", "where": {"u": float(u[k])}}) from None
        if result.status != "ok":
            reach = float(u[k - 1]) if k > 0 else 0.0
            binding = _bound_report(model, result.actuation, limits)
            constraint = binding[0] if binding else "workspace"
            raise PlanningError(
                f"tip target {np.round(np.nan_to_num(point) * 1e3, 2).tolist()} mm at path fraction u = {u[k]:.3f} "
                f"is unreachable with model '{model.name}'" + (f" ({'; '.join(binding)})" if binding else "")
                + f": {result.message}; the path is feasible up to u = {reach:.3f}",
                details={"constraint": constraint, "where": {"u": float(u[k])},
                         "closest": {"reachable_until_u": reach}, "tip_error_m": result.tip_error})
        if paths is not None and "path" in result.stats:
            paths.add(result.stats["path"])
        q[k] = result.actuation
        tips[k] = result.shape.tip_position
        if displacement:
            disp[k] = displacement(result.actuation)
        guess = result.actuation
        progress.update(1, f"u={u[k]:.2f}")
    return q, disp, tips


def check_range(names: list[str], values: np.ndarray, limits: ChannelLimits, u: np.ndarray) -> None:
    """Waypoint values within [lower, upper]; the error says which tendon, where, by how much."""
    for i, name in enumerate(names):
        for bound, bad, which in ((limits.lower[i], values[:, i] < limits.lower[i] - 1e-9, "minimum"),
                                  (limits.upper[i], values[:, i] > limits.upper[i] + 1e-9, "maximum")):
            if np.any(bad):
                k = int(np.flatnonzero(bad)[0])
                raise PlanningError(
                    f"{name} would need a {limits.name} of {values[k, i]:.6g} {limits.unit} at path fraction "
                    f"u = {u[k]:.3f}, beyond its {which} {bound:.6g} {limits.unit}",
                    details={"constraint": f"{which} {limits.name} of {name}", "where": {"u": float(u[k])},
                             "closest": {"feasible_until_u": float(u[k - 1]) if k else 0.0}})


def displacement_map(model, robot):
    """For a tension model, the commanded tendon displacement of a tension vector: geometric
    shortening of the solved shape plus the tendon's own stretch (tension - pretension) / stiffness
    when the description gives a stiffness. None for models without tendon geometry."""
    if model.actuation != "tension" or not model.capabilities.tendon_displacements:
        return None
    stiffness = np.array([t.stiffness if t.stiffness else np.inf for t in robot.tendons])
    pre = robot.effects.get("pretension", 0.0)
    stretch = np.isfinite(stiffness)

    def displacement(tau: np.ndarray) -> np.ndarray:
        return model.tendon_displacements(tau) + np.where(stretch, (tau - pre) / np.where(stretch, stiffness, 1.0), 0.0)

    return displacement


def _midpoint_tips(model, law, n: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward solves at the midpoints between waypoints, on the interpolated actuator path: where
    interpolating the actuator path between inverse solutions can make the tip leave the path."""
    mids = 0.5 * (u[:-1] + u[1:])
    return mids, np.array([model.tip(q) for q in law.path_at(mids)[:, :n]])


def _predict(law, u: np.ndarray, waypoint_tips: np.ndarray, mids: np.ndarray, mid_tips: np.ndarray,
             breaks=()) -> np.ndarray:
    """Model-predicted tip at every sample. The commands are a function of the path parameter only
    (q = q(s(t))), so the predicted tip is too: the inverse's tips at the waypoints, forward solves
    at the midpoints, and a cubic spline in s through both (one per piece between corners),
    evaluated at every sample's s."""
    s_all = np.concatenate([u, mids])
    order = np.argsort(s_all)
    spline = piecewise_spline(s_all[order], np.vstack([waypoint_tips, mid_tips])[order], breaks)
    return spline(np.clip(law.s, 0.0, 1.0))


def _time_law(request, u, q, disp, limits, disp_limits, names, breaks=()):
    """One time law for every constrained coordinate: the model's channel, and displacements too."""
    coords, lower, upper, vmax, amax = q, limits.lower, limits.upper, limits.rate, limits.accel
    coord_names = [f"{n} {limits.name}" for n in names]
    if disp is not None:
        coords = np.hstack([q, disp])
        lower, upper = np.r_[limits.lower, disp_limits.lower], np.r_[limits.upper, disp_limits.upper]
        vmax, amax = np.r_[limits.rate, disp_limits.rate], np.r_[limits.accel, disp_limits.accel]
        coord_names += [f"{n} displacement" for n in names]
    try:
        return time_parametrize(u, coords, vmax, amax, duration=request.duration, rate=request.rate,
                                names=coord_names, lower=lower, upper=upper, breaks=breaks)
    except InfeasibleError as exc:
        raise PlanningError(str(exc), details={"constraint": exc.constraint, "where": exc.where,
                                               "closest": exc.closest}) from None


PATH_TOLERANCE = 2e-6   # m: largest model-predicted tip deviation between waypoints before refining
REFINE_ROUNDS = 2


def plan(request: PlanRequest, progress_factory: Callable | None = None) -> Trajectory:
    """Plan a request into a time-parametrised trajectory."""
    timings: dict[str, float] = {}
    start = time.perf_counter()
    robot, model = load_for_request(request)
    model.forget_warm_start()   # the same request gives the same trajectory, whatever came before
    path = build_path(request.path)
    u, points = path.sample(request.waypoints)
    factory = progress_factory or (lambda total, label: null_progress(total, label))
    limits = model_limits(model, robot, request)
    names = model.actuator_names()

    t0 = time.perf_counter()
    solver_paths: set[str] = set()   # compiled / fallback, as the model's inverse reports them
    displacement = displacement_map(model, robot)
    with factory(len(points), "inverse statics along the path") as progress:
        q, disp, tips = solve_along_path(model, points, u, path.free_axes, limits, progress, displacement,
                                         paths=solver_paths)
    disp_limits = displacement_limits(robot, request) if disp is not None else None
    timings["inverse_statics_s"] = time.perf_counter() - t0
    timings["time_law_s"] = 0.0
    n = len(names)
    mask = np.array([0.0 if k in path.free_axes else 1.0 for k in range(3)])
    added = 0
    for round_ in range(REFINE_ROUNDS + 1):
        check_range(names, q, limits, u)
        if disp is not None:
            check_range(names, disp, disp_limits, u)
        t0 = time.perf_counter()
        law = _time_law(request, u, q, disp, limits, disp_limits, names, path.breaks)
        timings["time_law_s"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        mids, mid_tips = _midpoint_tips(model, law, n, u)
        timings["prediction_s"] = timings.get("prediction_s", 0.0) + time.perf_counter() - t0
        deviation = np.linalg.norm(np.nan_to_num(mid_tips - path.at(mids)) * mask, axis=1)
        bad = deviation > PATH_TOLERANCE
        if not np.any(bad) or round_ == REFINE_ROUNDS:
            break
        # waypoints where interpolating the commands lets the tip stray: solve there too
        t0 = time.perf_counter()
        new_u = mids[bad]
        left = np.searchsorted(u, new_u) - 1
        extra_q, extra_d, extra_tips = [], [], []
        for uk, k in zip(new_u, left):
            qk, dk, tk = solve_along_path(model, path.at([uk]), np.array([uk]), path.free_axes, limits,
                                          None, displacement, guess=q[k], paths=solver_paths)
            extra_q.append(qk[0]), extra_tips.append(tk[0])
            if dk is not None:
                extra_d.append(dk[0])
        order = np.argsort(np.concatenate([u, new_u]))
        u = np.concatenate([u, new_u])[order]
        q = np.vstack([q, extra_q])[order]
        tips = np.vstack([tips, extra_tips])[order]
        disp = np.vstack([disp, extra_d])[order] if disp is not None else None
        added += new_u.size
        timings["inverse_statics_s"] += time.perf_counter() - t0

    n = len(names)
    tq, tqd = law.q[:, :n], law.qd[:, :n]
    t0 = time.perf_counter()
    refinement = request.options.get("refine", "none")
    dynamic_tips = None
    if refinement != "none":
        tq, tqd, dynamic_tips = refine(model, robot, request, path, law, tq, limits)
    timings["refinement_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    planned = path.at(law.s)
    if refinement == "none":
        predicted, solves = _predict(law, u, tips, mids, mid_tips, path.breaks), len(mids)
    else:  # the dynamics model's own prediction of the refined commands, every sample
        predicted, solves = dynamic_tips, len(tq)
    snaps = []
    for t in np.linspace(0.0, law.duration, request.snapshots) if request.snapshots else []:
        k = int(np.argmin(np.abs(law.t - t)))
        shape = model.forward(tq[k])
        snaps.append({"time": float(law.t[k]), "s": shape.s.tolist(), "positions": shape.positions.tolist()})
    timings["prediction_s"] = timings.get("prediction_s", 0.0) + time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - start

    err = np.linalg.norm(np.nan_to_num(planned - predicted) * mask, axis=1)
    tension = model.actuation == "tension"
    positions = law.q[:, n:] if disp is not None else (None if tension else tq)
    velocities = law.qd[:, n:] if disp is not None else (None if tension else tqd)
    accelerations = law.qdd[:, n:] if disp is not None else (None if tension else law.qdd[:, :n])
    actuation = robot.actuation if (tension and disp is not None) else model.actuation
    limit_info = {limits.name: limits.to_dict()}
    if disp_limits is not None:
        limit_info["displacement"] = disp_limits.to_dict()
    if tension:
        limit_info["min_tension"] = limits.lower.tolist()
    return Trajectory(
        robot=robot.name, model=model.name, actuation=actuation, joint_names=names, time=law.t,
        positions=positions, velocities=velocities, accelerations=accelerations,
        efforts=tq if tension else None, effort_rates=tqd if tension else None,
        tip_planned=planned, tip_predicted=predicted, shapes=snaps, limits=limit_info,
        meta={"request": request.to_dict(), "timings": timings, "optimal_duration_s": law.optimal_duration,
              "tracking_error_max_m": float(np.max(err)), "tracking_error_rms_m": float(np.sqrt(np.mean(err**2))),
              "min_tension_N": float(tq.min()) if tension else None,
              "prediction": {"forward_solves": solves, "method": "forward solves between waypoints + inverse "
                             "tips at waypoints, cubic spline in the path parameter" if refinement == "none"
                             else "Cosserat dynamics (implicit time stepping) at every sample"},
              "time_law": {"grid_points": law.grid_points, "refinement": refinement},
              "inverse_statics_path": "+".join(sorted(solver_paths)) or None,
              "waypoints": {"requested": request.waypoints, "added_where_the_tip_strayed": added,
                            "path_tolerance_m": PATH_TOLERANCE}},
    )


def refine(model, robot, request: PlanRequest, path, law, tq, limits: ChannelLimits):
    """Optional inverse-dynamics refinement: re-plan the tensions over the timed path with the
    Cosserat dynamics (inertia, damping), per step, within the same tension range and rate limit,
    so the tip follows the path at speed rather than only in the quasi-static limit."""
    if model.name != "cosserat" or model.actuation != "tension":
        raise RequestError("options.refine: 'dynamics' needs the cosserat model in tension actuation")
    from planner.inverse_dynamics import TensionLimits, inverse_dynamics

    rate = None if not np.all(np.isfinite(limits.rate)) else limits.rate
    result = inverse_dynamics(model, law.t, path.at(law.s), TensionLimits(limits.lower, limits.upper, rate),
                              mode="per-step")
    if result.status == "failed":
        raise PlanningError(f"inverse-dynamics refinement failed: {result.message}",
                            details={"constraint": "dynamics", "where": {}})
    tensions = np.asarray(result.tensions)
    if tensions.shape != tq.shape:
        raise PlanningError("inverse-dynamics refinement returned a different time grid",
                            details={"constraint": "internal"})
    rates = np.gradient(tensions, law.t, axis=0)
    return tensions, rates, np.asarray(result.tips)
