"""Cosserat statics benchmark (same as `crp bench statics --json`). Run: python benchmarks/statics.py"""

import json

from planner.bench.benches.statics import run

if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
