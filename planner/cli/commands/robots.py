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


def _summary(robot) -> dict:
    out = {"name": robot.name, "kind": robot.kind, "description": robot.description}
    if robot.kind == "tendon-rod":
        out.update(length_m=robot.length, tendons=robot.n_tendons, sections=robot.n_sections,
                   actuation=robot.actuation)
    elif hasattr(robot, "length"):
        out.update(length_m=robot.length)
    return out


def run_list(args) -> Output:
    robots = [_summary(load_robot(name)) for name in builtin_names()]
    lines = [f"{r['name']:22s} {r['kind']:12s} {r['description']}" for r in robots]
    return Output({"robots": robots}, "\n".join(lines))


def run_show(args) -> Output:
    robot = load_robot(args.name)
    data = {"robot": robot.to_dict(), "summary": _summary(robot)}
    if robot.kind == "tendon-rod":
        bb = robot.backbone
        data["derived"] = {
            "section_ends_m": list(robot.section_ends),
            "bending_stiffness_Nm2": bb.bending_stiffness, "torsional_stiffness_Nm2": bb.torsional_stiffness,
            "axial_stiffness_N": bb.axial_stiffness, "shear_stiffness_N": bb.shear_stiffness,
            "mass_per_length_kg_m": bb.mass_per_length,
        }
    return Output(data, json.dumps(data, indent=2))
