"""PRB / subsegment / S-shape statics beside the Cosserat rod (same as `crp bench prbm --json`).
Run: python benchmarks/prbm.py"""

import json

from planner.bench.benches.prbm import run

if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
