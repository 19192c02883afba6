"""Localise: where the held-out residuals lie. By marker along the body, by motion direction at
matched commands (loading vs unloading, inferred from the command sequence), by command magnitude,
by mount, over time and during holds; the share a rigid transform removes; and how much the
refitted stiffness drifts between partitions of the (non-test) data.
"""

from __future__ import annotations

import math

import numpy as np

from planner.diagnosis.context import Prepared, matched_pairs
from planner.diagnosis.fit import Fitter, Stage
from planner.fitting.predict import EffectModel
from planner.fitting.registration import kabsch
from solvers.identification import Parameter, fit


def _rmse(r: np.ndarray) -> float:
    e2 = np.sum(np.asarray(r, float) ** 2, axis=-1)
    e2 = e2[np.isfinite(e2)]
    return float(math.sqrt(e2.mean())) if e2.size else float("nan")


def _entry(r: np.ndarray) -> dict:
    e2 = np.sum(np.asarray(r, float) ** 2, axis=-1)
    return {"rmse_m": _rmse(r), "n": int(np.isfinite(e2).sum())}


def by_marker(prep: Prepared, r: np.ndarray) -> dict:
    return {m.name: {"s_m": float(m.s), **_entry(r[:, j])} for j, m in enumerate(prep.ds.meta.markers)}


def by_direction(prep: Prepared, rows: np.ndarray, r: np.ndarray, meas: np.ndarray) -> dict:
    moving = prep.moving[rows]
    out = {k: _entry(r[moving == k]) for k in ("loading", "unloading", "hold") if np.any(moving == k)}
    pairs = matched_pairs(prep, rows)
    out["matched_pairs"] = int(len(pairs))
    if len(pairs):
        pos = {int(v): i for i, v in enumerate(rows)}
        a = np.array([pos[i] for i in pairs[:, 0]])
        b = np.array([pos[i] for i in pairs[:, 1]])
        meas_gap = np.linalg.norm(meas[a] - meas[b], axis=-1)
        pred_gap = np.linalg.norm((meas[a] + r[a]) - (meas[b] + r[b]), axis=-1)
        out["hysteresis_measured_m"] = float(np.nanmean(meas_gap))
        out["hysteresis_model_m"] = float(np.nanmean(pred_gap))
        # residual difference between the branches at matched commands: what the model misses
        out["hysteresis_residual_m"] = float(np.nanmean(np.linalg.norm(r[a] - r[b], axis=-1)))
        out["band_vs_load"] = band_vs_load(prep, pairs[:, 0], _marker_mean(meas_gap))
    return out


def _marker_mean(gap: np.ndarray) -> np.ndarray:
    """Mean over the markers of each pair, NaN (silently) where no marker of the pair was seen."""
    seen = np.isfinite(gap).sum(axis=-1)
    return np.where(seen > 0, np.nansum(gap, axis=-1) / np.maximum(seen, 1), np.nan)


def band_vs_load(prep: Prepared, rows: np.ndarray, gap: np.ndarray) -> dict:
    """The measured loading/unloading gap at matched commands below and above the median command:
    an additive dead band (backlash, a drive's) keeps its width at every load, a capstan band
    (tendon_friction) grows with the load (a ratio well above 1)."""
    load = prep.magnitude[rows]
    ok = np.isfinite(gap)
    if ok.sum() < 4:
        return {}
    split = float(np.median(load[ok]))
    low, high = gap[ok & (load <= split)], gap[ok & (load > split)]
    if not (low.size and high.size):
        return {}
    lo, hi = float(np.mean(low)), float(np.mean(high))
    return {"low_load_m": lo, "high_load_m": hi, "ratio": hi / lo if lo > 0 else None, "split_command": split}


def by_mount(prep: Prepared, rows: np.ndarray, r: np.ndarray) -> dict:
    if prep.mount is None:
        return {"all": _entry(r)}
    mounts = prep.mount[rows]
    return {str(m): _entry(r[mounts == m]) for m in sorted(set(mounts))}


