"""``kind = "subsegment"``: tendon-driven quasi-continuum robot of rigid subsegments joined by
universal joints with backbone coil springs (seed 004)."""

from __future__ import annotations

from dataclasses import dataclass

from robots.description import register_kind
from robots.description.common import COMMON_KEYS, RobotBase
from robots.schema import Context, Field, Table, TableList

SPRING = {
    "wire_diameter": Field(float, unit="m", check="positive"),
    "coil_diameter": Field(float, unit="m", check="positive"),
    "active_coils": Field(float, check="positive"),
}

SECTION = {
    "subsegments": Field(int, check="positive"),
    "subsegment_length": Field(float, unit="m", check="positive"),
    "disk_radius": Field(float, unit="m", check="positive"),
    "tendon_offset": Field(float, unit="m", check="positive"),
    "tendon_angles": Field("floats", unit="rad"),
    "springs_per_subsegment": Field(int, required=False, default=4, check="positive"),
    "spring_offset": Field(float, unit="m", check="positive", doc="radius of the spring circle"),
    "springs": TableList(SPRING, required=True, min_items=1,
                         doc="one block per subsegment, base to tip (NSS: stiffer proximally)"),
    "max_tension": Field(float, unit="N", check="positive"),
    "min_tension": Field(float, required=False, default=0.0, unit="N", check="nonnegative"),
}

MATERIAL = {
    "youngs_modulus": Field(float, unit="Pa", check="positive"),
    "poisson_ratio": Field(float, check=(0.0, 0.5)),
}

MASSES = {
    "disk": Field(float, required=False, default=0.0, unit="kg", check="nonnegative"),
    "joint": Field(float, required=False, default=0.0, unit="kg", check="nonnegative"),
    "spring": Field(float, required=False, default=0.0, unit="kg", check="nonnegative"),
}

SCHEMA = {
    **COMMON_KEYS,
    "sections": TableList(SECTION, required=True, min_items=1),
    "spring_material": Table(MATERIAL),
    "masses": Table(MASSES, required=False),
    "friction_coefficient": Field(float, required=False, default=0.0, check="nonnegative"),
}


@dataclass(frozen=True)
class SubsegmentRobot(RobotBase):
    sections: tuple = ()
    spring_material: dict = None  # type: ignore[assignment]
    masses: dict = None  # type: ignore[assignment]
    friction_coefficient: float = 0.0

    @property
    def length(self) -> float:
        return sum(s["subsegments"] * s["subsegment_length"] for s in self.sections)


def _build(data: dict, ctx: Context) -> SubsegmentRobot:
    for i, sec in enumerate(data["sections"]):
        if len(sec["springs"]) not in (1, sec["subsegments"]):
            raise ctx.fail(f"sections[{i}].springs",
                           f"got {len(sec['springs'])} blocks, expected 1 (all alike) or "
                           f"{sec['subsegments']} (one per subsegment)")
    return SubsegmentRobot(name=data["name"], kind=data["kind"], description=data["description"],
                           source=data["source"], gravity=tuple(data["gravity"]), raw=data,
                           sections=tuple(data["sections"]), spring_material=data["spring_material"],
                           masses=data["masses"], friction_coefficient=data["friction_coefficient"])


register_kind("subsegment", SCHEMA, _build, "rigid subsegments on universal joints with coil-spring backbones")
