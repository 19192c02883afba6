"""``crp bench statics``: Cosserat forward and inverse statics on seed001-tdcr (4 tendons), beside
a baseline measured in the same run: scipy ``solve_ivp`` + ``root`` single shooting of the same
equations to the same accuracy (tip agreement checked)."""

from __future__ import annotations

import math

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

    # baseline: scipy shooting, cold from the same constant-curvature guess
    base_times = []
    base_tip = None
    for _ in range(3):
        import time
        t0 = time.perf_counter()
        prob, res = model.shooting_solve(COLD_TENSIONS, dense=np.array([robot.length]))
        base_times.append(time.perf_counter() - t0)
        base_tip = res.y[-1, :3] * robot.length
    agreement = float(np.linalg.norm(base_tip - tip_cold)) / robot.length

    # inverse statics warm-started along a 50-point circle of tip targets
    points = 50
    targets = [TipTarget([-0.04 + 0.03 * math.cos(a), 0.04 + 0.03 * math.sin(a), 0.0], free_axes=(2,))
               for a in np.linspace(0, 2 * math.pi, points, endpoint=False)]
    guess = model.inverse(targets[0]).actuation
    inv_times, statuses = [], []
    for target in targets:
        import time
        t0 = time.perf_counter()
        res = model.inverse(target, guess=guess)
        inv_times.append(time.perf_counter() - t0)
        statuses.append(res.status)
        guess = res.actuation
    f_cold, f_warm = figure("forward statics, cold (CC guess, gravity sag)", cold), figure("forward statics, warm", warm)
    f_base = figure("baseline: scipy solve_ivp + root shooting, cold", base_times)
    f_inv = figure("inverse statics, warm, per point of a 50-point circle", inv_times)
    return bench_result(
        BENCH, [f_cold, f_warm, f_base, f_inv],
        [ratio("scipy shooting baseline / forward warm", f_base["median"] / f_warm["median"], 100.0),
         ratio("scipy shooting baseline / forward cold", f_base["median"] / f_cold["median"]),
         ratio("2 ms target / forward warm median", 2.0 / f_warm["median"], 1.0),
         ratio("5 ms target / inverse per point median", 5.0 / f_inv["median"], 1.0)],
        checks={"baseline_tip_agreement_of_length": agreement, "inverse_ok": statuses.count("ok"),
                "inverse_points": points})
