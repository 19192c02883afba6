"""Cosserat dynamics benchmark (same as `crp bench dynamics --json`): per-step inverse dynamics and
forward simulation of seed 001's 20 s circle at 100 Hz beside scipy shooting steps.
Run: python benchmarks/dynamics.py"""

import json

from planner.bench.benches.dynamics import run

if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