def by_command(prep: Prepared, rows: np.ndarray, r: np.ndarray, bins: int = 4) -> dict:
    mag = prep.magnitude[rows]
    edges = np.unique(np.quantile(mag, np.linspace(0, 1, bins + 1)))
    out = []
    for k in range(len(edges) - 1):
        sel = (mag >= edges[k]) & ((mag <= edges[k + 1]) if k == len(edges) - 2 else (mag < edges[k + 1]))
        if sel.any():
            out.append({"from": float(edges[k]), "to": float(edges[k + 1]), **_entry(r[sel])})
    return {"bins": out, "unit": "largest command / its range"}


def over_time(prep: Prepared, rows: np.ndarray, r: np.ndarray, meas: np.ndarray, bins: int = 5) -> dict:
    t = prep.ctx.t[rows]
    edges = np.unique(np.quantile(t, np.linspace(0, 1, bins + 1)))
    out = []
    for k in range(len(edges) - 1):
        sel = (t >= edges[k]) & ((t <= edges[k + 1]) if k == len(edges) - 2 else (t < edges[k + 1]))
        if sel.any():
            out.append({"t0_s": float(edges[k]), "t1_s": float(edges[k + 1]), **_entry(r[sel])})
    # position within each trial: first vs second half
    tri = prep.trial_index[rows]
    frac = np.zeros(len(rows))
    for k in np.unique(tri):
        idx = np.flatnonzero(tri == k)
        frac[idx] = np.linspace(0, 1, len(idx)) if len(idx) > 1 else 0.0
    within = {"first_half": _entry(r[frac < 0.5]), "second_half": _entry(r[frac >= 0.5])}
    pos = {int(v): i for i, v in enumerate(rows)}
    drift_m, drift_r, hold_rows = [], [], []
    for a, b in prep.hold_runs:
        if a in pos and (b - 1) in pos:
            i0, i1 = pos[a], pos[b - 1]
            drift_m.append(np.nanmean(np.linalg.norm(meas[i1] - meas[i0], axis=-1)))
            drift_r.append(np.nanmean(np.linalg.norm(r[i1] - r[i0], axis=-1)))
            hold_rows += list(range(i0, i1 + 1))
    holds = {"count": len(drift_m)}
    if drift_m:
        holds.update({"rmse_m": _rmse(r[hold_rows]), "drift_measured_m": float(np.mean(drift_m)),
                      "drift_residual_m": float(np.mean(drift_r))})
    return {"bins": out, "within_trial": within, "holds": holds}


def rigid_share(r: np.ndarray, meas: np.ndarray) -> float:
    """Share of the residual MSE that one rigid transform of the predictions removes."""
    pred = meas + r
    ok = np.all(np.isfinite(pred), axis=-1) & np.all(np.isfinite(meas), axis=-1)
    P, Y = pred[ok], meas[ok]
    if len(P) < 4:
        return float("nan")
    R, t = kabsch(P, Y)
    after = P @ R.T + t - Y
    before = P - Y
    mse_b = float(np.mean(np.sum(before ** 2, axis=-1)))
    return float(max(0.0, 1.0 - np.mean(np.sum(after ** 2, axis=-1)) / mse_b)) if mse_b > 0 else 0.0


