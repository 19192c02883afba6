"""``crp validate SUITE`` and ``crp validate --list``."""

from __future__ import annotations

from planner.cli import Output
from planner.errors import RequestError
from planner.progress import Progress


def register(sub, common) -> None:
    p = sub.add_parser("validate", parents=[common], help="run a validation suite against reference data")
    p.add_argument("suite", nargs="?", help="suite name (see --list)")
    p.add_argument("--list", action="store_true", help="list the suites")
    p.add_argument("--quick", action="store_true", help="a representative subset, for a fast check")
    p.set_defaults(func=run)


def _table(result: dict) -> str:
    lines = [f"suite {result['suite']}: {'PASS' if result['pass'] else 'FAIL'}"]
    if result.get("skipped"):
        lines.append(f"  skipped: {result['skipped']}")
    for c in result["cases"]:
        op = "<=" if c["better"] == "lower" else ">="
        value = "n/a" if c["value"] is None else f"{c['value']:.4g}"
        lines.append(f"  [{'ok' if c['pass'] else 'FAIL':4s}] {c['name']}: {value} {c['unit']} (target {op} {c['target']:g})")
    return "\n".join(lines)


def run(args) -> Output:
    from planner.validation import get_suite, suite_names

    if args.list or not args.suite:
        names = suite_names()
        return Output({"suites": [{"name": n, "summary": s} for n, s in names.items()]},
                      "\n".join(f"{n:20s} {s}" for n, s in names.items()))
    module = get_suite(args.suite)
    result = module.run(progress_factory=lambda total, label: Progress(total, label), quick=args.quick)
    if not isinstance(result, dict) or "cases" not in result:
        raise RequestError(f"suite {args.suite} returned no cases")
    return Output(result, _table(result), exit_code=0 if result["pass"] else 1)
