"""Planning benchmark (same as `crp bench plan --json`). Run: python benchmarks/plan.py"""

import json

from planner.bench.benches.plan import run

if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
