"""The EC (elasticity compensation) model of seed 000 for tendon robots with compressible backbones.

For a section bent to pitch theta in plane phi, seed 000 (eqs. 14, 21-23) writes the tendon
retractions as ``dl = A(phi)^-1 k * dl_meas`` with

    A(phi) = [[ cos(phi - t_1) ... cos(phi - t_n)],
              [-sin(phi - t_1) ... -sin(phi - t_n)],
              [ 1              ... 1             ]]

(t_j the tendon angles, t_1 = 0 in the paper) and ``k = [i; 0; 2 alpha]`` (constant compression)
or ``k = [i; 0; 2 i alpha]`` (maximum workspace), i = theta / theta_max in [0, 1]. The first row
sets the bend, the second keeps the moment in the bending plane, the third fixes the backbone
compression, hence the neutral-axis position. ``alpha`` in [0, 1] scales the compression: 0
gives plain CC kinematics, 1 keeps the neutral axis on the tendon circle so no tendon ever pays
out beyond its initial length. For n != 3 tendons ``A^-1`` is the Moore-Penrose pseudo-inverse
(the minimum-norm retraction), which for equally spaced tendons reads
``dl_j = (2/n)(i cos(phi - t_j) + alpha) dl_meas``.
"""

from __future__ import annotations

import math

import numpy as np

from robots.errors import ModelInputError
from robots.models.base import Capabilities, InverseResult, Model, Shape, TipTarget
from robots.models.constant_curvature import Arc, ConstantCurvatureModel

MODES = ("constant-compression", "max-workspace")


def ec_matrix(phi: float, tendon_angles) -> np.ndarray:
    """A(phi) of seed 000 eq. (14), generalised to any tendon angles."""
    d = phi - np.asarray(tendon_angles, dtype=float)
    return np.vstack([np.cos(d), -np.sin(d), np.ones_like(d)])


def ec_vector(pitch_fraction: float, alpha: float, mode: str = "constant-compression") -> np.ndarray:
    """The right-hand side k: [i, 0, 2 alpha] or [i, 0, 2 i alpha]."""
    if mode not in MODES:
        raise ModelInputError(f"EC mode '{mode}' unknown; allowed: {', '.join(MODES)}")
    third = 2.0 * alpha * (pitch_fraction if mode == "max-workspace" else 1.0)
    return np.array([pitch_fraction, 0.0, third])


def ec_retractions(phi: float, pitch_fraction: float, delta_l_meas: float, alpha: float,
                   tendon_angles, mode: str = "constant-compression", vector=None) -> np.ndarray:
    """Tendon retractions (m, positive = shortened) of one section, seed 000 eq. (23).

    ``vector`` overrides k entirely, e.g. the paper's hardware run used [1; 0; 2.4]."""
    k = ec_vector(pitch_fraction, alpha, mode) if vector is None else np.asarray(vector, dtype=float)
    return np.linalg.pinv(ec_matrix(phi, tendon_angles)) @ k * delta_l_meas


def straight_preload_fraction(n_tendons: int, alpha: float = 1.0) -> float:
    """Retraction of every tendon of a straight section, as a fraction of dl_meas: 2 alpha / n
    (seed 000: 0.66 dl_meas for three tendons), the minimum preload that reaches theta_max."""
    return 2.0 * alpha / n_tendons


