"""``crp dataset convert SOURCE OUT`` (or ``--from-bag BAG --map MAP OUT``), ``crp dataset export DIR
--bag OUT``, ``crp dataset check DIR``, ``crp dataset sources`` and ``crp dataset plot DIR --out PNG``:
recorded data in the ``crp-dataset/1`` format, and ROS 2 bags in and out."""

from __future__ import annotations

import json

from planner.cli import Output


def register(sub, common) -> None:
    parser = sub.add_parser("dataset", parents=[common],
                            help="convert, check and plot recorded datasets (crp-dataset/1)")
    inner = parser.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    p = inner.add_parser("sources", parents=[common], help="list the public recordings that can be converted")
    p.set_defaults(func=run_sources)
    p = inner.add_parser("convert", parents=[common], help="convert a public recording or a ROS 2 bag to crp-dataset/1",
                         usage="crp dataset convert SOURCE OUT | crp dataset convert --from-bag BAG [--map MAP] OUT")
    p.add_argument("source", nargs="?", help="opencr-v4, opencr-v6 or armlab (see `crp dataset sources`)")
    p.add_argument("out", nargs="?", help="output directory")
    p.add_argument("--from-bag", metavar="BAG", help="a rosbag2 recording (directory, sqlite3 or MCAP) to convert")
    p.add_argument("--map", metavar="MAP", help="crp-bagmap/1 TOML: topics, robot, markers, alignment "
                   "(default: BAG/crp-map.toml); see docs/datasets.md")
    p.set_defaults(func=run_convert)
    p = inner.add_parser("export", parents=[common], help="write a crp-dataset/1 recording as a ROS 2 bag (+ its map)")
    p.add_argument("data", help="dataset directory (or a source name)")
    p.add_argument("--bag", required=True, metavar="OUT", help="bag directory to create (must not exist)")
    p.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"), help="rosbag2 storage (default mcap)")
    p.set_defaults(func=run_export)
    p = inner.add_parser("check", parents=[common], help="validate a dataset directory and summarise it")
    p.add_argument("data", help="dataset directory (or a source name: converted into the cache)")
    p.add_argument("--robot", help="robot to check it against (default: the one meta.toml names)")
    p.set_defaults(func=run_check)
    p = inner.add_parser("plot", parents=[common], help="overview PNG: actuation and markers over time, workspace")
    p.add_argument("data", help="dataset directory (or a source name)")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.set_defaults(func=run_plot)


def run_sources(args) -> Output:
    from planner.datasets import SOURCES

    rows = [{"name": s.name, "summary": s.summary} for s in SOURCES.values()]
    return Output({"sources": rows}, "\n".join(f"{r['name']:10s} {r['summary']}" for r in rows))


def run_convert(args) -> Output:
    from planner.datasets import convert_source
    from planner.errors import RequestError

    if args.from_bag:
        return run_convert_bag(args)
    if args.map:
        raise RequestError("--map: only with --from-bag BAG")
    if not args.source or not args.out:
        raise RequestError("crp dataset convert: give SOURCE OUT (e.g. opencr-v4 data/v4) or --from-bag BAG OUT")
    ds = convert_source(args.source, args.out)
    data = {"dataset": str(ds.path), **ds.summary(), "provenance": ds.meta.provenance}
    text = (f"wrote {ds.path}: {len(ds)} samples, {data['trials']} trials {data['trials_by_split']}, "
            f"{ds.n_actuators} actuators ({ds.meta.actuation}), markers {', '.join(ds.marker_names)}")
    return Output(data, text)


def run_convert_bag(args) -> Output:
    from planner.datasets.rosbag import convert_bag
    from planner.errors import RequestError

    if args.source and args.out:
        raise RequestError(f"with --from-bag give only OUT; got {args.source!r} and {args.out!r}")
    out = args.out or args.source
    if not out:
        raise RequestError("--from-bag BAG: give the output directory OUT")
    ds, report = convert_bag(args.from_bag, args.map, out)
    data = {"dataset": str(ds.path), **ds.summary(), "conversion": report}
    al = report["alignment"]
    lines = [f"wrote {ds.path}: {len(ds)} samples, {data['trials']} trials, {ds.n_actuators} actuators "
             f"({ds.meta.actuation}), markers {', '.join(ds.marker_names)}"]
    for name, st in report["streams"].items():
        rate = f"{st['rate_hz']:.4g} Hz" if st.get("rate_hz") else "-"
        lines.append(f"  {name}: {st['topic']}, {st['messages']} messages, {rate}")
    line = f"  alignment on '{al['reference']}': delay {al['delay_s'] * 1e3:.4g} ms ({al['mode']})"
    if al["mode"] == "fit" and al.get("residual_at_zero_m") is not None and al.get("residual_at_delay_m") is not None:
        line += (f"; residual of the actuator->marker fit {al['residual_at_zero_m'] * 1e3:.3g} mm at 0, "
                 f"{al['residual_at_delay_m'] * 1e3:.3g} mm at the delay")
    lines.append(line)
    lines += [f"warning: {w}" for w in report["warnings"]]
    return Output(data, "\n".join(lines))


def run_export(args) -> Output:
    from planner.datasets.format import read_dataset
    from planner.datasets.sources import resolve_data
    from planner.ros.export import write_dataset_bag

    ds = read_dataset(resolve_data(args.data))
    data = write_dataset_bag(ds, args.bag, storage=args.storage)
    topics = ", ".join(f"{t} ({n})" for t, n in data["topics"].items())
    return Output(data, f"wrote {data['bag']} ({data['storage']}): {data['samples']} samples, {data['trials']} trials; "
                        f"topics {topics}\nmap {data['map']} "
                        f"(crp dataset convert --from-bag {data['bag']} OUT reads it back)")


def run_check(args) -> Output:
    from planner.datasets.format import check_against_robot, read_dataset
    from planner.datasets.quality import data_quality
    from planner.datasets.sources import resolve_data
    from robots.description import load_robot

    ds = read_dataset(resolve_data(args.data))
    robot = load_robot(args.robot or ds.resolve_robot())
    model = None
    if robot.kinematic_model is not None and ds.meta.actuation == "displacement":
        from robots.models import get_model

        model = get_model(robot.kinematic_model, robot)
    warnings = check_against_robot(ds, robot, model)
    summary = ds.summary()
    quality = data_quality(ds)
    data = {"dataset": str(ds.path), "valid": True, "robot": robot.name, "warnings": warnings, **summary,
            "quality": quality}
    lines = [f"{ds.path}: valid crp-dataset/1, {len(ds)} samples, "
             f"{summary['trials']} trials {summary['trials_by_split']}",
             f"robot {robot.name}, actuation {ds.meta.actuation} ({ds.meta.unit})"]
    lines += [f"warning: {w}" for w in warnings]
    lines.append("quality: " + json.dumps(quality))
    return Output(data, "\n".join(lines))


def run_plot(args) -> Output:
    from planner.datasets.format import read_dataset
    from planner.datasets.quality import plot_overview
    from planner.datasets.sources import resolve_data

    ds = read_dataset(resolve_data(args.data))
    path = plot_overview(ds, args.out)
    return Output({"plot": str(path)}, f"wrote {path}")
