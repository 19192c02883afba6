"""Calibration benchmark (same as `crp bench calibrate --json`): one full calibration on the OpenCR
FTDCR v4 train split and per-sample prediction time, beside scipy least_squares over a shooting
model measured in the same run. Run: python benchmarks/calibrate.py"""

import json

from planner.bench.benches.calibrate import run
from planner.progress import Progress

if __name__ == "__main__":
    print(json.dumps(run(progress_factory=lambda total, label: Progress(total, label)), indent=1))
