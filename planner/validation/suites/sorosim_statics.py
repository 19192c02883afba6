"""``crp validate sorosim-statics``: the Cosserat statics against SoRoSim's 500 reference shapes per
rod (spring steel 0.6 m, TPU 0.4 m) under gravity in random directions and mid/tip wrenches.

Error per shape: the largest distance over the 14 stations between the product's solution
(evaluated on its collocation polynomials at the stations' arc lengths) and the reference; the
table reports its max and mean over the shapes as % of the rod length. The reference stores
positions to 0.1 mm, which alone accounts for up to ~0.015 % of the length.
"""

from __future__ import annotations

import numpy as np

from planner.progress import null_progress
from planner.validation import case, shared_path, skipped, suite_result
from planner.validation.sorosim import ROD_FILES, read_statics, station_arc_lengths
from robots.description import load_robot
from robots.models import get_model
from robots.models.loads import Loads, PointLoad

SUITE = "sorosim-statics"
SUMMARY = "Cosserat statics vs SoRoSim: 500 shapes per rod under gravity and mid/tip wrenches (target max <= 0.1 % L)"
TARGET_MAX = 0.1


def rod_errors(rod: str, limit: int | None = None, progress=None) -> tuple[np.ndarray, float]:
    """Max station error (m) of each reference shape, and the rod length."""
    stem, robot_name = ROD_FILES[rod]
    arcl, cases = read_statics(shared_path("data", "sorosim-reference", "sorosim_statics", f"{stem}_dataStatics.csv"))
    cases = cases[:limit] if limit else cases
    robot = load_robot(robot_name)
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
        extra[rod] = {"p99_pct": float(np.quantile(pct, 0.99)), "worst_shape": int(np.argmax(pct)),
                      "shapes_over_target": int(np.sum(pct > TARGET_MAX))}
    return suite_result(SUITE, cases, details=extra)
