"""Constant-curvature (CC) kinematics for multi-section n-tendon robots (Webster & Jones 2010).

Split as in the review:

* robot-independent: arc parameters of each section -> backbone curve (:func:`arc_pose`,
  :func:`backbone_from_arcs`). A section's arc is written with its *bend vector*
  ``b = theta * (cos phi, sin phi)`` (theta = kappa * length is the bend angle, phi the bending
  plane measured from base x), which has no singularity at the straight pose;
* robot-specific: tendon displacements <-> bend vectors. With routing radius r_i and angle
  theta_i(s), the shortening of tendon i is linear in the bend vectors of the sections it crosses,
  ``dl_i = sum_k r_i (bx_k <cos theta_i>_k + by_k <sin theta_i>_k) [+ c_k]`` where ``<.>_k`` is the
  average over section k and ``c_k`` is the section's axial shortening in the extensible variant.

Positive displacement = tendon shortened (pulled).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, least_squares, minimize_scalar

from robots.models.base import Capabilities, InverseResult, Model, Shape, TipTarget


@dataclass(frozen=True)
class Arc:
    """One constant-curvature section: bend vector (bx, by) in rad and arc length in m."""

    bx: float
    by: float
    length: float

    @property
    def theta(self) -> float:
        return math.hypot(self.bx, self.by)

    @property
    def phi(self) -> float:
        return math.atan2(self.by, self.bx) if self.theta > 0 else 0.0

    @property
    def curvature(self) -> float:
        return self.theta / self.length

    @classmethod
    def from_angles(cls, theta: float, phi: float, length: float) -> "Arc":
        return cls(theta * math.cos(phi), theta * math.sin(phi), length)


def _sinc_terms(a: float) -> tuple[float, float]:
    """(1 - cos a)/a and sin(a)/a, accurate near a = 0."""
    if abs(a) < 1e-4:
        return a / 2.0 - a**3 / 24.0, 1.0 - a**2 / 6.0
    return (1.0 - math.cos(a)) / a, math.sin(a) / a


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def arc_pose(arc: Arc, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and rotation at ``fraction`` (0..1) of the arc, in the arc's base frame.

    Uses the no-torsion convention R = Rz(phi) Ry(theta) Rz(-phi), so tendon angles measured in
    one section's frame carry over unchanged to the next."""
    a = arc.theta * fraction
    phi = arc.phi
    ell = arc.length * fraction
    radial, axial = _sinc_terms(a)
    p = np.array([math.cos(phi) * ell * radial, math.sin(phi) * ell * radial, ell * axial])
    R = _rot_z(phi) @ _rot_y(a) @ _rot_z(-phi)
    return p, R


def backbone_from_arcs(arcs: list[Arc], points_per_section: int = 20) -> Shape:
    """Chain the arcs from the base; return the backbone sampled ``points_per_section`` times per
    section (plus the base point)."""
    s_list, p_list, R_list = [0.0], [np.zeros(3)], [np.eye(3)]
    p0, R0, s0 = np.zeros(3), np.eye(3), 0.0
    for arc in arcs:
        for j in range(1, points_per_section + 1):
            p, R = arc_pose(arc, j / points_per_section)
            s_list.append(s0 + arc.length * j / points_per_section)
            p_list.append(p0 + R0 @ p)
            R_list.append(R0 @ R)
        p, R = arc_pose(arc, 1.0)
        p0, R0, s0 = p0 + R0 @ p, R0 @ R, s0 + arc.length
    return Shape(np.array(s_list), np.array(p_list), np.array(R_list))


