"""``crp bench statics``: Cosserat forward and inverse statics on seed001-tdcr (4 tendons), beside
a baseline measured in the same run: scipy ``solve_ivp`` + ``root`` single shooting of the same
equations to the same accuracy (tip agreement checked).

The warm forward solve is measured on both paths where the compiled one is available
(``compiled="auto"``: cached library or a C compiler; the first run compiles, about a minute per
robot, announced on stderr): ``path`` says which ran for the compiled figures, ``compiled`` or
``fallback`` (the Python Newton, also measured). The two-section, six-tendon rao2021-tdcr robot
is measured the same way, and the warm inverse statics along a circle on both paths
(``inverse_path``: which ran for the compiled figure)."""

from __future__ import annotations

import math
import time

import numpy as np

from planner.bench import bench_result, figure, ratio, time_calls
from robots.description import load_robot
from robots.models import get_model
from robots.models.base import TipTarget

BENCH = "statics"
SUMMARY = "Cosserat forward (cold, warm) and inverse statics vs scipy shooting, seed001-tdcr"

# tendon 1 (+x) bends the rod in x while gravity (-y) sags it out of that plane
COLD_TENSIONS = np.array([3.0, 0.2, 0.2, 0.2])


def run(repeats: int | None = None, progress_factory=None) -> dict:
    n = repeats or 30
    robot = load_robot("seed001-tdcr")
    model = get_model("cosserat", robot)
    cold = time_calls(lambda: model.solve(COLD_TENSIONS, warm=False), max(5, n // 3))
    tip_cold = model.tip(COLD_TENSIONS)
    rng = np.random.default_rng(0)
    model.solve(COLD_TENSIONS)
    perturbed = [np.maximum(COLD_TENSIONS + rng.normal(0, 0.02, 4), 0.2) for _ in range(n + 1)]
    it = iter(perturbed)
    warm = time_calls(lambda: model.solve(next(it)), n)
    fast = get_model("cosserat", robot, compiled="auto")
    path = "compiled" if fast.problem().compiled is not None else "fallback"
    warm_fast, fast_diff = _warm(fast, model, perturbed, n)
    rao = load_robot("rao2021-tdcr")
    rao_models = [get_model("cosserat", rao), get_model("cosserat", rao, compiled="auto")]
    rao_u = np.clip(np.array([2.0, 0.2, 0.2, 0.2, 1.5, 0.2]), *rao_models[0].actuator_bounds())
    rao_perturbed = [np.clip(rao_u + rng.normal(0, 0.02, 6), *rao_models[0].actuator_bounds()) for _ in range(n + 1)]
    rao_warm, _ = _warm(rao_models[0], None, rao_perturbed, n)
    rao_fast, rao_diff = _warm(rao_models[1], rao_models[0], rao_perturbed, n)

    # baseline: scipy shooting, cold from the same constant-curvature guess
    base_times = []
    base_tip = None
    for _ in range(3):
        t0 = time.perf_counter()
        prob, res = model.shooting_solve(COLD_TENSIONS, dense=np.array([robot.length]))
        base_times.append(time.perf_counter() - t0)
        base_tip = res.y[-1, :3] * robot.length
    agreement = float(np.linalg.norm(base_tip - tip_cold)) / robot.length

    # inverse statics warm-started along a 50-point circle of tip targets
    points = 50
    targets = [TipTarget([-0.04 + 0.03 * math.cos(a), 0.04 + 0.03 * math.sin(a), 0.0], free_axes=(2,))
               for a in np.linspace(0, 2 * math.pi, points, endpoint=False)]
    inv_times, statuses, inv_fast, _ = _inverse_circle(model, fast, targets)
    inverse_path = fast.inverse(targets[0]).stats["path"]
    inv_diff = float(np.max(np.abs(model.inverse(targets[-1]).actuation - fast.inverse(targets[-1]).actuation)))
    f_cold, f_warm = (figure("forward statics, cold (CC guess, gravity sag)", cold),
                      figure("forward statics, warm", warm))
    f_base = figure("baseline: scipy solve_ivp + root shooting, cold", base_times)
    f_inv = figure("inverse statics, warm, per point of a 50-point circle", inv_times)
    f_fast = figure(f"forward statics, warm, {path}", warm_fast)
    f_rao = figure("forward statics, warm, rao2021-tdcr, fallback", rao_warm)
    f_rao_fast = figure(f"forward statics, warm, rao2021-tdcr, {path}", rao_fast)
    f_inv_fast = figure(f"inverse statics, warm, per point of a 50-point circle, {inverse_path}", inv_fast)
    return bench_result(
        BENCH, [f_cold, f_warm, f_base, f_inv, f_inv_fast, f_fast, f_rao, f_rao_fast],
        [ratio("scipy shooting baseline / forward warm", f_base["median"] / f_warm["median"], 100.0),
         ratio("scipy shooting baseline / forward cold", f_base["median"] / f_cold["median"]),
         ratio("2 ms target / forward warm median", 2.0 / f_warm["median"], 1.0),
         ratio("5 ms target / inverse per point median", 5.0 / f_inv["median"], 1.0),
         ratio(f"fallback / {path} forward warm", f_warm["median"] / f_fast["median"]),
         ratio(f"0.3 ms target / {path} forward warm", 0.3 / f_fast["median"], 1.0),
         ratio(f"1 ms target / rao2021-tdcr {path} forward warm", 1.0 / f_rao_fast["median"], 1.0),
         ratio(f"fallback / {inverse_path} inverse per point", f_inv["median"] / f_inv_fast["median"]),
         ratio(f"2 ms target / {inverse_path} inverse per point", 2.0 / f_inv_fast["median"], 1.0)],
        path=path, inverse_path=inverse_path,
        checks={"baseline_tip_agreement_of_length": agreement, "inverse_ok": statuses.count("ok"),
                "inverse_points": points, "compiled_vs_fallback_tip_of_length": max(fast_diff, rao_diff),
                "compiled_vs_fallback_inverse_tension_N": inv_diff})


def _inverse_circle(model, fast, targets: list) -> tuple[list, list, list, list]:
    """Warm inverse solves along ``targets`` on both models, alternating point by point (the same
    load for both): times and statuses of ``model``, then of ``fast``."""
    out = ([], [], [], [])
    guesses = [m.inverse(targets[0]).actuation for m in (model, fast)]
    for target in targets:
        for k, m in enumerate((model, fast)):
            t0 = time.perf_counter()
            res = m.inverse(target, guess=guesses[k])
            out[2 * k].append(time.perf_counter() - t0)
            out[2 * k + 1].append(res.status)
            guesses[k] = res.actuation
    return out


def _warm(model, reference, tensions: list, n: int) -> tuple[np.ndarray, float]:
    """Warm forward solve times along ``tensions`` (the first one solved untimed), and the largest
    tip distance from ``reference`` at the same tensions, as a fraction of the length (0 without)."""
    model.forget_warm_start()
    model.solve(tensions[0])
    it = iter(tensions[1:])
    times = time_calls(lambda: model.solve(next(it)), n - 1)
    if reference is None:
        return times, 0.0
    L = model.robot.length
    diff = max(float(np.linalg.norm(model.tip(u) - reference.tip(u))) / L for u in tensions[-3:])
    return times, diff
