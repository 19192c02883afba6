"""What a dataset can tell before any model: ranges, a noise floor, the spread at near-zero command
and the loading/unloading gap at matched commands, plus an overview plot. Used by
``crp dataset check`` / ``plot`` and reported in ``docs/datasets.md``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.datasets.format import Dataset


def _trial_rows(ds: Dataset) -> list[np.ndarray]:
    return [np.flatnonzero(ds.trial == tid) for tid in ds.trial_ids()]


def command_direction(ds: Dataset) -> np.ndarray:
    """Per sample: +1 while the command magnitude grows (loading), -1 while it shrinks, 0 at rest."""
    mag = np.linalg.norm(ds.act, axis=1)
    out = np.zeros(len(ds))
    for rows in _trial_rows(ds):
        if rows.size > 1:
            out[rows] = np.sign(np.gradient(mag[rows]))
    return out


def data_quality(ds: Dataset, matched_tol: float | None = None) -> dict:
    """Noise floor and repeatability figures (mm), per marker where it matters.

    * ``replicates``: consecutive samples of one trial with the same command (to 1e-9): RMS of the
      position difference / sqrt(2) is the noise floor when there are any;
    * ``second_difference``: RMS of p[i+1] - 2 p[i] + p[i-1] / sqrt(6) over runs where the command
      moves along a straight line at even steps (an upper bound of the noise: curvature adds to it);
    * ``near_zero``: samples whose largest |command| is below 3 % of the command range: position
      spread there (slack tendons or hysteresis show up as a wide spread);
    * ``matched_commands``: pairs of samples of one trial, one loading and one unloading, with
      commands within ``matched_tol`` (default 3 % of the range): mean position difference (the
      loading/unloading gap a static model cannot explain)."""
    pos = ds.positions()                                  # (N, M, 3)
    act = ds.act
    span = float(np.nanmax(act) - np.nanmin(act)) or 1.0
    tol = matched_tol if matched_tol is not None else 0.03 * span
    out: dict = {"command_range": [float(np.nanmin(act)), float(np.nanmax(act))], "unit": ds.meta.unit}
    pos_range = np.nanmax(pos, axis=0) - np.nanmin(pos, axis=0)
    out["marker_range_mm"] = {m.name: (pos_range[j] * 1e3).round(2).tolist() for j, m in enumerate(ds.meta.markers)}
    rep, d2 = [], []
    for rows in _trial_rows(ds):
        for a, b in zip(rows[:-1], rows[1:]):
            if np.max(np.abs(act[a] - act[b])) < 1e-9:
                rep.append(pos[b] - pos[a])
        for a, b, c in zip(rows[:-2], rows[1:-1], rows[2:]):
            da, db = act[b] - act[a], act[c] - act[b]
            step = np.linalg.norm(da)
            if step > 0 and np.linalg.norm(db - da) < 0.05 * step:
                d2.append(pos[c] - 2 * pos[b] + pos[a])
    if rep:
        r = np.array(rep)
        out["replicates"] = {"pairs": len(rep), "noise_mm": float(np.sqrt(np.nanmean(np.sum(r**2, axis=2)) / 2) * 1e3)}
    else:
        out["replicates"] = {"pairs": 0, "noise_mm": None}
    if d2:
        r = np.array(d2)
        norms = np.sqrt(np.nansum(r**2, axis=2)).reshape(-1)
        out["second_difference"] = {"triples": len(d2),
                                    "noise_upper_mm": float(np.sqrt(np.nanmean(norms**2) / 6) * 1e3),
                                    "median_mm": float(np.nanmedian(norms) / np.sqrt(6) * 1e3)}
    near = np.max(np.abs(act), axis=1) < 0.03 * span
    if near.sum() >= 3:
        p = pos[near]
        out["near_zero"] = {"samples": int(near.sum()),
                            "std_mm": (np.nanstd(p, axis=0).mean(axis=0) * 1e3).round(3).tolist(),
                            "range_mm": ((np.nanmax(p, axis=0) - np.nanmin(p, axis=0)).mean(axis=0)
                                         * 1e3).round(2).tolist()}
    direction = command_direction(ds)
    gaps = []
    for rows in _trial_rows(ds):
        load = rows[direction[rows] > 0]
        unload = rows[direction[rows] < 0]
        if load.size == 0 or unload.size == 0:
            continue
        dist = np.max(np.abs(act[load][:, None, :] - act[unload][None, :, :]), axis=2)
        for i, j in zip(*np.nonzero(dist < tol)):
            gaps.append(np.nanmean(np.linalg.norm(pos[load[i]] - pos[unload[j]], axis=1)))
    if gaps:
        g = np.array(gaps) * 1e3
        out["matched_commands"] = {"pairs": int(g.size), "tolerance": tol, "mean_gap_mm": float(np.nanmean(g)),
                                   "median_gap_mm": float(np.nanmedian(g))}
    return out


def plot_overview(ds: Dataset, path: str | Path) -> Path:
    """Actuation and marker coordinates over the samples (trial boundaries marked), and the
    workspace seen from the marker's two axes of largest spread."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from planner.fileio import atomic_savefig

    pos = ds.positions()[:, 0] * 1e3
    scale = {"m": 1e3, "N": 1.0, "Pa": 1e-3}[ds.meta.unit]
    unit = {"m": "mm", "N": "N", "Pa": "kPa"}[ds.meta.unit]
    fig = plt.figure(figsize=(16, 9))
    ax1 = fig.add_subplot(3, 3, (1, 2))
    for j in range(ds.n_actuators):
        ax1.plot(ds.act[:, j] * scale, lw=0.6, label=(ds.meta.actuators[j] if ds.meta.actuators else f"act_{j + 1}"))
    ax1.set_ylabel(f"{ds.meta.actuation} ({unit})")
    ax1.legend(ncol=min(9, ds.n_actuators), fontsize=6)
    ax2 = fig.add_subplot(3, 3, (4, 5), sharex=ax1)
    for k, c in enumerate("xyz"):
        ax2.plot(pos[:, k] - np.nanmean(pos[:, k]), lw=0.6, label=f"{ds.meta.markers[0].name} {c} - mean")
    ax2.set_ylabel("marker (mm)")
    ax2.legend(fontsize=6)
    starts = [int(np.flatnonzero(ds.trial == t)[0]) for t in ds.trial_ids()]
    if len(starts) <= 120:
        for s in starts:
            ax1.axvline(s, color="k", lw=0.2)
            ax2.axvline(s, color="k", lw=0.2)
    ax3 = fig.add_subplot(3, 3, (7, 8), sharex=ax1)
    splits = [ds.trial_info(str(t)).split or "-" for t in ds.trial]
    names = sorted(set(splits))
    ax3.plot([names.index(s) for s in splits], ".", ms=1)
    ax3.set_yticks(range(len(names)), names)
    ax3.set_xlabel("sample")
    spread = np.nanstd(pos, axis=0)
    a, b = np.argsort(-spread)[:2]
    ax4 = fig.add_subplot(2, 3, 3)
    ax4.scatter(pos[:, a], pos[:, b], c=np.arange(len(ds)), s=2)
    ax4.set_xlabel(f"{'xyz'[a]} (mm)")
    ax4.set_ylabel(f"{'xyz'[b]} (mm)")
    ax4.set_aspect("equal", adjustable="datalim")
    ax4.set_title("workspace (colour = sample order)", fontsize=9)
    c = 3 - a - b
    ax5 = fig.add_subplot(2, 3, 6)
    ax5.scatter(pos[:, a], pos[:, c], c=np.arange(len(ds)), s=2)
    ax5.set_xlabel(f"{'xyz'[a]} (mm)")
    ax5.set_ylabel(f"{'xyz'[c]} (mm)")
    ax5.set_aspect("equal", adjustable="datalim")
    fig.suptitle(f"{ds.meta.name or ds.path}: {len(ds)} samples, {len(ds.trial_ids())} trials", fontsize=10)
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.06, top=0.94, wspace=0.3, hspace=0.35)
    out = atomic_savefig(fig, path, dpi=80)
    plt.close(fig)
    return out
