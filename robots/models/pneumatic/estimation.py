"""Contact-force estimation for the pneumatic segment (seed 003, section 4.C): given the chamber
pressures and a measured shape (marker points along the body, optionally the tip orientation of an
EM sensor), estimate the external force and where along the body it acts.

The unknowns are the force f and its material arc length s. With ``contact="normal"`` (default)
the force is taken normal to the body surface at s (a frictionless indenter or obstacle: two
components in the cross-section plane); ``contact="any"`` also estimates the axial component,
which the shape barely shows (the axial compliance is ~1 mm/N for the STIFF-FLOP body, so with
0.5 mm marker noise that component is only known to ~0.2 N). The force is parametrised in the
body frame at s, which makes every model evaluation a single explicit
tip-to-base pass (no orientation iteration); the physical force is reported in the base frame
(the frames at the two nodes around s, weighted as the load is lumped). A single static
equilibrium is the same whether the load is thought of as body- or base-fixed, so nothing is lost.

The fit is bounded least squares with :func:`solvers.identification.fit`: first the force alone
at each position of a grid along the body (the residual is nearly linear in f), then the best few
grid points are refined jointly in (f, s). Residuals are marker errors divided by the marker noise,
so the returned standard errors are in N and m.

:func:`synthetic_measurement` makes test data that the estimator did not produce: a finer
discretisation (400 sections by default against the estimator's 100), the load applied in the base
frame (a fixed indenter direction, solved through the tip-orientation iteration) and Gaussian
marker noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from robots.errors import ModelInputError
from robots.models.loads import Loads, PointLoad
from robots.models.pneumatic.laws import LawRangeError
from robots.models.pneumatic.model import PneumaticModel
from robots.models.so3 import skew
from solvers.identification import Parameter, fit


def quarter_of(s: float, length: float) -> int:
    """Quarter of the body counted from the tip, as in the paper: 1 = distal quarter (tip
    included), 4 = the quarter at the base."""
    frac = float(s) / length
    return int(min(4, max(1, 4 - int(np.floor(min(frac, 1.0 - 1e-12) * 4.0)))))


@dataclass
class Measurement:
    """What the estimator is given. ``marker_s`` are material arc lengths (m) of the markers,
    ``markers`` their measured base-frame positions (k, 3), ``noise`` the marker standard deviation
    (m). ``tip_rotation`` (3x3, optional) is an orientation sensor at the tip with standard
    deviation ``angle_noise`` (rad). ``base_wrench`` (6, optional) is a force/torque sensor under
    the base reporting the resultant of the external loads (N, N m about the base origin, base
    frame) with standard deviations ``wrench_noise`` (force, moment)."""

    pressures: np.ndarray
    marker_s: np.ndarray
    markers: np.ndarray
    noise: float = 5e-4
    tip_rotation: np.ndarray | None = None
    angle_noise: float = 0.01
    base_wrench: np.ndarray | None = None
    wrench_noise: tuple[float, float] = (0.02, 5e-4)
    truth: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.pressures = np.asarray(self.pressures, dtype=float)
        self.marker_s = np.asarray(self.marker_s, dtype=float).reshape(-1)
        self.markers = np.asarray(self.markers, dtype=float).reshape(-1, 3)
        if self.markers.shape[0] != self.marker_s.size:
            raise ModelInputError(f"{self.markers.shape[0]} marker positions "
                                  f"for {self.marker_s.size} marker arc lengths")
        if not self.noise > 0:
            raise ModelInputError(f"marker noise is {self.noise}, must be > 0 m")


@dataclass
class ForceEstimate:
    force: np.ndarray            # base frame, N
    force_local: np.ndarray      # body frame at s, N
    s: float                     # material arc length of the contact, m
    quarter: int                 # 1 (tip quarter) .. 4 (base quarter)
    rms_residual: float          # marker RMS misfit, m
    std_force: np.ndarray        # body-frame standard errors, N
    std_s: float                 # m
    status: str
    evaluations: int
    candidates: list = field(default_factory=list)   # (s, cost) of the grid stage

    @property
    def magnitude(self) -> float:
        return float(np.linalg.norm(self.force))

    def to_dict(self) -> dict[str, Any]:
        return {"force_N": self.force.tolist(), "magnitude_N": self.magnitude, "s_m": self.s,
                "quarter_from_tip": self.quarter, "force_local_N": self.force_local.tolist(),
                "std_force_local_N": self.std_force.tolist(), "std_s_m": self.std_s,
                "rms_residual_m": self.rms_residual, "status": self.status, "evaluations": self.evaluations}


def _lumped_rotation(shape, s: float, length: float, n: int) -> np.ndarray:
    """(1 - w) R_i + w R_{i+1}: how a body-frame load at s between nodes i, i+1 acts in the base frame."""
    x = min(max(s / length * n, 0.0), float(n))
    i = min(int(np.floor(x)), n - 1)
    w = x - i
    return (1.0 - w) * shape.rotations[i] + w * shape.rotations[i + 1]


CONTACTS = ("normal", "any")


def estimate_contact_force(model: PneumaticModel, meas: Measurement, *, contact: str = "normal",
                           force_bound: float = 5.0, s_range: tuple[float, float] | None = None, grid: int = 12,
                           refine: int = 3, params: dict | None = None) -> ForceEstimate:
    """Estimate one contact force (base frame) and its arc length from pressures and markers."""
    if contact not in CONTACTS:
        raise ModelInputError(f"contact is {contact!r}, allowed: {', '.join(CONTACTS)}")
    L = model.length
    s_lo, s_hi = s_range or (0.0, L)
    if not (0.0 <= s_lo < s_hi <= L + 1e-12):
        raise ModelInputError(f"s_range [{s_lo}, {s_hi}] m must lie within [0, {L:g}] m")
    u = model.check_actuation(meas.pressures)
    evals = [0]

    def residual_at(f_local, s):
        evals[0] += 1
        try:
            pts, tip_R, wrench = model.points(u, meas.marker_s, local_loads=[(s, f_local)], params=params)
        except LawRangeError:
            return None
        r = (pts - meas.markers).ravel() / meas.noise
        if meas.base_wrench is not None:
            sf, sm = meas.wrench_noise
            r = np.concatenate((r, (wrench[:3] - meas.base_wrench[:3]) / sf, (wrench[3:] - meas.base_wrench[3:]) / sm))
        if meas.tip_rotation is not None:
            D = tip_R.T @ meas.tip_rotation
            r = np.r_[r, 0.5 * np.array([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]]) / meas.angle_noise]
        return r

    size = meas.markers.size + (3 if meas.tip_rotation is not None else 0) + (6 if meas.base_wrench is not None else 0)

    def safe(r):
        return np.full(size, 1e3) if r is None else r

    axes = "xy" if contact == "normal" else "xyz"
    fparams = [Parameter(f"f{a}", 0.0, -force_bound, force_bound, unit="N") for a in axes]

    def f_of(p):
        return [p["fx"], p["fy"], p.get("fz", 0.0)]

    # grid stage: the force alone at fixed positions (distal end first: the tip is a common contact)
    s_grid = np.linspace(s_hi, s_lo + (s_hi - s_lo) / grid, grid)
    stage = []
    for s in s_grid:
        res = fit(lambda p, s=s: safe(residual_at(f_of(p), s)), fparams, xtol=1e-8, ftol=1e-8)
        stage.append((float(res.cost), float(s), res))
    stage.sort(key=lambda t: t[0])
    best = None
    for cost, s0, res in stage[:refine]:
        joint = fparams + [Parameter("s", s0, s_lo, s_hi, unit="m")]
        init = {**res.params, "s": s0}
        out = fit(lambda p: safe(residual_at(f_of(p), p["s"])), joint, initial=init, xtol=1e-10, ftol=1e-10)
        if best is None or out.cost < best.cost:
            best = out
    f_local = np.array(f_of(best.params))
    s = float(best.params["s"])
    shape = model.forward(u, local_loads=[(s, f_local)], params=params)
    f_base = _lumped_rotation(shape, s, L, model.sections) @ f_local
    marker_err = shape.position_at(meas.marker_s) - meas.markers
    rms = float(np.sqrt(np.mean(np.sum(marker_err**2, axis=1))))
    std_f = np.array([best.std_errors.get(k, 0.0) for k in ("fx", "fy", "fz")], dtype=float)
    return ForceEstimate(f_base, f_local, s, quarter_of(s, L), rms, std_f, float(best.std_errors["s"]),
                         best.status, evals[0], [(t[1], t[0]) for t in stage])


def synthetic_measurement(robot: Any, pressures: Sequence[float], force: Sequence[float], s: float,
                          marker_s: Sequence[float], noise: float, rng: np.random.Generator, *,
                          frame: str = "base", sections: int = 400, law: str | None = None,
                          tip_angle_noise: float | None = None, wrench_noise: tuple[float, float] | None = None,
                          params: dict | None = None) -> Measurement:
    """Markers of a segment under one point force, computed with a *finer* model (``sections``,
    default 400) than the estimator's and perturbed by Gaussian noise (m).

    ``frame="base"``: ``force`` is fixed in the base frame (a rigid indenter pushing in a fixed
    direction), solved through the tip-orientation iteration. ``frame="body"``: ``force`` is in
    the body frame at s in the *loaded* shape (e.g. (fx, fy, 0) is a contact normal to the
    surface). ``truth["force"]`` is always the base-frame force that acted. ``tip_angle_noise``
    (rad) adds a noisy tip orientation, ``wrench_noise`` (N, N m) a noisy base force/torque sensor."""
    if frame not in ("base", "body"):
        raise ModelInputError(f"frame is {frame!r}, allowed: base, body")
    truth_model = PneumaticModel(robot, law=law, sections=sections)
    force = np.asarray(force, dtype=float)
    if frame == "base":
        loads = Loads(points=(PointLoad(float(s), tuple(float(v) for v in force)),))
        shape = truth_model.forward(pressures, loads=loads, params=params)
        f_base = force
    else:
        shape = truth_model.forward(pressures, local_loads=[(float(s), force)], params=params)
        f_base = _lumped_rotation(shape, float(s), robot.length, sections) @ force
    exact = shape.position_at(marker_s)
    markers = exact + rng.normal(0.0, noise, exact.shape)
    tip_R = None
    if tip_angle_noise:
        w = rng.normal(0.0, tip_angle_noise, 3)
        th = np.linalg.norm(w)
        K = skew(w)
        dR = (np.eye(3) + (np.sin(th) / th if th > 0 else 1.0) * K
              + ((1 - np.cos(th)) / th**2 if th > 0 else 0.5) * K @ K)
        tip_R = shape.tip_rotation @ dR
    wrench = None
    if wrench_noise:
        base = np.concatenate((shape.info["base_force"], shape.info["base_moment"]))
        wrench = base + np.concatenate((rng.normal(0.0, wrench_noise[0], 3), rng.normal(0.0, wrench_noise[1], 3)))
    return Measurement(np.asarray(pressures, dtype=float), np.asarray(marker_s, dtype=float), markers, noise,
                       tip_R, tip_angle_noise or 0.01, wrench, tuple(wrench_noise or (0.02, 5e-4)),
                       truth={"force": f_base, "s": float(s), "quarter": quarter_of(s, robot.length),
                              "exact_markers": exact, "sections": sections, "frame": frame})
