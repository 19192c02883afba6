"""Which fitted quantities the train data pin down (calibration and diagnosis report it)."""

from __future__ import annotations

import numpy as np

from solvers.identification import FitResult, Parameter


def data_rows(result: FitResult, n_data: int) -> FitResult:
    """The fit with only its first ``n_data`` residual rows (the data, without the prior rows)."""
    return FitResult(result.params, result.x, result.cost, result.rmse, result.residuals[:n_data],
                     result.jacobian[:n_data], {}, {}, result.nfev, result.status, result.message)


def identifiability(result: FitResult, parameters: list[Parameter], rel_std: float = 0.5,
                    null_tol: float = 1e-7) -> dict:
    """Which fitted quantities the train data pin down.

    Exact symmetries of the problem (a *gauge*: e.g. turning every tendon angle and gravity one way
    and the base registration the other leaves every prediction unchanged) are found as the null
    space of the scaled Jacobian and reported as named groups; standard errors are then computed in
    the complement (pseudo-inverse), so a parameter is called identifiable when the data fix it up to
    those symmetries, with a standard error below ``rel_std`` of its magnitude (or of a tenth of its
    bound span when it is near zero)."""
    J = np.asarray(result.jacobian, dtype=float)
    r = np.asarray(result.residuals, dtype=float)
    sizes = [p.size for p in parameters]
    lo = np.concatenate([np.broadcast_to(np.asarray(p.lower, float), (p.size,)) for p in parameters])
    hi = np.concatenate([np.broadcast_to(np.asarray(p.upper, float), (p.size,)) for p in parameters])
    x = np.asarray(result.x, dtype=float)
    span = np.where(np.isfinite(hi - lo) & (hi > lo), hi - lo, np.maximum(np.abs(x), 1.0))
    unit = np.maximum(np.abs(x), 0.01 * span)       # natural size of each component
    Js = J * unit[None, :]
    _, S, Vt = np.linalg.svd(Js, full_matrices=False)
    keep = S > null_tol * S.max()
    dof = max(1, J.shape[0] - int(keep.sum()))
    sigma2 = float(r @ r) / dof
    cov_diag = (Vt[keep].T ** 2) @ (1.0 / S[keep] ** 2)
    std = np.sqrt(sigma2 * cov_diag) * unit
    names = []
    for p in parameters:
        names += [p.name] * p.size
    gauges = []
    for v in Vt[~keep]:
        group = sorted({names[i] for i in np.flatnonzero(np.abs(v) > 0.1)})
        if group and group not in gauges:
            gauges.append(group)
    out, k = {}, 0
    for p, size in zip(parameters, sizes):
        sl = slice(k, k + size)
        ref = np.maximum(np.abs(x[sl]), 0.1 * span[sl])
        ok = std[sl] <= rel_std * ref
        out[p.name] = {"std": std[sl].tolist() if size > 1 else float(std[sl][0]),
                       "identifiable": bool(np.all(ok)),
                       "identifiable_components": int(np.count_nonzero(ok))}
        k += size
    return {"parameters": out, "gauges": gauges, "null_space_dim": int((~keep).sum()),
            "condition": float(S[keep].max() / S[keep].min()) if keep.any() else float("inf")}
