"""``crp soft``: the pneumatic soft-segment model of seed 003 from the command line.

Forward: ``crp soft --robot seed003-stiff-flop --pressures 1.2e5,0,0 [--load fx,fy,fz@s] --json``
prints the tip pose, the base reaction, the chamber stretches and the shape with the internal force
and moment at every node. Inverse: ``--target x,y,z`` finds pressures within 0..p_max instead.
"""

from __future__ import annotations

import math
import time

import numpy as np

from planner.cli import Output, parse_floats
from planner.errors import RequestError

DEFAULT_ROBOT = "seed003-stiff-flop"
UNITS = {"Pa": 1.0, "kPa": 1e3, "bar": 1e5}


def register(sub, common) -> None:
    p = sub.add_parser("soft", parents=[common],
                       help="pneumatic soft segment (seed 003): pressures -> shape, or a tip target -> pressures",
                       description="Evaluate the pneumatic soft-segment model: chamber pressures (and external "
                                   "loads) -> shape, internal forces and base reaction; or --target x,y,z -> "
                                   "pressures.")
    p.add_argument("--robot", default=DEFAULT_ROBOT, help=f"pneumatic robot or .toml path (default {DEFAULT_ROBOT})")
    p.add_argument("--pressures", help="chamber pressures, comma-separated (in --unit, default Pa)")
    p.add_argument("--unit", default="Pa", choices=sorted(UNITS), help="unit of --pressures (default Pa)")
    p.add_argument("--load", action="append", default=[], metavar="FX,FY,FZ[,MX,MY,MZ]@S",
                   help="point load in the base frame (N, N m) at material arc length S (m; default the tip); "
                        "repeatable")
    p.add_argument("--target", help="desired tip position x,y,z in m (write --target=-0.02,0,0.04 for a leading "
                                    "minus): solve for the pressures instead")
    p.add_argument("--law", help="chamber law (default: the description's), e.g. hooke, neo-hookean-uni, gent-nr")
    p.add_argument("--sections", type=int, help="number of sections (default: the description's)")
    p.add_argument("--gravity", action="store_true",
                   help="apply the description's gravity to the body (the paper neglects it)")
    p.set_defaults(func=run)


def _summary(model, shape, pressures, loads_text, elapsed_ms: float, inverse=None) -> dict:
    R = shape.tip_rotation
    tangent = R[:, 2]
    bend = math.degrees(math.acos(max(-1.0, min(1.0, float(tangent[2])))))
    data = {
        "robot": model.robot.name, "model": "pneumatic", "law": model.law.name, "sections": model.sections,
        "pressures_Pa": [float(v) for v in pressures], "loads": loads_text, "gravity": model.gravity,
        "tip": {"position_m": shape.tip_position.tolist(), "rotation": R.tolist(), "bend_angle_deg": bend,
                "bend_direction_deg": math.degrees(math.atan2(tangent[1], tangent[0])) if bend > 1e-9 else 0.0},
        "length_m": float(shape.info["arc_length"][-1]),
        "chamber_stretch_mean": np.mean(shape.info["stretch"], axis=0).tolist(),
        "base_reaction": {"force_N": (0.0 - shape.info["base_force"] + 0.0).tolist(),
                          "moment_Nm": (0.0 - shape.info["base_moment"] + 0.0).tolist()},
        "max_internal_force_N": float(np.max(np.linalg.norm(shape.forces, axis=1))),
        "shape": {"s_m": shape.s.tolist(), "positions_m": shape.positions.tolist(),
                  "forces_N": shape.forces.tolist(), "moments_Nm": shape.moments.tolist()},
        "elapsed_ms": elapsed_ms,
    }
    if inverse is not None:
        data["inverse"] = {"status": inverse.status, "tip_error_m": inverse.tip_error, "message": inverse.message,
                           "evaluations": inverse.iterations}
    return data


def run(args) -> Output:
    from robots.description import load_robot
    from robots.models import get_model
    from robots.models.base import TipTarget
    from robots.models.loads import Loads, parse_load

    robot = load_robot(args.robot)
    options = {"gravity": args.gravity}
    if args.law:
        options["law"] = args.law
    if args.sections is not None:
        options["sections"] = args.sections
    model = get_model("pneumatic", robot, **options)
    points = tuple(parse_load(text, robot.length) for text in args.load)
    loads = Loads(points=points) if points else None
    if (args.pressures is None) == (args.target is None):
        raise RequestError("give either --pressures p1,p2,... or --target x,y,z")
    t0 = time.perf_counter()
    inverse = None
    if args.target is not None:
        target = parse_floats(args.target, "--target")
        if len(target) != 3:
            raise RequestError(f"--target: got {len(target)} values, expected x,y,z in m")
        inverse = model.inverse(TipTarget(np.array(target)), loads=loads)
        pressures, shape = inverse.actuation, inverse.shape
    else:
        pressures = np.array(parse_floats(args.pressures, "--pressures")) * UNITS[args.unit]
        shape = model.forward(pressures, loads=loads)
    elapsed = (time.perf_counter() - t0) * 1e3
    data = _summary(model, shape, pressures, list(args.load), elapsed, inverse)
    tip = data["tip"]
    lines = [f"{robot.name}: {model.law.name} chambers, {model.sections} sections",
             "pressures: " + ", ".join(f"{p / 1e3:.4g} kPa" for p in pressures)]
    if inverse is not None:
        lines.append(f"inverse: {inverse.status}, tip error {inverse.tip_error * 1e3:.3g} mm"
                     + (f" ({inverse.message})" if inverse.message else ""))
    lines += [f"tip: ({', '.join(f'{v * 1e3:.2f}' for v in tip['position_m'])}) mm, "
              f"bent {tip['bend_angle_deg']:.1f} deg "
              f"towards {tip['bend_direction_deg']:.0f} deg, length {data['length_m'] * 1e3:.2f} mm",
              "base reaction: F = (" + ", ".join(f"{v:.3f}" for v in data["base_reaction"]["force_N"]) + ") N, M = ("
              + ", ".join(f"{v * 1e3:.2f}" for v in data["base_reaction"]["moment_Nm"]) + ") N mm"]
    exit_code = 0 if inverse is None or inverse.status == "ok" else 1
    return Output(data, "\n".join(lines), exit_code=exit_code)
