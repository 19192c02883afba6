"""``crp bench plan``: wall time to plan the 20 s seed-001 circle at 100 Hz with the Cosserat
model, broken into inverse statics, time law (TOPPRA) and prediction, beside a baseline in the same
run: the same inverse statics done by scipy single shooting (least squares over base wrench and
tensions), timed on a few path points and projected to the whole path, and by CasADi + IPOPT (one
NLP per point). The same plan with the compiled solvers (``model_options.compiled = "auto"``,
compiling the libraries first when absent: minutes, once per robot) is timed beside it, alternating;
``path`` says which path its inverse statics ran. Also the QP fast path: re-targeting 1, 5 and
10 mm away with one OSQP correction vs the full nonlinear inverse."""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.optimize import least_squares

from planner.bench import bench_result, figure, ratio
from planner.paths import preset
from planner.pipeline import load_for_request, plan
from planner.request import PlanRequest
from robots.models.base import TipTarget
from solvers.qp import QPBounds, correct
from solvers.shooting import integrate

BENCH = "plan"
SUMMARY = "Plan the 20 s seed-001 circle at 100 Hz (target <= 1 s) vs a scipy-shooting inverse; QP re-targeting"

REQUEST = {"robot": "seed001-tdcr", "path": "circle", "duration": 20.0, "rate": 100.0}


def shooting_inverse(model, target: TipTarget, guess: np.ndarray, rtol: float = 1e-9) -> tuple[np.ndarray, float]:
    """Inverse statics by scipy shooting: least squares over [base force, base moment, tensions]
    with the tip boundary conditions, the tip target and a small effort term as residuals."""
    robot = model.robot
    lo, hi = model.actuator_bounds()
    prob, p = model.pack(guess)
    sp = prob.shooting_problem(p, guess)
    L = robot.length
    axes = target.constrained_axes
    w0 = prob.guess(p, guess)
    x_base = w0[prob.tr.y_index[0, 0]][sp.free]
    act = prob.P["act"]

    def residual(x):
        q = p.copy()
        q[act] = x[6:]
        sp_q = prob.shooting_problem(q, x[6:]) if False else sp
        y0 = sp_q.y0.copy()
        y0[sp_q.free] = x[:6]
        yK, _ = integrate(_with_params(prob, q, x[6:]), y0, rtol, rtol * 1e-2)
        bc = sp_q.bc(y0, yK)[sp_q.rows]
        tip = yK[:3] * L
        return np.concatenate([bc, (tip - target.position)[axes] / L * 1e3, 1e-4 * (x[6:] - lo) / (hi - lo)])

    cache = {}

    def _with_params(prob, q, tensions):
        key = tuple(np.round(tensions, 15))
        if key not in cache:
            cache.clear()
            cache[key] = prob.shooting_problem(q, tensions)
        return cache[key]

    sol = least_squares(residual, np.concatenate([x_base, guess]),
                        bounds=(np.r_[np.full(6, -np.inf), lo], np.r_[np.full(6, np.inf), hi]), xtol=1e-12, ftol=1e-12)
    return sol.x[6:], float(np.linalg.norm(residual(sol.x)[6:6 + len(axes)]) * L / 1e3)


def _timed_plans(requests: list[PlanRequest], n: int) -> list[dict]:
    """``n`` plans of each request, alternating (the same load for all): totals, the pipeline's
    timings, the last trajectory."""
    out = [{"totals": [], "inverse_statics_s": [], "time_law_s": [], "prediction_s": [], "traj": plan(r)}
           for r in requests]  # the first plan builds and caches the model (reported separately below)
    for _ in range(n):
        for request, entry in zip(requests, out):
            t0 = time.perf_counter()
            entry["traj"] = plan(request)
            entry["totals"].append(time.perf_counter() - t0)
            for key in ("inverse_statics_s", "time_law_s", "prediction_s"):
                entry[key].append(entry["traj"].meta["timings"][key])
    return out


