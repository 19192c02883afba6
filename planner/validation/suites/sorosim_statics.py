"""``crp validate sorosim-statics``: the Cosserat statics against SoRoSim's 500 reference shapes per
rod (spring steel 0.6 m, TPU 0.4 m) under gravity in random directions and mid/tip wrenches.

Error per shape: the largest distance over the 14 stations between the product's solution
(evaluated on its collocation polynomials at the stations' arc lengths) and the reference; the
table reports its max and mean over the shapes as % of the rod length. The reference stores
positions to 0.1 mm, which alone accounts for up to ~0.015 % of the length.

Independent reference: SoRoSim (a different Cosserat code, geometric variable strain) solutions
published with opencr-mujoco, not made by this product.

Known miss (steel, full set): one shape of 500 (index 199) sits at 0.1005 %. The product's
solution there is converged in its discretisation (the same to 1e-9 % from 8 to 64 collocation
intervals, degree 3 and 4). The reference prints its loads to 4 decimals (N, N m, m/s^2); moving
the 15 load components of that shape by at most half a unit of the last printed digit (5e-5)
brings it to ~0.04 %: the shape is sensitive enough that the reference's rounding of its own
inputs explains the miss. The full run reports that check (``details.steel.worst_shape_*``); the
target is not moved. ``--quick``: 50 shapes per rod drawn evenly across all 500.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import lsq_linear

from planner.progress import null_progress
from planner.validation import case, shared_path, skipped, spread, suite_result
from planner.validation.sorosim import ROD_FILES, read_statics, station_arc_lengths
from robots.description import load_robot
from robots.models import get_model
from robots.models.loads import Loads, PointLoad

SUITE = "sorosim-statics"
SUMMARY = "Cosserat statics vs SoRoSim: 500 shapes per rod under gravity and mid/tip wrenches (target max <= 0.1 % L)"
TARGET_MAX = 0.1


LOAD_ROUNDING = 5e-5   # half a unit of the 4th decimal the reference prints its loads with


def _reference(rod: str):
    stem, robot_name = ROD_FILES[rod]
    arcl, cases = read_statics(shared_path("data", "sorosim-reference", "sorosim_statics", f"{stem}_dataStatics.csv"))
    return arcl, cases, load_robot(robot_name)


def shape_indices(rod: str, limit: int | None = None) -> list[int]:
    """The shapes a run uses: all, or ``limit`` drawn evenly across the whole set."""
    _, cases, _ = _reference(rod)
    return spread(range(len(cases)), limit) if limit else list(range(len(cases)))


def rod_errors(rod: str, limit: int | None = None, progress=None, indices=None) -> tuple[np.ndarray, float]:
    """Max station error (m) of each reference shape used (``indices``, or ``limit`` spread across
    the set, or all), and the rod length."""
    arcl, cases, robot = _reference(rod)
    indices = list(indices) if indices is not None else shape_indices(rod, limit)
    cases = [cases[i] for i in indices]
    L = robot.length
    s = station_arc_lengths(arcl, L)
    model = get_model("cosserat", robot, load_stations=(L / 2, L))
    prob = model.problem((L / 2, L))
    errors = np.zeros(len(cases))
    progress = progress or null_progress(len(cases))
    for i, c in enumerate(cases):
        loads = Loads(points=(PointLoad(L / 2, tuple(c.mid_force), tuple(c.mid_moment)),
                              PointLoad(L, tuple(c.tip_force), tuple(c.tip_moment))))
        _, sol = model.solve([], loads=loads, gravity=c.gravity)
        pos = prob.tr.interpolate(sol.w, s / L)[:, :3] * L
        errors[i] = float(np.max(np.linalg.norm(pos - c.positions, axis=1)))
        progress.update(1)
    return errors, L


def rounding_check(rod: str, index: int) -> float:
    """Smallest max station error (% of length) of one shape when its 15 load components move by at
    most :data:`LOAD_ROUNDING` (linearised, bounded least squares, then re-solved)."""
    arcl, cases, robot = _reference(rod)
    c = cases[index]
    L = robot.length
    s = station_arc_lengths(arcl, L)
    model = get_model("cosserat", robot, load_stations=(L / 2, L))
    prob = model.problem((L / 2, L))

    def positions(x):
        loads = Loads(points=(PointLoad(L / 2, tuple(x[3:6]), tuple(x[6:9])),
                              PointLoad(L, tuple(x[9:12]), tuple(x[12:15]))))
        _, sol = model.solve([], loads=loads, gravity=x[:3])
        return prob.tr.interpolate(sol.w, s / L)[:, :3] * L

    x0 = np.concatenate([c.gravity, c.mid_force, c.mid_moment, c.tip_force, c.tip_moment])
    p0 = positions(x0)
    h = 1e-5
    J = np.array([((positions(x0 + h * e) - p0) / h).ravel() for e in np.eye(15)]).T
    dx = lsq_linear(J, (c.positions - p0).ravel(), bounds=(-LOAD_ROUNDING, LOAD_ROUNDING)).x
    return 100 * float(np.max(np.linalg.norm(positions(x0 + dx) - c.positions, axis=1))) / L


def run(progress_factory=None, quick: bool = False) -> dict:
    if not shared_path("data", "sorosim-reference").is_dir():
        return skipped(SUITE, f"reference data not found at {shared_path('data', 'sorosim-reference')}")
    cases = []
    extra = {}
    for rod in ("steel", "tpu"):
        limit = 50 if quick else None
        factory = progress_factory or (lambda total, label: null_progress(total, label))
        with factory(limit or 500, f"sorosim {rod}") as progress:
            errors, L = rod_errors(rod, limit, progress)
        pct = 100 * errors / L
        cases.append(case(f"{rod} rod: max position error", pct.max(), "% of length", TARGET_MAX, "lower",
                          shapes=int(errors.size)))
        cases.append(case(f"{rod} rod: mean position error", pct.mean(), "% of length", TARGET_MAX, "lower"))
        idx = shape_indices(rod, limit)
        worst = idx[int(np.argmax(pct))]
        extra[rod] = {"p99_pct": float(np.quantile(pct, 0.99)), "worst_shape": worst,
                      "shapes_over_target": int(np.sum(pct > TARGET_MAX)),
                      "shapes_used": "all" if limit is None else idx}
        if pct.max() > TARGET_MAX:
            extra[rod]["worst_shape_pct_with_loads_within_their_rounding"] = rounding_check(rod, worst)
            extra[rod]["known_miss"] = ("the reference prints its loads to 4 decimals; within that rounding the worst "
                                        "shape comes within target (see the suite's docstring)")
    return suite_result(SUITE, cases, details=extra)
