"""Pneumatic soft-segment benchmark (same as `crp bench soft --json`). Run: python benchmarks/soft.py"""

import json

from planner.bench.benches.soft import run

if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
