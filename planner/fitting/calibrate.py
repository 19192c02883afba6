"""Calibration of a mechanics model on recorded data (``crp-dataset/1``), model-agnostic.

What is fitted, on the train split only:

* the model's own parameters (``model.parameters()``: a name -> :class:`ParamSpec` table; by default
  the model's declared ``calibration_defaults``, else all of them), evaluated through
  ``model.forward(u, params=...)``;
* a rigid registration of the model's base frame in the measurement frame: rotation ``R`` (a
  rotation vector about a closed-form Kabsch initial guess) and translation ``t``, plus for each
  marker a correction of its offset along the backbone tangent at its arc length (the marker
  stalk / tip-cap length);
* optionally input effects (:mod:`planner.fitting.inputs`) between the command and the mechanics.

A measured marker is predicted as ``R (p(s) + R_b(s) (o + d e_z)) + t`` with ``p(s), R_b(s)`` the model's
backbone position and frame at the marker's arc length ``s``, ``o`` the dataset's marker offset and
``d`` the fitted tangent correction. Held-out splits (``val``, ``test``) are only evaluated.

Models may declare a fast path (``capabilities.marker_frames``): ``marker_frames(U, stations, params,
warm=None, jacobian=False) -> (P, R, dP, dR, state)`` (positions (N, S, 3) and frames (N, S, 3, 3) at
arc lengths ``stations`` for all samples at once, with derivatives with respect to the packed
parameters in the order of ``parameters()``). Without it the calibration calls ``forward`` per sample
and the least squares uses finite differences. ``pcc-statics`` has the fast path (exact implicit-function
sensitivities).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from planner.datasets.format import Dataset, DatasetError
from planner.errors import RequestError
from planner.fitting.identifiability import data_rows, identifiability
from planner.fitting.inputs import InputEffects
from planner.fitting.predict import MarkerPredictor
from planner.fitting.registration import kabsch, place_markers, registration_columns, through_registration
from robots.models.so3 import matrix_to_rotvec, rotvec_to_matrix
from solvers.identification import FitResult, Parameter, fit

HELD_OUT = ("val", "test")
MARKER_OFFSET_AXES = {"tangent": [2], "full": [0, 1, 2], "none": []}


@dataclass(frozen=True)
class CalibrationOptions:
    """How :func:`calibrate` fits; the defaults are the ones ``crp calibrate`` uses.

    ``fit_names``: model parameters to fit (None: the model's calibration defaults); ``fixed``:
    values for model parameters held fixed (others stay nominal). ``train_split``: the trials fitted.
    ``loss``/``f_scale``: scipy's least-squares loss; the default ``soft_l1`` with ``f_scale`` = 1.5 %
    of the robot length (m) limits the pull of samples no static model can explain (slack, the
    loading/unloading gap) and was chosen by cross-validation over the pattern families of the OpenCR
    train splits. ``max_nfev``: evaluation budget per start; ``starts``: least-squares starts;
    ``tol``: its xtol and ftol. ``model_options``: passed to the model when :func:`calibrate`
    builds it. ``prior``: weight (m per natural unit of a parameter) of a weak pull of the model
    parameters towards their nominal values; it only decides directions the data cannot see at all
    (e.g. the overall stiffness level when no force is measured), and is left out of the
    identifiability analysis. ``marker_offset``: ``tangent`` fits each marker's offset along the
    backbone tangent, ``full`` its whole 3-D offset in the body frame, ``none`` keeps the dataset's
    offsets. ``initial``: start values of fitted model parameters (default nominal);
    ``initial_registration``: (R, t[, marker offsets]) to start from instead of the closed-form
    Kabsch guess (e.g. another model's calibration). ``effects``: input effects fitted with the
    model (``backlash``, ``creep``: a memory of the command sequence that a static model lacks)."""

    fit_names: tuple[str, ...] | list[str] | None = None
    fixed: dict | None = None
    train_split: str = "train"
    loss: str = "soft_l1"
    f_scale: float | None = None
    max_nfev: int = 200
    starts: int = 1
    tol: float = 1e-10
    model_options: dict | None = None
    prior: float = 1e-3
    marker_offset: str = "tangent"
    initial: dict | None = None
    initial_registration: tuple | None = None
    effects: tuple[str, ...] | list[str] = ()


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
# the result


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
        for j, m in enumerate(markers):   # marker by marker (2-D products: the numbers the files were made with)
            local = np.asarray(m.offset) + np.asarray(self.marker_offsets.get(m.name, (0.0, 0.0, 0.0)), dtype=float)
            body = P[:, j] + np.einsum("nab,b->na", R[:, j], local)
            out[:, j] = body @ self.rotation.T + self.translation
        return out

    def input_effect_table(self) -> dict:
        """{effect: {parameter: value}} of the fitted input effects."""
        return InputEffects.table(self.input_params)

    def registration(self) -> dict:
        return {"rotation": self.rotation.tolist(), "translation_m": self.translation.tolist(),
                "rotation_vector_rad": matrix_to_rotvec(self.rotation).tolist(),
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


# ---------------------------------------------------------------------------------------------
# the least-squares problem


def model_for(robot, model_name: str, **options):
    from robots.models import get_model

    model = get_model(model_name, robot, **options)
    if model.actuation != "displacement" and model.actuation not in ("tension", "pressure"):
        raise RequestError(f"model '{model_name}' has actuation {model.actuation!r}")
    return model


def default_fit_names(model) -> list[str]:
    specs = model.parameters()
    return [n for n in (model.calibration_defaults or list(specs)) if n in specs]


def _flat_param_names(specs: dict, names: list[str]) -> list[tuple[str, int]]:
    out = []
    for n in names:
        out += [(n, k) for k in range(specs[n].size)]
    return out


class TrainFit:
    """The least-squares problem of one calibration on its train rows: the parameters (model,
    registration, input effects), their residuals (data rows, then the weak prior rows) and their
    Jacobian (exact through the model's fast path when it has one)."""

    def __init__(self, model, robot, train: Dataset, names: list[str], options: CalibrationOptions,
                 progress: Callable[[int, str], Any] | None = None) -> None:
        specs = self.specs = model.parameters()
        self.names = names
        self.prior = options.prior
        self.progress = progress
        self.inputs = inputs = InputEffects(list(options.effects or []), model.actuation)
        if inputs:
            train = train.subset(train.trial_order())
            self.input_ctx = inputs.context(train, robot)
        self.markers = markers = train.meta.markers
        self.meas = train.positions()                                  # (N, M, 3)
        self.seen = np.all(np.isfinite(self.meas), axis=2)              # (N, M)
        if not self.seen.any():
            raise DatasetError("no marker position in the train split")
        self.base_params = {n: np.asarray(specs[n].nominal, dtype=float) for n in specs}
        for n, v in (options.fixed or {}).items():
            self.base_params[n] = np.broadcast_to(np.asarray(v, dtype=float), (specs[n].size,)).copy()
        start = {n: np.broadcast_to(np.asarray(v, dtype=float), (specs[n].size,)).copy()
                 for n, v in (options.initial or {}).items() if n in specs}
        self.predictor = MarkerPredictor(model, [m.s for m in markers], train.act)
        input_parameters = inputs.parameters(self.input_ctx) if inputs else []
        if inputs:
            self.predictor.U = inputs.apply(self.input_ctx, {pp.name: pp.nominal for pp in input_parameters})
        self.offsets0 = np.array([m.offset for m in markers])            # (M, 3)
        self.R0, t0 = self._initial_registration(start, options.initial_registration)
        length = self.length = float(robot.length)
        self.f_scale = 0.015 * length if options.f_scale is None else float(options.f_scale)
        self.axes = MARKER_OFFSET_AXES[options.marker_offset]
        self.parameters = [Parameter(n, start[n] if n in start else np.asarray(specs[n].nominal, float),
                                     specs[n].lower, specs[n].upper, specs[n].size, specs[n].unit) for n in names]
        self.parameters += [Parameter("reg_rotation", np.zeros(3), -0.6, 0.6, 3, "rad"),
                            Parameter("reg_translation", t0, t0 - length, t0 + length, 3, "m")]
        if self.axes:
            self.parameters.append(self._marker_offset_parameter(options.initial_registration))
        self.parameters += input_parameters
        self.input_keys = [pp.name for pp in input_parameters]
        cols_model = {key: i for i, key in enumerate(_flat_param_names(specs, list(specs)))}   # packed order
        self.fit_cols = [cols_model[key] for key in _flat_param_names(specs, names)]
        per_actuator_zero = "zero_offset" in specs and specs["zero_offset"].size == model.n_actuators
        self.zero_cols = [cols_model[("zero_offset", i)] for i in range(model.n_actuators)] if per_actuator_zero \
            else None
        # weak prior on the model parameters (rows after the data rows); a parameter's natural unit:
        # its nominal magnitude, or a quarter of its bound span when nominal 0
        fitted = self.parameters[:len(names)]
        self.x_nom = np.concatenate([np.broadcast_to(np.asarray(pp.nominal, float), (pp.size,)) for pp in fitted]) \
            if names else np.zeros(0)
        span_m = np.concatenate([np.broadcast_to(np.asarray(pp.upper, float) - np.asarray(pp.lower, float), (pp.size,))
                                 for pp in fitted]) if names else np.zeros(0)
        self.unit_m = np.where(np.abs(self.x_nom) > 1e-12 * span_m, np.abs(self.x_nom), 0.25 * span_m)
        self.n_data = int(self.seen.sum()) * 3
        # no sensitivity to the actuation without a per-actuator zero offset: finite differences throughout
        self.exact_jacobian = self.predictor.fast and not (inputs and self.zero_cols is None)

    def _initial_registration(self, start: dict, given: tuple | None) -> tuple[np.ndarray, np.ndarray]:
        """Closed-form registration at the start values: Kabsch between predicted and measured
        markers, unless one is given."""
        P0, R0b, _, _ = self.predictor(self.model_params(start))
        body0 = P0 + np.einsum("nmab,mb->nma", R0b, self.offsets0)
        if given is None:
            return kabsch(body0[self.seen], self.meas[self.seen])
        return np.asarray(given[0], float), np.asarray(given[1], float)

    def _marker_offset_parameter(self, given: tuple | None) -> Parameter:
        axes, n_mark = self.axes, len(self.markers)
        lo = np.tile([-0.1 * self.length if a < 2 else -0.5 * self.length for a in axes], n_mark)
        d0 = np.zeros((n_mark, 3))
        if given is not None and len(given) > 2:
            for j, m in enumerate(self.markers):
                d0[j] = np.asarray(given[2].get(m.name, (0.0, 0.0, 0.0)), dtype=float)
        return Parameter("reg_marker_offset", np.clip(d0[:, axes].reshape(-1), lo, -lo), lo, -lo,
                         n_mark * len(axes), "m")

    def model_params(self, p: dict) -> dict:
        """Every model parameter: the fitted ones from ``p``, the others fixed or nominal."""
        specs = self.specs
        out = dict(self.base_params)
        out.update({k: np.asarray(v, dtype=float) for k, v in p.items() if k in specs})
        return {k: (float(np.asarray(v).reshape(-1)[0]) if specs[k].size == 1 else np.asarray(v))
                for k, v in out.items()}

    def registration(self, p: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rotation, translation and the (M, 3) marker offset corrections of ``p``."""
        Rr = rotvec_to_matrix(p["reg_rotation"]) @ self.R0
        t = np.asarray(p["reg_translation"], dtype=float)
        d = np.zeros((len(self.markers), 3))
        if self.axes:
            d[:, self.axes] = np.asarray(p["reg_marker_offset"], dtype=float).reshape(len(self.markers), len(self.axes))
        return Rr, t, d

    def input_values(self, p: dict) -> dict:
        return {k: float(np.asarray(p[k], dtype=float).reshape(-1)[0]) for k in self.input_keys}

    def _predict(self, p: dict, jacobian: bool):
        if self.inputs:
            self.predictor.U = self.inputs.apply(self.input_ctx, self.input_values(p))
        P, Rb, dP, dR = self.predictor(self.model_params(p), jacobian=jacobian)
        Rr, t, d = self.registration(p)
        local = self.offsets0 + d                                  # (M, 3)
        body, y = place_markers(P, Rb, local, Rr, t)
        return y, body, Rb, dP, dR, local, Rr

    def _model_vector(self, p: dict) -> np.ndarray:
        return np.concatenate([np.atleast_1d(np.asarray(p[n], dtype=float)) for n in self.names]) if self.names \
            else np.zeros(0)

    def residual(self, p: dict) -> np.ndarray:
        y = self._predict(p, False)[0]
        r = (y - self.meas)[self.seen]
        if self.progress:
            self.progress(1, f"rms {math.sqrt(np.mean(np.sum(r * r, axis=-1))) * 1e3:.2f} mm")
        return np.concatenate([r.reshape(-1), self.prior * (self._model_vector(p) - self.x_nom) / self.unit_m])

    def jacobian(self, p: dict) -> np.ndarray:
        y, body, Rb, dP, dR, local, Rr = self._predict(p, True)
        cols = [through_registration(Rr, dP[..., self.fit_cols], dR[..., self.fit_cols], local)]
        cols += registration_columns(body, Rb, p["reg_rotation"], self.R0, Rr, self.axes)
        if self.inputs:   # d marker / d q = d marker / d zero_offset (the command enters as q + z)
            Jq = through_registration(Rr, dP[..., self.zero_cols], dR[..., self.zero_cols], local)
            dU = self.inputs.derivatives(self.input_ctx, self.input_values(p), base=self.predictor.U)
            cols.append(np.einsum("nmai,nik->nmak", Jq, dU))
        J = np.concatenate(cols, axis=-1)                       # (N, M, 3, n_total)
        J = J[self.seen].reshape(-1, J.shape[-1])
        Jp = np.zeros((len(self.x_nom), J.shape[1]))
        Jp[:, :len(self.x_nom)] = np.diag(self.prior / self.unit_m)
        return np.vstack([J, Jp])


# ---------------------------------------------------------------------------------------------
# calibration


def calibrate(ds: Dataset, robot, model_name: str = "pcc-statics", options: CalibrationOptions | None = None, *,
              model=None, progress: Callable[[int, str], Any] | None = None) -> Calibration:
    """Fit ``model_name`` (or the given ``model``) for ``robot`` on the train trials of ``ds`` as
    ``options`` say (:class:`CalibrationOptions`); evaluate every split. ``progress(step, note)`` is
    called on every residual evaluation (at most ``max_nfev`` per start)."""
    options = options or CalibrationOptions()
    if options.marker_offset not in MARKER_OFFSET_AXES:
        raise RequestError(f"marker_offset: got {options.marker_offset!r}, expected tangent, full or none")
    t_start = time.perf_counter()
    model = model or model_for(robot, model_name, **(options.model_options or {}))
    if model.actuation != ds.meta.actuation:
        raise DatasetError(f"dataset actuation is {ds.meta.actuation!r} but model '{model_name}' "
                           f"takes {model.actuation!r}")
    if ds.n_actuators != model.n_actuators:
        raise DatasetError(f"dataset has {ds.n_actuators} actuation columns but model '{model_name}' of robot "
                           f"'{robot.name}' has {model.n_actuators} actuators")
    specs = model.parameters()
    names = list(options.fit_names) if options.fit_names is not None else default_fit_names(model)
    unknown = [n for n in names + list(options.fixed or {}) if n not in specs]
    if unknown:
        raise RequestError(f"model '{model_name}' has no parameter {unknown[0]!r}; parameters: {', '.join(specs)}")
    train_mask = ds.split_mask(options.train_split)
    if not train_mask.any():
        raise DatasetError(f"dataset has no trials in split {options.train_split!r}; give trials a split in meta.toml")
    problem = TrainFit(model, robot, ds.subset(train_mask), names, options, progress)
    t_fit = time.perf_counter()
    result = fit(problem.residual, problem.parameters, jacobian=problem.jacobian if problem.exact_jacobian else None,
                 loss=options.loss, f_scale=problem.f_scale, max_nfev=options.max_nfev, starts=options.starts,
                 xtol=options.tol, ftol=options.tol)
    t_fit = time.perf_counter() - t_fit
    p = result.params
    Rr, t, d = problem.registration(p)
    cal = Calibration(model_name, robot, model, problem.model_params({n: p[n] for n in names}), names, Rr, t,
                      {m.name: d[j].tolist() for j, m in enumerate(problem.markers)}, fit=result,
                      dataset=str(ds.path or ds.meta.name), inputs=problem.inputs if problem.inputs else None,
                      input_params=problem.input_values(p))
    cal.identifiability = identifiability(data_rows(result, problem.n_data), problem.parameters)
    cal.errors = evaluate(cal, ds)
    cal.timing = {"fit_s": t_fit, "total_s": time.perf_counter() - t_start,
                  "model_evaluations": problem.predictor.evaluations, "fast_path": bool(problem.exact_jacobian)}
    return cal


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
    length = float(cal.robot.length)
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
