"""Predicted marker positions in the measurement frame, with their Jacobian, for calibration and
diagnosis alike: the model evaluated at the markers' arc lengths, then placed through the
registration of :mod:`planner.fitting.registration` (one implementation of the marker formula and
of the registration's Jacobian columns).

* :class:`MarkerPredictor` (calibration): a model's own parameters, through the model's batch
  fast path (``capabilities.marker_frames``) or ``forward`` per sample.
* :class:`EffectModel` (diagnosis): a kernel (:mod:`planner.fitting.kernels`) composed with effects.
  Parameters, in this order: ``stiffness`` (the backbone stiffness scale per section, always
  fitted), ``tendon_angle`` (optional, ``fit_angles``: the routing angle correction of each tendon;
  off by default: on the OpenCR recordings it lowers the train error but raises the held-out one),
  ``reg_rotation`` (rotation vector about a closed-form Kabsch guess), ``reg_translation``,
  ``reg_marker_offset`` (each marker's offset along the backbone tangent), ``reg_delay`` (the
  tracker's lag behind the command stream, 0 to 1 sample: the rig's timing, applied to the
  commands before any effect), then ``<effect>.<param>`` for each effect. A marker at arc length s
  with offset o is predicted as ``R_reg (p'(s) + R_b(s) (o + d e_z)) + t`` with p' the backbone
  positions after the output-port effects (a linear map over the stations: axial compression), p
  itself without them. Its Jacobian is exact through the kernel and by finite differences through
  the effects' sequence maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.fitting.registration import fractional_delay, place_markers, registration_columns, through_registration
from robots.effects.base import Effect, ModelState, SampleContext
from robots.models.so3 import rotvec_to_matrix
from solvers.identification import Parameter

DELAY_STEP = 1e-4   # samples: forward difference of the delay through the (cheap) input chain


class MarkerPredictor:
    """Backbone positions and frames at the markers' arc lengths for every sample, through the
    model's batch fast path when its capabilities declare one (``marker_frames``)."""

    def __init__(self, model, stations: list[float], U: np.ndarray):
        self.model = model
        self.stations = [float(s) for s in stations]
        self.U = np.asarray(U, dtype=float)
        self.fast = bool(model.capabilities.marker_frames)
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


@dataclass
class Prediction:
    Y: np.ndarray                 # (N, M, 3)
    J: np.ndarray | None          # (N, M, 3, P)
    P: np.ndarray                 # (N, S, 3) backbone positions at the stations (base frame)
    state: ModelState
    u_eff: np.ndarray


