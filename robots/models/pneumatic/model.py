"""The pneumatic soft-segment model of seed 003 behind the common :class:`Model` interface.

``forward(pressures, loads=Loads(...))`` gives the shape, the internal force and moment at every
node and the chamber stretches; ``inverse(TipTarget)`` finds pressures within 0..p_max that put
the tip on a target; ``parameters()`` exposes E and nu for calibration. The mechanics live in
:mod:`~robots.models.pneumatic.kernel` (chamber laws in :mod:`~robots.models.pneumatic.laws`).

Arc lengths ``s`` (of loads, markers and ``Shape.s``) are *material* coordinates on the
undeformed body, 0 at the base and L at the tip: a marker painted at 30 mm stays at s = 30 mm when
the segment elongates. ``Shape.info["arc_length"]`` holds the deformed arc length.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from typing import Any, Sequence

import numpy as np
from scipy.optimize import least_squares

from robots.errors import ModelInputError
from robots.models.base import Capabilities, InverseResult, Model, ParamSpec, Shape, TipTarget
from robots.models.loads import Loads
from robots.models.pneumatic.kernel import Kernel
from robots.models.pneumatic.laws import LAWS, ChamberLaw, LawRangeError, make_law
from robots.models.pneumatic.section import SectionConstants, section_constants

_KERNELS: "OrderedDict[tuple, Kernel]" = OrderedDict()
_KERNEL_CACHE_SIZE = 16


def _kernel(sc: SectionConstants, law: ChamberLaw, n: int, kb: int, kl: int, kd: int, compile: bool) -> Kernel:
    """Kernels are costly to build (graph + C compile): share them between models of the same
    robot constants, law and section count."""
    key = (sc.length, sc.angles.tobytes(), sc.radii.tobytes(), sc.lumen_area.tobytes(), sc.stress_factor.tobytes(),
           sc.weights.tobytes(), sc.area, sc.bending.tobytes(), sc.polar, law, n, kb, kl, kd, compile)
    k = _KERNELS.get(key)
    if k is None:
        k = Kernel(sc, law, n, kb, kl, kd, compile=compile)
        _KERNELS[key] = k
        while len(_KERNELS) > _KERNEL_CACHE_SIZE:
            _KERNELS.popitem(last=False)
    else:
        _KERNELS.move_to_end(key)
    return k


LocalLoad = tuple  # (s, (fx, fy, fz), (mx, my, mz)) in the node frame at s


class PneumaticModel(Model):
    """Seed 003's STIFF-FLOP model: Hooke / Neo-Hookean / Gent chambers driving a discrete
    variable-curvature backbone with bending, torsion, shear and extension.

    Options: ``law`` (default: the description's), ``sections`` (default: the description's, 100),
    ``gravity`` (default False: the paper neglects it; True applies the description's gravity to the
    body's mass), ``compile`` (default True: C kernel when a compiler is found)."""

    name = "pneumatic"
    summary = "pneumatic soft segment: chamber laws + discrete VC backbone with loads (seed 003)"
    actuation = "pressure"
    unit = "Pa"
    kinds = ("pneumatic",)
    capabilities = Capabilities(inverse=True, loads=True)
    stiffness_parameter = "youngs_modulus"

    def __init__(self, robot: Any, law: str | None = None, sections: int | None = None, gravity: bool = False,
                 compile: bool = True, gent_lambda_m: float | None = None, braid_angle: float | None = None) -> None:
        super().__init__(robot)
        material = robot.material
        law = law or material["law"]
        if law not in LAWS:
            raise ModelInputError(f"chamber law '{law}' unknown; allowed: {', '.join(LAWS)}")
        self.law = make_law(law, gent_lambda_m or material["gent_lambda_m"],
                            material["braid_angle"] if braid_angle is None else braid_angle)
        n = robot.model["sections"] if sections is None else sections
        if not isinstance(n, (int, np.integer)) or not 1 <= n <= 5000:
            raise ModelInputError(f"sections is {n}, allowed range is 1..5000")
        self.sections = int(n)
        self.sc = section_constants(robot)
        self.gravity = bool(gravity)
        self.compile = compile
        self.length = self.sc.length
        self._s = np.linspace(0.0, self.length, self.sections + 1)
        self.last_stats: dict = {}

    # -- actuators ----------------------------------------------------------------------------
    def actuator_names(self) -> list[str]:
        return [f"chamber{i + 1}" for i in range(self.sc.n_chambers)]

    def actuator_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(self.sc.n_chambers), self.sc.max_pressure.copy()

    def parameters(self) -> dict[str, ParamSpec]:
        return {
            "youngs_modulus": ParamSpec(self.sc.youngs_modulus, 10e3, 2e6, "Pa",
                                        doc="silicone Young's modulus (bending, torsion, shear and the chamber law)"),
            "poisson_ratio": ParamSpec(self.sc.poisson_ratio, 0.3, 0.4999, "",
                                       doc="sets G = E / 2(1 + nu) for torsion and shear"),
        }

    def _params(self, params: dict | None) -> tuple[float, float]:
        spec = self.parameters()
        values = {k: v.nominal for k, v in spec.items()}
        for key, value in (params or {}).items():
            if key not in spec:
                raise ModelInputError(f"unknown parameter '{key}' of model pneumatic; known: {', '.join(spec)}")
            value = float(value)
            if not (spec[key].lower <= value <= spec[key].upper):
                raise ModelInputError(f"parameter {key} is {value:.6g} {spec[key].unit}, allowed range is "
                                      f"[{spec[key].lower:.6g}, {spec[key].upper:.6g}] {spec[key].unit}")
            values[key] = value
        return values["youngs_modulus"], values["poisson_ratio"]

    # -- evaluation -------------------------------------------------------------------------
    def kernel(self, kb: int = 2, kl: int = 2, kd: int = 2) -> Kernel:
        return _kernel(self.sc, self.law, self.sections, kb, kl, kd, self.compile)

    def _load_rows(self, loads: Loads | None, local: Sequence[LocalLoad] | None):
        L = self.length
        PB, DB, PL = [], [], []
        if loads is not None:
            loads.check(L, self.robot.name)
            PB = [[p.s, *p.force, *p.moment] for p in loads.points]
            DB = [[d.s0, L if d.s1 is None else d.s1, *d.force, *d.moment] for d in loads.distributed]
        if self.gravity and np.any(self.robot.gravity):
            DB.append([0.0, L, *(self.sc.mass_per_length * np.asarray(self.robot.gravity)), 0.0, 0.0, 0.0])
        for i, item in enumerate(local or ()):
            s, f = float(item[0]), np.asarray(item[1], dtype=float)
            mom = np.asarray(item[2], dtype=float) if len(item) > 2 else np.zeros(3)
            if not (0.0 <= s <= L + 1e-12) or not (np.all(np.isfinite(f)) and np.all(np.isfinite(mom))):
                raise ModelInputError(f"{self.robot.name}: local load {i + 1} at s = {s} m "
                                      f"must lie within [0, {L:g}] m and be finite")
            PL.append([s, *f, *mom])
        return PB, PL, DB

    def _evaluate(self, u, loads, local, params, warm_start: bool = False) -> tuple[Kernel, np.ndarray]:
        """Run the kernel; returns it and a copy of its packed output (kernels are shared between
        models and threads, so the buffers are only touched under the kernel's lock)."""
        E, nu = self._params(params)
        PB, PL, DB = self._load_rows(loads, local)
        k = self.kernel(max(2, len(PB)), max(2, len(PL)), max(2, len(DB)))
        sigma = self.sc.stress_factor * u
        lam0 = self.law.stretch(sigma, E, what=f"{self.robot.name}: chamber wall stress")
        with k.lock:
            k.set_inputs(u, lam0, (E, nu), PB, PL, DB)
            y = k.solve(warm_start=warm_start).copy()
            self.last_stats = dict(k.stats)
        return k, y

    def forward(self, u: Any, *, params: dict | None = None, loads: Loads | None = None, gravity: Any = None,
                warm: bool = False, local_loads: Sequence[LocalLoad] | None = None) -> Shape:
        """Pressures (Pa) -> shape. ``loads`` are in the base frame (what a fixed force sensor
        measures); ``local_loads`` are (s, force, moment) in the body frame at s (a follower load,
        used by the force estimator); the weight is the model option ``gravity``, not a forward
        input. ``warm`` starts the tip-orientation solve of base-frame
        loads from the previous call's solution (faster along a sequence of nearby inputs; off by
        default so that a result never depends on what was computed before). Raises
        ModelInputError (LawRangeError) when a chamber's stress passes its law's threshold."""
        self.refuse_unsupported(gravity=gravity)
        u = self.check_actuation(u)
        k, y = self._evaluate(u, loads, local_loads, params, warm)
        out = k.unpack(y)
        self._check(out)
        n = self.sections
        s = self._s.copy()
        arc = np.concatenate(([0.0], np.cumsum(out["ds"])))
        info = {
            "model": "pneumatic", "law": self.law.name, "sections": n, "stretch": out["stretch"],
            "curvature": out["curvature"], "arc_length": arc, "base_force": out["forces"][0],
            "base_moment": out["moments"][0] - self.sc.actuation_moment(u),
            "newton_iterations": self.last_stats.get("newton_iterations", 0),
            "compiled": k.compiled,
        }
        return Shape(s, out["positions"], out["rotations"], out["forces"], out["moments"], info)

    def tip(self, u: Any, **options: Any) -> np.ndarray:
        u = self.check_actuation(u)
        k, y = self._evaluate(u, options.get("loads"), options.get("local_loads"), options.get("params"),
                              options.get("warm", False))
        return y[k.osl["pos"]][-3:].copy()

    def _check(self, out: dict) -> None:
        if out["law_residual"] > 1e-8:
            raise LawRangeError(
                f"{self.robot.name}: the axial load drives a chamber past the {self.law.name} law's range "
                f"(stretch residual {out['law_residual']:.3g}); reduce the pressure or the load")
        if np.any(out["stretch"] <= 0):
            raise LawRangeError(f"{self.robot.name}: a section is compressed to zero length; reduce the axial load")

    def points(self, u: Any, s: np.ndarray, *, local_loads: Sequence[LocalLoad] | None = None,
               loads: Loads | None = None, params: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions at material arc lengths ``s``, tip rotation, base wrench) without building a
        Shape: the inner loop of force estimation and calibration. Positions are linear between
        nodes (< 1 um at 100 sections). The base wrench (6,) is the resultant of the external loads
        (force, moment about the base origin, base frame): what a force/torque sensor under the
        base reads, with the opposite sign."""
        k, y = self._evaluate(np.asarray(u, dtype=float), loads, local_loads, params)
        if self.law.name != "hooke" and y[k.osl["res"]][0] > 1e-8:
            self._check(k.unpack(y))
        pos = y[k.osl["pos"]].reshape(-1, 3)
        x = np.clip(np.asarray(s, dtype=float) / self.length * self.sections, 0.0, self.sections)
        i = np.minimum(np.floor(x).astype(int), self.sections - 1)
        w = (x - i)[:, None]
        tip_R = y[k.osl["rot"]][-9:].reshape(3, 3).T
        f0 = y[k.osl["force"]][0:3]
        m0 = y[k.osl["moment"]][0:3] - self.sc.actuation_moment(u)
        return (1.0 - w) * pos[i] + w * pos[i + 1], tip_R, np.concatenate((f0, m0))

    def rest_actuation(self) -> np.ndarray:
        return np.zeros(self.sc.n_chambers)

    # -- inverse ------------------------------------------------------------------------------
    def inverse(self, target: TipTarget, guess: Any = None, loads: Loads | None = None, tol: float = 1e-6,
                params: dict | None = None, **options: Any) -> InverseResult:
        """Tip position (and optionally tip direction) -> chamber pressures within [0, p_max]
        (bounded least squares from a few starts). ``ok`` when the tip is within ``tol`` (m) of the
        target on the constrained axes (and the tangent within tol / L rad of a demanded direction),
        else ``unreachable`` with the closest pressures found."""
        lo, hi = self.actuator_bounds()
        axes = target.constrained_axes
        w = np.ones(3) if target.weights is None else np.asarray(target.weights, dtype=float)
        scale = hi - lo

        direction = target.direction
        size = len(axes) + (3 if direction is not None else 0)

        def residual(x):
            u = lo + scale * x
            try:
                if direction is None:   # consecutive evaluations are close: warm-start the load solve
                    tip = self.tip(u, loads=loads, params=params, warm=True)
                    return (w * (tip - target.position))[axes] / self.length
                shape = self.forward(u, loads=loads, params=params, warm=True)
            except LawRangeError:
                return np.full(size, 1.0)
            r = (w * (shape.tip_position - target.position))[axes] / self.length
            return np.concatenate((r, shape.tip_tangent - direction))

        starts = self._inverse_starts(target, guess)
        best, evaluations = None, 0
        for x0 in starts:
            sol = least_squares(residual, x0, bounds=(0.0, 1.0), method="trf", x_scale=1.0, diff_step=1e-6,
                                xtol=1e-12, ftol=1e-14, gtol=1e-14, max_nfev=200)
            evaluations += sol.nfev
            if best is None or sol.cost < best.cost:
                best = sol
            if np.sqrt(2 * best.cost) * self.length <= 0.1 * tol:
                break
        u = lo + scale * np.where(best.x < 1e-9, 0.0, best.x)   # bounded-solver residue at the limits
        shape = self.forward(u, loads=loads, params=params)
        err = target.error(shape.tip_position) if axes else 0.0
        angle = target.direction_error(shape.tip_tangent) if direction is not None else 0.0
        status = "ok" if err <= tol and angle <= tol / self.length else "unreachable"
        message = "" if status == "ok" else (
            f"target is {err * 1e3:.3g} mm and {np.degrees(angle):.3g} deg from the closest tip reachable with "
            f"pressures in [0, {hi.max():.4g}] Pa")
        return InverseResult(u, shape, status, err, iterations=evaluations, message=message,
                             stats={"starts": len(starts)})

    def _inverse_starts(self, target: TipTarget, guess) -> list[np.ndarray]:
        lo, hi = self.actuator_bounds()
        m = self.sc.n_chambers
        starts = []
        if guess is not None:
            g = np.asarray(guess, dtype=float).reshape(m)
            starts.append(np.clip((g - lo) / (hi - lo), 0.0, 1.0))
        # bend away from the chambers facing the target azimuth
        az = math.atan2(target.position[1], target.position[0])
        facing = np.cos(self.sc.angles - az)
        starts.append(np.clip(0.2 - 0.4 * facing, 0.0, 1.0))
        starts.append(np.full(m, 0.2))
        starts.append(np.clip(0.5 - 0.5 * facing, 0.0, 1.0))
        return starts
