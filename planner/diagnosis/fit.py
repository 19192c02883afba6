"""Fitting a kernel + effects + registration on the train trials, evaluating it on others.

:class:`Fitter` holds the prepared dataset, its split and the kernel; :meth:`Fitter.fit` is a
bounded least-squares fit (``solvers.identification.fit``) with the exact kernel Jacobian,
warm-started from a previous stage; :meth:`Fitter.residuals` evaluates a stage on any split with the
load fixed point of load-dependent effects iterated to rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from planner.diagnosis.context import Prepared
from planner.fitting.identifiability import data_rows, identifiability
from planner.fitting.predict import EffectModel
from planner.fitting.registration import kabsch
from robots.effects.base import Effect
from solvers.identification import FitResult, fit

PRIOR = 1e-4   # m per unit of stiffness scale: decides only directions the data cannot see
SETTLE_TOL = 1e-8   # m: a load fixed point whose markers move less than this in a pass has settled


@dataclass
class Stage:
    """One fitted model: its effects, parameter values and fit statistics."""

    effects: list[Effect]
    x: dict
    result: FitResult | None = None
    ident: dict = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def names(self) -> list[str]:
        return [e.name for e in self.effects]

    def effect_params(self, effect: Effect) -> dict:
        return {k.split(".", 1)[1]: float(v) for k, v in self.x.items() if k.startswith(effect.name + ".")}


def rms(r: np.ndarray) -> float:
    r = np.asarray(r, dtype=float)
    e2 = np.sum(r ** 2, axis=-1)
    e2 = e2[np.isfinite(e2)]
    return float(math.sqrt(np.mean(e2))) if e2.size else float("nan")


def settled(em: EffectModel, x: dict, passes: int):
    """The prediction after up to ``passes`` passes of the load fixed point of load-dependent
    effects, stopping once a pass moves no marker by SETTLE_TOL (a state already at rest, e.g. the
    same parameters evaluated again, costs one pass instead of ``passes``)."""
    pred = em.predict(x)
    for _ in range(passes - 1 if em.uses_state() else 0):
        nxt = em.predict(x)
        still = bool(np.nanmax(np.abs(nxt.Y - pred.Y)) < SETTLE_TOL)
        pred = nxt
        if still:
            break
    return pred


class Fitter:
    def __init__(self, prep: Prepared, kernel, rows: dict[str, np.ndarray], progress: Callable | None = None) -> None:
        self.prep = prep
        self.kernel = kernel
        self.rows = rows
        self.progress = progress or (lambda *a, **k: None)
        markers = prep.ds.meta.markers
        self.marker_s = [float(m.s) for m in markers]
        self.offsets = np.array([m.offset for m in markers], dtype=float)
        self.meas = prep.ds.positions()                                   # (N, M, 3)
        self.seen = np.all(np.isfinite(self.meas), axis=2)
        self.length = float(prep.ctx.length)
        self.ctxs = {k: prep.ctx.subset(v) for k, v in rows.items() if v.size}
        self._models: dict = {}
        self.evaluations = 0
        self.R0, self.t0 = self._initial_registration()

    def _initial_registration(self) -> tuple[np.ndarray, np.ndarray]:
        """Kabsch between the nominal model's markers and the measured ones (train)."""
        em = EffectModel(self.kernel, [], self.ctxs["train"], self.marker_s, self.offsets, np.eye(3), key="reg")
        x = {"stiffness": np.ones(self.kernel.role_sizes()["stiffness_scale"]),
             "tendon_angle": np.zeros(self.kernel.role_sizes().get("tendon_angle", 0)), "reg_rotation": np.zeros(3),
             "reg_translation": np.zeros(3), "reg_marker_offset": np.zeros(len(self.marker_s)), "reg_delay": 0.0}
        Y = em.predict(x).Y
        rows = self.rows["train"]
        seen = self.seen[rows]
        R, t = kabsch(Y[seen], self.meas[rows][seen])
        return R, t

    def model(self, effects: list[Effect], split: str) -> EffectModel:
        key = (tuple(e.name for e in effects), split)
        if key not in self._models:
            self._models[key] = EffectModel(self.kernel, effects, self.ctxs[split], self.marker_s, self.offsets,
                                            self.R0, key=f"{split}")
        return self._models[key]

    def start(self, effects: list[Effect], previous: dict | None = None, extra: dict | None = None) -> dict:
        """Initial values: the previous stage's where it has them, each new effect at nominal."""
        em = self.model(effects, "train")
        x = {p.name: (np.asarray(p.nominal, float) if p.size > 1 else float(np.asarray(p.nominal).reshape(-1)[0]))
             for p in em.parameters(self.t0, self.length)}
        for k, v in (previous or {}).items():
            if k in x:
                x[k] = v
        for k, v in (extra or {}).items():
            if k in x:
                x[k] = v
        return x

    def fit(self, effects: list[Effect], x0: dict, max_nfev: int = 40, label: str = "") -> Stage:
        import time

        t_start = time.perf_counter()
        em = self.model(effects, "train")
        params = em.parameters(self.t0, self.length)
        rows = self.rows["train"]
        meas, seen = self.meas[rows], self.seen[rows]
        # weak prior on the stiffness (towards the description) and the tendon angles (towards 0):
        # it only decides directions the data cannot see (e.g. turning every tendon and the tracker
        # the opposite ways about the axis)
        m = params[0].size + (params[1].size if params[1].name == "tendon_angle" else 0)

        def prior_rows(p: dict) -> np.ndarray:
            out = np.atleast_1d(np.asarray(p["stiffness"], float)) - 1.0
            if "tendon_angle" in p and params[1].name == "tendon_angle":
                out = np.concatenate([out, np.atleast_1d(np.asarray(p["tendon_angle"], float))])
            return PRIOR * out

        def residual(p: dict) -> np.ndarray:
            self.evaluations += 1
            Y = em.predict(p, settle=2).Y
            r = (Y - meas)[seen].reshape(-1)
            return np.concatenate([r, prior_rows(p)])

        def jacobian(p: dict) -> np.ndarray:
            self.evaluations += 1
            pred = em.predict(p, jacobian=True)
            J = pred.J[seen].reshape(-1, pred.J.shape[-1])
            Jp = np.zeros((m, J.shape[1]))
            Jp[:, :m] = PRIOR * np.eye(m)
            return np.vstack([J, Jp])

        initial = {k: v for k, v in x0.items()}
        for p in params:   # keep the start inside the bounds
            lo, hi = np.broadcast_to(p.lower, (p.size,)), np.broadcast_to(p.upper, (p.size,))
            v = np.clip(np.asarray(initial.get(p.name, p.nominal), float).reshape(p.size), lo, hi)
            initial[p.name] = v if p.size > 1 else float(v[0])
        settled(em, initial, 6)
        result = fit(residual, params, jacobian=jacobian, initial=initial, max_nfev=max_nfev, xtol=1e-8, ftol=1e-9)
        x = dict(result.params)
        n_data = int(seen.sum()) * 3
        try:
            ident = identifiability(data_rows(result, n_data), params)
        except np.linalg.LinAlgError:
            ident = {}
        self.progress(1, label)
        return Stage(list(effects), x, result, ident, time.perf_counter() - t_start)

    def residuals(self, stage: Stage, split: str) -> np.ndarray:
        """(N_split, M, 3) predicted - measured (NaN where a marker was not seen)."""
        em = self.model(stage.effects, split)
        Y = settled(em, stage.x, 8).Y
        rows = self.rows[split]
        return Y - self.meas[rows]

    def rmse(self, stage: Stage, split: str) -> float:
        return rms(self.residuals(stage, split))