class TendonGeometry:
    """Robot-specific linear map between section bend vectors (and shortenings) and tendon
    displacements, built once per robot."""

    def __init__(self, robot) -> None:
        self.robot = robot
        self.bounds = robot.section_bounds()
        self.lengths = np.array([b - a for a, b in self.bounds])
        n, m = robot.n_tendons, len(self.bounds)
        self.bend = np.zeros((n, 2 * m))    # d(dl)/d(bx_k, by_k)
        self.shorten = np.zeros((n, m))     # d(dl)/d(c_k)
        self.section_of = np.array([robot.tendon_section(i) for i in range(n)], dtype=int)
        for i, t in enumerate(robot.tendons):
            for k in range(self.section_of[i] + 1):
                s0, s1 = self.bounds[k]
                c, s = self._mean_direction(t.angle, t.twist, s0, s1)
                self.bend[i, 2 * k] = t.offset * c
                self.bend[i, 2 * k + 1] = t.offset * s
                self.shorten[i, k] = 1.0

    @staticmethod
    def _mean_direction(angle: float, twist: float, s0: float, s1: float) -> tuple[float, float]:
        """Average of (cos, sin) of the routing angle over [s0, s1]."""
        if abs(twist) < 1e-12:
            return math.cos(angle), math.sin(angle)
        span = twist * (s1 - s0)
        a0 = angle + twist * s0
        return ((math.sin(a0 + span) - math.sin(a0)) / span, (math.cos(a0) - math.cos(a0 + span)) / span)

    def displacements(self, bend: np.ndarray, shortening: np.ndarray | None = None) -> np.ndarray:
        dl = self.bend @ np.asarray(bend, dtype=float).reshape(-1)
        if shortening is not None:
            dl = dl + self.shorten @ np.asarray(shortening, dtype=float)
        return dl

    def solve(self, dl: np.ndarray, extensible: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
        """Displacements -> (bend vectors (2m,), shortenings (m,), residual norm).

        Section by section from the base: a section's own tendons fix its arc once the
        contributions of the proximal sections they cross are subtracted. The part of the
        displacements that no arc explains (for instance equal pulls on all tendons of an
        inextensible section) is returned as the residual."""
        m = len(self.bounds)
        bend = np.zeros(2 * m)
        short = np.zeros(m)
        residual = 0.0
        for k in range(m):
            rows = np.flatnonzero(self.section_of == k)
            if rows.size == 0:
                continue
            rhs = dl[rows] - self.bend[rows, : 2 * k] @ bend[: 2 * k] - self.shorten[rows, :k] @ short[:k]
            A = self.bend[rows, 2 * k: 2 * k + 2]
            if extensible:
                A = np.hstack([A, np.ones((rows.size, 1))])
            x, *_ = np.linalg.lstsq(A, rhs, rcond=None)
            bend[2 * k: 2 * k + 2] = x[:2]
            if extensible:
                short[k] = x[2]
            residual += float(np.sum((A @ x - rhs) ** 2))
        return bend, short, math.sqrt(residual)

    def arcs(self, bend: np.ndarray, shortening: np.ndarray | None = None) -> list[Arc]:
        short = np.zeros(len(self.lengths)) if shortening is None else shortening
        return [Arc(bend[2 * k], bend[2 * k + 1], self.lengths[k] - short[k]) for k in range(len(self.lengths))]


class ConstantCurvatureModel(Model):
    """Constant-curvature kinematics: each section a circular arc, tendons pure geometry.

    ``extensible=True`` reads the common-mode pull of a section's tendons as axial shortening of
    that section (the compressible-backbone variant the EC model builds on)."""

    name = "cc"
    summary = "constant-curvature kinematics (Webster & Jones)"
    actuation = "displacement"
    unit = "m"
    kinds = ("tendon-rod",)
    capabilities = Capabilities(inverse=True)

    def __init__(self, robot, extensible: bool = False, points_per_section: int = 20) -> None:
        super().__init__(robot)
        self.geometry = TendonGeometry(robot)
        self.extensible = extensible
        self.points_per_section = points_per_section

    def actuator_names(self) -> list[str]:
        return self.robot.tendon_names()

    def actuator_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.robot.displacement_bounds()

    # -- robot-specific maps -----------------------------------------------------------------
    def arcs_from_displacements(self, u) -> tuple[list[Arc], float]:
        bend, short, residual = self.geometry.solve(np.asarray(u, dtype=float), self.extensible)
        return self.geometry.arcs(bend, short if self.extensible else None), residual

    def displacements_from_arcs(self, arcs: list[Arc]) -> np.ndarray:
        bend = np.array([[a.bx, a.by] for a in arcs]).reshape(-1)
        short = self.geometry.lengths - np.array([a.length for a in arcs]) if self.extensible else None
        return self.geometry.displacements(bend, short)

    # -- Model interface ---------------------------------------------------------------------
    def forward(self, u, *, params: dict | None = None, loads=None, gravity=None, warm: bool = True,
                points_per_section: int | None = None) -> Shape:
        """Pure geometry: no parameters, nothing kept between calls (``warm`` has no effect)."""
        self.refuse_unsupported(loads, gravity)
        u = self.check_actuation(u, what="displacement")
        arcs, residual = self.arcs_from_displacements(u)
        shape = backbone_from_arcs(arcs, self.points_per_section if points_per_section is None else points_per_section)
        shape.info = {"arcs": [(a.theta, a.phi, a.length) for a in arcs], "unexplained_displacement": residual}
        return shape

    def tip(self, u, **options) -> np.ndarray:
        """The tip alone: the arcs' end poses chained (the same numbers as the last backbone
        point, without sampling the rest; the digital twin asks for this every control tick)."""
        u = self.check_actuation(u, what="displacement")
        arcs, _ = self.arcs_from_displacements(u)
        return backbone_from_arcs(arcs, 1).tip_position

    def inverse(self, target: TipTarget, guess=None, tol: float = 1e-9, **options) -> InverseResult:
        """Tip position -> displacements. One section: closed form (closest point on the reachable
        surface when the target is off it); several sections: least squares on the bend vectors,
        with a small pull towards the guess (or straight) to pick one of the redundant solutions."""
        if len(self.geometry.lengths) == 1 and not self.extensible and tuple(target.free_axes) in ((), (2,)):
            arc, err = _single_section_inverse(self.geometry.lengths[0], target)
            arcs = [arc]
        else:
            arcs, err = self._numeric_inverse(target, guess)
        u = self.displacements_from_arcs(arcs)
        shape = backbone_from_arcs(arcs, self.points_per_section)
        status = "ok" if err <= max(tol, 1e-9 * self.robot.length) else "unreachable"
        return InverseResult(u, shape, status, err, message="" if status == "ok" else
                             f"target is {err * 1e3:.3g} mm from the closest reachable constant-curvature tip")

    def _numeric_inverse(self, target: TipTarget, guess) -> tuple[list[Arc], float]:
        m = len(self.geometry.lengths)
        axes = target.constrained_axes
        w = np.ones(3) if target.weights is None else np.asarray(target.weights, dtype=float)
        x0 = np.zeros(2 * m)
        if guess is not None:
            x0 = self.geometry.solve(np.asarray(guess, dtype=float), False)[0]
        reg = 1e-6

        def residual(x):
            tip = backbone_from_arcs(self.geometry.arcs(x), 1).tip_position
            return np.concatenate([(w * (tip - target.position))[axes], reg * (x - x0)])

        sol = least_squares(residual, x0 + 1e-3, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
        arcs = self.geometry.arcs(sol.x)
        return arcs, target.error(backbone_from_arcs(arcs, 1).tip_position)


def _single_section_inverse(length: float, target: TipTarget) -> tuple[Arc, float]:
    """Closed-form inverse of one inextensible CC section.

    The tip of a CC section lies at radial distance rho = L (1 - cos t)/t and height
    z = L sin(t)/t in its bending plane phi. With z free, rho alone fixes t (rho grows
    monotonically up to t* ~ 2.33 rad, rho* ~ 0.725 L); with z given, t is the closest point on the
    (rho, z) curve."""
    x, y, z = target.position
    phi = math.atan2(y, x) if math.hypot(x, y) > 0 else 0.0
    rho_target = math.hypot(x, y)

    def rho(t: float) -> float:
        return length * _sinc_terms(t)[0]

    def height(t: float) -> float:
        return length * _sinc_terms(t)[1]

    t_star = minimize_scalar(lambda t: -rho(t), bounds=(1.0, 3.0), method="bounded", options={"xatol": 1e-12}).x
    if 2 in target.free_axes:
        if rho_target >= rho(t_star):
            t = t_star
        elif rho_target == 0.0:
            t = 0.0
        else:
            t = brentq(lambda t: rho(t) - rho_target, 0.0, t_star, xtol=1e-15, rtol=1e-15)
    else:
        dist = lambda t: (rho(t) - rho_target) ** 2 + (height(t) - z) ** 2  # noqa: E731
        grid = np.linspace(0.0, 2 * math.pi, 721)
        t0 = grid[int(np.argmin([dist(t) for t in grid]))]
        t = minimize_scalar(dist, bounds=(max(0.0, t0 - 0.01), t0 + 0.01), method="bounded",
                            options={"xatol": 1e-14}).x
        # polish with Gauss-Newton on the residual (rho - rho_target, height - z): a scalar search
        # on the squared distance stalls at ~1e-8 in t, i.e. nm at the tip
        for _ in range(8):
            r = np.array([rho(t) - rho_target, height(t) - z])
            h = 1e-7 * max(1.0, t)
            d = np.array([(rho(t + h) - rho(t - h)) / (2 * h), (height(t + h) - height(t - h)) / (2 * h)])
            step = float(d @ r / (d @ d))
            t = max(0.0, t - step)
            if abs(step) < 1e-15:
                break
    arc = Arc.from_angles(t, phi, length)
    tip = arc_pose(arc, 1.0)[0]
    return arc, target.error(tip)
