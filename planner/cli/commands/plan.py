"""``crp plan``: plan a tip path for a robot and write the trajectory (JSON, CSV) and a plot."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

from planner.cli import Output, parse_floats
from planner.errors import PlanningError, RequestError
from planner.outputs import summarize, write_outputs
from planner.paths import PRESETS, TYPES, preset_duration
from planner.progress import Progress
from planner.request import LIMIT_KEYS, PlanRequest

DEFAULT_ROBOT = "seed001-tdcr"
DEFAULT_MODEL = "cosserat"


def register(sub, common) -> None:
    p = sub.add_parser("plan", parents=[common], help="plan a trajectory for a tip path",
                       description="Plan a time-parametrised actuator trajectory that moves the tip along a path.")
    p.add_argument("--robot", default=DEFAULT_ROBOT, help=f"built-in robot or .toml path (default {DEFAULT_ROBOT})")
    p.add_argument("--path", default="circle",
                   help=f"a preset ({', '.join(PRESETS)}) or a path type ({', '.join(TYPES)}); default circle")
    p.add_argument("--path-file", help="JSON or TOML file holding a path object (or a whole plan request)")
    p.add_argument("--center", help="circle centre x,y[,z] in m")
    p.add_argument("--radius", type=float, help="circle radius in m")
    p.add_argument("--start", help="line/s-shape start x,y[,z] in m")
    p.add_argument("--end", help="line end x,y[,z] in m")
    p.add_argument("--corner", help="square corner x,y[,z] in m")
    p.add_argument("--side", type=float, help="square side in m")
    p.add_argument("--points", help="polyline/spline points 'x,y;x,y;...' in m")
    p.add_argument("--duration", type=float, help="duration in s (default: the preset's, else time-optimal)")
    p.add_argument("--model", default=DEFAULT_MODEL,
                   help=f"mechanics model (default {DEFAULT_MODEL}); see `crp models`")
    p.add_argument("--compiled", choices=("off", "auto", "on"),
                   help="cosserat: run the inverse statics in compiled C (auto: build and cache the library, "
                        "fall back without a C compiler; on: refuse without one; default off, the Python path)")
    p.add_argument("--rate", type=float, default=100.0, help="trajectory sample rate in Hz (default 100)")
    p.add_argument("--waypoints", type=int, default=101, help="inverse solves along the path (default 101)")
    p.add_argument("--limit", action="append", default=[], metavar="KEY=VALUE",
                   help=f"override a limit ({', '.join(LIMIT_KEYS)}); repeatable")
    p.add_argument("--out", default="out", help="output directory (default ./out)")
    p.add_argument("--batch", metavar="SPEC", help="plan every job of a TOML/JSON batch spec in parallel "
                   "(see planner/batch.py); reruns skip finished jobs")
    p.add_argument("--workers", type=int, help="parallel workers for --batch (default: all cores); with --remote: "
                   "queries in flight (default: 2 per live service)")
    p.add_argument("--remote", metavar="ENDPOINT",
                   help="plan on a `crp serve` service reached at ENDPOINT (e.g. tcp/127.0.0.1:7447) instead of here; "
                   "with --batch: spread the jobs over every service behind it (planner/remote_batch.py)")
    p.add_argument("--publish", action="store_true",
                   help="with --remote: the service delivers the signed plan to the executor and reports its verdict "
                        "(needs the operator's key: $CRP_KEYS_DIR/operator.key)")
    p.add_argument("--executor", help="with --publish: the executor id to deliver to (default: the one alive)")
    p.add_argument("--bag", action="store_true", help="also write OUT/trajectory_bag/: a ROS 2 bag (MCAP) with the "
                   "trajectory as trajectory_msgs/JointTrajectory and the predicted tip as nav_msgs/Path (docs/ros.md)")
    p.set_defaults(func=run)


def _path_spec(args) -> dict:
    geometry = {"center": args.center, "radius": args.radius, "start": args.start, "end": args.end,
                "corner": args.corner, "side": args.side, "points": args.points}
    given = {k: v for k, v in geometry.items() if v is not None}
    if not given:
        if args.path in PRESETS:
            return {"preset": args.path}
        raise RequestError(f"--path {args.path}: give its geometry (e.g. --center/--radius for a circle) "
                           f"or use a preset: {', '.join(PRESETS)}")
    spec = dict(PRESETS[args.path]["path"]) if args.path in PRESETS else {"type": args.path}
    for key, value in given.items():
        if key in ("radius", "side"):
            spec[key] = value
        elif key == "points":
            spec[key] = [parse_floats(p, "--points") for p in value.split(";") if p.strip()]
        else:
            spec[key] = parse_floats(value, f"--{key}")
    return spec


def _read_file(path: str) -> dict:
    text = Path(path).read_text()
    try:
        return tomllib.loads(text) if path.endswith(".toml") else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise RequestError(f"{path}: cannot parse ({exc})") from None


def build_request(args) -> PlanRequest:
    if args.path_file:
        data = _read_file(args.path_file)
        if "robot" in data:  # a whole request
            return PlanRequest.from_dict(data)
        path_spec = data
    else:
        path_spec = _path_spec(args)
    duration = args.duration
    if duration is None and "preset" in path_spec:
        duration = preset_duration(path_spec["preset"])
    limits = {}
    for item in args.limit:
        key, _, value = item.partition("=")
        if not value:
            raise RequestError(f"--limit {item!r}: expected KEY=VALUE, e.g. min_tension=0.5")
        values = parse_floats(value, f"--limit {key}")
        limits[key] = values[0] if len(values) == 1 else values
    model_options = {"compiled": args.compiled} if args.compiled else {}
    return PlanRequest.from_dict({"robot": args.robot, "path": path_spec, "model": args.model,
                                  "duration": duration, "rate": args.rate, "waypoints": args.waypoints,
                                  "limits": limits, "model_options": model_options})


def run_batch(args) -> Output:
    from planner.batch import read_spec
    from planner.batch import run_batch as batch

    if args.publish:
        raise RequestError("--publish: not with --batch (a batch writes files; publish one plan at a time)")
    total = len(read_spec(args.batch))
    if args.remote:
        return run_remote_batch(args, total)
    with Progress(total, "batch") as progress:
        data = batch(args.batch, args.out, workers=args.workers, progress=progress)
    lines = [f"batch: {data['done']} planned, {data['skipped']} skipped, {data['failed']} failed "
             f"({data['workers']} workers); index {data['index']}"]
    lines += [f"  {r['name']}: {r['status']}" + (f" ({r['error']})" if r.get("error") else "") for r in data["results"]]
    return Output(data, "\n".join(lines), exit_code=0 if data["failed"] == 0 else 1)


def run_remote_batch(args, total: int) -> Output:
    from planner.remote_batch import run_remote_batch as remote

    with Progress(total, "remote batch") as progress:
        data = remote(args.batch, args.out, args.remote, capacity=args.workers, progress=progress)
    by_service = ", ".join(f"{k} {v}" for k, v in sorted(data["jobs_by_service"].items())) or "none"
    lines = [f"remote batch on {args.remote}: {data['done']} planned, {data['skipped']} skipped, "
             f"{data['failed']} failed, {data['pending']} pending, {data['retries']} retries; "
             f"{len(data['services_seen'])} services seen, answers by service: {by_service}; "
             f"addressing: {data['addressing']}; index {data['index']}"]
    if data.get("error"):
        lines.append(f"  stopped: {data['error']} (rerun to resume the pending jobs)")
    lines += [f"  {r['name']}: {r['status']}" + (f" ({r['error']})" if r.get("error") else "") for r in data["results"]]
    return Output(data, "\n".join(lines), exit_code=0 if data["failed"] == 0 and data["pending"] == 0 else 1)


def run(args) -> Output:
    from planner.pipeline import plan

    if args.batch:
        return run_batch(args)

    request = build_request(args)
    if args.remote:
        from planner.client import remote_plan

        reply = remote_plan(args.remote, request.to_dict(), publish=args.publish, executor=args.executor)
        traj = reply.trajectory
    else:
        traj = plan(request, progress_factory=lambda total, label: Progress(total, label))
    files = write_outputs(traj, Path(args.out), bag=args.bag)
    data = summarize(traj, files)
    if args.remote:
        data["remote"] = {"endpoint": args.remote, "id": reply.id, "published": reply.data.get("published"),
                          "delivery": reply.data.get("delivery"),
                          "signed": reply.data.get("signed"), "round_trip_s": reply.round_trip_s,
                          "service_s": reply.service_s}
    if args.remote and args.publish and not reply.data.get("published"):
        d = reply.data.get("delivery") or {}
        raise PlanningError(f"planned, but not delivered: {d.get('reason')}: {d.get('message')} (files written to "
                            f"{args.out})", code="delivery_failed", details={"delivery": d})
    unit = "N" if traj.actuation == "tension" else "m"
    text = (f"planned {traj.robot} with model {traj.model}: {traj.duration:.2f} s, {len(traj.time)} samples\n"
            f"  actuators ({unit}): " + ", ".join(
                f"{n} [{lo:.4g}, {hi:.4g}]"
                for n, lo, hi in zip(traj.joint_names, data['actuator_min'], data['actuator_max']))
            + f"\n  wrote {', '.join(files.values())}")
    err, tol = traj.meta.get("tracking_error_max_m"), traj.meta.get("waypoints", {}).get("path_tolerance_m")
    if err is not None:
        text += f"\n  model-predicted tip error: max {err * 1e6:.3g} um"
        if tol is not None and err > tol:
            text += (f"\n  warning: above the {tol * 1e6:.3g} um path tolerance after refining the waypoints; "
                     "more --waypoints or a smoother path bring it down")
            data.setdefault("warnings", []).append(f"model-predicted tip error {err * 1e6:.3g} um exceeds the path "
                                                   f"tolerance {tol * 1e6:.3g} um")
    return Output(data, text)