class EffectModel:
    """Kernel + effects + registration on one block of whole trials (see the module doc)."""

    def __init__(self, kernel, effects: list[Effect], ctx: SampleContext, marker_s: list[float],
                 marker_offsets: np.ndarray, R0: np.ndarray, key: str = "", fit_angles: bool = False) -> None:
        self.kernel = kernel
        self.effects = sorted(effects, key=lambda e: e.order)
        self.ctx = ctx
        self.key = key
        self.stations = list(kernel.stations)
        self.marker_station = [self.stations.index(float(s)) for s in marker_s]
        self.offsets = np.asarray(marker_offsets, dtype=float)
        self.R0 = np.asarray(R0, dtype=float)
        self.M = len(marker_s)
        end = ctx.tendon_end
        self.end_station = None if end is None else [int(np.argmin(np.abs(np.array(self.stations) - e))) for e in end]
        self.state = ModelState.zeros(ctx.N, ctx.n)
        self._primed = False
        self.specs = {e.name: e.parameters(ctx) for e in self.effects}
        self.fit_angles = bool(fit_angles) and "tendon_angle" in kernel.role_sizes()

    # -- parameters -------------------------------------------------------------------------
    def parameters(self, t0: np.ndarray, length: float) -> list[Parameter]:
        m = self.kernel.role_sizes()["stiffness_scale"]
        out = [Parameter("stiffness", np.ones(m), 0.05, 20.0, m, "1")]
        if self.fit_angles:
            n = self.kernel.role_sizes()["tendon_angle"]
            out.append(Parameter("tendon_angle", np.zeros(n), -0.5, 0.5, n, "rad"))
        out += [Parameter("reg_rotation", np.zeros(3), -0.6, 0.6, 3, "rad"),
               Parameter("reg_translation", t0, t0 - length, t0 + length, 3, "m"),
               Parameter("reg_marker_offset", np.zeros(self.M), -0.1 * length, 0.1 * length, self.M, "m"),
               Parameter("reg_delay", 0.0, 0.0, 1.0, 1, "samples")]
        for e in self.effects:
            for k, spec in self.specs[e.name].items():
                out.append(Parameter(f"{e.name}.{k}", spec.nominal, spec.lower, spec.upper, 1, spec.unit))
        return out

    def effect_params(self, x: dict, effect: Effect) -> dict:
        return {k: float(x[f"{effect.name}.{k}"]) for k in self.specs[effect.name]}

    # -- pieces -----------------------------------------------------------------------------
    def _inputs(self, x: dict, state: ModelState) -> np.ndarray:
        u = fractional_delay(self.ctx.u, float(x.get("reg_delay", 0.0)), self.ctx.starts, self.ctx.rest)
        for e in self.effects:
            if e.has_input():
                u = e.input(u, self.ctx, self.effect_params(x, e), state)
        return u

    def _roles(self, x: dict) -> tuple[dict, dict]:
        values = {"stiffness_scale": np.asarray(x["stiffness"], dtype=float)}
        if self.fit_angles and "tendon_angle" in x:
            values["tendon_angle"] = np.asarray(x["tendon_angle"], dtype=float)
        derivs = {}
        gravity = None
        for e in self.effects:
            for role, (value, d) in e.model(self.ctx, self.effect_params(x, e)).items():
                if role == "gravity":
                    gravity = value
                else:
                    values[role] = float(np.asarray(value))
                derivs[(e.name, role)] = d
        values["gravity"] = gravity
        return values, derivs

    def _output_map(self, x: dict, state: ModelState) -> np.ndarray | None:
        """(N, S, S) station map of the output-port effects, None when there is none."""
        C = None
        for e in self.effects:
            if e.has_output():
                Ce = e.output(self.ctx, self.effect_params(x, e), state, self.stations)
                C = Ce if C is None else np.einsum("nab,nbc->nac", Ce, C)
        return C

    def _new_state(self, out, values) -> ModelState:
        T = np.asarray(out.tension, dtype=float)
        k = self.kernel.tendon_stiffness(values)
        stretch = T / k[None, :] if np.all(np.isfinite(k)) else np.zeros_like(T)
        if self.end_station is not None and len(self.end_station) == T.shape[1]:
            tz = out.R[:, self.end_station, 2, 2]
            wrap = np.arccos(np.clip(tz, -1.0, 1.0))
        else:
            wrap = np.zeros_like(T)
        return ModelState(T, stretch, wrap)

    def _relax(self, old: ModelState, new: ModelState) -> ModelState:
        """Damped fixed-point update of the loads (plain iteration can oscillate when compression
        or friction feed back strongly on the tension); a fresh state is taken as it is."""
        if not self._primed:
            self._primed = True
            return new
        w = 0.5
        return ModelState(w * old.tension + (1 - w) * new.tension, w * old.stretch + (1 - w) * new.stretch,
                          w * old.wrap + (1 - w) * new.wrap)

    def uses_state(self) -> bool:
        return any(e.uses_state for e in self.effects)

    # -- prediction -------------------------------------------------------------------------
    def predict(self, x: dict, jacobian: bool = False, settle: int = 1) -> Prediction:
        """Marker positions (and Jacobian); ``settle`` > 1 iterates the load fixed point of
        load-dependent effects (the state of the previous call is the first guess)."""
        values, derivs = self._roles(x)
        gravity = values.pop("gravity")
        passes = max(1, settle if self.uses_state() else 1)
        for k in range(passes):
            u = self._inputs(x, self.state)
            last = k == passes - 1
            out = self.kernel.evaluate(u, gravity, values, jacobian=jacobian and last, key=self.key)
            state_used = self.state
            self.state = self._relax(self.state, self._new_state(out, values))
        C = self._output_map(x, state_used)
        Pm = out.P if C is None else np.einsum("nab,nbc->nac", C, out.P)
        Rr = rotvec_to_matrix(np.asarray(x["reg_rotation"], float)) @ self.R0
        t = np.asarray(x["reg_translation"], float)
        d = np.asarray(x["reg_marker_offset"], float).reshape(self.M)
        local = self.offsets.copy()
        local[:, 2] += d
        Ps = Pm[:, self.marker_station]                       # (N, M, 3)
        Rs = out.R[:, self.marker_station]                    # (N, M, 3, 3)
        body, Y = place_markers(Ps, Rs, local, Rr, t)
        if not jacobian:
            return Prediction(Y, None, Pm, state_used, u)
        N, M = Y.shape[:2]

        def through_kernel(dP: np.ndarray, dR: np.ndarray) -> np.ndarray:
            """(N, S, 3, k), (N, S, 3, 3, k) kernel derivatives -> marker derivatives (N, M, 3, k)."""
            if C is not None:
                dP = np.einsum("nab,nbck->nack", C, dP)
            return through_registration(Rr, dP[:, self.marker_station], dR[:, self.marker_station], local)

        cols = [through_kernel(out.dP["stiffness_scale"], out.dR["stiffness_scale"])]
        if self.fit_angles:
            cols.append(through_kernel(out.dP["tendon_angle"], out.dR["tendon_angle"]))
        cols += registration_columns(body, Rs, x["reg_rotation"], self.R0, Rr, [2])
        dPu = through_kernel(out.dPu, out.dRu)                        # (N, M, 3, n)
        xd = dict(x)
        xd["reg_delay"] = float(x.get("reg_delay", 0.0)) + DELAY_STEP
        du = (self._inputs(xd, state_used) - u) / DELAY_STEP                # (N, n)
        cols.append(np.einsum("nmak,nk->nma", dPu, du)[..., None])
        for e in self.effects:
            names = list(self.specs[e.name])
            Je = np.zeros((N, M, 3, len(names)))
            p0 = self.effect_params(x, e)
            # model port: chain through the kernel's role derivatives
            for (ename, role), dval in derivs.items():
                if ename != e.name or role not in out.dP:
                    continue
                dKr = through_kernel(out.dP[role], out.dR[role])          # (N, M, 3, k)
                dval = np.asarray(dval, dtype=float)
                if role == "gravity":                                  # dval (N, 3, Pe)
                    Je += np.einsum("nmak,nkp->nmap", dKr, dval)
                else:                                                  # dval (1, Pe)
                    Je += dKr[..., :1] * dval.reshape(1, 1, 1, -1)
            # input and output ports: finite differences of the (cheap) sequence maps
            if e.has_input() or e.has_output():
                for c, name in enumerate(names):
                    spec = self.specs[e.name][name]
                    h = 1e-6 * (spec.upper - spec.lower)
                    if p0[name] + h > spec.upper:
                        h = -h
                    xp = dict(x)
                    xp[f"{e.name}.{name}"] = p0[name] + h
                    if e.has_input():
                        du = (self._inputs(xp, state_used) - u) / h            # (N, n)
                        Je[..., c] += np.einsum("nmak,nk->nma", dPu, du)
                    if e.has_output():
                        dC = (self._output_map(xp, state_used) - C) / h       # (N, S, S)
                        dPm = np.einsum("nab,nbc->nac", dC, out.P)[:, self.marker_station]
                        Je[..., c] += np.einsum("ab,nmb->nma", Rr, dPm)
            cols.append(Je)
        J = np.concatenate(cols, axis=-1)
        return Prediction(Y, J, Pm, state_used, u)
