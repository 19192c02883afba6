"""``crp validate armlab``: calibrate on the train lines of the ARM-Lab 3-cable grid, report the tip
error on the held-out lines (interleaved blocks of whole sweep lines, see
:mod:`planner.datasets.armlab` and ``docs/datasets.md``).

Independent reference: the ARM-Lab group's measured grid (tracker positions of the real robot).

The issue names no number for this robot; the targets are ours and stated here: held-out mean tip
error <= 5 mm (the OpenCR bar) and held-out / train mean error <= 1.25 (the fit carries over to
grid regions it never saw)."""

from __future__ import annotations

import os

from planner.validation import case, shared_path, skipped, suite_result

SUITE = "armlab"
SUMMARY = "ARM-Lab 3-cable grid: calibrate on train sweep lines, tip error on held-out interleaved blocks"


TRAIN_STRIDE = 3


UNKNOWN_GEOMETRY = ("axial_stiffness_scale", "routing_radius_scale", "axial_scale", "tendon_offset_scale")


def _fit_names(robot, model_name: str) -> list[str]:
    from planner.fitting.calibrate import default_fit_names, model_for

    m = model_for(robot, model_name)
    names = default_fit_names(m)
    return names + [n for n in UNKNOWN_GEOMETRY if n in m.parameters() and n not in names]


def run(progress_factory=None, quick: bool = False, model: str | None = None) -> dict:
    if not (shared_path("data", "armlab-3cable") / "Dataset.txt").is_file():
        return skipped(SUITE, f"reference data not found at {shared_path('data', 'armlab-3cable')}")
    from planner.datasets import converted, read_dataset
    from planner.fitting.calibrate import CalibrationOptions, calibrate, thin_train
    from robots.description import load_robot

    model = model or os.environ.get("CRP_CALIBRATION_MODEL", "pcc-statics")
    nfev = 15 if quick else 200
    bar = progress_factory(nfev, "armlab (least-squares evaluations)") if progress_factory else None
    ds = read_dataset(converted("armlab"))
    if quick:   # every fourth line, same split rule
        keep = set(ds.trial_ids()[::4])
        ds = ds.subset([str(t) in keep for t in ds.trial])
    # fit on every third sample of each train line (the grid steps 0.1 mm of cable: neighbours carry
    # the same information); every held-out sample is evaluated
    ds = ds.subset(thin_train(ds, TRAIN_STRIDE))
    robot = load_robot(ds.resolve_robot())
    # nothing about this robot is published: its axial stiffness and routing radius are fitted too
    fitted = _fit_names(robot, model)
    cal = calibrate(ds, robot, model, CalibrationOptions(fit_names=fitted, max_nfev=nfev),
                    progress=(lambda k, note: bar.update(k, note)) if bar else None)
    test, train = cal.errors["test"], cal.errors["train"]
    detail = {"rms_mm": test["rms_mm"], "p95_mm": test["p95_mm"], "max_mm": test["max_mm"], "n": test["n"],
              "mean_pct_of_assumed_length": test["mean_pct"],
              "by_pattern_mean_mm": {k: round(v["mean_mm"], 3) for k, v in test["by_pattern"].items() if v.get("n")}}
    cases = [case("held-out lines: mean tip error", test["mean_mm"], "mm", 5.0, "lower", **detail),
             case("held-out / train mean tip error", test["mean_mm"] / train["mean_mm"], "1", 1.25, "lower",
                  train_mean_mm=train["mean_mm"])]
    if bar:
        bar.update(nfev)
        bar.close()
    return suite_result(SUITE, cases, model=model, fit_s=cal.timing["fit_s"], fitted=fitted,
                        split="held out: sweep lines whose outer value // 10 is 1, 4 or 7 (30 % of the grid); "
                              f"fit on every {TRAIN_STRIDE}rd sample of the other lines",
                        gauges=cal.identifiability.get("gauges", []),
                        params={k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in cal.params.items()})
