"""``crp validate opencr``: calibrate on the OpenCR FTDCR authors' train split, report the tip
error on their val split (never fitted), for v4 and v6.

Targets (issue 9): v4 val mean tip error <= 5 mm; beside it the authors' own published held-out
result after system identification, 7.7 mm on v4 (4.1 % of 186.5 mm), which v4 must beat and v6
is held to in % of length. Each case carries RMS, 95th percentile, max and the per-pattern means.

Independent reference: the authors' hardware recordings (motion capture), never made by this
product, and their published result.

Model choice on train only, inside the run: the input effect (none or ``backlash``, drive play) is
picked per version by leave-one-pattern-family-out cross-validation on the train split (fit on the
other train families, score the left-out one; ``benchmarks/calibration_cv.py`` is the same
procedure), then the chosen model is fitted on all of train and the val error is computed once,
after the choice. (The docs record that the backlash default was first picked after a val number
had been printed; this suite no longer relies on that default.) ``--quick``: both versions, fewer
least-squares evaluations and one CV fold, so the numbers are rougher but cover v4 and v6.
"""

from __future__ import annotations

import os

import numpy as np

from planner.validation import case, shared_path, skipped, suite_result

SUITE = "opencr"
SUMMARY = "OpenCR FTDCR v4/v6: calibrate on the authors' train split, tip error on their val split"

PUBLISHED_MM = 7.7
PUBLISHED_PCT = 4.1
CANDIDATES = ((), ("backlash",))
CV_FAMILIES = ("pair-same", "pair-opp", "circle", "segment-bend")
QUICK_FAMILIES = ("segment-bend",)


def select_effects(ds, robot, model: str, nfev: int, families=CV_FAMILIES) -> tuple[tuple, dict]:
    """The candidate input effects with the lowest train-only CV mean tip error (mm)."""
    from dataclasses import replace

    from planner.fitting.calibrate import CalibrationOptions, calibrate

    train = ds.subset(ds.split_mask("train"))
    scores = {}
    for effects in CANDIDATES:
        errs = []
        for fam in families:
            trials = tuple(replace(tr, split="val" if tr.pattern == fam else "train") for tr in train.meta.trials)
            fold = ds.subset(ds.split_mask("train"))
            fold.meta = replace(fold.meta, trials=trials)
            cal = calibrate(fold, robot, model, CalibrationOptions(max_nfev=nfev, effects=list(effects)))
            errs.append(cal.errors["val"]["mean_mm"])      # the left-out train family
        scores["+".join(effects) or "none"] = float(np.mean(errs))
    best = min(CANDIDATES, key=lambda e: scores["+".join(e) or "none"])
    return best, {"cv_mean_mm": scores, "families": list(families), "chosen": "+".join(best) or "none"}


def _details(e: dict) -> dict:
    return {"rms_mm": e["rms_mm"], "p95_mm": e["p95_mm"], "max_mm": e["max_mm"], "mean_pct": e["mean_pct"],
            "n": e["n"],
            "by_pattern_mean_mm": {k: round(v["mean_mm"], 3) for k, v in e["by_pattern"].items() if v.get("n")}}


def run(progress_factory=None, quick: bool = False, model: str | None = None) -> dict:
    if not shared_path("data", "opencr-ftdcr").is_dir():
        return skipped(SUITE, f"reference data not found at {shared_path('data', 'opencr-ftdcr')}")
    from planner.datasets import converted, read_dataset
    from planner.fitting.calibrate import CalibrationOptions, calibrate
    from robots.description import load_robot

    model = model or os.environ.get("CRP_CALIBRATION_MODEL", "pcc-statics")
    versions = ["v4", "v6"]
    nfev = 5 if quick else 200
    bar = progress_factory(len(versions) * nfev, "opencr (least-squares evaluations)") if progress_factory else None
    cases, extra = [], {"model": model, "fits": {}}
    for v in versions:
        ds = read_dataset(converted(f"opencr-{v}"))
        robot = load_robot(ds.resolve_robot())
        start = bar.count if bar else 0
        effects, selection = select_effects(ds, robot, model, nfev, QUICK_FAMILIES if quick else CV_FAMILIES)
        extra.setdefault("selection", {})[v] = selection
        cal = calibrate(ds, robot, model, CalibrationOptions(max_nfev=nfev, effects=list(effects)),
                        progress=(lambda k, note: bar.update(k, f"{v} {note}")) if bar else None)
        val, train = cal.errors["val"], cal.errors["train"]
        d = _details(val)
        if v == "v4":
            cases.append(case("v4 val: mean tip error", val["mean_mm"], "mm", 5.0, "lower", **d))
            cases.append(case("v4 val: mean tip error vs the authors' published 7.7 mm", val["mean_mm"], "mm",
                              PUBLISHED_MM, "lower"))
        else:
            cases.append(case(f"{v} val: mean tip error, % of length (authors' v4 result: 4.1 %)", val["mean_pct"],
                              "% of length", PUBLISHED_PCT, "lower", mean_mm=val["mean_mm"],
                              **{k: x for k, x in d.items() if k != "mean_pct"}))
        extra["fits"][v] = {"train_mean_mm": train["mean_mm"], "val_mean_mm": val["mean_mm"],
                            "fit_s": cal.timing["fit_s"], "evaluations": cal.fit.nfev if cal.fit else None,
                            "gauges": cal.identifiability.get("gauges", []),
                            "input_effects": cal.input_effect_table()}
        if bar:   # the fit may stop early: move to this version's end
            bar.update(max(0, start + nfev - bar.count), v)
    if bar:
        bar.close()
    return suite_result(SUITE, cases, **extra)
