"""The whole diagnosis: detect -> identify -> verdict and localise -> report (see ``docs/diagnosis.md``)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from planner.datasets.format import Dataset, DatasetError, read_dataset
from planner.diagnosis.context import Prepared, check_dataset, prepare
from planner.diagnosis.fit import Fitter, Stage
from planner.diagnosis.identify import greedy
from planner.diagnosis.localise import localise
from planner.diagnosis.noise import noise_floor
from planner.diagnosis.report import assemble
from planner.diagnosis.split import split_rows, split_trials
from planner.diagnosis.verdict import judge
from planner.errors import RequestError
from planner.fitting.kernels import make_kernel
from robots.effects import EFFECTS, get_effect

FORMAT = "crp-diagnosis/1"
#: the diagnosis's own assumption (the kernel lists the model's): memory effects need a start state
TRIALS_FROM_REST = {"what": "every trial starts from rest (the command at rest, no stored play, friction or creep)",
                    "why": "the dataset records no state before its first sample",
                    "changes": "a trial that starts loaded shows its first samples as hysteresis or creep"}


@dataclass
class Diagnosis:
    """The result: ``data`` is the crp-diagnosis/1 object; the rest feeds the report."""

    data: dict
    prep: Prepared
    fitter: Fitter
    stages: list[Stage]
    tried: list
    residuals: dict = field(default_factory=dict)   # (stage index, split) -> residuals


def _null(total: int, label: str):
    from planner.progress import null_progress

    return null_progress(total, label)


def diagnose(data: str | Path | Dataset, robot: str | None = None, model: str | None = None,
             with_effects: list[str] | tuple = (), progress_factory: Callable | None = None) -> Diagnosis:
    from robots.description import load_robot

    t_start = time.perf_counter()
    ds = data if isinstance(data, Dataset) else read_dataset(data)
    robot_obj = load_robot(robot or ds.resolve_robot())
    actuation = ds.meta.actuation
    declared = []
    for name in with_effects:
        if name not in EFFECTS:
            raise RequestError(f"--with {name}: unknown effect; effects: {', '.join(EFFECTS)}")
        declared.append(get_effect(name))
    prep = prepare(ds, robot_obj, actuation)
    for e in declared:
        why = e.applicable(prep.ctx)
        if why:
            raise RequestError(f"--with {e.name}: {why}")
    assignment, how = split_trials(prep)
    rows = split_rows(prep, assignment)
    stations = sorted({float(m.s) for m in ds.meta.markers} | set(robot_obj.stations) - {0.0})
    kernel = make_kernel(robot_obj, actuation, stations, model)
    check_dataset(ds, robot_obj, kernel)
    warnings = []
    if prep.features.get("trials_cut_into_pieces"):
        warnings.append(f"the dataset has fewer than 3 trials: each run was cut into contiguous pieces treated as "
                        f"trials ({len(prep.trials)} pieces), each assumed to start from rest")
    if ds.loads is not None and np.any(np.abs(ds.loads[:, :3]) > 0):
        warnings.append(f"the dataset's external loads (load_fx/fy/fz) are not modelled by '{kernel.name}': their "
                        "effect shows as part of the gap")
    candidates, skipped = [], {}
    for name in EFFECTS:
        if name in with_effects:
            continue
        e = get_effect(name)
        why = e.applicable(prep.ctx)
        if why:
            skipped[name] = why
        else:
            candidates.append(e)
    total = 2 + 3 * (2 * len(candidates) + 1) + 2
    progress = (progress_factory or _null)(total, "diagnose")
    fitter = Fitter(prep, kernel, rows, progress=lambda k, note="": progress.update(k, note))
    x0 = fitter.start(declared)
    nominal = fitter.fit(declared, x0, max_nfev=60, label="nominal fit")
    r_train = fitter.residuals(nominal, "train")
    floor = noise_floor(prep, r_train, rows["train"])
    fl = floor["value_m"]
    if floor["method"] == "residual_roughness":
        warnings.append("no holds or replicate commands: the noise floor is the roughness of the nominal fit's "
                        "residuals along each trial (an upper bound when the model error varies quickly)")
    if not np.isfinite(fl) or fl <= 0:
        raise DatasetError("cannot estimate a noise floor: no holds, no replicate commands "
                           "and too few samples per trial")
    stages, tried = greedy(fitter, nominal, candidates, fl,
                           progress=lambda k, note="": progress.update(k, note))
    progress.close()
    res = {}
    for k, st in enumerate(stages):
        for split in ("train", "val", "test"):
            res[(k, split)] = fitter.residuals(st, split)
    verdict = judge(prep, stages, res, floor, list(declared) + list(candidates), skipped)
    final_k = len(stages) - 1
    localization = localise(fitter, stages[0], res[(0, "val")], res[(0, "test")], drift=True)
    remaining = localise(fitter, stages[-1], res[(final_k, "val")], res[(final_k, "test")], drift=False) \
        if final_k > 0 else None
    data_out = assemble(prep, fitter, stages, tried, res, floor, how, assignment, skipped, declared, kernel, verdict,
                        localization, remaining, seconds=time.perf_counter() - t_start)
    data_out["warnings"] = warnings
    data_out["assumptions"] = kernel.assumptions() + [TRIALS_FROM_REST]
    return Diagnosis(data_out, prep, fitter, stages, tried, res)
