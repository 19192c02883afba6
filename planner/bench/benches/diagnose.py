"""``crp bench diagnose``: wall time of a full sim-to-real diagnosis of a 1000-sample recording
(target <= 2 min), with a progress bar, beside a baseline measured in the same run: the nominal
calibration fit with scipy's finite-difference Jacobian instead of the kernel's exact
implicit-function sensitivities (same model, data, start and tolerances)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from planner.bench import bench_result, figure, ratio
from planner.validation import diagnosis_generator as gen

BENCH = "diagnose"
SUMMARY = "full diagnosis of a 1000-sample recording (target <= 120 s) vs a finite-difference-Jacobian fit"
TARGET_S = 120.0


def recording(root: Path, samples: int = 1000):
    """A generated recording of about ``samples`` samples (rich protocol, two hidden effects)."""
    steps = 6
    while True:
        case = gen.Case("bench", ("backlash", "gravity"), seed=4242, steps=steps)
        plans = gen.protocol(case.protocol, steps)
        if sum(len(p.q) for p in plans) >= samples or steps > 30:
            break
        steps += 1
    path = gen.simulate(case, root / "bench")
    from planner.datasets import read_dataset

    return path, read_dataset(path)


def run(repeats: int | None = None, progress_factory=None) -> dict:
    from planner.diagnosis import diagnose
    from planner.diagnosis.context import prepare
    from planner.diagnosis.fit import Fitter
    from planner.diagnosis.split import split_rows, split_trials
    from planner.fitting.kernels import make_kernel
    from robots.description import load_robot
    from solvers.identification import fit

    n = repeats or 1
    with tempfile.TemporaryDirectory(prefix="crp-bench-diagnose-") as tmp:
        path, ds = recording(Path(tmp))
        times, verdicts = [], []
        for _ in range(n):
            t0 = time.perf_counter()
            d = diagnose(path, progress_factory=progress_factory)
            times.append(time.perf_counter() - t0)
            verdicts.append(d.data["verdict"])
        # the nominal fit alone: exact sensitivities vs finite differences
        robot = load_robot(ds.resolve_robot())
        prep = prepare(ds, robot, ds.meta.actuation)
        rows = split_rows(prep, split_trials(prep)[0])
        stations = sorted({m.s for m in ds.meta.markers} | {t.end for t in robot.tendons})
        fitter = Fitter(prep, make_kernel(robot, ds.meta.actuation, stations), rows)
        t0 = time.perf_counter()
        exact = fitter.fit([], fitter.start([]), max_nfev=60)
        t_exact = time.perf_counter() - t0
        em = fitter.model([], "train")
        params = em.parameters(fitter.t0, fitter.length)
        meas, seen = fitter.meas[rows["train"]], fitter.seen[rows["train"]]
        import numpy as np

        def residual(p):
            r = (em.predict(p).Y - meas)[seen].reshape(-1)
            return np.concatenate([r, 1e-4 * (np.atleast_1d(np.asarray(p["stiffness"], float)) - 1.0)])

        t0 = time.perf_counter()
        fd = fit(residual, params, jacobian=None, initial=fitter.start([]), max_nfev=60 * 20, xtol=1e-8, ftol=1e-9)
        t_fd = time.perf_counter() - t0
    f_full = figure(f"full diagnosis, {len(ds)} samples ({d.data['split']['samples']['train']} train)", times, "s")
    f_exact = figure("nominal fit, exact implicit-function Jacobian", [t_exact], "s")
    f_fd = figure("baseline: nominal fit, finite-difference Jacobian (scipy 2-point)", [t_fd], "s")
    return bench_result(
        BENCH, [f_full, f_exact, f_fd],
        [ratio("120 s target / full diagnosis", TARGET_S / f_full["median"], 1.0),
         ratio("finite-difference baseline / exact-Jacobian nominal fit", t_fd / t_exact, 1.0)],
        checks={"samples": len(ds), "verdict": verdicts[-1], "effects": [e["name"] for e in d.data["effects"]],
                "exact_fit_rmse_m": exact.result.rmse, "fd_fit_rmse_m": fd.rmse,
                "exact_fit_nfev": exact.result.nfev, "fd_fit_nfev": fd.nfev})
