"""Calibration of a mechanics model on recorded data (``crp-dataset/1``), model-agnostic.

What is fitted, on the train split only:

* the model's own parameters (``model.parameters()``: a name -> :class:`ParamSpec` table; by default
  the model's ``calibration_defaults`` when it declares them, else all of them), evaluated through
  ``model.forward(u, params=...)``;
* a rigid registration of the model's base frame in the measurement frame: rotation ``R`` (a
  rotation vector about a closed-form Kabsch initial guess) and translation ``t``, plus for each
  marker a correction of its offset along the backbone tangent at its arc length (the marker
  stalk / tip-cap length).

A measured marker is predicted as ``R (p(s) + R_b(s) (o + d e_z)) + t`` with ``p(s), R_b(s)`` the model's
backbone position and frame at the marker's arc length ``s``, ``o`` the dataset's marker offset and
``d`` the fitted tangent correction. Held-out splits (``val``, ``test``) are only evaluated.

Models may offer a fast path, used when present: ``marker_frames(U, stations, params, warm=None,
jacobian=False) -> (P, R, dP, dR, state)`` (positions (N, S, 3) and frames (N, S, 3, 3) at arc lengths
``stations`` for all samples at once, with derivatives with respect to the packed parameters in the
order of ``parameters()``). Without it the calibration calls ``forward`` per sample and the least
squares uses finite differences. ``pcc-statics`` has the fast path (exact implicit-function
sensitivities).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from planner.calibration_inputs import InputEffects
from planner.datasets.format import Dataset, DatasetError
from planner.errors import RequestError
from solvers.identification import FitResult, Parameter, fit

HELD_OUT = ("val", "test")


# ---------------------------------------------------------------------------------------------
# small geometry helpers


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    w = np.asarray(w, dtype=float)
    th = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / th**2 * K @ K


def kabsch(model_pts: np.ndarray, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Proper rotation R and translation t minimising |R x + t - y|^2 over point pairs."""
    mx, my = model_pts.mean(axis=0), measured.mean(axis=0)
    C = (measured - my).T @ (model_pts - mx)
    U, _, Vt = np.linalg.svd(C)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = U @ np.diag([1.0, 1.0, d]) @ Vt
    return R, my - R @ mx


# ---------------------------------------------------------------------------------------------
# model evaluation (fast path or per-sample forward)


class MarkerPredictor:
    """Backbone positions and frames at the markers' arc lengths for every sample, through the
    model's fast path when it has one."""

    def __init__(self, model, stations: list[float], U: np.ndarray):
        self.model = model
        self.stations = [float(s) for s in stations]
        self.U = np.asarray(U, dtype=float)
        self.fast = callable(getattr(model, "marker_frames", None))
        self.state = None
        self.evaluations = 0

    def __call__(self, params: dict, jacobian: bool = False):
        self.evaluations += 1
        if self.fast:
            P, R, dP, dR, state = self.model.marker_frames(self.U, self.stations, params, warm=self.state,
                                                           jacobian=jacobian)
            self.state = state
            return P, R, dP, dR
        P = np.empty((len(self.U), len(self.stations), 3))
        R = np.empty((len(self.U), len(self.stations), 3, 3))
        for i, u in enumerate(self.U):
            shape = self.model.forward(u, params=params)
            P[i] = shape.position_at(self.stations)
            for j, s in enumerate(self.stations):
                R[i, j] = shape.rotations[int(np.argmin(np.abs(shape.s - s)))]
        return P, R, None, None


def _flat_param_names(specs: dict, names: list[str]) -> list[tuple[str, int]]:
    out = []
    for n in names:
        out += [(n, k) for k in range(specs[n].size)]
    return out


# ---------------------------------------------------------------------------------------------
# metrics


def error_stats(err_m: np.ndarray, length: float) -> dict:
    """Tip (marker) error statistics in mm and % of the robot length."""
    e = np.asarray(err_m, dtype=float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"n": 0}
    mm = e * 1e3
    out = {"n": int(e.size), "mean_mm": float(mm.mean()), "rms_mm": float(np.sqrt(np.mean(mm**2))),
           "p95_mm": float(np.percentile(mm, 95)), "max_mm": float(mm.max())}
    for key in ("mean", "rms", "p95", "max"):
        out[f"{key}_pct"] = float(out[f"{key}_mm"] / (length * 1e3) * 100.0)
    return out


