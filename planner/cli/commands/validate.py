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
    p.add_argument("--all", action="store_true",
                   help="run every suite; exit 1 if one fails, 2 if one crashed (the others still run)")
    p.set_defaults(func=run)


def _table(result: dict) -> str:
    mode = " (quick subset)" if result.get("quick") else ""
    lines = [f"suite {result['suite']}{mode}: {'PASS' if result['pass'] else 'FAIL'}"]
    if result.get("error"):
        lines.append(f"  crashed: {result['error']}")
    if result.get("skipped"):
        lines.append(f"  skipped: {result['skipped']}")
    for c in result["cases"]:
        op = "<=" if c["better"] == "lower" else ">="
        value = "n/a" if c["value"] is None else f"{c['value']:.4g}"
        lines.append(f"  [{'ok' if c['pass'] else 'FAIL':4s}] {c['name']}: {value} {c['unit']} (target {op} {c['target']:g})")
    return "\n".join(lines)


def run(args) -> Output:
    from planner.validation import run_suite, suite_names

    if args.list or not (args.suite or args.all):
        names = suite_names()
        return Output({"suites": [{"name": n, "summary": s} for n, s in names.items()]},
                      "\n".join(f"{n:20s} {s}" for n, s in names.items()))
    factory = lambda total, label: Progress(total, label)  # noqa: E731
    if args.all:
        return _run_all(args, names=list(suite_names()), factory=factory)
    result = run_suite(args.suite, quick=args.quick, progress_factory=factory)
    return Output(result, _table(result), exit_code=0 if result["pass"] else 1)


def _run_all(args, names, factory) -> Output:
    """Every suite in turn; a suite that raises is reported with its error and the run goes on."""
    import sys
    import time

    from planner.validation import run_suite

    results, crashed = [], False
    for name in names:
        t0 = time.perf_counter()
        try:
            result = run_suite(name, quick=args.quick, progress_factory=factory)
        except Exception as exc:   # a crash of one suite must not hide the others' results
            crashed = True
            result = {"suite": name, "pass": False, "quick": bool(args.quick), "cases": [],
                      "error": f"{type(exc).__name__}: {exc}"}
        result["seconds"] = round(time.perf_counter() - t0, 1)
        print(f"validate {name}: {'PASS' if result['pass'] else 'FAIL'} ({result['seconds']} s)", file=sys.stderr)
        results.append(result)
    out = {"pass": all(r["pass"] for r in results), "quick": bool(args.quick), "suites": results,
           "failed": [r["suite"] for r in results if not r["pass"]],
           "crashed": [r["suite"] for r in results if r.get("error")]}
    text = "\n\n".join(_table(r) for r in results)
    return Output(out, text, exit_code=2 if crashed else (0 if out["pass"] else 1))
