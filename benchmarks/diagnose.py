"""Diagnosis benchmark (same as `crp bench diagnose --json`). Run: python benchmarks/diagnose.py"""

import json

from planner.bench.benches.diagnose import run
from planner.progress import Progress

if __name__ == "__main__":
    print(json.dumps(run(progress_factory=lambda total, label: Progress(total, label)), indent=1))