def stats_by(err_m: np.ndarray, groups: np.ndarray, length: float) -> dict:
    out = {}
    for g in sorted({str(x) for x in groups}):
        mask = np.array([str(x) == g for x in groups])
        out[g or "unlabelled"] = error_stats(err_m[mask], length)
    return out


# ---------------------------------------------------------------------------------------------
# calibration


@dataclass
class Calibration:
    """Everything needed to predict with a calibrated model, and how well it did."""

    model_name: str
    robot: Any
    model: Any
    params: dict                       # model parameters (all, fitted ones included)
    fitted: list[str]                  # names of the model parameters that were fitted
    rotation: np.ndarray               # (3, 3) base frame -> measurement frame
    translation: np.ndarray            # (3,) m
    marker_offsets: dict[str, list]    # offset correction per marker (body frame at s), m
    fit: FitResult | None = None
    errors: dict = field(default_factory=dict)
    timing: dict = field(default_factory=dict)
    dataset: str = ""
    identifiability: dict = field(default_factory=dict)
    inputs: InputEffects | None = None       # input effects (drive play, creep) before the mechanics
    input_params: dict = field(default_factory=dict)   # "<effect>.<name>" -> value

    def actuation_felt(self, ds: Dataset) -> np.ndarray:
        """The actuation the mechanics feels for each row of ``ds``: the commands, through the
        input effects (applied to whole trials in time order) when there are any."""
        if not self.inputs:
            return np.asarray(ds.act, dtype=float)
        order = ds.trial_order()
        ordered = ds.subset(order)
        out = np.empty_like(np.asarray(ds.act, dtype=float))
        out[order] = self.inputs.apply(self.inputs.context(ordered, self.robot), self.input_params)
        return out

    def predict(self, ds: Dataset, predictor: MarkerPredictor | None = None) -> np.ndarray:
        """(N, n_markers, 3) predicted marker positions in the measurement frame."""
        markers = ds.meta.markers
        predictor = predictor or MarkerPredictor(self.model, [m.s for m in markers], self.actuation_felt(ds))
        P, R, _, _ = predictor(self.params)
        out = np.empty((len(ds), len(markers), 3))
        for j, m in enumerate(markers):
            local = np.asarray(m.offset) + np.asarray(self.marker_offsets.get(m.name, (0.0, 0.0, 0.0)), dtype=float)
            body = P[:, j] + np.einsum("nab,b->na", R[:, j], local)
            out[:, j] = body @ self.rotation.T + self.translation
        return out

    def input_effect_table(self) -> dict:
        """{effect: {parameter: value}} of the fitted input effects."""
        return InputEffects.table(self.input_params)

    def registration(self) -> dict:
        return {"rotation": self.rotation.tolist(), "translation_m": self.translation.tolist(),
                "rotation_vector_rad": _matrix_to_rotvec(self.rotation).tolist(),
                "marker_offset_correction_m": dict(self.marker_offsets)}

    def summary(self) -> dict:
        def plain(v):
            return np.asarray(v).tolist() if isinstance(v, (np.ndarray, tuple, list)) else v
        out = {"model": self.model_name, "robot": self.robot.name, "dataset": self.dataset,
               "params": {k: plain(v) for k, v in self.params.items()}, "fitted": list(self.fitted),
               "registration": self.registration(), "errors": self.errors, "timing_s": self.timing}
        if self.inputs:
            out["input_effects"] = self.input_effect_table()
        if self.fit is not None:
            s = self.fit.summary()
            out["fit"] = {"status": s["status"], "message": self.fit.message, "rmse_m": s["rmse"],
                          "nfev": s["nfev"], "starts": s["starts"]}
        if self.identifiability:
            out["identifiability"] = self.identifiability
        return out


