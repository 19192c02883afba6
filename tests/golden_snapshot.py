"""Behaviour snapshot for refactors that must not change behaviour (issue 13).

``python tests/golden_snapshot.py record`` plans a fixed set of requests (the six seed 001
presets with the Cosserat planner, and the circle with PRB and constant curvature) and writes
their trajectory checksums and per-channel sums to ``tests/golden/plans.json``;
``tests/test_behaviour_golden.py`` plans them again and compares. ``compare-validate A.json
B.json`` compares every number of two ``crp validate --all --json`` outputs (timings excluded).

The reference is the code before the change, recorded from a checkout of that commit; it is not
an independent reference of the physics (the validation suites are), only of "nothing moved".
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).with_name("golden") / "plans.json"
PRESETS = ("horizontal", "vertical", "diagonal", "circle", "square", "s-shape")
# (name, request) -- reduced waypoints and rate keep the default test set fast
REQUESTS = [(f"cosserat-{p}", {"robot": "seed001-tdcr", "path": p, "waypoints": 41, "rate": 50.0})
            for p in PRESETS] + [
    ("prbm-circle", {"robot": "seed001-tdcr", "path": "circle", "model": "prbm", "waypoints": 21, "rate": 50.0}),
    ("cc-circle", {"robot": "seed001-tdcr", "path": "circle", "model": "cc", "waypoints": 41, "rate": 50.0}),
]
TIMING_KEYS = {"seconds", "elapsed_s", "wall_s", "time_s", "duration_s", "started", "finished"}


def plan_one(request: dict) -> dict:
    from planner.pipeline import plan
    from planner.request import PlanRequest

    traj = plan(PlanRequest.from_dict(request))
    sums = {}
    for key in ("positions", "efforts", "tip_predicted"):
        a = getattr(traj, key)
        if a is not None:
            sums[key] = [float(x) for x in np.nansum(np.asarray(a, dtype=float), axis=0)]
    return {"checksum": traj.checksum(), "samples": int(len(traj.time)), "duration": traj.duration, "sums": sums}


def record() -> None:
    out = {name: plan_one(req) for name, req in REQUESTS}
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN} ({len(out)} plans)")


def numbers(obj, prefix=""):
    """Flatten a JSON value into (path, number) pairs, timings left out."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k in TIMING_KEYS or k.endswith("_s") and "time" in k:
                continue
            yield from numbers(v, f"{prefix}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from numbers(v, f"{prefix}[{i}]")
    elif isinstance(obj, bool) or obj is None or isinstance(obj, str):
        yield prefix, obj
    elif isinstance(obj, (int, float)):
        yield prefix, float(obj)


def compare_validate(a_path: str, b_path: str, rtol: float = 1e-6) -> int:
    a = dict(numbers(json.loads(Path(a_path).read_text())))
    b = dict(numbers(json.loads(Path(b_path).read_text())))
    diffs = []
    for key in sorted(set(a) | set(b)):
        if "seconds" in key or "elapsed" in key:
            continue
        x, y = a.get(key, "<missing>"), b.get(key, "<missing>")
        if isinstance(x, float) and isinstance(y, float):
            if not (math.isclose(x, y, rel_tol=rtol, abs_tol=1e-12) or (math.isnan(x) and math.isnan(y))):
                diffs.append((key, x, y))
        elif x != y:
            diffs.append((key, x, y))
    for key, x, y in diffs:
        print(f"{key}: {x!r} -> {y!r}")
    print(f"{len(diffs)} differences in {len(set(a) | set(b))} values")
    return 1 if diffs else 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["record"]:
        record()
    elif sys.argv[1:2] == ["compare-validate"]:
        sys.exit(compare_validate(*sys.argv[2:4]))
    else:
        sys.exit(__doc__)