class ECModel(Model):
    """EC position control on top of CC geometry.

    The inverse maps a desired tip (through the CC inverse, which gives each section's bending
    plane and pitch) to EC retractions. ``theta_max`` (rad, per section or scalar) is the pitch
    envelope; ``delta_l_meas`` the measured midplane retraction at theta_max. When it is not given
    it is the value for which alpha = 0 reproduces CC kinematics, n r theta_max / 2. The forward
    map reads the common-mode retraction as backbone compression (extensible CC)."""

    name = "ec"
    summary = "elasticity-compensation model for compressible backbones (seed 000)"
    actuation = "displacement"
    unit = "m"
    kinds = ("tendon-rod",)
    capabilities = Capabilities(inverse=True)

    def __init__(self, robot, alpha: float = 1.0, theta_max=math.pi / 2, delta_l_meas=None,
                 mode: str = "constant-compression", points_per_section: int = 20) -> None:
        super().__init__(robot)
        if not 0.0 <= alpha <= 1.0:
            raise ModelInputError(f"EC alpha is {alpha}, allowed range is [0, 1]")
        if mode not in MODES:
            raise ModelInputError(f"EC mode '{mode}' unknown; allowed: {', '.join(MODES)}")
        self.alpha = alpha
        self.mode = mode
        self.cc = ConstantCurvatureModel(robot, points_per_section=points_per_section)
        self.cc_extensible = ConstantCurvatureModel(robot, extensible=True, points_per_section=points_per_section)
        m = robot.n_sections
        self.theta_max = np.broadcast_to(np.asarray(theta_max, dtype=float), (m,)).copy()
        self.sections = [robot.tendons_of_section(k) for k in range(m)]
        for k, rows in enumerate(self.sections):
            if 0 < len(rows) < 3:
                raise ModelInputError(f"EC needs at least 3 tendons per section; section {k + 1} has {len(rows)}")
        if delta_l_meas is None:
            delta_l_meas = [len(rows) * (robot.tendons[rows[0]].offset if rows else 0.0) * self.theta_max[k] / 2.0
                            for k, rows in enumerate(self.sections)]
        self.delta_l_meas = np.broadcast_to(np.asarray(delta_l_meas, dtype=float), (m,)).copy()

    def actuator_names(self) -> list[str]:
        return self.robot.tendon_names()

    def actuator_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.robot.displacement_bounds()

    def retractions(self, arcs: list[Arc]) -> np.ndarray:
        """Per-section EC retractions for the given arcs, summed along each tendon's route.

        Section k's EC retraction is applied to its own tendons; tendons that cross it on the way to
        a distal section also follow its bending and compression, as in CC."""
        robot = self.robot
        dl = np.zeros(robot.n_tendons)
        for k, arc in enumerate(arcs):
            rows = self.sections[k]
            if not rows:
                continue
            frac = arc.theta / self.theta_max[k]
            if frac > 1.0 + 1e-9:
                raise ModelInputError(
                    f"section {k + 1}: pitch {math.degrees(arc.theta):.2f} deg exceeds theta_max "
                    f"{math.degrees(self.theta_max[k]):.2f} deg of the EC envelope")
            angles = [robot.tendons[i].angle for i in rows]
            own = ec_retractions(arc.phi, frac, self.delta_l_meas[k], self.alpha, angles, self.mode)
            dl[rows] += own
            # bending + the same compression for the tendons passing through to distal sections
            compression = float(np.mean(own))
            bend = np.zeros(2 * len(arcs))
            bend[2 * k: 2 * k + 2] = [arc.bx, arc.by]
            for i in range(robot.n_tendons):
                if self.cc.geometry.section_of[i] > k:
                    dl[i] += self.cc.geometry.bend[i] @ bend + compression
        return dl

    def forward(self, u, *, params: dict | None = None, loads=None, gravity=None, warm: bool = True,
                points_per_section: int | None = None) -> Shape:
        self.refuse_unsupported(loads, gravity)
        return self.cc_extensible.forward(u, points_per_section=points_per_section)

    def inverse(self, target: TipTarget, guess=None, **options) -> InverseResult:
        geo = self.cc.inverse(target, guess=guess, **options)
        arcs = [Arc(*a) for a in self._arcs_of(geo.shape, geo.actuation)]
        u = self.retractions(arcs)
        return InverseResult(u, geo.shape, geo.status, geo.tip_error, geo.iterations, geo.message)

    def _arcs_of(self, shape: Shape, u) -> list[tuple[float, float, float]]:
        arcs, _ = self.cc.arcs_from_displacements(u)
        return [(a.bx, a.by, a.length) for a in arcs]
