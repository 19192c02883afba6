"""``crp validate seed001-paths``: the six demand paths of seed 001 on seed001-tdcr, planned by
per-step inverse dynamics at 100 Hz (the paper's control rate) and then replayed by the same
model's forward simulation at a 4x finer time step (tensions interpolated linearly) and in
PyElastica (below). The tracking error is the tip distance in the demand plane (x, y; the
axis along the backbone is free, as in the paper) at every plan sample, in mm and in % of the
0.113 m quadrant diagonal the paper reports against (Table 1: 4.5-9.3 % on hardware; the target
here, 0.1 %, is for the model's own consistency). Every plan keeps every tension within
[preload, max] and under the rate limit of the description.

What this suite is and is not: the forward replay uses the product's own CosseratDynamics (a
finer step, an independent *integration* of the same equations), so its 0.1 % target is the
model's self-consistency, not a fidelity claim. The independent references are (a) the paper's
hardware tracking errors, Table 1, reported beside each path in ``paper_rows`` (not targets: no
data to replay against), and (b) the planned tensions replayed in PyElastica, an explicit discrete
Cosserat rod code the product did not write (:mod:`planner.validation.elastica_replay`: tendons
as distributed forces and couples from straight pieces between 4 routing points per element, 20
elements; axial and shear stiffness softened 30x and rotary inertia scaled 100x so that a 4e-6 s
explicit step is stable; the 20 s paths played 10x faster with the damping coefficient divided
by 10, so that the damping forces along the path are those of real time and only inertia grows,
by 100x, which on these slow paths is small: with an earlier set-up of the replay the horizontal
path gave 0.961 % at 5x and 0.945 % at 10x, so the time scaling is converged to ~0.02 %). Target: max tracking
error <= 1 % of the diagonal on every path (all six in the full run; the first quick path in
``--quick``). Measured on the development machine: horizontal 0.30 %, vertical 0.27 %, diagonal
0.60 % with 16 elements; square 1.03 % with 16, 0.88 % with 20 elements (the default); circle
and s-shape not yet measured one by one (the full run does). The product's forward
dynamics is held to an independent engine by ``sorosim-dynamics`` (SoRoSim tip-release tests).
``--quick``: three paths drawn across the six (horizontal, diagonal, s-shape), at the same 100 Hz
plan and 400 Hz replay as the full run; the horizon and constant-speed rows are full-run only.

Time law: minimum-jerk, rest-to-rest along each straight piece (the robot stops at the square's
and the S-shape's corners; the circle is one piece), over the paper's durations. A last case
shows what the horizon mode is for: the circle under a rate limit it cannot meet step by step.
"""

from __future__ import annotations

import numpy as np

from planner.inverse_dynamics import TensionLimits, inverse_dynamics, timed_targets, tracking_error, verify
from planner.paths import preset, preset_duration
from planner.progress import null_progress
from planner.validation import case, spread, suite_result
from robots.description import load_robot

SUITE = "seed001-paths"
SUMMARY = ("Seed 001's six demand paths: inverse dynamics at 100 Hz, verified by forward replay at 400 Hz "
           "(target <= 0.1 % of 0.113 m)")
DIAGONAL = 0.113
TARGET_PCT = 0.1
PATHS = ("horizontal", "vertical", "diagonal", "circle", "square", "s-shape")
TABLE1_HARDWARE_PCT = {"vertical": 6.61, "horizontal": 4.47, "diagonal": 7.06, "circle": 7.33, "square": 9.27,
                       "s-shape": 7.76}


INDEPENDENT_TARGET_PCT = 1.0
INDEPENDENT_TIME_SCALE = 10.0


def independent_replay(robot, plan, time_scale: float = INDEPENDENT_TIME_SCALE) -> dict:
    """The plan's tensions replayed in PyElastica (:mod:`planner.validation.elastica_replay`),
    time-scaled by ``time_scale`` with the damping matched; tracking error against the targets."""
    from planner.validation.elastica_replay import replay

    out = replay(robot, plan.times, plan.tensions, time_scale=time_scale, settle=0.4)
    err = tracking_error(out["tips"], plan.targets)
    return {"max_error_mm": float(err.max()) * 1e3, "max_error_pct": 100 * float(err.max()) / DIAGONAL,
            "rms_error_mm": float(np.sqrt(np.mean(err**2))) * 1e3,
            "vs_product_model_max_mm": float(np.max(np.linalg.norm(out["tips"] - plan.tips, axis=1))) * 1e3,
            "steps": out["steps"], "seconds": out["seconds"], "settings": out["settings"]}


def elastica_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("elastica") is not None


