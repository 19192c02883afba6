"""ROS 2 bag benchmark (same as `crp bench ros --json`). Run: python benchmarks/ros.py"""

import json

from planner.bench.benches.ros import run

if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
