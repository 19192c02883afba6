"""``crp bench soft``: forward evaluation rate of the seed 003 pneumatic model with 100 sections
(the paper: 170 Hz in MATLAB), beside a straightforward numpy loop implementation of the same
equations measured in the same run.

Every call goes through the public ``PneumaticModel.forward`` (input checks, chamber law,
kernel, Shape) with pressures and loads that change from call to call. Two cases: pressures only,
and pressures plus a base-frame tip force (which needs the tip-orientation Newton iteration, cold
started each call).
"""

from __future__ import annotations

import time

import numpy as np

from planner.bench import bench_result, figure, ratio
from robots.description import load_robot
from robots.models.loads import Loads, PointLoad
from robots.models.pneumatic.loop import LoopModel
from robots.models.pneumatic.model import PneumaticModel

BENCH = "soft"
SUMMARY = "pneumatic segment (seed 003): forward rate at 100 sections vs a plain numpy loop"
PAPER_RATE_HZ = 170.0
TARGET_RATE_HZ = 1000.0


def _inputs(model: PneumaticModel, count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    lo, hi = model.actuator_bounds()
    pressures = rng.uniform(lo, hi, size=(count, lo.size)) * (rng.uniform(size=(count, lo.size)) < 0.7)
    forces = rng.uniform(-1.0, 1.0, size=(count, 3))
    return pressures, forces


def _time_each(fn, args, warmup: int = 2) -> np.ndarray:
    for a in args[:warmup]:
        fn(*a)
    out = np.empty(len(args))
    for k, a in enumerate(args):
        t0 = time.perf_counter()
        fn(*a)
        out[k] = time.perf_counter() - t0
    return out


def run(repeats: int | None = None, progress_factory=None) -> dict:
    robot = load_robot("seed003-stiff-flop")
    model = PneumaticModel(robot, sections=100)
    model.forward(model.rest_actuation())              # build (and compile) outside the timing
    n_fast = repeats or 400
    n_loop = max(5, (repeats or 400) // 40)
    L = robot.length
    pressures, forces = _inputs(model, n_fast)
    free = [(p, None) for p in pressures]
    loaded = [(p, Loads(points=(PointLoad(L, tuple(f)),))) for p, f in zip(pressures, forces)]

    def fwd(p, loads):
        return model.forward(p, loads=loads, warm=False)

    sc, E, nu = model.sc, model.sc.youngs_modulus, model.sc.poisson_ratio
    loop = LoopModel(sc, model.law, 100)

    def loop_fwd(p, loads):
        PB = [[q.s, *q.force, *q.moment] for q in loads.points] if loads else ()
        return loop.forward(p, E, nu, PB=PB)

    progress = progress_factory(4, "soft bench") if progress_factory else None
    t_free = _time_each(fwd, free)
    progress and progress.update(1)
    t_loaded = _time_each(fwd, loaded)
    progress and progress.update(1)
    t_loop_free = _time_each(loop_fwd, free[:n_loop], warmup=1)
    progress and progress.update(1)
    t_loop_loaded = _time_each(loop_fwd, loaded[:n_loop], warmup=1)
    progress and progress.update(1)
    progress and progress.close()
    # the two implementations must agree, or the comparison means nothing
    agree = max(float(np.max(np.abs(model.forward(p, loads=ld).positions - loop_fwd(p, ld)["positions"])))
                for p, ld in (free[0], loaded[0]))
    kernel = model.kernel()
    rate_free = 1.0 / float(np.median(t_free))
    rate_loaded = 1.0 / float(np.median(t_loaded))
    figures = [
        figure("forward, 100 sections, pressures only", t_free, "us"),
        figure("forward, 100 sections, pressures + base-frame tip force (cold Newton)", t_loaded, "us"),
        figure("numpy loop, 100 sections, pressures only", t_loop_free, "ms"),
        figure("numpy loop, 100 sections, pressures + tip force", t_loop_loaded, "ms"),
    ]
    ratios = [
        ratio("forward rate, pressures only (Hz)", rate_free, TARGET_RATE_HZ),
        ratio("forward rate, pressures + tip force (Hz)", rate_loaded, TARGET_RATE_HZ),
        ratio("numpy loop / model, pressures only", float(np.median(t_loop_free) / np.median(t_free))),
        ratio("numpy loop / model, pressures + tip force", float(np.median(t_loop_loaded) / np.median(t_loaded))),
        ratio("model rate with tip force / paper's MATLAB 170 Hz", rate_loaded / PAPER_RATE_HZ),
    ]
    return bench_result(BENCH, figures, ratios, compiled_kernel=kernel.compiled,
                        max_position_difference_model_vs_loop_m=agree, sections=100)
