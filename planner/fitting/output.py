"""What a calibration leaves behind: the calibrated description (valid TOML that loads with
``load_robot``) with its ``.calibration.json`` sidecar, reading them back for prediction, the
held-out path plot and the error table ``crp calibrate`` prints."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from planner.datasets.format import Dataset
from planner.errors import RequestError
from planner.fitting.calibrate import HELD_OUT, Calibration, model_for
from planner.fitting.inputs import InputEffects


def _toml_value(v: Any) -> str:
    from planner.datasets.format import _toml_value as tv

    return tv(v)


def description_to_toml(raw: dict, header: list[str]) -> str:
    """A robot description table -> TOML text (None values dropped: they are the defaults)."""
    lines = [f"# {h}" for h in header]
    scalars = {k: v for k, v in raw.items() if not isinstance(v, (dict, list)) or (isinstance(v, list) and
               not (v and isinstance(v[0], dict)))}
    for k, v in scalars.items():
        if v is not None:
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in raw.items():
        if isinstance(v, dict):
            items = {a: b for a, b in v.items() if b is not None}
            if not items:
                continue
            lines += ["", f"[{k}]"] + [f"{a} = {_toml_value(b)}" for a, b in items.items()]
    for k, v in raw.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines += ["", f"[[{k}]]"] + [f"{a} = {_toml_value(b)}" for a, b in item.items() if b is not None]
    return "\n".join(lines) + "\n"


def write_calibrated(cal: Calibration, out: str | Path) -> dict:
    """Write the calibrated description (valid TOML, loads with ``load_robot``) and, beside it,
    ``<stem>.calibration.json`` with the model, the parameters that do not fit the description's
    schema (pass them as ``params=`` with the new description), the registration and the errors."""
    from planner.fileio import atomic_write_json, atomic_write_text
    from robots.description import load_robot

    out = Path(out)
    if out.suffix != ".toml":
        raise RequestError(f"--out {out}: expected a .toml file name")
    raw, rest = cal.model.calibrated_description(cal.params)
    raw = dict(raw)
    raw["name"] = f"{cal.robot.name}-calibrated"
    raw["description"] = f"{cal.robot.description} (calibrated: {cal.model_name} on {Path(cal.dataset).name})"
    sidecar = out.with_name(out.stem + ".calibration.json")
    held = {k: v for k, v in cal.errors.items() if k in HELD_OUT}
    header = [f"calibrated by `crp calibrate` (model {cal.model_name}) on the train split of {cal.dataset}",
              f"train mean tip error {cal.errors.get('train', {}).get('mean_mm', float('nan')):.3g} mm"]
    header += [f"{k} (held out) mean tip error {v.get('mean_mm', float('nan')):.3g} mm" for k, v in held.items()]
    header += [f"model parameters the schema has no place for, and the registration: {sidecar.name}"]
    text = description_to_toml(raw, header)
    atomic_write_text(out, text)
    load_robot(out)   # it must load
    plain = {k: (np.asarray(v).tolist()) for k, v in rest.items()}
    atomic_write_json(sidecar, {"format": "crp-calibration/1", "robot": out.name, "model": cal.model_name,
                                "params": plain, "registration": cal.registration(), "errors": cal.errors,
                                "fitted": cal.fitted,
                                "params_for_original_robot": {k: np.asarray(v).tolist() for k, v in cal.params.items()},
                                "original_robot": cal.robot.name,
                                "input_effects": cal.input_effect_table()})
    return {"robot": str(out), "calibration": str(sidecar)}


def load_calibrated(path: str | Path, model_options: dict | None = None) -> Calibration:
    """Read back a calibrated description + sidecar as a :class:`Calibration` (for prediction)."""
    import json

    from robots.description import load_robot

    path = Path(path)
    sidecar = path.with_name(path.stem + ".calibration.json")
    data = json.loads(sidecar.read_text())
    robot = load_robot(path)
    model = model_for(robot, data["model"], **(model_options or {}))
    specs = model.parameters()
    params = {n: np.asarray(specs[n].nominal, dtype=float) for n in specs}
    params.update({k: np.asarray(v, dtype=float) for k, v in data["params"].items()})
    reg = data["registration"]
    inputs, values = InputEffects.from_table(data.get("input_effects") or {}, model.actuation)
    return Calibration(data["model"], robot, model, params, data.get("fitted", []), np.asarray(reg["rotation"]),
                       np.asarray(reg["translation_m"]), dict(reg["marker_offset_correction_m"]), errors=data["errors"],
                       inputs=inputs, input_params=values)


def plot_paths(cal: Calibration, ds: Dataset, path: str | Path, split: str | None = None, max_trials: int = 12) -> Path:
    """PNG: predicted vs measured tip paths of the held-out trials (one panel per trial, the
    measurement frame's two axes of largest spread), plus the error over the samples."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from planner.fileio import atomic_savefig

    if split is None:
        split = next((s for s in HELD_OUT if ds.split_mask(s).any()), "train")
    mask = ds.split_mask(split)
    sub = ds.subset(mask)
    pred = cal.predict(sub)[:, 0]
    meas = sub.positions()[:, 0]
    spread = np.nanstd(meas, axis=0)
    ax_a, ax_b = np.argsort(-spread)[:2]
    trials = sub.trial_ids()
    pick = np.unique(np.linspace(0, len(trials) - 1, min(max_trials, len(trials))).round().astype(int))
    chosen = [trials[i] for i in pick]
    cols = 4
    rows = int(math.ceil(len(chosen) / cols)) + 1
    fig = plt.figure(figsize=(4 * cols, 3.6 * rows))
    names = "xyz"
    for k, tid in enumerate(chosen):
        ax = fig.add_subplot(rows, cols, k + 1)
        sel = np.array([str(t) == tid for t in sub.trial])
        ax.plot(meas[sel, ax_a] * 1e3, meas[sel, ax_b] * 1e3, "k.-", ms=3, lw=0.8, label="measured")
        ax.plot(pred[sel, ax_a] * 1e3, pred[sel, ax_b] * 1e3, "r.-", ms=3, lw=0.8, label="predicted")
        e = np.linalg.norm(pred[sel] - meas[sel], axis=1) * 1e3
        ax.set_title(f"{tid[-28:]}\nmean {np.nanmean(e):.1f} mm", fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
        if k == 0:
            ax.legend(fontsize=7)
        ax.set_xlabel(f"{names[ax_a]} (mm)", fontsize=7)
        ax.set_ylabel(f"{names[ax_b]} (mm)", fontsize=7)
    ax = fig.add_subplot(rows, 1, rows)
    e = np.linalg.norm(pred - meas, axis=1) * 1e3
    ax.plot(e, lw=0.7)
    ax.set_xlabel(f"{split} sample")
    ax.set_ylabel("tip error (mm)")
    ax.set_title(f"{cal.model_name} on {cal.robot.name}, {split}: mean {np.nanmean(e):.2f} mm, "
                 f"p95 {np.nanpercentile(e, 95):.2f} mm", fontsize=9)
    fig.tight_layout()
    out = atomic_savefig(fig, path, dpi=90)
    plt.close(fig)
    return out


def error_table(errors: dict) -> str:
    lines = []
    for split, e in errors.items():
        if not e.get("n"):
            continue
        lines.append(f"{split:6s} n={e['n']:5d}  mean {e['mean_mm']:6.2f} mm ({e['mean_pct']:.2f} %)  "
                     f"rms {e['rms_mm']:6.2f}"
                     f"  p95 {e['p95_mm']:6.2f}  max {e['max_mm']:6.2f} mm")
        for pat, s in e.get("by_pattern", {}).items():
            if s.get("n"):
                lines.append(f"         {pat:28s} n={s['n']:5d} mean {s['mean_mm']:6.2f}  p95 {s['p95_mm']:6.2f}  "
                             f"max {s['max_mm']:6.2f} mm")
    return "\n".join(lines)