def parameter_drift(fitter: Fitter, stage: Stage, max_nfev: int = 15) -> dict:
    """Refit the backbone stiffness alone (registration and effects held) on partitions of the
    train and validation trials; a stiffness that differs between loading and unloading points at
    hysteresis, between mounts at gravity, early/late at creep or drift, low/high commands at a
    nonlinearity."""
    prep = fitter.prep
    stateless = not any(e.has_input() and e.memory for e in stage.effects)
    rows = np.sort(np.concatenate([fitter.rows["train"], fitter.rows["val"]]))
    parts: dict[str, dict[str, np.ndarray]] = {}
    if stateless:
        mv = prep.direction[rows]
        parts["direction"] = {"loading": rows[mv > 0], "unloading": rows[mv < 0]}
    if prep.mount is not None and len(set(prep.mount[rows])) > 1:
        ms = sorted(set(prep.mount[rows]))
        parts["mount"] = {str(m): rows[prep.mount[rows] == m] for m in ms[:2]}
    trials = np.unique(prep.trial_index[rows])
    half = trials[: max(1, len(trials) // 2)]
    parts["time"] = {"early": rows[np.isin(prep.trial_index[rows], half)],
                     "late": rows[~np.isin(prep.trial_index[rows], half)]}
    mag = prep.magnitude[rows]
    med = float(np.median(mag))
    parts["command"] = {"low": rows[mag <= med], "high": rows[mag > med]}
    out = {}
    m = fitter.kernel.role_sizes()["stiffness_scale"]
    for key, groups in parts.items():
        vals = {}
        for label, sub in groups.items():
            if len(sub) < 10:
                continue
            if key in ("direction", "command") and not stateless:
                continue
            ctx = prep.ctx.subset(sub)
            em = EffectModel(fitter.kernel, stage.effects, ctx, fitter.marker_s, fitter.offsets, fitter.R0,
                             key=f"drift-{key}-{label}")
            meas, seen = fitter.meas[sub], fitter.seen[sub]
            x0 = dict(stage.x)

            def residual(p, em=em, meas=meas, seen=seen, x0=x0):
                x = dict(x0)
                x["stiffness"] = p["stiffness"]
                return (em.predict(x, settle=2).Y - meas)[seen].reshape(-1)

            def jacobian(p, em=em, seen=seen, x0=x0):
                x = dict(x0)
                x["stiffness"] = p["stiffness"]
                J = em.predict(x, jacobian=True, settle=2).J
                return J[seen].reshape(-1, J.shape[-1])[:, :m]

            res = fit(residual, [Parameter("stiffness", np.asarray(stage.x["stiffness"], float), 0.05, 20.0, m)],
                      jacobian=jacobian, max_nfev=max_nfev)
            vals[label] = {"stiffness": np.atleast_1d(res.params["stiffness"]).tolist(),
                           "std": np.atleast_1d(res.std_errors["stiffness"]).tolist(), "n": int(len(sub))}
        if len(vals) == 2:
            (la, a), (lb, b) = vals.items()
            va, vb = np.array(a["stiffness"]), np.array(b["stiffness"])
            sa, sb = np.array(a["std"]), np.array(b["std"])
            rel = np.abs(va - vb) / np.maximum(0.5 * (va + vb), 1e-9)
            z = np.abs(va - vb) / np.maximum(np.sqrt(sa ** 2 + sb ** 2), 1e-12)
            k = int(np.argmax(rel))
            vals["max_relative_change"] = float(rel[k])
            vals["z"] = float(z[k])
            vals["drifts"] = bool(rel[k] > 0.1 and z[k] > 3.0)
        out[key] = vals
    return out


def localise(fitter: Fitter, stage: Stage, r_val: np.ndarray, r_test: np.ndarray, drift: bool = True) -> dict:
    """Localisation of one model's held-out (validation + test) residuals."""
    prep = fitter.prep
    rows = np.concatenate([fitter.rows["val"], fitter.rows["test"]])
    order = np.argsort(rows)
    rows = rows[order]
    r = np.concatenate([r_val, r_test])[order]
    meas = fitter.meas[rows]
    out = {"by_marker": by_marker(prep, r), "by_direction": by_direction(prep, rows, r, meas),
           "by_mount": by_mount(prep, rows, r), "over_time": over_time(prep, rows, r, meas),
           "by_command": by_command(prep, rows, r), "rigid_share": rigid_share(r, meas)}
    if drift:
        out["parameter_drift"] = parameter_drift(fitter, stage)
    return out
