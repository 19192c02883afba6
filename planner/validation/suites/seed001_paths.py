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
error <= 1 % of the diagonal on every path (all six in the full run; the first half of the first quick path in
``--quick``). Measured on the development machine: horizontal 0.30 %, vertical 0.27 %, diagonal
0.60 % with 16 elements; square 1.03 % with 16, 0.88 % with 20 elements (the default); circle
and s-shape not yet measured one by one (the full run does). The product's forward
dynamics is held to an independent engine by ``sorosim-dynamics`` (SoRoSim tip-release tests).
``--quick`` (CI's 10 min budget): three paths drawn across the six (horizontal, diagonal, s-shape),
planned at the same 100 Hz as the full run, with three cuts: the s-shape up to its second corner
(the first 50 of its 100 s: two of its four rest-to-rest pieces, the robot at rest there; it alone
was 70 % of the quick run's dynamics steps); the forward replay at 200 Hz (2x the plan's rate
instead of 4x: still an integration at a finer step than the plan's); the PyElastica replay of the
first path over its first half only (10 of 20 s: from rest through the acceleration peak at 4.2 s
to the top speed), on the full run's 20-element mesh, 4e-6 s step and 10x time scale. Cheaper
replays were tried and not taken: 20x time scale 0.64 % (inertia, at t = 3.3 s) and 10 elements at
8e-6 s 1.56 % (mesh), against 0.154 % for the whole horizontal path at the full run's settings (1e-5 s
on 10 elements diverges). The horizon and constant-speed rows are full-run only.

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
# --quick (the module docstring says why each is enough): the forward replay at 200 Hz, the s-shape up
# to its second corner (rest-to-rest pieces: the robot is at rest there), the PyElastica replay over
# the first half of the first path (same mesh, step and time scale as the full run)
QUICK_REFINE = 2
QUICK_WINDOW = {"s-shape": 0.5}
QUICK_ELASTICA = {"window": 0.5}


def independent_replay(robot, plan, time_scale: float = INDEPENDENT_TIME_SCALE, window: float = 1.0,
                       **options) -> dict:
    """The plan's tensions replayed in PyElastica (:mod:`planner.validation.elastica_replay`),
    time-scaled by ``time_scale`` with the damping matched, over the plan's first ``window`` of its
    duration (from rest, as the plan); tracking error against the targets."""
    from planner.validation.elastica_replay import replay

    keep = plan.times <= plan.times[0] + window * (plan.times[-1] - plan.times[0]) + 1e-9
    out = replay(robot, plan.times[keep], plan.tensions[keep], time_scale=time_scale, **{"settle": 0.4, **options})
    err = tracking_error(out["tips"], plan.targets[keep])
    return {"max_error_mm": float(err.max()) * 1e3, "max_error_pct": 100 * float(err.max()) / DIAGONAL,
            "rms_error_mm": float(np.sqrt(np.mean(err**2))) * 1e3, "window": window,
            "max_error_at_s": float(plan.times[keep][np.argmax(err)]),
            "vs_product_model_max_mm": float(np.max(np.linalg.norm(out["tips"] - plan.tips[keep], axis=1))) * 1e3,
            "steps": out["steps"], "seconds": out["seconds"], "settings": out["settings"]}


def elastica_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("elastica") is not None


def path_check(robot, name: str, dt: float = 0.01, refine: int = 4, time_law: str = "min-jerk",
               independent: dict | None = None, window: float = 1.0) -> dict:
    """Plan one path, replay it at dt / ``refine`` and, with ``independent`` (replay options, {} for
    the defaults), in PyElastica; ``window`` < 1 plans the path's first fraction of its duration."""
    times, targets = timed_targets(preset(name), preset_duration(name), dt, time_law)
    keep = times <= window * times[-1] + 1e-9
    times, targets = times[keep], targets[keep]
    limits = TensionLimits.of(robot)
    plan = inverse_dynamics(robot, times, targets, limits, mode="per-step")
    check = verify(plan, robot, refine=refine)
    rates = np.abs(np.diff(plan.tensions, axis=0)) / dt
    extra = {} if independent is None else {"independent": independent_replay(robot, plan, **independent)}
    return {**extra, "path": name, "duration_s": float(times[-1]), "window": window, "dt_s": dt,
            "replay_dt_s": check["dt"],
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
    dt, refine = 0.01, QUICK_REFINE if quick else 4
    factory = progress_factory or (lambda total, label: null_progress(total, label))
    rows, cases = [], []
    with factory(len(paths) + (0 if quick else 1), "seed 001 paths") as progress:
        independent = elastica_available()
        for i, name in enumerate(paths):
            # quick: the independent replay of the first path only (it costs ~1e5 explicit steps a path)
            replay_options = (QUICK_ELASTICA if quick else {}) if independent and (not quick or i == 0) else None
            r = path_check(robot, name, dt, refine, independent=replay_options,
                           window=QUICK_WINDOW.get(name, 1.0) if quick else 1.0)
            rows.append(r)
            label = name if r["window"] == 1.0 else f"{name} (first {r['window']:.0%} of {preset_duration(name):g} s)"
            if "independent" in r:
                ind = r["independent"]
                cases.append(case(f"{label}: max tip tracking error, independent replay (PyElastica, explicit discrete "
                                  f"Cosserat, {ind['settings']['time_scale']:g}x time-scaled, damping matched"
                                  + ("" if ind["window"] == 1.0 else f"; its first {ind['window']:.0%}") + ")",
                                  ind["max_error_pct"], "% of 0.113 m", INDEPENDENT_TARGET_PCT, "lower",
                                  mm=ind["max_error_mm"], vs_product_model_max_mm=ind["vs_product_model_max_mm"],
                                  settings=ind["settings"]))
            cases.append(case(f"{label}: max tip tracking error (forward replay at {r['replay_dt_s'] * 1e3:g} ms)",
                              r["max_error_pct"], "% of 0.113 m", TARGET_PCT, "lower", mm=r["max_error_mm"]))
            cases.append(case(f"{label}: smallest tension minus preload", r["min_tension_N"] - r["preload_N"], "N", 0.0,
                              "higher"))
            if r["rate_limit_N_per_s"] is not None:
                cases.append(case(f"{label}: largest tension rate minus the limit",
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
    paper_rows = [{"path": r["path"], "window": r["window"],
                   "paper_hardware_mean_error_pct": TABLE1_HARDWARE_PCT[r["path"]],
                   "simulated_max_error_pct": r["max_error_pct"],
                   "source": "seed 001, Table 1 (hardware, mean error, % of the 0.113 m diagonal)"} for r in rows]
    return suite_result(SUITE, cases, paths=rows, horizon=h, time_law="min-jerk per straight piece",
                        constant_speed=constant, paper_rows=paper_rows, table1_hardware_pct=TABLE1_HARDWARE_PCT)