def path_check(robot, name: str, dt: float = 0.01, refine: int = 4, time_law: str = "min-jerk",
               independent: bool = False) -> dict:
    times, targets = timed_targets(preset(name), preset_duration(name), dt, time_law)
    limits = TensionLimits.of(robot)
    plan = inverse_dynamics(robot, times, targets, limits, mode="per-step")
    check = verify(plan, robot, refine=refine)
    rates = np.abs(np.diff(plan.tensions, axis=0)) / dt
    extra = {"independent": independent_replay(robot, plan)} if independent else {}
    return {**extra,"path": name, "duration_s": float(times[-1]), "dt_s": dt, "replay_dt_s": check["dt"],
            "status": plan.status, "max_error_mm": check["max_error_m"] * 1e3,
            "rms_error_mm": check["rms_error_m"] * 1e3, "max_error_pct": 100 * check["max_error_m"] / DIAGONAL,
            "plan_max_error_mm": plan.max_tracking_error * 1e3, "min_tension_N": float(plan.tensions.min()),
            "preload_N": float(limits.min_tension.min()), "max_tension_N": float(plan.tensions.max()),
            "max_rate_N_per_s": float(rates.max()),
            "rate_limit_N_per_s": None if limits.max_rate is None else float(limits.max_rate.min()),
            "ms_per_step": plan.stats["ms_per_step"], "replay_ms_per_step": check["ms_per_step"]}


def horizon_check(robot, rate: float = 0.8, dt: float = 0.01) -> dict:
    """The circle with a rate limit below what it needs (~1 N/s): per-step (rate limiter on the
    exact plan) vs horizon (anticipates), both verified by forward replay."""
    times, targets = timed_targets(preset("circle"), preset_duration("circle"), dt)
    limits = TensionLimits.of(robot, max_rate=rate)
    out = {"rate_limit_N_per_s": rate}
    for mode in ("per-step", "horizon"):
        plan = inverse_dynamics(robot, times, targets, limits, mode=mode)
        check = verify(plan, robot, refine=2)
        out[mode] = {"max_error_mm": check["max_error_m"] * 1e3, "plan_max_error_mm": plan.max_tracking_error * 1e3,
                     "max_rate_N_per_s": float(np.max(np.abs(np.diff(plan.tensions, axis=0))) / dt),
                     "min_tension_N": float(plan.tensions.min()), "status": plan.status}
    return out


def run(progress_factory=None, quick: bool = False) -> dict:
    robot = load_robot("seed001-tdcr")
    paths = tuple(spread(PATHS, 3)) if quick else PATHS
    dt, refine = 0.01, 4
    factory = progress_factory or (lambda total, label: null_progress(total, label))
    rows, cases = [], []
    with factory(len(paths) + (0 if quick else 1), "seed 001 paths") as progress:
        independent = elastica_available()
        for i, name in enumerate(paths):
            # quick: the independent replay of the first path only (it costs ~1e5 explicit steps a path)
            r = path_check(robot, name, dt, refine, independent=independent and (not quick or i == 0))
            rows.append(r)
            if "independent" in r:
                ind = r["independent"]
                cases.append(case(f"{name}: max tip tracking error, independent replay (PyElastica, explicit discrete "
                                  f"Cosserat, {ind['settings']['time_scale']:g}x time-scaled, damping matched)",
                                  ind["max_error_pct"], "% of 0.113 m", INDEPENDENT_TARGET_PCT, "lower",
                                  mm=ind["max_error_mm"], vs_product_model_max_mm=ind["vs_product_model_max_mm"],
                                  settings=ind["settings"]))
            cases.append(case(f"{name}: max tip tracking error (forward replay at {r['replay_dt_s'] * 1e3:g} ms)",
                              r["max_error_pct"], "% of 0.113 m", TARGET_PCT, "lower", mm=r["max_error_mm"]))
            cases.append(case(f"{name}: smallest tension minus preload", r["min_tension_N"] - r["preload_N"], "N", 0.0,
                              "higher"))
            if r["rate_limit_N_per_s"] is not None:
                cases.append(case(f"{name}: largest tension rate minus the limit",
                                  r["max_rate_N_per_s"] - r["rate_limit_N_per_s"], "N/s", 0.0, "lower"))
            progress.update(1)
        h = None if quick else horizon_check(robot)
        if h:
            progress.update(1)
    # the paper's literal demand (constant speed: velocity jumps at the start and the corners) is
    # reported beside, not checked: the jumps ring the undamped rod at frequencies 100 Hz resolves
    # only roughly (seen: circle 0.095 %, square 0.083 % of the diagonal)
    constant = [] if quick else [path_check(robot, name, dt, refine, "constant") for name in ("circle", "square")]
    if h:
        cases.append(case("circle under a 0.8 N/s rate limit: horizon / per-step max tracking error (replayed)",
                          h["horizon"]["max_error_mm"] / h["per-step"]["max_error_mm"], "", 1.0, "lower"))
        cases.append(case("circle under a 0.8 N/s rate limit: horizon's largest rate minus the limit",
                          h["horizon"]["max_rate_N_per_s"] - h["rate_limit_N_per_s"], "N/s", 1e-9, "lower"))
    paper_rows = [{"path": r["path"], "paper_hardware_mean_error_pct": TABLE1_HARDWARE_PCT[r["path"]],
                   "simulated_max_error_pct": r["max_error_pct"],
                   "source": "seed 001, Table 1 (hardware, mean error, % of the 0.113 m diagonal)"} for r in rows]
    return suite_result(SUITE, cases, paths=rows, horizon=h, time_law="min-jerk per straight piece",
                        constant_speed=constant, paper_rows=paper_rows, table1_hardware_pct=TABLE1_HARDWARE_PCT)
