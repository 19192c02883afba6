"""The noise floor: the error a perfect model would still show, from repeated measurements of the
same state, never from a model fit when the data allow.

1. **holds** (commands held for >= 3 samples): second differences of each marker coordinate along a
   hold cancel a steady pose and a linear drift (creep), leaving 6 sigma^2 of white noise; robust
   (median absolute deviation) so that a single tracking glitch does not inflate it;
2. **replicates** (the same command at other times, approached the same way, same mount): half the
   variance of their differences (this includes repeatability, so it is an upper bound);
3. otherwise the **residual roughness** of the nominal fit: second differences of the residuals
   along each trial (a smooth model error largely cancels), marked as a fallback.

The floor is the root-mean-square 3-D marker error: sqrt(sigma_x^2 + sigma_y^2 + sigma_z^2).
"""

from __future__ import annotations

import numpy as np

from planner.diagnosis.context import MATCH_TOL, Prepared


def _mad_sigma(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    if x.size < 5:
        return float("nan")
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def from_holds(prep: Prepared, rows_allowed: np.ndarray | None = None) -> tuple[float, int]:
    Y = prep.ds.positions()                       # (N, M, 3)
    allowed = np.ones(len(Y), dtype=bool) if rows_allowed is None else np.isin(np.arange(len(Y)), rows_allowed)
    diffs = []
    for a, b in prep.hold_runs:
        if not allowed[a:b].all():
            continue
        y = Y[a:b]
        if len(y) >= 3:
            diffs.append(y[2:] - 2 * y[1:-1] + y[:-2])
    if not diffs:
        return float("nan"), 0
    d = np.concatenate(diffs)                      # (K, M, 3)
    sig = np.array([[_mad_sigma(d[:, m, a]) for a in range(3)] for m in range(d.shape[1])]) / np.sqrt(6.0)
    return float(np.sqrt(np.nanmean(np.sum(sig ** 2, axis=1)))), int(d.shape[0])


def from_replicates(prep: Prepared) -> tuple[float, int]:
    from scipy.spatial import cKDTree

    U = prep.ctx.u / prep.ctx.span
    Y = prep.ds.positions()
    branch = np.sign(prep.direction)
    mounts = prep.mount if prep.mount is not None else np.zeros(len(U), dtype=object)
    tree = cKDTree(U)
    pairs = tree.query_pairs(0.25 * MATCH_TOL, output_type="ndarray")
    if len(pairs) == 0:
        return float("nan"), 0
    i, j = pairs[:, 0], pairs[:, 1]
    keep = (prep.trial_index[i] != prep.trial_index[j]) & (branch[i] == branch[j]) & (mounts[i] == mounts[j])
    i, j = i[keep], j[keep]
    if i.size < 10:
        return float("nan"), int(i.size)
    d = (Y[i] - Y[j]).reshape(len(i), -1, 3)
    sig = np.array([[_mad_sigma(d[:, m, a]) for a in range(3)] for m in range(d.shape[1])]) / np.sqrt(2.0)
    return float(np.sqrt(np.nanmean(np.sum(sig ** 2, axis=1)))), int(i.size)


def from_residuals(prep: Prepared, residuals: np.ndarray, rows: np.ndarray) -> tuple[float, int]:
    """Second differences of residuals (N_rows, M, 3) along each trial."""
    tri = prep.trial_index[rows]
    same = (tri[2:] == tri[1:-1]) & (tri[1:-1] == tri[:-2])
    d = (residuals[2:] - 2 * residuals[1:-1] + residuals[:-2])[same]
    if len(d) < 5:
        return float("nan"), 0
    sig = np.array([[_mad_sigma(d[:, m, a]) for a in range(3)] for m in range(d.shape[1])]) / np.sqrt(6.0)
    return float(np.sqrt(np.nanmean(np.sum(sig ** 2, axis=1)))), int(len(d))


def noise_floor(prep: Prepared, residuals: np.ndarray | None = None, rows: np.ndarray | None = None) -> dict:
    """{"value_m", "method", "n", "candidates"}: holds when there are enough, else replicates, else
    residual roughness."""
    h, nh = from_holds(prep)
    r, nr = from_replicates(prep)
    cands = {"holds": {"value_m": h, "n": nh}, "replicates": {"value_m": r, "n": nr}}
    if residuals is not None and rows is not None:
        f, nf = from_residuals(prep, residuals, rows)
        cands["residual_roughness"] = {"value_m": f, "n": nf}
    if np.isfinite(h) and nh >= 20:
        method, value, n = "holds", h, nh
    elif np.isfinite(r) and nr >= 20:
        method, value, n = "replicates", r, nr
    elif "residual_roughness" in cands and np.isfinite(cands["residual_roughness"]["value_m"]):
        method, value, n = "residual_roughness", cands["residual_roughness"]["value_m"], cands["residual_roughness"]["n"]
    else:
        method, value, n = "none", float("nan"), 0
    clean = {k: {"value_m": (None if not np.isfinite(v["value_m"]) else v["value_m"]), "n": v["n"]} for k, v in cands.items()}
    return {"value_m": value, "method": method, "n": n, "candidates": clean}
