"""``crp models``: the mechanics models, what they apply to and what they can do."""

from __future__ import annotations

from dataclasses import asdict

from planner.cli import Output


def register(sub, common) -> None:
    p = sub.add_parser("models", parents=[common], help="list the mechanics models and their capabilities")
    p.set_defaults(func=run)


def run(args) -> Output:
    from robots.models import model_class, model_names, model_summary

    rows = []
    for name in model_names():
        cls = model_class(name)
        rows.append({"name": name, "summary": model_summary(name), "actuation": list(cls.actuation_modes()),
                     "kinds": list(cls.kinds), "capabilities": asdict(cls.capabilities)})
    lines = []
    for r in rows:
        can = [k for k, v in r["capabilities"].items() if v]
        lines.append(f"{r['name']:12s} {r['summary']}\n{'':12s} actuation {'/'.join(r['actuation'])}; "
                     f"kinds {', '.join(r['kinds']) or 'any'}; can: {', '.join(can) or 'forward only'}")
    return Output({"models": rows}, "\n".join(lines))
