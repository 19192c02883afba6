"""``crp bench NAME``: run a benchmark with its same-run baseline."""

from __future__ import annotations

from planner.cli import Output
from planner.progress import Progress


def register(sub, common) -> None:
    p = sub.add_parser("bench", parents=[common],
                       help="run a benchmark (figures and ratios against a same-run baseline)")
    p.add_argument("name", nargs="?", help="benchmark name (see --list)")
    p.add_argument("--list", action="store_true", help="list the benchmarks")
    p.add_argument("--repeats", type=int, help="timed repetitions (default: the benchmark's own)")
    p.set_defaults(func=run)


def render(result: dict) -> str:
    lines = [f"bench {result['bench']} on {result['machine']}"]
    for f in result["figures"]:
        lines.append(f"  {f['name']}: median {f['median']:.4g} {f['unit']} "
                     f"(min {f['min']:.4g}, max {f['max']:.4g}, n={f['n']})")
    for r in result["ratios"]:
        target = f" (target {r['target']:g}: {'pass' if r.get('pass') else 'MISS'})" if "target" in r else ""
        lines.append(f"  {r['name']}: {r['value']:.4g}{target}")
    return "\n".join(lines)


def run(args) -> Output:
    from planner.bench import bench_names, get_bench

    if args.list or not args.name:
        names = bench_names()
        return Output({"benches": [{"name": n, "summary": s} for n, s in names.items()]},
                      "\n".join(f"{n:16s} {s}" for n, s in names.items()) or "no benchmarks yet")
    module = get_bench(args.name)
    result = module.run(repeats=args.repeats, progress_factory=lambda total, label: Progress(total, label))
    return Output(result, render(result))