def run(repeats: int | None = None, progress_factory=None) -> dict:
    n = repeats or 3
    request = PlanRequest.from_dict(REQUEST)
    # the same plan with the compiled solvers (cached libraries, else compiled now: minutes, once)
    compiled_request = PlanRequest.from_dict({**REQUEST, "model_options": {"compiled": "auto"}})
    fallback, compiled = _timed_plans([request, compiled_request], n)
    totals, parts, traj = fallback["totals"], fallback, fallback["traj"]
    path = compiled["traj"].meta["inverse_statics_path"]
    agreement = float(np.max(np.abs(compiled["traj"].efforts - traj.efforts))) \
        if compiled["traj"].efforts.shape == traj.efforts.shape else float("inf")
    _, model = load_for_request(request)
    t0 = time.perf_counter()
    load_for_request(PlanRequest.from_dict({**REQUEST, "robot": "seed001-tdcr", "model_options": {"degree": 3}}))
    build = time.perf_counter() - t0

    # baseline: scipy-shooting inverse on a few points of the same path, projected to all 101
    _, pts = preset("circle").sample(request.waypoints)
    guess = traj.efforts[0].copy()
    base_times, base_err = [], []
    for point in pts[:: max(1, len(pts) // 3)][:3]:
        target = TipTarget(np.nan_to_num(point), free_axes=(2,))
        t0 = time.perf_counter()
        tau, err = shooting_inverse(model, target, guess)
        base_times.append(time.perf_counter() - t0)
        base_err.append(err)
    ours_inv = np.median(parts["inverse_statics_s"]) / request.waypoints
    fast_inv = np.median(compiled["inverse_statics_s"]) / request.waypoints
    base_inv = float(np.median(base_times))
    # the CasADi + IPOPT baseline: the same inverse as one NLP over the collocation unknowns and
    # the tensions (what a user of CasADi writes first), warm-started point to point
    ipopt_times = []
    guess = traj.efforts[0].copy()
    for point in pts[:5]:
        t0 = time.perf_counter()
        guess = model.inverse(TipTarget(np.nan_to_num(point), free_axes=(2,)), guess=guess, method="ipopt").actuation
        ipopt_times.append(time.perf_counter() - t0)
    ipopt_inv = float(np.median(ipopt_times[1:]))

    # QP fast path: re-target the mid-path point by 1, 5, 10 mm
    k = len(traj.time) // 2
    u0 = traj.efforts[k].copy()
    tip0 = model.tip(u0)
    lo, hi = model.actuator_bounds()
    qp_rows, qp_times = [], []
    for dist in (1e-3, 5e-3, 10e-3):
        direction = np.array([math.cos(0.7), math.sin(0.7), 0.0])
        target = tip0 + dist * direction
        target_nan = target.copy()
        target_nan[2] = np.nan
        J = model.tip_jacobian(u0)
        c = correct(model, u0, target_nan, QPBounds(lo, hi), jacobian=J, tip=tip0)
        qp_times.append(c.solve_time_s)
        full = model.inverse(TipTarget(target, free_axes=(2,)), guess=u0)
        tip_qp = model.tip(c.u)
        qp_rows.append({"target_mm": dist * 1e3, "qp_tip_error_mm": float(np.linalg.norm((tip_qp - target)[:2]) * 1e3),
                        "nlp_tip_error_mm": float(full.tip_error * 1e3),
                        "qp_vs_nlp_tension_diff_N": float(np.max(np.abs(c.u - full.actuation))),
                        "qp_solve_ms": c.solve_time_s * 1e3})
    figures = [figure("whole plan, 20 s circle at 100 Hz (model cached)", totals, "s"),
               figure("  inverse statics along the path (101 points)", parts["inverse_statics_s"], "s"),
               figure("  TOPPRA time law + limit checks", parts["time_law_s"], "s"),
               figure("  model prediction of the tip", parts["prediction_s"], "s"),
               figure(f"whole plan, {path}", compiled["totals"], "s"),
               figure(f"  inverse statics along the path, {path}", compiled["inverse_statics_s"], "s"),
               figure(f"  TOPPRA time law + limit checks, {path}", compiled["time_law_s"], "s"),
               figure(f"  model prediction of the tip, {path}", compiled["prediction_s"], "s"),
               figure("model build (first plan of a robot in a process)", [build], "s"),
               figure("inverse statics per point", [ours_inv], "ms"),
               figure(f"inverse statics per point, {path}", [fast_inv], "ms"),
               figure("baseline: scipy-shooting inverse statics per point", base_times, "ms"),
               figure("baseline: CasADi + IPOPT inverse statics per point (warm)", ipopt_times[1:], "ms"),
               figure("QP correction solve (OSQP, warm object)", qp_times, "ms")]
    projected = base_inv * request.waypoints + np.median(totals) - np.median(parts["inverse_statics_s"])
    whole, whole_fast = float(np.median(totals)), float(np.median(compiled["totals"]))
    return bench_result(
        BENCH, figures,
        [ratio("1 s target / whole plan median", 1.0 / whole, 1.0),
         ratio(f"0.5 s target / whole plan median, {path}", 0.5 / whole_fast, 1.0),
         ratio(f"fallback / {path} whole plan", whole / whole_fast),
         ratio(f"2 ms target / inverse per point, {path}", 2e-3 / fast_inv, 1.0),
         ratio("baseline inverse / ours, per point", base_inv / ours_inv),
         ratio(f"IPOPT baseline / {path} inverse, per point", ipopt_inv / fast_inv, 20.0),
         ratio("projected baseline plan / ours", projected / whole),
         ratio("0.5 ms target / QP correction median", 0.5 / (1e3 * float(np.median(qp_times))), 1.0)],
        qp_vs_nlp=qp_rows, baseline_tip_error_m=base_err, path=path,
        checks={"compiled_vs_fallback_max_tension_diff_N": agreement},
        samples=len(traj.time), duration_s=traj.duration)
