"""``crp validate SUITE`` and ``crp validate --list``."""

from __future__ import annotations

from planner.cli import Output
from planner.progress import Progress


def register(sub, common) -> None:
    p = sub.add_parser("validate", parents=[common], help="run a validation suite against reference data")
    p.add_argument("suite", nargs="?", help="suite name (see --list)")
    p.add_argument("--list", action="store_true", help="list the suites")
    p.add_argument("--quick", action="store_true", help="a representative subset, for a fast check")
    p.add_argument("--all", action="store_true",
                   help="run every suite; exit 1 if one fails, 2 if one crashed (the others still run)")
    p.add_argument("--jobs", type=int, default=1, help="with --all: suites run in this many worker processes")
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
        lines.append(f"  [{'ok' if c['pass'] else 'FAIL':4s}] {c['name']}: {value} {c['unit']} "
                     f"(target {op} {c['target']:g})")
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


def _one_suite(name: str, quick: bool, factory=None) -> dict:
    """Run one suite; an exception becomes a crashed result (the other suites still run)."""
    import time

    from planner.validation import run_suite

    t0 = time.perf_counter()
    try:
        result = run_suite(name, quick=quick, progress_factory=factory)
    except Exception as exc:   # a crash of one suite must not hide the others' results
        result = {"suite": name, "pass": False, "quick": bool(quick), "cases": [],
                  "error": f"{type(exc).__name__}: {exc}"}
    result["seconds"] = round(time.perf_counter() - t0, 1)
    return result


def _run_all(args, names, factory) -> Output:
    """Every suite, in turn or in ``--jobs`` worker processes (spawned: zenoh and forks do not mix)."""
    import multiprocessing
    import sys
    from concurrent.futures import ProcessPoolExecutor

    jobs = max(1, int(args.jobs))
    by_name = {}
    if jobs == 1:
        for name in names:
            by_name[name] = _one_suite(name, args.quick, factory)
            r = by_name[name]
            print(f"validate {name}: {'PASS' if r['pass'] else 'FAIL'} ({r['seconds']} s)", file=sys.stderr)
    else:
        with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(_one_suite, name, args.quick): name for name in names}
            for fut in futures:
                name = futures[fut]
                try:
                    by_name[name] = fut.result()
                except Exception as exc:   # the worker itself died
                    by_name[name] = {"suite": name, "pass": False, "quick": bool(args.quick), "cases": [],
                                     "error": f"worker: {type(exc).__name__}: {exc}"}
                r = by_name[name]
                print(f"validate {name}: {'PASS' if r['pass'] else 'FAIL'} ({r.get('seconds', '?')} s)",
                      file=sys.stderr)
    results = [by_name[n] for n in names]
    crashed = [r["suite"] for r in results if r.get("error")]
    out = {"pass": all(r["pass"] for r in results), "quick": bool(args.quick), "suites": results,
           "failed": [r["suite"] for r in results if not r["pass"]], "crashed": crashed}
    text = "\n\n".join(_table(r) for r in results)
    return Output(out, text, exit_code=2 if crashed else (0 if out["pass"] else 1))
