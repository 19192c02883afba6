"""Model selection for `crp calibrate` on the train split only: leave one motion-pattern family of
the train trials out, fit on the rest of train, score the left-out family (mean tip error, mm).
The held-out split of the dataset (its `val`) is dropped before anything is fitted.

    .venv/bin/python benchmarks/calibration_cv.py --data opencr-v4 [--effect backlash] [--json]

This is how the defaults of docs/calibration.md were chosen.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

from planner.datasets.format import read_dataset
from planner.datasets.sources import resolve_data
from planner.fitting.calibrate import CalibrationOptions, calibrate
from robots.description import load_robot

FAMILIES = ("pair-same", "pair-opp", "circle", "segment-bend")


def fold(ds, family: str):
    """Train trials only; those of ``family`` become the scored split."""
    train = ds.subset(ds.split_mask("train"))
    trials = tuple(replace(tr, split="val" if tr.pattern == family else "train") for tr in train.meta.trials)
    train.meta = replace(train.meta, trials=trials)
    return train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="opencr-v4")
    ap.add_argument("--effect", action="append", default=[])
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    ds = read_dataset(resolve_data(args.data))
    robot = load_robot(ds.resolve_robot())
    rows = {}
    for family in args.families.split(","):
        t0 = time.perf_counter()
        cal = calibrate(fold(ds, family), robot, options=CalibrationOptions(effects=args.effect))
        rows[family] = {"left_out_mean_mm": cal.errors["val"]["mean_mm"],
                        "train_mean_mm": cal.errors["train"]["mean_mm"],
                        "input_effects": cal.input_effect_table(), "seconds": time.perf_counter() - t0}
        if not args.json:
            print(f"{family:14s} left out {rows[family]['left_out_mean_mm']:.3f} mm  "
                  f"(train {rows[family]['train_mean_mm']:.3f})"
                  f"  {rows[family]['input_effects']}", flush=True)
    cv = float(np.mean([r["left_out_mean_mm"] for r in rows.values()]))
    out = {"data": args.data, "effects": args.effect, "cv_mean_mm": cv, "folds": rows}
    print(json.dumps(out, indent=1) if args.json else f"CV mean {cv:.3f} mm")


if __name__ == "__main__":
    main()
