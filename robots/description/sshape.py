"""``kind = "sshape-prbm"``: FDM-printed planar TDCR with a serial S-shaped backbone (seed 002),
modelled as a pseudo-rigid body with N pseudo pivots."""

from __future__ import annotations

from dataclasses import dataclass

from robots.description import register_kind
from robots.description.common import COMMON_KEYS, RobotBase
from robots.schema import Context, Field, Table

BACKBONE = {
    "R": Field(float, unit="m", check="positive", doc="radius of the semicircular arcs"),
    "a": Field(float, unit="m", check="positive", doc="geometric parameter a of Fig. 4"),
    "b": Field(float, unit="m", check="positive", doc="geometric parameter b of Fig. 4"),
    "pivots": Field(int, check="positive", doc="number of pseudo pivots N (N + 1 rigid links)"),
    "line_width": Field(float, required=False, unit="m", check="positive", doc="printed line width t"),
    "hole_distance": Field(float, required=False, unit="m", check="positive", doc="threading hole distance d"),
    "thickness": Field(float, required=False, unit="m", check="positive", doc="out-of-plane depth"),
    "youngs_modulus": Field(float, required=False, unit="Pa", check="positive"),
    "spring_constant": Field(float, required=False, unit="N*m/rad", check="positive",
                             doc="pivot torsional stiffness K (identified from data when absent)"),
}

TENDON = {
    "max_tension": Field(float, unit="N", check="positive"),
    "min_tension": Field(float, required=False, default=0.0, unit="N", check="nonnegative"),
}

SCHEMA = {**COMMON_KEYS, "backbone": Table(BACKBONE), "tendon": Table(TENDON)}


@dataclass(frozen=True)
class SShapeRobot(RobotBase):
    backbone: dict = None  # type: ignore[assignment]
    tendon: dict = None  # type: ignore[assignment]


def _build(data: dict, ctx: Context) -> SShapeRobot:
    return SShapeRobot(name=data["name"], kind=data["kind"], description=data["description"],
                       source=data["source"], gravity=tuple(data["gravity"]), raw=data,
                       backbone=data["backbone"], tendon=data["tendon"])


register_kind("sshape-prbm", SCHEMA, _build, "planar S-shaped printed backbone, pseudo-rigid-body model")
