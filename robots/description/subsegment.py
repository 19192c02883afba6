"""``kind = "subsegment"``: tendon-driven quasi-continuum robot of rigid subsegments joined by
universal joints with backbone coil springs (seed 004).

Each subsegment is two joint disks ``subsegment_length`` apart with a universal joint between
them (at ``joint_position`` of the length) and ``springs_per_subsegment`` coil springs fixed to
both disks on a circle of radius ``spring_offset``. Springs may differ per subsegment (the NSS
structure: stiffer proximally). A section's tendons run through the disks of every more proximal
section at the same offset and angles and end at the section's last disk. Gravity (common key,
base frame) encodes any base mounting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robots.description import KindSpec
from robots.description.common import COMMON_KEYS, RobotBase
from robots.schema import Context, Field, Table, TableList, require

SPRING = {
    "wire_diameter": Field(float, unit="m", check="positive"),
    "coil_diameter": Field(float, unit="m", check="positive", doc="mean coil diameter D"),
    "active_coils": Field(float, check="positive"),
}

SECTION = {
    "subsegments": Field(int, check="positive"),
    "subsegment_length": Field(float, unit="m", check="positive", doc="disk-to-disk distance at rest"),
    "joint_position": Field(float, required=False, default=0.5, check=(0.0, 1.0),
                            doc="universal joint centre, as a fraction of the subsegment length from its lower disk"),
    "disk_radius": Field(float, unit="m", check="positive"),
    "tendon_offset": Field(float, unit="m", check="positive"),
    "tendon_angles": Field("floats", unit="rad"),
    "springs_per_subsegment": Field(int, required=False, default=4, check="positive"),
    "spring_offset": Field(float, unit="m", check="positive", doc="radius of the spring circle"),
    "spring_angle": Field(float, required=False, default=0.0, unit="rad",
                          doc="angular position of the first spring; the others are evenly spaced"),
    "springs": TableList(SPRING, required=True, min_items=1,
                         doc="one block per subsegment, base to tip (NSS: stiffer proximally), or one for all"),
    "max_tension": Field(float, unit="N", check="positive"),
    "min_tension": Field(float, required=False, default=0.0, unit="N", check="nonnegative"),
}

MATERIAL = {
    "youngs_modulus": Field(float, unit="Pa", check="positive"),
    "poisson_ratio": Field(float, check=(0.0, 0.5)),
}

MASSES = {
    "disk": Field(float, required=False, default=0.0, unit="kg", check="nonnegative", doc="per joint disk"),
    "joint": Field(float, required=False, default=0.0, unit="kg", check="nonnegative", doc="per universal joint"),
    "spring": Field(float, required=False, default=0.0, unit="kg", check="nonnegative", doc="per backbone spring"),
}

SCHEMA = {
    **COMMON_KEYS,
    "sections": TableList(SECTION, required=True, min_items=1),
    "spring_material": Table(MATERIAL),
    "masses": Table(MASSES, required=False),
    "friction_coefficient": Field(float, required=False, default=0.0, check="nonnegative",
                                  doc="static friction of the tendon routing channels (capstan mu)"),
}


def spring_axial_stiffness(spring: dict, E: float, nu: float) -> float:
    """k = G d^4 / (8 D^3 n) (N/m), G = E / (2 (1 + nu))."""
    G = E / (2.0 * (1.0 + nu))
    return G * spring["wire_diameter"]**4 / (8.0 * spring["coil_diameter"]**3 * spring["active_coils"])


def spring_bending_stiffness(spring: dict, E: float, nu: float) -> float:
    """Lateral bending stiffness of a helical spring, M = E d^4 theta / (32 D n (2 + nu)) (N m/rad):
    each coil bends and twists the wire (Wahl; the relation seed 004 cites as its ref. [36])."""
    return E * spring["wire_diameter"]**4 / (32.0 * spring["coil_diameter"] * spring["active_coils"] * (2.0 + nu))


@dataclass(frozen=True)
class SubsegmentRobot(RobotBase):
    sections: tuple = ()
    spring_material: dict = None  # type: ignore[assignment]
    masses: dict = None  # type: ignore[assignment]
    friction_coefficient: float = 0.0

    @property
    def length(self) -> float:
        return sum(s["subsegments"] * s["subsegment_length"] for s in self.sections)

    def section_springs(self, j: int) -> list[dict]:
        """The spring block of every subsegment of section j (one block repeated when all alike)."""
        sec = self.sections[j]
        springs = sec["springs"]
        return list(springs) if len(springs) == sec["subsegments"] else [springs[0]] * sec["subsegments"]

    def tendon_names(self) -> list[str]:
        """t<section><k>, numbered from 1 as in seed 004 (t12 = section 1, tendon 2)."""
        return [f"t{j + 1}{k + 1}" for j, sec in enumerate(self.sections) for k in range(len(sec["tendon_angles"]))]

    def actuator_names(self) -> list[str] | None:
        return self.tendon_names()

    def joint_bending_stiffness(self, j: int, i: int) -> float:
        """Small-angle bending stiffness (N m/rad) of subsegment i of section j: the springs'
        lateral bending plus their axial stiffness on the spring circle, sum k (r cos psi)^2."""
        sec = self.sections[j]
        spring = self.section_springs(j)[i]
        E, nu = self.spring_material["youngs_modulus"], self.spring_material["poisson_ratio"]
        n = sec["springs_per_subsegment"]
        k = spring_axial_stiffness(spring, E, nu)
        r = sec["spring_offset"]
        axial = sum(k * (r * math.cos(sec["spring_angle"] + 2 * math.pi * m / n))**2 for m in range(n))
        return n * spring_bending_stiffness(spring, E, nu) + axial


def _build(data: dict, ctx: Context) -> SubsegmentRobot:
    for i, sec in enumerate(data["sections"]):
        sctx = Context(ctx.source, [f"sections[{i}]"])
        if len(sec["springs"]) not in (1, sec["subsegments"]):
            raise ctx.fail(f"sections[{i}].springs",
                           f"got {len(sec['springs'])} blocks, expected 1 (all alike) or "
                           f"{sec['subsegments']} (one per subsegment)")
        require(len(sec["tendon_angles"]) >= 1, sctx, "tendon_angles", "got an empty list, expected at least one angle")
        require(sec["tendon_offset"] <= sec["disk_radius"], sctx, "tendon_offset",
                f"got {sec['tendon_offset']} m, must lie on the disk (<= disk_radius {sec['disk_radius']} m)")
        require(sec["spring_offset"] <= sec["disk_radius"], sctx, "spring_offset",
                f"got {sec['spring_offset']} m, must lie on the disk (<= disk_radius {sec['disk_radius']} m)")
        require(sec["min_tension"] <= sec["max_tension"], sctx, "min_tension",
                f"got {sec['min_tension']} N, must not exceed max_tension ({sec['max_tension']} N)")
        for k, sp in enumerate(sec["springs"]):
            require(sp["wire_diameter"] < sp["coil_diameter"], Context(ctx.source, [f"sections[{i}].springs[{k}]"]),
                    "wire_diameter",
                    f"got {sp['wire_diameter']} m, must be below coil_diameter ({sp['coil_diameter']} m)")
    return SubsegmentRobot(name=data["name"], kind=data["kind"], description=data["description"],
                           source=data["source"], gravity=tuple(data["gravity"]), raw=data,
                           sections=tuple(data["sections"]), spring_material=data["spring_material"],
                           masses=data["masses"], friction_coefficient=data["friction_coefficient"])


KIND = KindSpec("subsegment", SCHEMA, _build, "rigid subsegments on universal joints with coil-spring backbones")
