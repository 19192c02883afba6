"""``crp log export LOG --bag OUT``: the executor's log (JSON Lines, planner/execlog.py) as a ROS 2
bag, so an execution opens in Foxglove beside the plan (``crp plan --bag``); ``crp log show LOG``
summarises a log."""

from __future__ import annotations

from planner.cli import Output


def register(sub, common) -> None:
    parser = sub.add_parser("log", parents=[common], help="executor logs: summarise, export as a ROS 2 bag")
    inner = parser.add_subparsers(dest="log_command", metavar="ACTION", required=True)
    p = inner.add_parser("export", parents=[common], help="write an executor log as a ROS 2 bag (Foxglove)")
    p.add_argument("log", help="executor log file (crp execute --log)")
    p.add_argument("--bag", required=True, metavar="OUT", help="bag directory to create (must not exist)")
    p.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"), help="rosbag2 storage (default mcap)")
    p.add_argument("--frame", default="base", help="frame_id of the tip points (default base)")
    p.set_defaults(func=run_export)
    p = inner.add_parser("show", parents=[common],
                         help="summarise an executor log: records by kind, faults, trajectories")
    p.add_argument("log", help="executor log file")
    p.set_defaults(func=run_show)


def run_export(args) -> Output:
    from planner.ros.export import write_log_bag

    data = write_log_bag(args.log, args.bag, storage=args.storage, frame_id=args.frame)
    topics = ", ".join(f"{t} ({n})" for t, n in data["topics"].items())
    return Output(data, f"wrote {data['bag']} ({data['storage']}): {data['ticks']} ticks, {data['events']} events over "
                        f"{data['duration_s']:.3f} s; topics {topics}")


def run_show(args) -> Output:
    from pathlib import Path

    from planner.errors import RequestError
    from planner.execlog import LogError, read_log

    if not Path(args.log).is_file():
        raise RequestError(f"{args.log}: no such executor log")
    kinds: dict[str, int] = {}
    faults, trajectories = [], []
    try:
        for rec in read_log(args.log):
            kinds[rec["kind"]] = kinds.get(rec["kind"], 0) + 1
            if rec["kind"] == "fault":
                faults.append(rec.get("fault"))
            if rec["kind"] == "trajectory":
                trajectories.append({k: rec.get(k) for k in ("id", "checksum", "duration_s")})
    except LogError as exc:
        raise RequestError(str(exc)) from None
    data = {"log": args.log, "records": sum(kinds.values()), "kinds": kinds, "faults": faults,
            "trajectories": trajectories}
    text = f"{args.log}: {data['records']} records " + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items()))
    text += "".join(f"\n  fault: {f}" for f in faults)
    return Output(data, text)
