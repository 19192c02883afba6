"""``crp robots list`` and ``crp robots show NAME``."""

from __future__ import annotations

import json

from planner.cli import Output
from robots.description import builtin_names, load_robot


def register(sub, common) -> None:
    parser = sub.add_parser("robots", help="list and show robot descriptions", parents=[common])
    inner = parser.add_subparsers(dest="robots_command", metavar="ACTION", required=True)
    p = inner.add_parser("list", help="list the built-in robots", parents=[common])
    p.set_defaults(func=run_list)
    p = inner.add_parser("show", help="print one robot description (validated, defaults filled)", parents=[common])
    p.add_argument("name", help="built-in robot name or path to a .toml description")
    p.set_defaults(func=run_show)


def run_list(args) -> Output:
    robots = [load_robot(name).summary() for name in builtin_names()]
    lines = [f"{r['name']:22s} {r['kind']:12s} {r['description']}" for r in robots]
    return Output({"robots": robots}, "\n".join(lines))


def run_show(args) -> Output:
    robot = load_robot(args.name)
    data = {"robot": robot.to_dict(), "summary": robot.summary()}
    derived = robot.derived()
    if derived:
        data["derived"] = derived
    return Output(data, json.dumps(data, indent=2))
