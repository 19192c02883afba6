"""``crp models``: the mechanics models, what they apply to and what they can do."""

from __future__ import annotations

from dataclasses import asdict

from planner.cli import Output


def register(sub, common) -> None:
    p = sub.add_parser("models", parents=[common], help="list the mechanics models and their capabilities")
    p.set_defaults(func=run)


def run(args) -> Output:
    from robots.models import model_class, model_names, model_summary

    rows, lines = [], []
    for name in model_names():
        cls = model_class(name)
        rows.append({"name": name, "summary": model_summary(name), "actuation": list(cls.actuation_modes()),
                     "kinds": list(cls.kinds), "capabilities": asdict(cls.capabilities)})
        can = ", ".join(cls.capabilities.names()) or "forward only"
        lines.append(f"{name:12s} {model_summary(name)}\n{'':12s} actuation {'/'.join(cls.actuation_modes())}; "
                     f"kinds {', '.join(cls.kinds) or 'any'}; can: {can}")
    return Output({"models": rows}, "\n".join(lines))
