"""The noise floor: the error a perfect model would still show, from repeated measurements of the
same state, never from a model fit when the data allow.

1. **holds** (commands held for >= 3 samples). Tracker noise is often coloured (filtered: AR(1)
   along the sample stream), and plain differences along a hold then see only its fast part (0.55
   of sigma at phi = 0.6). Where the holds are long (>= 6 samples after the first, which a tracker
   lagging by up to one sample still sees moving), each coordinate of each hold is modelled as a
   quadratic drift (creep) plus AR(1) noise, and phi and the variance are estimated by restricted
   maximum likelihood pooled over the holds (the drift profiled out, so short holds give no bias).
   Otherwise second differences of each coordinate along a hold (they cancel a steady pose and a
   linear drift, leaving 6 sigma^2 of white noise), robust (median absolute deviation) so that a
   single tracking glitch does not inflate it: an under-estimate when the noise is coloured;
2. **replicates** (the same command at other times, approached the same way, same mount): half the
   variance of their differences (this includes repeatability, so it is an upper bound);
3. otherwise the **residual roughness** of the nominal fit: second differences of the residuals
   along each trial (a smooth model error largely cancels), marked as a fallback.

The floor is the root-mean-square 3-D marker error: sqrt(sigma_x^2 + sigma_y^2 + sigma_z^2). The
output says how it was obtained (``how``, and ``autocorrelation`` for the holds).
"""

from __future__ import annotations

import numpy as np

from planner.diagnosis.context import MATCH_TOL, Prepared

PHI_GRID = np.linspace(0.0, 0.9, 37)   # AR(1) coefficients the holds' likelihood is profiled over
MIN_HOLD = 6                            # samples (after the first) for a hold to enter the likelihood
MIN_SERIES = 12                         # hold coordinates needed for the likelihood estimate


def _mad_sigma(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    if x.size < 5:
        return float("nan")
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _reml_ar1(series: list[tuple[int, np.ndarray]], coords: int) -> tuple[float, np.ndarray]:
    """(phi, variance per coordinate) of AR(1) noise around a quadratic drift, by restricted maximum
    likelihood over ``series`` ((coordinate, samples) pairs), phi on :data:`PHI_GRID`."""
    best = (-np.inf, 0.0, np.full(coords, np.nan))
    for phi in PHI_GRID:
        ss, dof = np.zeros(coords), np.zeros(coords)
        logdet = 0.0
        for c, y in series:
            t = np.arange(len(y), dtype=float)
            Si = np.linalg.inv(phi ** np.abs(t[:, None] - t[None, :]))
            X = np.c_[np.ones_like(t), t, t * t]
            A = X.T @ Si @ X
            r = Si @ y
            ss[c] += y @ r - r @ X @ np.linalg.solve(A, X.T @ r)
            dof[c] += len(y) - 3
            logdet += (len(y) - 1) * np.log(1.0 - phi * phi) + np.linalg.slogdet(A)[1]
        used = dof > 0
        var = np.where(used, ss / np.maximum(dof, 1), np.nan)
        ll = -0.5 * (logdet + np.sum(dof[used] * np.log(var[used])))
        if ll > best[0]:
            best = (ll, float(phi), var)
    return best[1], best[2]


def from_holds(prep: Prepared, rows_allowed: np.ndarray | None = None) -> tuple[float, int, float | None]:
    """(floor, samples used, noise autocorrelation phi or None for the white-noise estimate)."""
    Y = prep.ds.positions()                       # (N, M, 3)
    M = Y.shape[1]
    allowed = np.ones(len(Y), dtype=bool) if rows_allowed is None else np.isin(np.arange(len(Y)), rows_allowed)
    runs = [(a, b) for a, b in prep.hold_runs if allowed[a:b].all()]
    series = [(3 * m + ax, y[np.isfinite(y)]) for a, b in runs if b - a - 1 >= MIN_HOLD
              for m in range(M) for ax in range(3) for y in [Y[a + 1:b, m, ax]]]
    series = [(c, y) for c, y in series if len(y) >= MIN_HOLD]
    if len(series) >= MIN_SERIES:
        phi, var = _reml_ar1(series, 3 * M)
        per_marker = np.nansum(var.reshape(M, 3), axis=1)
        return float(np.sqrt(np.nanmean(per_marker))), int(sum(len(y) for _, y in series)), phi
    diffs = [Y[a + 2:b] - 2 * Y[a + 1:b - 1] + Y[a:b - 2] for a, b in runs]
    if not diffs:
        return float("nan"), 0, None
    d = np.concatenate(diffs)                      # (K, M, 3)
    sig = np.array([[_mad_sigma(d[:, m, a]) for a in range(3)] for m in range(d.shape[1])]) / np.sqrt(6.0)
    return float(np.sqrt(np.nanmean(np.sum(sig ** 2, axis=1)))), int(d.shape[0]), None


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
    h, nh, phi = from_holds(prep)
    r, nr = from_replicates(prep)
    cands = {"holds": {"value_m": h, "n": nh, "autocorrelation": phi}, "replicates": {"value_m": r, "n": nr}}
    if residuals is not None and rows is not None:
        f, nf = from_residuals(prep, residuals, rows)
        cands["residual_roughness"] = {"value_m": f, "n": nf}
    if np.isfinite(h) and nh >= 20:
        method, value, n = "holds", h, nh
    elif np.isfinite(r) and nr >= 20:
        method, value, n = "replicates", r, nr
    elif "residual_roughness" in cands and np.isfinite(cands["residual_roughness"]["value_m"]):
        method, value, n = ("residual_roughness", cands["residual_roughness"]["value_m"],
                            cands["residual_roughness"]["n"])
    else:
        method, value, n = "none", float("nan"), 0
    clean = {k: {**v, "value_m": (None if not np.isfinite(v["value_m"]) else v["value_m"])} for k, v in cands.items()}
    how = HOW[method] if method != "holds" else HOW["holds" if phi is not None else "holds_white"].format(phi=phi)
    return {"value_m": value, "method": method, "n": n, "candidates": clean, "how": how}


#: how each floor was obtained, in the report's words
HOW = {"holds": "AR(1) noise around a quadratic drift along each long hold, restricted maximum likelihood "
                "(phi = {phi:.2f})",
       "holds_white": "robust second differences along the holds, white noise assumed (no hold long enough "
                      "to estimate its autocorrelation: an under-estimate if the noise is coloured)",
       "replicates": "half the variance of differences between replicate commands (an upper bound: it "
                     "includes repeatability)",
       "residual_roughness": "second differences of the nominal fit's residuals along each trial (an upper "
                             "bound when the model error varies quickly)",
       "none": "no estimate"}
