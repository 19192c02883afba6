"""``crp models``: the mechanics models and what they apply to."""

from __future__ import annotations

from planner.cli import Output


def register(sub, common) -> None:
    p = sub.add_parser("models", parents=[common], help="list the mechanics models")
    p.set_defaults(func=run)


def run(args) -> Output:
    from robots.models import model_names, model_summary

    rows = [{"name": n, "summary": model_summary(n)} for n in model_names()]
    return Output({"models": rows}, "\n".join(f"{r['name']:12s} {r['summary']}" for r in rows))
