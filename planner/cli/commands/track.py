"""``crp track``: inverse dynamics of a demanded tip path (seed 001): tensions over time that make
the tip follow it, with tension >= preload, <= max and the rate limit, verified by replaying
them in the forward dynamics at a finer time step."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.cli import Output, require_model
from planner.errors import RequestError
from planner.progress import Progress
from robots.description import load_robot

QUADRANT_DIAGONAL = 0.113   # m: seed 001 reports tracking errors as % of this


def register(sub, common) -> None:
    from planner.paths import PRESETS

    p = sub.add_parser("track", parents=[common], help="inverse dynamics: tip path over time -> tendon tensions")
    p.add_argument("--robot", default="seed001-tdcr", help="built-in robot or .toml path")
    p.add_argument("--path", required=True, choices=sorted(PRESETS), help="demand path preset (seed 001)")
    p.add_argument("--duration", type=float, default=None, help="s (default: the preset's, from the paper)")
    p.add_argument("--dt", type=float, default=0.01, help="time step of the plan in s (default 0.01: 100 Hz)")
    p.add_argument("--mode", default="per-step", choices=["per-step", "horizon"],
                   help="per-step (seed 001) or one optimisation over the horizon")
    p.add_argument("--time-law", default="min-jerk", choices=["min-jerk", "constant"],
                   help="min-jerk: rest-to-rest along each straight piece; constant: constant speed")
    p.add_argument("--max-rate", type=float, default=None, help="tension rate limit in N/s (default: description)")
    p.add_argument("--verify-refine", type=int, default=4,
                   help="replay the plan with the forward model at dt / this (default 4; 0 skips)")
    p.add_argument("--out", default=None, help="directory for tensions.csv, tip_path.csv and track.png")
    p.set_defaults(func=run)


def _plot(path: Path, times, targets, tips, replay, tensions, names, title: str) -> Path:
    from planner.plots import plot_tip_paths_and_tensions

    paths = [(targets, "k--", "demand"), (tips, "-", "planned (model)")]
    if replay is not None:
        paths.append((replay, ":", "forward replay"))
    return plot_tip_paths_and_tensions(path, times, tensions, names, paths, title=title)


def run(args) -> Output:
    from planner.fileio import atomic_write_text
    from planner.inverse_dynamics import TensionLimits, inverse_dynamics, timed_targets, verify
    from planner.paths import preset, preset_duration

    robot = load_robot(args.robot)
    require_model(robot, "cosserat", "inverse dynamics")
    duration = args.duration if args.duration is not None else preset_duration(args.path)
    if not (np.isfinite(args.dt) and args.dt > 0):
        raise RequestError(f"--dt {args.dt}: must be a positive number of seconds")
    if args.verify_refine < 0:
        raise RequestError(f"--verify-refine {args.verify_refine}: must be >= 0")
    path = preset(args.path)
    times, targets = timed_targets(path, duration, args.dt, args.time_law)
    limits = TensionLimits.of(robot, max_rate="description" if args.max_rate is None else args.max_rate)
    with Progress(times.size - 1, f"track {args.path}") as progress:
        plan = inverse_dynamics(robot, times, targets, limits, mode=args.mode, dt=args.dt, progress=progress)
    check = verify(plan, robot, refine=args.verify_refine) if args.verify_refine else None
    lo = limits.min_tension
    data = {"robot": robot.name, "path": args.path, "duration_s": duration, "mode": args.mode,
            "time_law": args.time_law, "dt_s": plan.stats["dt"], "status": plan.status, "message": plan.message,
            "max_plan_tracking_error_m": plan.max_tracking_error,
            "min_tension_N": float(plan.tensions.min()), "preload_N": float(lo.min()),
            "max_tension_N": float(plan.tensions.max()),
            "max_tension_rate_N_per_s": float(np.max(np.abs(np.diff(plan.tensions, axis=0))) / plan.stats["dt"]),
            "rate_limit_N_per_s": None if limits.max_rate is None else float(np.min(limits.max_rate)),
            "plan_seconds": plan.stats["seconds"], "ms_per_step": plan.stats["ms_per_step"],
            "real_time_factor": plan.stats["real_time_factor"]}
    if check is not None:
        data["verification"] = {"dt_s": check["dt"], "max_error_m": check["max_error_m"],
                                "rms_error_m": check["rms_error_m"],
                                "max_error_pct_of_quadrant_diagonal": 100 * check["max_error_m"] / QUADRANT_DIAGONAL,
                                "seconds": check["seconds"]}
    text = (f"{robot.name} {args.path} ({args.mode}, {duration:g} s at {plan.stats['dt']:g} s): {plan.status}; "
            f"tensions {plan.tensions.min():.3f}..{plan.tensions.max():.3f} N (preload {lo.min():g} N); "
            f"{plan.stats['ms_per_step']:.2f} ms/step ({plan.stats['real_time_factor']:.1f}x real time)")
    if check is not None:
        text += (f"\n  forward replay at {check['dt']:g} s: max tip error {check['max_error_m'] * 1e3:.4f} mm "
                 f"({100 * check['max_error_m'] / QUADRANT_DIAGONAL:.4f} % of the quadrant diagonal)")
    if plan.message:
        text += f"\n  {plan.message}"
    if args.out:
        out = Path(args.out)
        names = robot.tendon_names()
        rows = ["time," + ",".join(names)]
        rows += [",".join(f"{v:.9g}" for v in [t, *tau]) for t, tau in zip(plan.times, plan.tensions)]
        tip_rows = ["time,target_x,target_y,target_z,tip_x,tip_y,tip_z"
                    + (",replay_x,replay_y,replay_z" if check is not None else "")]
        for k, t in enumerate(plan.times):
            vals = [t, *plan.targets[k], *plan.tips[k]] + (list(check["tips"][k]) if check is not None else [])
            tip_rows.append(",".join("" if not np.isfinite(v) else f"{v:.9g}" for v in vals))
        files = {"tensions": str(atomic_write_text(out / "tensions.csv", "\n".join(rows) + "\n")),
                 "tip_path": str(atomic_write_text(out / "tip_path.csv", "\n".join(tip_rows) + "\n")),
                 "plot": str(_plot(out / "track.png", plan.times, plan.targets, plan.tips,
                                   None if check is None else check["tips"], plan.tensions, names,
                                   f"{robot.name}: {args.path} ({args.mode})"))}
        data["files"] = files
        text += f"\n  wrote {files['tensions']}, {files['tip_path']}, {files['plot']}"
    return Output(data, text, exit_code=0 if plan.status == "ok" else 3)
