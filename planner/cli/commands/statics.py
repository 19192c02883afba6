"""``crp statics`` (forward: tensions -> shape) and ``crp inverse`` (tip -> tensions) with the
Cosserat rod model."""

from __future__ import annotations

import numpy as np

from planner.cli import Output, parse_floats, require_model
from planner.errors import RequestError
from robots.description import load_robot
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.loads import Loads, parse_load


def _model_args(p) -> None:
    p.add_argument("--robot", default="seed001-tdcr", help="built-in robot or .toml path")
    p.add_argument("--variant", default="cosserat", choices=["cosserat", "kirchhoff"],
                   help="cosserat (shear + extension) or kirchhoff (inextensible)")
    p.add_argument("--load", action="append", default=[], metavar="FX,FY,FZ[,MX,MY,MZ]@S",
                   help="external point load in the base frame (N, N m) at arc length S (m); repeatable")
    p.add_argument("--no-gravity", action="store_true", help="ignore the description's gravity")


def register(sub, common) -> None:
    p = sub.add_parser("statics", parents=[common], help="forward statics: tendon tensions -> backbone shape")
    _model_args(p)
    p.add_argument("--tensions", required=True, help="comma-separated tensions in N, one per tendon")
    p.add_argument("--points", type=int, default=15, help="backbone points to print (default 15)")
    p.set_defaults(func=run_statics)
    p = sub.add_parser("inverse", parents=[common], help="inverse statics: tip position -> tendon tensions")
    _model_args(p)
    p.add_argument("--tip", required=True, help="target tip x,y[,z] in m (two values leave z free); "
                   "write --tip=-0.04,0.04 when the first value is negative")
    p.set_defaults(func=run_inverse)


def _build(args):
    robot = load_robot(args.robot)
    require_model(robot, "cosserat", "statics")
    loads = Loads(points=tuple(parse_load(text, robot.length) for text in args.load))
    model = get_model("cosserat", robot, variant=args.variant, actuation="tension",
                      load_stations=[pl.s for pl in loads.points], gravity=not args.no_gravity)
    return robot, model, loads


def _shape_summary(shape, points: int) -> dict:
    s = np.linspace(0.0, shape.s[-1], max(2, points))
    return {"s": s.tolist(), "positions": shape.position_at(s).tolist()}


def run_statics(args) -> Output:
    robot, model, loads = _build(args)
    tensions = parse_floats(args.tensions, "--tensions")
    shape = model.forward(tensions, loads=loads, warm=False)
    tip = shape.tip_position
    data = {"robot": robot.name, "model": "cosserat", "variant": args.variant, "tensions_N": tensions,
            "tip_position_m": tip.tolist(), "tip_rotation": shape.tip_rotation.tolist(),
            "base_force_N": shape.forces[0].tolist(), "base_moment_Nm": shape.moments[0].tolist(),
            "tendon_displacements_m": shape.info["tendon_displacements"],
            "newton_iterations": shape.info["iterations"], "solve_ms": shape.info["seconds"] * 1e3,
            "shape": _shape_summary(shape, args.points)}
    text = (f"{robot.name}: tip at [{', '.join(f'{v * 1e3:.3f}' for v in tip)}] mm "
            f"({shape.info['iterations']} Newton iterations, {shape.info['seconds'] * 1e3:.1f} ms)\n"
            f"  tendon displacements: {', '.join(f'{v * 1e3:.3f}' for v in shape.info['tendon_displacements'])} mm")
    return Output(data, text)


def run_inverse(args) -> Output:
    robot, model, loads = _build(args)
    tip = parse_floats(args.tip, "--tip")
    if len(tip) not in (2, 3):
        raise RequestError(f"--tip {args.tip}: expected x,y (z free) or x,y,z in m")
    target = TipTarget(tip + [0.0] * (3 - len(tip)), free_axes=(2,) if len(tip) == 2 else ())
    res = model.inverse(target, loads=loads)
    data = {"robot": robot.name, "status": res.status, "tensions_N": res.actuation.tolist(),
            "tip_position_m": res.shape.tip_position.tolist(), "tip_error_m": res.tip_error,
            "iterations": res.iterations, "message": res.message, "solve_ms": res.stats.get("seconds", 0) * 1e3,
            "objective": "minimum sum of squared (tension - preload), scaled by the tension range"}
    text = (f"{robot.name}: {res.status}, tensions {', '.join(f'{v:.4f}' for v in res.actuation)} N, "
            f"tip error {res.tip_error * 1e3:.3g} mm" + (f"\n  {res.message}" if res.message else ""))
    return Output(data, text, exit_code=0 if res.status == "ok" else 3)
