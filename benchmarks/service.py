"""Service benchmark (same as `crp bench service --json`). Run: python benchmarks/service.py"""

import json

from planner.bench.benches.service import run

if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
