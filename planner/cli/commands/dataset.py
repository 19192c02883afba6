"""``crp dataset convert SOURCE OUT``, ``crp dataset check DIR``, ``crp dataset sources`` and
``crp dataset plot DIR --out PNG``: recorded data in the ``crp-dataset/1`` format."""

from __future__ import annotations

import json

from planner.cli import Output


def register(sub, common) -> None:
    parser = sub.add_parser("dataset", parents=[common], help="convert, check and plot recorded datasets (crp-dataset/1)")
    inner = parser.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    p = inner.add_parser("sources", parents=[common], help="list the public recordings that can be converted")
    p.set_defaults(func=run_sources)
    p = inner.add_parser("convert", parents=[common], help="convert a public recording to crp-dataset/1")
    p.add_argument("source", help="opencr-v4, opencr-v6 or armlab (see `crp dataset sources`)")
    p.add_argument("out", help="output directory")
    p.set_defaults(func=run_convert)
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

    ds = convert_source(args.source, args.out)
    data = {"dataset": str(ds.path), **ds.summary(), "provenance": ds.meta.provenance}
    text = (f"wrote {ds.path}: {len(ds)} samples, {data['trials']} trials {data['trials_by_split']}, "
            f"{ds.n_actuators} actuators ({ds.meta.actuation}), markers {', '.join(ds.marker_names)}")
    return Output(data, text)


def run_check(args) -> Output:
    from planner.datasets.format import check_against_robot, read_dataset
    from planner.datasets.quality import data_quality
    from planner.datasets.sources import resolve_data
    from robots.description import load_robot

    ds = read_dataset(resolve_data(args.data))
    robot = load_robot(args.robot or ds.resolve_robot())
    model = None
    if robot.kind == "tendon-rod" and ds.meta.actuation == "displacement":
        from robots.models import get_model

        model = get_model("cc", robot)
    warnings = check_against_robot(ds, robot, model)
    summary = ds.summary()
    quality = data_quality(ds)
    data = {"dataset": str(ds.path), "valid": True, "robot": robot.name, "warnings": warnings, **summary,
            "quality": quality}
    lines = [f"{ds.path}: valid crp-dataset/1, {len(ds)} samples, {summary['trials']} trials {summary['trials_by_split']}",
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
