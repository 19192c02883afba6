"""``crp validate sorosim-dynamics``: the Cosserat dynamics against SoRoSim's tip-release tests
(10 per rod: spring steel 0.6 m, TPU 0.4 m). Each rod starts in static equilibrium under gravity
and mid/tip holding wrenches, which vanish at t = 0; it then swings under gravity with
Kelvin-Voigt damping for 10 s. The product's motion (BDF-alpha, started from the accelerations of
the released rod) is compared with the reference's mid-point and tip at every 5 ms sample.

Independent reference: SoRoSim's tip-release solutions (another Cosserat code).

Per test: RMS and max over time of the position error, as % of the rod length; the table reports
the worst test of each rod. The reference stores positions to 0.1 mm (~0.02 % of L).
"""

from __future__ import annotations

import numpy as np

from planner.progress import null_progress
from planner.validation import case, shared_path, skipped, suite_result
from planner.validation.sorosim import ROD_FILES, read_release
from robots.description import load_robot
from robots.models.cosserat_dynamics import CosseratDynamics
from robots.models.loads import Loads, PointLoad

SUITE = "sorosim-dynamics"
SUMMARY = "Cosserat dynamics vs SoRoSim tip release: mid and tip RMS/max error, 10 tests per rod (target <= 1 % L)"
TARGET = 1.0
DT = 0.00125         # s: a quarter of the reference's sampling (0.0025 s leaves the worst steel test at 0.97 % L)


def release_errors(rod: str, test: int, duration: float | None = None, dt: float = DT,
                   model: CosseratDynamics | None = None) -> dict:
    """Errors (% of length) of one release test over ``duration`` s (default: all 10 s)."""
    stem, robot_name = ROD_FILES[rod]
    ref = read_release(shared_path("data", "sorosim-reference", "sorosim_dynamics", f"{stem}_{test}.txt"))
    robot = load_robot(robot_name)
    L = robot.length
    if model is None:
        model = CosseratDynamics(robot, dt=dt, load_stations=(L / 2, L))
    model.damping = ref.damping
    model.set_dt(dt)
    holding = Loads(points=(PointLoad(L / 2, tuple(ref.mid_force), tuple(ref.mid_moment)),
                            PointLoad(L, tuple(ref.tip_force), tuple(ref.tip_moment))))
    t_end = ref.times[-1] if duration is None else min(duration, ref.times[-1])
    keep = ref.times <= t_end + 1e-9
    rest = model.rest_state([], loads=holding, gravity=ref.gravity)
    sim = model.simulate(np.array([0.0, t_end]), np.zeros((2, 0)), dt=dt, initial=rest, loads=Loads(),
                         gravity=ref.gravity, stations=np.array([L / 2, L]))
    idx = np.rint(ref.times[keep] / dt).astype(int)
    mid = sim.station_positions[idx, 0]
    tip = sim.station_positions[idx, 1]
    e_mid = 100 * np.linalg.norm(mid - ref.mid[keep], axis=1) / L
    e_tip = 100 * np.linalg.norm(tip - ref.tip[keep], axis=1) / L
    return {"rod": rod, "test": test, "damping_s": ref.damping, "samples": int(keep.sum()),
            "tip_rms": float(np.sqrt(np.mean(e_tip**2))), "tip_max": float(e_tip.max()),
            "mid_rms": float(np.sqrt(np.mean(e_mid**2))), "mid_max": float(e_mid.max()),
            "ms_per_step": sim.stats["ms_per_step"], "steps": sim.stats["steps"]}


def run(progress_factory=None, quick: bool = False) -> dict:
    if not shared_path("data", "sorosim-reference", "sorosim_dynamics").is_dir():
        return skipped(SUITE, f"reference data not found at {shared_path('data', 'sorosim-reference')}")
    tests = (1, 5, 9) if quick else tuple(range(1, 11))
    duration = 2.0 if quick else None
    cases, rows = [], []
    for rod in ("steel", "tpu"):
        robot = load_robot(ROD_FILES[rod][1])
        L = robot.length
        model = CosseratDynamics(robot, dt=DT, load_stations=(L / 2, L))
        factory = progress_factory or (lambda total, label: null_progress(total, label))
        with factory(len(tests), f"sorosim dynamics {rod}") as progress:
            for test in tests:
                rows.append(release_errors(rod, test, duration, DT, model))
                progress.update(1)
        mine = [r for r in rows if r["rod"] == rod]
        for key, label in (("tip_rms", "tip RMS"), ("tip_max", "tip max"), ("mid_rms", "mid-point RMS"),
                           ("mid_max", "mid-point max")):
            worst = max(mine, key=lambda r: r[key])
            cases.append(case(f"{rod} rod: {label} position error, worst of {len(mine)} tests", worst[key],
                              "% of length", TARGET, "lower", test=worst["test"]))
    return suite_result(SUITE, cases, tests=rows, dt_s=DT, duration_s=duration or 10.0,
                        scheme="bdf-alpha (alpha -0.2), trapezoidal first step from the released accelerations")
