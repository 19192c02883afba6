"""Identify: add each candidate effect to the current model, refit on train, score on validation;
accept the best only if it clears a threshold set by the noise floor and its parameters are
identifiable; repeat (so two effects can be found); stop when nothing passes.

Screening first: at the current fit, the linearised reduction of the train residual that each
candidate's parameters could buy (a bounded linear least squares, the score test of adding
them). Only the most promising candidates are refitted in full, which keeps a diagnosis of a
1000-sample dataset within a minute or two.

Acceptance of a candidate (validation trials, never seen by the fit; F = noise floor^2, G = current
validation MSE - F, the attainable gap left, D = the candidate's validation MSE reduction):

* there is a gap to explain: validation RMSE > ``GAP_RATIO`` x floor;
* D >= ``MIN_SHARE`` G (it explains a real share of what is left) and D >= ``MIN_FLOOR_SHARE`` F;
* the improvement is consistent: in a bootstrap over validation trials it is positive in >=
  ``CONSISTENCY`` of the resamples;
* its parameters are identifiable on train (standard error below half their size, up to the
  exact symmetries of the problem) and it is not at its switched-off value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear

from planner.diagnosis.fit import Fitter, Stage
from robots.effects.base import Effect

GAP_RATIO = 1.15
MIN_SHARE = 0.15
MIN_FLOOR_SHARE = 0.3
CONSISTENCY = 0.95
REFIT_TOP = 5
QUICK_NFEV = 15      # refits that rank the candidates; the winner is then refitted to convergence


@dataclass
class Trial:
    """One candidate tried in one round."""

    name: str
    round: int
    screen_gain: float = 0.0
    val_mse_before: float = float("nan")
    val_mse_after: float = float("nan")
    consistency: float = float("nan")
    identifiable: bool | None = None
    accepted: bool = False
    reason: str = ""
    stage: Stage | None = None
    params: dict = field(default_factory=dict)
    ambiguous_with: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        out = {"name": self.name, "round": self.round, "screen_gain_m2": self.screen_gain,
               "accepted": self.accepted, "reason": self.reason}
        if np.isfinite(self.val_mse_after):
            out.update({"val_rmse_before_m": math.sqrt(self.val_mse_before),
                        "val_rmse_after_m": math.sqrt(self.val_mse_after),
                        "consistency": self.consistency, "identifiable": self.identifiable, "params": self.params})
        if self.ambiguous_with:
            out["ambiguous_with"] = list(self.ambiguous_with)
        return out


def ambiguous_with(best_residual: np.ndarray, rivals: list[tuple[str, np.ndarray]], trial_idx: np.ndarray) -> list[str]:
    """The rivals the accepted candidate does not beat consistently on validation (its MSE lower in
    fewer than CONSISTENCY of the bootstrap resamples of trials): they explain the data as well."""
    return [name for name, r in rivals if _consistency(r, best_residual, trial_idx) < CONSISTENCY]


def _mse(r: np.ndarray) -> float:
    e2 = np.sum(r ** 2, axis=-1)
    return float(np.nanmean(e2))


def screen(fitter: Fitter, stage: Stage, effect: Effect) -> tuple[float, dict]:
    """Linearised train-SSR reduction from freeing ``effect``'s parameters at the current fit, and
    the parameter values of the best linear step (a start for the refit)."""
    ctx = fitter.ctxs["train"]
    starts = effect.screen_starts(ctx)
    effects = stage.effects + [effect]
    em = fitter.model(effects, "train")
    params = em.parameters(fitter.t0, fitter.length)
    rows = fitter.rows["train"]
    meas, seen = fitter.meas[rows], fitter.seen[rows]
    best = (0.0, {})
    for extra in starts:
        x = fitter.start(effects, stage.x, {f"{effect.name}.{k}": v for k, v in extra.items()})
        pred = em.predict(x, jacobian=True, settle=2 if em.uses_state() else 1)
        r = (pred.Y - meas)[seen].reshape(-1)
        J = pred.J[seen].reshape(-1, pred.J.shape[-1])
        lo, hi, names = [], [], []
        k = 0
        for p in params:
            lo_p = np.broadcast_to(np.asarray(p.lower, float), (p.size,))
            hi_p = np.broadcast_to(np.asarray(p.upper, float), (p.size,))
            v = np.asarray(x[p.name], float).reshape(p.size)
            lo += list(lo_p - v)
            hi += list(hi_p - v)
            names += [(p.name, i) for i in range(p.size)]
            k += p.size
        lo, hi = np.minimum(np.array(lo), 0.0), np.maximum(np.array(hi), 0.0)
        scale = np.linalg.norm(J, axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        ncur = J.shape[1] - len(fitter.model(effects, "train").specs[effect.name])

        def gain(cols: slice | np.ndarray) -> tuple[float, np.ndarray]:
            A = J[:, cols] / scale[cols]
            sol = lsq_linear(A, -r, bounds=(lo[cols] * scale[cols], hi[cols] * scale[cols]),
                             method="bvls" if A.shape[1] < 60 else "trf")
            return float(r @ r - np.sum((r + A @ sol.x) ** 2)), sol.x / scale[cols]

        base_gain, _ = gain(np.arange(ncur))
        full_gain, step = gain(np.arange(J.shape[1]))
        g = max(0.0, full_gain - base_gain)
        if g > best[0] or not best[1]:
            vals = {}
            for (name, i), dv in zip(names[ncur:], step[ncur:]):
                vals[name] = float(np.asarray(x[name]).reshape(-1)[i] + dv)
            best = (g, vals)
    return best


def _consistency(r_before: np.ndarray, r_after: np.ndarray, trial_idx: np.ndarray, draws: int = 400) -> float:
    """Share of bootstrap resamples of validation trials in which the MSE drops."""
    e_b = np.nansum(r_before ** 2, axis=(1, 2))
    e_a = np.nansum(r_after ** 2, axis=(1, 2))
    trials = np.unique(trial_idx)
    diff = np.array([np.sum(e_b[trial_idx == t] - e_a[trial_idx == t]) for t in trials])
    if len(trials) < 4:                     # few trials: blocks of consecutive samples instead
        d = e_b - e_a
        blocks = np.array_split(d, min(20, max(2, len(d) // 10)))
        diff = np.array([b.sum() for b in blocks])
    rng = np.random.default_rng(0)
    pick = rng.integers(0, len(diff), size=(draws, len(diff)))
    return float(np.mean(diff[pick].sum(axis=1) > 0))


def identifiable_effect(stage: Stage, effect: Effect) -> tuple[bool, str]:
    """Whether the train data pin down the effect (gauge-aware standard errors; which parameters
    must be pinned down is the effect's call, e.g. a backlash's width but not its spread)."""
    info = stage.ident.get("parameters", {})
    ok = {k: bool(info.get(f"{effect.name}.{k}", {"identifiable": True})["identifiable"])
          for k in stage.effect_params(effect)}
    if effect.identified(ok):
        return True, ""
    bad = [k for k, v in ok.items() if not v]
    return False, f"parameters {', '.join(bad)} not identifiable from the train data"


def _switched_off(stage: Stage, effect: Effect, ctx) -> bool:
    specs = effect.parameters(ctx)
    vals = stage.effect_params(effect)
    for k, spec in specs.items():
        span = spec.upper - spec.lower
        if abs(vals[k] - float(spec.nominal)) > 1e-3 * span:
            return False
    return True


def greedy(fitter: Fitter, nominal: Stage, candidates: list[Effect], floor: float, progress=None,
           max_rounds: int = 3) -> tuple[list[Stage], list[Trial]]:
    """Stages [nominal, +first, +second, ...] and every candidate tried."""
    F = floor ** 2
    stages = [nominal]
    tried: list[Trial] = []
    remaining = list(candidates)
    current = nominal
    strong: set[str] = set()
    r_cur = fitter.residuals(current, "val")
    val_trials = fitter.prep.trial_index[fitter.rows["val"]]
    for rnd in range(1, max_rounds + 1):
        mse_cur = _mse(r_cur)
        if not remaining:
            break
        if mse_cur <= (GAP_RATIO ** 2) * F:
            for e in remaining:
                tried.append(Trial(e.name, rnd,
                                   reason=f"not tried: validation RMSE {math.sqrt(mse_cur) * 1e3:.3g} mm is "
                                          f"within {GAP_RATIO} x the noise floor"))
            break
        scored = []
        for e in remaining:
            g, start = screen(fitter, current, e)
            scored.append((g, e, start))
            if progress:
                progress(1, f"screen {e.name}")
        scored.sort(key=lambda s: -s[0])
        top = scored[0][0]
        refit = [s for s in scored[:REFIT_TOP] if s[0] > 0 and s[0] >= 0.05 * top]
        # a candidate that passed last round but lost to another is refitted again whatever its
        # linearised gain (the linearisation at the switched-off value can undersell it)
        refit += [s for s in scored if s[1].name in strong and not any(s[1] is r[1] for r in refit)]
        round_trials = []
        for g, e, start in scored:
            tr = Trial(e.name, rnd, screen_gain=g)
            round_trials.append(tr)
            if not any(e is s[1] for s in refit):
                tr.reason = "screened out: small linearised gain" if g > 0 else "screened out: no linearised gain"
                continue
            effects = current.effects + [e]
            x0 = fitter.start(effects, current.x, start)
            st = fitter.fit(effects, x0, max_nfev=QUICK_NFEV, label=f"fit +{e.name}")
            r_new = fitter.residuals(st, "val")
            tr.stage = st
            tr.val_mse_before, tr.val_mse_after = mse_cur, _mse(r_new)
            tr.consistency = _consistency(r_cur, r_new, val_trials)
            tr.identifiable, why = identifiable_effect(st, e)
            tr.params = st.effect_params(e)
            tr._residual_val = r_new  # type: ignore[attr-defined]
            D = mse_cur - tr.val_mse_after
            G = mse_cur - F
            if _switched_off(st, e, fitter.ctxs["train"]):
                tr.reason = "fitted to its switched-off value"
            elif D < MIN_SHARE * G:
                tr.reason = (f"explains {100 * D / G:.0f} % of the remaining validation gap (< {100 * MIN_SHARE:.0f} %)"
                             if G > 0 else "no gap left")
            elif D < MIN_FLOOR_SHARE * F:
                tr.reason = f"improvement below {MIN_FLOOR_SHARE} of the noise variance"
            elif tr.consistency < CONSISTENCY:
                tr.reason = (f"improvement not consistent over validation trials "
                             f"({100 * tr.consistency:.0f} % of resamples)")
            elif not tr.identifiable:
                tr.reason = why
            else:
                tr.reason = "passes"
        passing = [t for t in round_trials if t.reason == "passes"]
        tried.extend(round_trials)
        if not passing:
            break
        best = min(passing, key=lambda t: t.val_mse_after)
        refined = fitter.fit(best.stage.effects, best.stage.x, max_nfev=40, label=f"refine +{best.name}")
        r_ref = fitter.residuals(refined, "val")
        if _mse(r_ref) <= best.val_mse_after:
            best.stage, best.val_mse_after, best._residual_val = refined, _mse(r_ref), r_ref  # type: ignore[attr-defined]
            best.params = refined.effect_params(next(e for e in refined.effects if e.name == best.name))
        best.accepted = True
        best.reason = (f"accepted: validation RMSE {math.sqrt(best.val_mse_before) * 1e3:.3g} -> "
                       f"{math.sqrt(best.val_mse_after) * 1e3:.3g} mm")
        best.ambiguous_with = ambiguous_with(best._residual_val,  # type: ignore[attr-defined]
                                             [(t.name, t._residual_val) for t in passing if t is not best],  # type: ignore[attr-defined]
                                             val_trials)
        for t in passing:
            if t is not best:
                t.reason = ("passes, and explains the validation data as well (within the bootstrap spread)"
                            if t.name in best.ambiguous_with
                            else "passes, but another candidate explained more this round")
        strong = {t.name for t in passing if t is not best}
        current = best.stage
        r_cur = best._residual_val  # type: ignore[attr-defined]
        stages.append(current)
        remaining = [e for e in remaining if e.name != best.name]
    if len(stages) > 2:
        stages = backward(fitter, stages, tried, floor, val_trials)
    return stages, tried


def _passes(mse_without: float, mse_with: float, F: float, consistency: float) -> bool:
    D, G = mse_without - mse_with, mse_without - F
    return D >= MIN_SHARE * G and D >= MIN_FLOOR_SHARE * F and consistency >= CONSISTENCY


def backward(fitter: Fitter, stages: list[Stage], tried: list[Trial], floor: float, val_trials) -> list[Stage]:
    """Drop an accepted effect that the others made redundant (it no longer passes the acceptance
    test against the model without it), then refit the kept effects in their order of acceptance."""
    F = floor ** 2
    final = stages[-1]
    declared = stages[0].effects
    accepted = [e for e in final.effects if e not in declared]
    r_final = fitter.residuals(final, "val")
    changed = False
    for e in list(reversed(accepted)):
        keep = [f for f in final.effects if f is not e]
        # the model without the last accepted effect is the stage before it, already fitted
        st = next((s for s in stages if s.names == [f.name for f in keep]), None) or \
            fitter.fit(keep, fitter.start(keep, final.x), label=f"check -{e.name}")
        r_wo = fitter.residuals(st, "val")
        cons = _consistency(r_wo, r_final, val_trials)
        if not _passes(_mse(r_wo), _mse(r_final), F, cons):
            for t in tried:
                if t.name == e.name and t.accepted:
                    t.accepted = False
                    t.reason = (f"accepted, then dropped: with the later effects it no longer passes "
                                f"(validation RMSE {math.sqrt(_mse(r_wo)) * 1e3:.3g} mm without it, "
                                f"{math.sqrt(_mse(r_final)) * 1e3:.3g} mm with it)")
            final, r_final, changed = st, r_wo, True
            accepted.remove(e)
    if not changed:
        return stages
    out = [stages[0]]
    for k, e in enumerate(accepted):
        effects = declared + accepted[:k + 1]
        out.append(final if k == len(accepted) - 1 else
                   fitter.fit(effects, fitter.start(effects, final.x), label=f"restage +{e.name}"))
    return out
