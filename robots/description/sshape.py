"""``kind = "sshape-prbm"``: FDM-printed planar TDCR with a serial S-shaped backbone (seed 002),
modelled as a pseudo-rigid body with N pseudo pivots.

Geometry (seed 002, Fig. 4 and eq. 16): straight lines stacked 2R apart, joined alternately left
and right by semicircular arcs of (centre-line) radius R; a pseudo pivot sits at the middle of
every arc. The tendon's threading hole on each line lies b from the pivots on its own side
(odd pivots) and a from those on the other side (even pivots), so the two opposite holes are
d = a - b apart and each is b - R from the nearer end of its line; a line is a + b - 2R long.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robots.description import KindSpec
from robots.description.common import COMMON_KEYS, RobotBase
from robots.errors import DescriptionError
from robots.schema import Context, Field, Table, require

BACKBONE = {
    "R": Field(float, unit="m", check="positive", doc="centre-line radius of the semicircular arcs"),
    "a": Field(float, unit="m", check="positive", doc="hole-to-pivot distance on the far side (Fig. 4, eq. 16)"),
    "b": Field(float, unit="m", check="positive", doc="hole-to-pivot distance on the near side (Fig. 4, eq. 16)"),
    "pivots": Field(int, check="positive", doc="number of pseudo pivots N (N + 1 rigid links)"),
    "line_width": Field(float, required=False, unit="m", check="positive", doc="printed line width t"),
    "hole_distance": Field(float, required=False, unit="m", check="positive",
                           doc="threading hole distance d; must equal a - b when given"),
    "thickness": Field(float, required=False, unit="m", check="positive", doc="out-of-plane depth h"),
    "youngs_modulus": Field(float, required=False, unit="Pa", check="positive"),
    "spring_constant": Field(float, required=False, unit="N*m/rad", check="positive",
                             doc="pivot torsional stiffness K; identified from data, or estimated by beam "
                                 "theory from E, h, t when absent"),
}

TENDON = {
    "max_tension": Field(float, unit="N", check="positive"),
    "min_tension": Field(float, required=False, default=0.0, unit="N", check="nonnegative"),
}

SCHEMA = {**COMMON_KEYS, "backbone": Table(BACKBONE), "tendon": Table(TENDON)}


def beam_spring_constant(R: float, a: float, b: float, line_width: float, thickness: float,
                         youngs_modulus: float) -> float:
    """Beam-theory estimate of the pivot stiffness K (N m / rad).

    Each pivot stands for one U-shaped substructure: one semicircular arc (length pi R) and one
    straight line (a + b - 2R) of a rectangular t x h section. Under a bending moment the rotation
    of a thin curved beam is M * length / (E I), I = h t^3 / 12, so K = E h t^3 / (12 (pi R + a + b
    - 2R)). Seed 002 notes K is hard to get from beam theory for a printed part (FDM material
    scatter); this is the geometric trend, the identified K is the number to use."""
    inertia = thickness * line_width**3 / 12.0
    return youngs_modulus * inertia / (math.pi * R + a + b - 2.0 * R)


@dataclass(frozen=True)
class SShapeRobot(RobotBase):
    backbone: dict = None  # type: ignore[assignment]
    tendon: dict = None  # type: ignore[assignment]

    @property
    def pivots(self) -> int:
        return self.backbone["pivots"]

    @property
    def hole_distance(self) -> float:
        """d = a - b: the distance between the two opposite threading holes."""
        return self.backbone["a"] - self.backbone["b"]

    @property
    def line_length(self) -> float:
        bb = self.backbone
        return bb["a"] + bb["b"] - 2.0 * bb["R"]

    @property
    def length(self) -> float:
        """Axial length at rest, base hole line to tip hole line: N pitches of 2R."""
        return 2.0 * self.backbone["R"] * self.backbone["pivots"]

    @property
    def inner_radius(self) -> float | None:
        t = self.backbone["line_width"]
        return None if t is None else self.backbone["R"] - 0.5 * t

    def beam_spring_constant(self) -> float | None:
        bb = self.backbone
        if bb["line_width"] is None or bb["thickness"] is None or bb["youngs_modulus"] is None:
            return None
        return beam_spring_constant(bb["R"], bb["a"], bb["b"], bb["line_width"], bb["thickness"], bb["youngs_modulus"])

    @property
    def spring_constant(self) -> float:
        """K: the description's value, else the beam-theory estimate."""
        k = self.backbone["spring_constant"] or self.beam_spring_constant()
        if k is None:
            raise DescriptionError(
                f"{self.name}: backbone.spring_constant is missing and cannot be estimated (needs line_width, "
                "thickness and youngs_modulus); identify it from measured angles or give it")
        return k


def _build(data: dict, ctx: Context) -> SShapeRobot:
    bb = data["backbone"]
    bctx = Context(ctx.source, ["backbone"])
    require(bb["b"] > bb["R"], bctx, "b",
            f"got {bb['b']} m, must exceed R ({bb['R']} m): the hole lies on the straight line")
    require(bb["a"] > bb["b"], bctx, "a", f"got {bb['a']} m, must exceed b ({bb['b']} m): d = a - b > 0")
    if bb["hole_distance"] is not None:
        d = bb["a"] - bb["b"]
        require(abs(bb["hole_distance"] - d) <= 1e-9 + 1e-6 * d, bctx, "hole_distance",
                f"got {bb['hole_distance']} m, must equal a - b = {d:.6g} m")
    if bb["line_width"] is not None:
        require(bb["line_width"] < 2.0 * bb["R"], bctx, "line_width",
                f"got {bb['line_width']} m, must be below the line pitch 2R = {2 * bb['R']:.6g} m")
    t = data["tendon"]
    require(t["min_tension"] <= t["max_tension"], Context(ctx.source, ["tendon"]), "min_tension",
            f"got {t['min_tension']} N, must not exceed max_tension ({t['max_tension']} N)")
    return SShapeRobot(name=data["name"], kind=data["kind"], description=data["description"],
                       source=data["source"], gravity=tuple(data["gravity"]), raw=data,
                       backbone=data["backbone"], tendon=data["tendon"])


KIND = KindSpec("sshape-prbm", SCHEMA, _build, "planar S-shaped printed backbone, pseudo-rigid-body model")
