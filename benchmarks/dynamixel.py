"""Dynamixel adapter benchmark (same as `crp bench dynamixel --json`). Run: python benchmarks/dynamixel.py"""

import json

from planner.bench.benches.dynamixel import run

if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
