"""The verdict of a diagnosis: is there a gap beyond the noise on the untouched test trials (a
lack-of-fit test against the noise floor), did the protocol cover what could cause one, and do the
accepted effects explain it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from planner.diagnosis.fit import rms

NO_GAP_RATIO = 1.25       # test RMSE within this x the noise floor (and no significant lack of fit): no gap
EXPLAINED_RATIO = 1.5     # after the accepted effects, within this x the noise floor: explained


def _n_eff(r: np.ndarray) -> float:
    """Effective number of independent residual vectors (lag-1 autocorrelation along the rows)."""
    e = np.sqrt(np.nansum(r ** 2, axis=-1)).reshape(-1)
    e = e[np.isfinite(e)]
    if e.size < 4:
        return float(e.size)
    e = e - e.mean()
    rho = float(np.dot(e[1:], e[:-1]) / max(np.dot(e, e), 1e-300))
    rho = min(max(rho, 0.0), 0.99)
    return float(e.size * (1 - rho) / (1 + rho))


def lack_of_fit(r_test: np.ndarray, floor: dict) -> dict:
    """F test of the test-trial MSE against the noise variance, with autocorrelation-corrected
    degrees of freedom (a model error is smooth along a run, noise is not)."""
    fl = floor["value_m"]
    mse = float(np.nanmean(np.nansum(r_test ** 2, axis=-1)))
    ratio = mse / fl ** 2
    d1 = max(1.0, 3 * _n_eff(r_test))
    d2 = max(1.0, 3 * float(floor.get("n", 1)))
    p = float(stats.f.sf(ratio, d1, d2))
    return {"mse_ratio": ratio, "rmse_ratio": math.sqrt(ratio), "dof": [d1, d2], "p_value": p,
            "significant": bool(p < 0.01 and math.sqrt(ratio) > NO_GAP_RATIO)}


def coverage(prep, effects: list, skipped: dict) -> dict:
    """What the protocol exercised and which effects it could reveal; an effect that declares
    ``protocol_problem`` (gravity: the mounts) makes a short excitation a named protocol problem."""
    feats = prep.features
    table = {}
    weak = []
    for e in effects:
        score, note = e.excitation(prep.ctx, feats)
        table[e.name] = {"excitation": score, "note": note}
        if score < 0.5:
            weak.append(e.name)
    for name, why in skipped.items():
        table[name] = {"excitation": None, "note": f"not applicable: {why}"}
    problems = []
    if feats.get("matched_pairs", 0) == 0:
        problems.append("no unloading at commands also reached while loading (loading-only protocol): "
                        "hysteresis (friction, backlash) cannot be seen")
    critical = {e.name for e in effects if e.protocol_problem}
    scores = {name: v["excitation"] for name, v in table.items() if name in critical and v["excitation"] is not None}
    problems += [f"{name}: {table[name]['note']}" for name, score in scores.items() if score < 1.0]
    if feats.get("holds", 0) == 0:
        problems.append("no holds: creep and drift show only as lag, and the noise floor comes from "
                        "replicates or residual roughness")
    poor = feats.get("matched_pairs", 0) == 0 or len(weak) >= 2 or \
        (any(score <= 0.5 for score in scores.values()) and len(weak) >= 1)
    rating = "poor" if poor else ("adequate" if problems or weak else "good")
    return {"rating": rating, "not_excited": weak, "problems": problems, "effects": table,
            "protocol": feats}


@dataclass
class Verdict:
    """``name``: no-gap | explained | partly-explained, with the reason and what decided it."""

    name: str
    reason: str
    lack_of_fit: dict
    coverage: dict


def judge(prep, stages, res, floor: dict, effects: list, skipped: dict) -> Verdict:
    """The verdict from the stages' test residuals ``res[(stage, split)]``, the noise floor, and the
    protocol's coverage of ``effects`` (declared and candidate; ``skipped``: not applicable, why)."""
    fl = floor["value_m"]
    r_test0 = res[(0, "test")]
    base = rms(r_test0)
    final_k = len(stages) - 1
    final = rms(res[(final_k, "test")])
    lof = lack_of_fit(r_test0, floor)
    cov = coverage(prep, effects, skipped)
    has_gap = lof["significant"]
    if not has_gap:
        verdict = "partly-explained" if cov["rating"] == "poor" else "no-gap"
    elif final_k > 0 and final <= EXPLAINED_RATIO * fl:
        verdict = "explained"
    else:
        verdict = "partly-explained"
    if not has_gap and cov["rating"] == "poor":
        reason = ("no gap within what the data covered, but the coverage is poor (" + "; ".join(cov["problems"]) +
                  "): effects the data never excited cannot be ruled out")
    elif not has_gap:
        reason = f"held-out RMSE {base * 1e3:.3g} mm is within {NO_GAP_RATIO} x the noise floor {fl * 1e3:.3g} mm"
    elif verdict == "explained":
        reason = (f"the accepted effects bring the held-out RMSE from {base * 1e3:.3g} to {final * 1e3:.3g} mm, "
                  f"within {EXPLAINED_RATIO} x the noise floor ({fl * 1e3:.3g} mm)")
    elif final_k == 0:
        reason = (f"a gap of {base * 1e3:.3g} mm against a noise floor of {fl * 1e3:.3g} mm that no library effect "
                  "explains (an effect outside the library, or a model-form error)")
    else:
        reason = (f"the accepted effects bring the held-out RMSE from {base * 1e3:.3g} to {final * 1e3:.3g} mm; "
                  f"{final / fl:.2g} x the noise floor remains unexplained")
    return Verdict(verdict, reason, lof, cov)