def _matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    c = max(-1.0, min(1.0, (np.trace(R) - 1) / 2))
    th = math.acos(c)
    if th < 1e-9:
        return np.zeros(3)
    if abs(th - math.pi) < 1e-6:
        w, V = np.linalg.eigh((R + R.T) / 2)
        return V[:, np.argmax(w)] * th
    return th / (2 * math.sin(th)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def model_for(robot, model_name: str, **options):
    from robots.models import get_model

    model = get_model(model_name, robot, **options)
    if model.actuation != "displacement" and model.actuation not in ("tension", "pressure"):
        raise RequestError(f"model '{model_name}' has actuation {model.actuation!r}")
    return model


def default_fit_names(model) -> list[str]:
    specs = model.parameters()
    names = getattr(model, "calibration_defaults", None)
    return [n for n in (names or list(specs)) if n in specs]


def calibrate(ds: Dataset, robot, model_name: str = "pcc-statics", *, fit_names: list[str] | None = None,
              fixed: dict | None = None, train_split: str = "train", loss: str = "soft_l1",
              f_scale: float | None = None,
              max_nfev: int = 200, starts: int = 1, model_options: dict | None = None, prior: float = 1e-3,
              marker_offset: str = "tangent", progress: Callable[[int, str], Any] | None = None,
              model=None, tol: float = 1e-10, initial: dict | None = None,
              initial_registration: tuple | None = None, effects: list[str] | None = None) -> Calibration:
    """Fit ``model_name`` for ``robot`` on the ``train_split`` trials of ``ds``; evaluate every split.

    ``fit_names``: model parameters to fit (default: the model's calibration defaults);
    ``fixed``: values for model parameters held fixed (others stay nominal). ``loss``/``f_scale``:
    scipy's least-squares loss; the default ``soft_l1`` with ``f_scale`` = 1.5 % of the robot length
    (m) limits the pull of samples no static model can explain (slack, the loading/unloading gap)
    and was chosen by cross-validation over the pattern families of the OpenCR train splits.
    ``prior``: weight (m per natural unit of a parameter) of a weak pull of the model parameters
    towards their nominal values; it only decides directions the data cannot see at all (e.g. the
    overall stiffness level when no force is measured), and is left out of the identifiability
    analysis. ``initial``: start values of fitted model parameters (default nominal);
    ``initial_registration``: (R, t[, marker offsets]) to start from instead of the closed-form
    Kabsch guess (e.g. another model's calibration).
    ``progress(step, note)`` is called on every residual evaluation (at most ``max_nfev`` per start).
    ``marker_offset``: ``tangent`` fits each marker's offset along the backbone tangent, ``full``
    its whole 3-D offset in the body frame, ``none`` keeps the dataset's offsets.
    ``effects``: input effects fitted with the model (``backlash``, ``creep``: a memory of the
    command sequence that a static model lacks; :mod:`planner.calibration_inputs`)."""
    if marker_offset not in ("tangent", "full", "none"):
        raise RequestError(f"marker_offset: got {marker_offset!r}, expected tangent, full or none")
    t_start = time.perf_counter()
    model = model or model_for(robot, model_name, **(model_options or {}))
    if model.actuation != ds.meta.actuation:
        raise DatasetError(f"dataset actuation is {ds.meta.actuation!r} but model '{model_name}' takes {model.actuation!r}")
    if ds.n_actuators != model.n_actuators:
        raise DatasetError(f"dataset has {ds.n_actuators} actuation columns but model '{model_name}' of robot "
                           f"'{robot.name}' has {model.n_actuators} actuators")
    specs = model.parameters()
    names = list(fit_names) if fit_names is not None else default_fit_names(model)
    unknown = [n for n in names + list(fixed or {}) if n not in specs]
    if unknown:
        raise RequestError(f"model '{model_name}' has no parameter {unknown[0]!r}; parameters: {', '.join(specs)}")
    train_mask = ds.split_mask(train_split)
    if not train_mask.any():
        raise DatasetError(f"dataset has no trials in split {train_split!r}; give trials a split in meta.toml")
    train = ds.subset(train_mask)
    inputs = InputEffects(list(effects or []), model.actuation)
    if inputs:
        train = train.subset(train.trial_order())
        input_ctx = inputs.context(train, robot)
    markers = train.meta.markers
    meas = train.positions()                                  # (N, M, 3)
    seen = np.all(np.isfinite(meas), axis=2)                   # (N, M)
    if not seen.any():
        raise DatasetError("no marker position in the train split")
    base_params = {n: np.asarray(specs[n].nominal, dtype=float) for n in specs}
    for n, v in (fixed or {}).items():
        base_params[n] = np.broadcast_to(np.asarray(v, dtype=float), (specs[n].size,)).copy()
    start = {n: np.broadcast_to(np.asarray(v, dtype=float), (specs[n].size,)).copy() for n, v in (initial or {}).items()
             if n in specs}

    def full(p: dict) -> dict:
        out = dict(base_params)
        out.update({k: np.asarray(v, dtype=float) for k, v in p.items() if k in specs})
        return {k: (float(np.asarray(v).reshape(-1)[0]) if specs[k].size == 1 else np.asarray(v)) for k, v in out.items()}

    predictor = MarkerPredictor(model, [m.s for m in markers], train.act)
    input_parameters = inputs.parameters(input_ctx) if inputs else []
    if inputs:
        predictor.U = inputs.apply(input_ctx, {pp.name: pp.nominal for pp in input_parameters})
    offsets0 = np.array([m.offset for m in markers])           # (M, 3)
    # closed-form registration at the nominal model: Kabsch between predicted and measured markers
    P0, R0b, _, _ = predictor(full(start))
    body0 = P0 + np.einsum("nmab,mb->nma", R0b, offsets0)
    R0, t0 = kabsch(body0[seen], meas[seen]) if initial_registration is None else \
        (np.asarray(initial_registration[0], float), np.asarray(initial_registration[1], float))
    length = float(getattr(robot, "length", 1.0))
    f_scale = 0.015 * length if f_scale is None else float(f_scale)
    parameters = [Parameter(n, start[n] if n in start else np.asarray(specs[n].nominal, float),
                            specs[n].lower, specs[n].upper, specs[n].size, specs[n].unit) for n in names]
    parameters += [Parameter("reg_rotation", np.zeros(3), -0.6, 0.6, 3, "rad"),
                   Parameter("reg_translation", t0, t0 - length, t0 + length, 3, "m"),
                   ]
    n_mark = len(markers)
    axes = {"tangent": [2], "full": [0, 1, 2], "none": []}[marker_offset]
    if axes:
        lo = np.tile([-0.1 * length if a < 2 else -0.5 * length for a in axes], n_mark)
        d0 = np.zeros((n_mark, 3))
        if initial_registration is not None and len(initial_registration) > 2:
            for j, m in enumerate(markers):
                d0[j] = np.asarray(initial_registration[2].get(m.name, (0.0, 0.0, 0.0)), dtype=float)
        parameters.append(Parameter("reg_marker_offset", np.clip(d0[:, axes].reshape(-1), lo, -lo), lo, -lo,
                                    n_mark * len(axes), "m"))
    parameters += input_parameters
    input_keys = [pp.name for pp in input_parameters]
    flat_model = _flat_param_names(specs, list(specs))        # order of the model's packed vector
    cols_model = {key: i for i, key in enumerate(flat_model)}
    fit_cols = [cols_model[key] for key in _flat_param_names(specs, names)]

    def unpack(p: dict):
        Rr = rotvec_to_matrix(p["reg_rotation"]) @ R0
        t = np.asarray(p["reg_translation"], dtype=float)
        d = np.zeros((n_mark, 3))
        if axes:
            d[:, axes] = np.asarray(p["reg_marker_offset"], dtype=float).reshape(n_mark, len(axes))
        return Rr, t, d

    def input_values(p: dict) -> dict:
        return {k: float(np.asarray(p[k], dtype=float).reshape(-1)[0]) for k in input_keys}

    def predict_train(p: dict, jacobian: bool):
        if inputs:
            predictor.U = inputs.apply(input_ctx, input_values(p))
        P, Rb, dP, dR = predictor(full(p), jacobian=jacobian)
        Rr, t, d = unpack(p)
        local = offsets0 + d                                  # (M, 3)
        body = P + np.einsum("nmab,mb->nma", Rb, local)
        y = body @ Rr.T + t
        return y, body, P, Rb, dP, dR, local, Rr

    # weak prior on the model parameters (rows after the data rows)
    x_nom = np.concatenate([np.broadcast_to(np.asarray(pp.nominal, float), (pp.size,)) for pp in parameters[:len(names)]]) \
        if names else np.zeros(0)
    span_m = np.concatenate([np.broadcast_to(np.asarray(pp.upper, float) - np.asarray(pp.lower, float), (pp.size,))
                             for pp in parameters[:len(names)]]) if names else np.zeros(0)
    # a parameter's natural unit: its nominal magnitude, or a quarter of its bound span when nominal 0
    unit_m = np.where(np.abs(x_nom) > 1e-12 * span_m, np.abs(x_nom), 0.25 * span_m)
    n_data = int(seen.sum()) * 3

    def model_vector(p: dict) -> np.ndarray:
        return np.concatenate([np.atleast_1d(np.asarray(p[n], dtype=float)) for n in names]) if names else np.zeros(0)

    def residual(p: dict) -> np.ndarray:
        y = predict_train(p, False)[0]
        r = (y - meas)[seen]
        if progress:
            progress(1, f"rms {math.sqrt(np.mean(np.sum(r * r, axis=-1))) * 1e3:.2f} mm")
        return np.concatenate([r.reshape(-1), prior * (model_vector(p) - x_nom) / unit_m])

    def jacobian(p: dict) -> np.ndarray:
        y, body, P, Rb, dP, dR, local, Rr = predict_train(p, True)
        N, M = seen.shape
        cols = []
        # model parameters: R_reg (dP + dR local)
        dbody = dP + np.einsum("nmabk,mb->nmak", dR, local)    # (N, M, 3, Pm)
        Jm = np.einsum("ab,nmbk->nmak", Rr, dbody[..., fit_cols])
        cols.append(Jm)
        # rotation vector: finite differences of the registration alone (cheap, no model solve)
        w = np.asarray(p["reg_rotation"], dtype=float)
        Jr = np.empty((N, M, 3, 3))
        for k in range(3):
            h = np.zeros(3)
            h[k] = 1e-7
            Rp = rotvec_to_matrix(w + h) @ R0
            Rm = rotvec_to_matrix(w - h) @ R0
            Jr[..., k] = (body @ Rp.T - body @ Rm.T) / 2e-7
        cols.append(Jr)
        cols.append(np.broadcast_to(np.eye(3), (N, M, 3, 3)))
        if axes:
            Jd = np.zeros((N, M, 3, M * len(axes)))
            frame = np.einsum("ab,nmbc->nmac", Rr, Rb)          # R_reg * body axes
            for j in range(M):
                for q, a in enumerate(axes):
                    Jd[:, j, :, j * len(axes) + q] = frame[:, j, :, a]
            cols.append(Jd)
        if inputs:   # d marker / d q = d marker / d zero_offset (the command enters as q + z)
            Jq = np.einsum("ab,nmbk->nmak", Rr, dbody[..., zero_cols])
            dU = inputs.derivatives(input_ctx, input_values(p), base=predictor.U)   # U set by predict_train
            cols.append(np.einsum("nmai,nik->nmak", Jq, dU))
        J = np.concatenate(cols, axis=-1)                       # (N, M, 3, n_total)
        J = J[seen].reshape(-1, J.shape[-1])
        Jp = np.zeros((len(x_nom), J.shape[1]))
        Jp[:, :len(x_nom)] = np.diag(prior / unit_m)
        return np.vstack([J, Jp])

    n_steps = [0]


    use_jac = predictor.fast and getattr(model, "marker_frames", None) is not None
    per_actuator_zero = "zero_offset" in specs and specs["zero_offset"].size == model.n_actuators
    zero_cols = [cols_model[("zero_offset", i)] for i in range(model.n_actuators)] if per_actuator_zero else None
    if inputs and zero_cols is None:
        use_jac = False    # no sensitivity to the actuation: finite differences throughout
    t_fit = time.perf_counter()
    result = fit(residual, parameters, jacobian=jacobian if use_jac else None, loss=loss, f_scale=f_scale,
                 max_nfev=max_nfev, starts=starts, xtol=tol, ftol=tol)
    t_fit = time.perf_counter() - t_fit
    n_steps[0] = result.nfev
    p = result.params
    Rr, t, d = unpack(p)
    params = full({n: p[n] for n in names})
    cal = Calibration(model_name, robot, model, params, names, Rr, t,
                      {m.name: d[j].tolist() for j, m in enumerate(markers)}, fit=result,
                      dataset=str(ds.path or ds.meta.name), inputs=inputs if inputs else None,
                      input_params=input_values(p))
    data_only = FitResult(result.params, result.x, result.cost, result.rmse, result.residuals[:n_data],
                          result.jacobian[:n_data], {}, {}, result.nfev, result.status, result.message)
    cal.identifiability = identifiability(data_only, parameters)
    cal.errors = evaluate(cal, ds)
    cal.timing = {"fit_s": t_fit, "total_s": time.perf_counter() - t_start, "model_evaluations": predictor.evaluations,
                  "fast_path": bool(use_jac)}
    return cal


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


def thin_train(ds: Dataset, stride: int, split: str = "train") -> np.ndarray:
    """Mask keeping every ``stride``-th sample of each ``split`` trial and every other sample (for
    slow models, or dense grids whose neighbours carry the same information)."""
    if stride < 1:
        raise RequestError(f"train stride must be >= 1, got {stride}")
    keep = ~ds.split_mask(split)
    for tid in ds.trial_ids():
        if ds.trial_info(tid).split == split:
            rows = np.flatnonzero(ds.trial == tid)
            keep[rows[::stride]] = True
    return keep


def evaluate(cal: Calibration, ds: Dataset) -> dict:
    """Error tables per split (train, val, test present in the dataset): overall, per motion
    pattern and per marker."""
    length = float(getattr(cal.robot, "length", 1.0))
    pred = cal.predict(ds)
    meas = ds.positions()
    err = np.linalg.norm(pred - meas, axis=2)                  # (N, M)
    patterns = ds.patterns()
    splits = {tid_split for tid_split in ds.trial_split().values()}
    out = {}
    for split in ["train", *HELD_OUT, None]:
        if split not in splits:
            continue
        mask = ds.split_mask(split) if split else np.array([ds.trial_info(str(t)).split is None for t in ds.trial])
        if not mask.any():
            continue
        e = err[mask]
        entry = error_stats(e.reshape(-1), length)
        entry["by_pattern"] = stats_by(np.nanmean(e, axis=1), patterns[mask], length)
        if e.shape[1] > 1:
            entry["by_marker"] = {m.name: error_stats(e[:, j], length) for j, m in enumerate(ds.meta.markers)}
        out[split or "unassigned"] = entry
    return out


# ---------------------------------------------------------------------------------------------
# outputs: calibrated description, plots, text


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
    hook = getattr(cal.model, "calibrated_description", None)
    if callable(hook):
        raw, rest = hook(cal.params)
    else:
        import copy

        raw, rest = copy.deepcopy(cal.robot.to_dict()), dict(cal.params)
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
        lines.append(f"{split:6s} n={e['n']:5d}  mean {e['mean_mm']:6.2f} mm ({e['mean_pct']:.2f} %)  rms {e['rms_mm']:6.2f}"
                     f"  p95 {e['p95_mm']:6.2f}  max {e['max_mm']:6.2f} mm")
        for pat, s in e.get("by_pattern", {}).items():
            if s.get("n"):
                lines.append(f"         {pat:28s} n={s['n']:5d} mean {s['mean_mm']:6.2f}  p95 {s['p95_mm']:6.2f}  "
                             f"max {s['max_mm']:6.2f} mm")
    return "\n".join(lines)
