"""Cross-section constants of a pneumatic segment, derived once from its description.

The body is a silicone tube (outer radius R_o, central lumen R_i) with pressurised lumens of
radius r_n at radius d_j and angle a_j. Bending uses the second-moment tensor of the *solid*
(tube minus every lumen, parallel-axis terms included), torsion its polar moment, shear and axial
load its solid area. A chamber's wall stress is eq. (2) of seed 003:
``sigma = P r_n^2 / (r_o^2 - r_n^2) + f_z`` with ``f_z`` the axial internal force spread over the
solid area.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SHEAR_FORM_FACTOR = 10.0 / 9.0  # beta for a circular cross-section (seed 003, eq. 22)


@dataclass(frozen=True)
class SectionConstants:
    length: float
    angles: np.ndarray          # (m,) chamber angles, rad
    radii: np.ndarray           # (m,) chamber centre distance d_j, m
    lumen_area: np.ndarray      # (m,) pressurised area of the chamber group (count * pi r_n^2), m^2
    stress_factor: np.ndarray   # (m,) r_n^2 / (r_o^2 - r_n^2)
    weights: np.ndarray         # (m,) count / sum(count): eq. (14) mean over chambers
    max_pressure: np.ndarray    # (m,) Pa
    area: float                 # solid area, m^2
    bending: np.ndarray         # (2, 2) [[Ixx, -Ixy], [-Ixy, Iyy]], m^4 (times E = bending stiffness)
    polar: float                # Ixx + Iyy, m^4
    mass_per_length: float      # kg/m
    youngs_modulus: float
    poisson_ratio: float
    shear_form_factor: float = SHEAR_FORM_FACTOR

    @property
    def n_chambers(self) -> int:
        return int(self.angles.size)

    def actuation_moment(self, pressures: np.ndarray) -> np.ndarray:
        """Local bending moment d x F of the chamber end-cap forces (N m), eq. M_i = d x sum F_i."""
        f = self.lumen_area * np.asarray(pressures, dtype=float)
        return np.array([np.sum(f * self.radii * np.sin(self.angles)),
                         -np.sum(f * self.radii * np.cos(self.angles)), 0.0])


def section_constants(robot) -> SectionConstants:
    """Constants of a ``kind = "pneumatic"`` robot description."""
    body = robot.body
    Ro, Ri = body["outer_radius"], body["inner_radius"]
    ch = robot.chambers
    angles = np.array([c.angle for c in ch])
    radii = np.array([c.radial_position for c in ch])
    counts = np.array([c.count for c in ch], dtype=float)
    rn = np.array([c.inner_radius for c in ch])
    ro = np.array([c.outer_radius for c in ch])
    hole = math.pi * rn**2
    area = math.pi * (Ro**2 - Ri**2) - float(np.sum(counts * hole))
    tube = math.pi / 4.0 * (Ro**4 - Ri**4)
    own = counts * math.pi * rn**4 / 4.0
    x, y = radii * np.cos(angles), radii * np.sin(angles)
    Ixx = tube - float(np.sum(own + counts * hole * y**2))
    Iyy = tube - float(np.sum(own + counts * hole * x**2))
    Ixy = -float(np.sum(counts * hole * x * y))
    return SectionConstants(
        length=robot.length, angles=angles, radii=radii, lumen_area=counts * hole,
        stress_factor=rn**2 / (ro**2 - rn**2), weights=counts / counts.sum(),
        max_pressure=np.array([c.max_pressure for c in ch]), area=area,
        bending=np.array([[Ixx, -Ixy], [-Ixy, Iyy]]), polar=Ixx + Iyy,
        mass_per_length=body["density"] * area, youngs_modulus=body["youngs_modulus"],
        poisson_ratio=body["poisson_ratio"])
