"""``kind = "tendon-rod"``: a slender elastic backbone with tendons routed along it.

Covers tendon-driven continuum robots (one or several sections: a section ends wherever a tendon
ends) and passive rods (no tendons, loaded by wrenches, e.g. the SoRoSim reference rods).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from robots.description import KindSpec
from robots.description.common import COMMON_KEYS, RobotBase
from robots.schema import Context, Field, Table, TableList, require

BACKBONE = {
    "length": Field(float, unit="m", check="positive"),
    "outer_radius": Field(float, unit="m", check="positive"),
    "inner_radius": Field(float, required=False, default=0.0, unit="m", check="nonnegative",
                          doc="> 0 makes the backbone a tube"),
    "youngs_modulus": Field(float, unit="Pa", check="positive"),
    "poisson_ratio": Field(float, required=False, default=0.3, check=(0.0, 0.5)),
    "shear_modulus": Field(float, required=False, unit="Pa", check="positive",
                           doc="defaults to E / (2 (1 + nu))"),
    "axial_modulus": Field(float, required=False, unit="Pa", check="positive",
                           doc="modulus for extension/compression when it differs from bending "
                               "(reinforced hoses); defaults to youngs_modulus"),
    "density": Field(float, unit="kg/m^3", check="positive"),
    "damping": Field(float, required=False, default=0.0, unit="s", check="nonnegative",
                     doc="Kelvin-Voigt damping time constant (dynamics only)"),
}

TENDON = {
    "name": Field(str, required=False, doc="defaults to tendon_<i>"),
    "offset": Field(float, unit="m", check="positive", doc="radial distance from the centreline"),
    "angle": Field(float, unit="rad", doc="angular position around the backbone, from base x"),
    "end": Field(float, unit="m", check="positive", doc="arc length where the tendon terminates"),
    "twist": Field(float, required=False, default=0.0, unit="rad/m",
                   doc="helical routing: d(angle)/ds; 0 = parallel to the backbone"),
    "min_tension": Field(float, required=False, default=0.0, unit="N", check="nonnegative",
                         doc="preload: the tendon is never allowed below this"),
    "max_tension": Field(float, unit="N", check="positive"),
    "max_tension_rate": Field(float, required=False, unit="N/s", check="positive"),
    "max_displacement": Field(float, required=False, unit="m", check="positive",
                              doc="largest pull (shortening) the actuator can make"),
    "min_displacement": Field(float, required=False, unit="m",
                              doc="most negative displacement (pay-out); defaults to -max_displacement"),
    "max_velocity": Field(float, required=False, unit="m/s", check="positive"),
    "max_acceleration": Field(float, required=False, unit="m/s^2", check="positive"),
    "stiffness": Field(float, required=False, unit="N/m", check="positive",
                       doc="axial stiffness of the tendon and its drive (displacement actuation)"),
    "servo_id": Field(int, required=False, check=(0, 252),
                      doc="id of the smart servo (Dynamixel) that drives this tendon; see [drive]"),
    "servo_reverse": Field(bool, required=False, default=False,
                           doc="the servo shortens this tendon when its position decreases"),
}

DRIVE = {
    "drum_radius": Field(float, required=False, unit="m", check="positive",
                         doc="radius of the drum/pulley the tendon winds on: displacement = radius x servo angle"),
    "control": Field(str, required=False, choices=("position", "current"),
                     doc="servo operating mode; default: current for tension actuation, position for displacement"),
    "baud": Field(int, required=False, default=1000000, check="positive", doc="bus baud rate"),
    "ticks_per_rev": Field(int, required=False, default=4096, check="positive",
                           doc="position resolution (X series: 4096)"),
    "zero_position": Field(int, required=False, default=2048,
                           doc="servo position (ticks) at zero tendon displacement"),
    "current_unit": Field(float, required=False, default=0.00269, unit="A", check="positive",
                          doc="A per Present/Goal Current unit (XM430: 2.69 mA)"),
    "torque_constant": Field(float, required=False, unit="N m/A", check="positive",
                             doc="servo torque per ampere (current control: tension = kt I / radius)"),
    "latency_timer_ms": Field(float, required=False, default=16.0, unit="ms", check="positive",
                              doc="USB-serial latency timer (FTDI default 16 ms; 1 ms when set so): a servo "
                                  "answer times out after 2 x this + 2 ms + transfer"),
    "fast_sync_read": Field(bool, required=False, default=False,
                            doc="read all servos with one FAST_SYNC_READ status packet (X series firmware >= 45)"),
    "torque_off_on_stop": Field(bool, required=False, default=True,
                                doc="a safe stop (fault, e-stop, shutdown) holds the last setpoint, then turns "
                                    "torque off; false keeps torque on, holding"),
}

DISK = {
    "s": Field(float, unit="m", check="nonnegative"),
    "mass": Field(float, required=False, default=0.0, unit="kg", check="nonnegative"),
    "radius": Field(float, required=False, unit="m", check="positive"),
}

ACTUATION = {
    "mode": Field(str, required=False, default="tension", choices=("tension", "displacement"),
                  doc="what the motors command"),
}

EFFECTS = {
    "tendon_stiffness": Field(float, required=False, unit="N/m", check="positive",
                              doc="default tendon stiffness when tendons give none"),
    "pretension": Field(float, required=False, unit="N", check="nonnegative"),
}

SCHEMA = {
    **COMMON_KEYS,
    "backbone": Table(BACKBONE),
    "tendons": TableList(TENDON),
    "disks": TableList(DISK),
    "actuation": Table(ACTUATION, required=False),
    "effects": Table(EFFECTS, required=False),
    "drive": Table(DRIVE, required=False, doc="how the tendons are driven (hardware adapters read it)"),
}


@dataclass(frozen=True)
class Backbone:
    length: float
    outer_radius: float
    inner_radius: float
    youngs_modulus: float
    poisson_ratio: float
    density: float
    shear_modulus: float
    axial_modulus: float
    damping: float

    @property
    def area(self) -> float:
        return math.pi * (self.outer_radius**2 - self.inner_radius**2)

    @property
    def second_moment(self) -> float:
        """I = pi/4 (ro^4 - ri^4), bending about either cross-section axis."""
        return math.pi / 4.0 * (self.outer_radius**4 - self.inner_radius**4)

    @property
    def polar_moment(self) -> float:
        return 2.0 * self.second_moment

    @property
    def bending_stiffness(self) -> float:
        return self.youngs_modulus * self.second_moment

    @property
    def torsional_stiffness(self) -> float:
        return self.shear_modulus * self.polar_moment

    @property
    def axial_stiffness(self) -> float:
        return self.axial_modulus * self.area

    @property
    def shear_stiffness(self) -> float:
        return self.shear_modulus * self.area

    @property
    def mass_per_length(self) -> float:
        return self.density * self.area


@dataclass(frozen=True)
class Tendon:
    name: str
    offset: float
    angle: float
    end: float
    twist: float
    min_tension: float
    max_tension: float
    max_tension_rate: float | None
    max_displacement: float | None
    min_displacement: float | None
    max_velocity: float | None
    max_acceleration: float | None
    stiffness: float | None
    servo_id: int | None = None
    servo_reverse: bool = False

    def routing(self, s: float | np.ndarray) -> np.ndarray:
        """Position of the tendon in the cross-section frame at arc length s: shape (..., 2)."""
        phase = self.angle + self.twist * np.asarray(s, dtype=float)
        return self.offset * np.stack([np.cos(phase), np.sin(phase)], axis=-1)


@dataclass(frozen=True)
class Disk:
    s: float
    mass: float
    radius: float | None


@dataclass(frozen=True)
class TendonRobot(RobotBase):
    backbone: Backbone = None  # type: ignore[assignment]
    tendons: tuple[Tendon, ...] = ()
    disks: tuple[Disk, ...] = ()
    actuation: str = "tension"
    effects: dict = field(default_factory=dict)
    drive: dict = field(default_factory=dict)   # [drive], defaults filled (empty-valued when absent)

    kinematic_model: ClassVar[str | None] = "cc"

    @property
    def length(self) -> float:
        return self.backbone.length

    @property
    def stations(self) -> tuple[float, ...]:
        return tuple(sorted({float(t.end) for t in self.tendons} | {float(self.length)}))

    @property
    def has_mass(self) -> bool:
        return self.backbone.mass_per_length > 0 or any(d.mass > 0 for d in self.disks)

    @property
    def drives_tendons(self) -> bool:
        return bool(self.tendons)

    def actuator_names(self) -> list[str] | None:
        return self.tendon_names()

    def summary(self) -> dict[str, Any]:
        out = super().summary()
        out.update(tendons=self.n_tendons, sections=self.n_sections, actuation=self.actuation)
        return out

    def derived(self) -> dict[str, Any]:
        bb = self.backbone
        return {
            "section_ends_m": list(self.section_ends),
            "bending_stiffness_Nm2": bb.bending_stiffness, "torsional_stiffness_Nm2": bb.torsional_stiffness,
            "axial_stiffness_N": bb.axial_stiffness, "shear_stiffness_N": bb.shear_stiffness,
            "mass_per_length_kg_m": bb.mass_per_length,
        }

    @property
    def n_tendons(self) -> int:
        return len(self.tendons)

    @property
    def section_ends(self) -> tuple[float, ...]:
        """Arc lengths where sections end: every distinct tendon termination, plus the tip."""
        ends = sorted({round(t.end, 12) for t in self.tendons} | {round(self.length, 12)})
        return tuple(ends)

    @property
    def n_sections(self) -> int:
        return len(self.section_ends)

    def section_bounds(self) -> list[tuple[float, float]]:
        starts = (0.0,) + self.section_ends[:-1]
        return list(zip(starts, self.section_ends))

    def tendon_section(self, i: int) -> int:
        """Index of the section in which tendon i terminates."""
        return self.section_ends.index(round(self.tendons[i].end, 12))

    def tendons_of_section(self, k: int) -> list[int]:
        return [i for i in range(self.n_tendons) if self.tendon_section(i) == k]

    def tension_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.array([t.min_tension for t in self.tendons]),
                np.array([t.max_tension for t in self.tendons]))

    def displacement_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) tendon displacements in m; +inf where the description gives no limit."""
        hi = np.array([t.max_displacement if t.max_displacement is not None else np.inf
                       for t in self.tendons])
        lo = np.array([t.min_displacement if t.min_displacement is not None else -h
                       for t, h in zip(self.tendons, hi)])
        return lo, hi

    def tendon_names(self) -> list[str]:
        return [t.name for t in self.tendons]


def _build(data: dict, ctx: Context) -> TendonRobot:
    bb = data["backbone"]
    require(bb["inner_radius"] < bb["outer_radius"], Context(ctx.source, ["backbone"]),
            "inner_radius", f"got {bb['inner_radius']}, must be smaller than outer_radius "
            f"({bb['outer_radius']} m)")
    shear = bb["shear_modulus"] or bb["youngs_modulus"] / (2.0 * (1.0 + bb["poisson_ratio"]))
    backbone = Backbone(
        length=bb["length"], outer_radius=bb["outer_radius"], inner_radius=bb["inner_radius"],
        youngs_modulus=bb["youngs_modulus"], poisson_ratio=bb["poisson_ratio"], density=bb["density"],
        shear_modulus=shear, axial_modulus=bb["axial_modulus"] or bb["youngs_modulus"],
        damping=bb["damping"],
    )
    tendons = []
    for i, t in enumerate(data["tendons"]):
        tctx = Context(ctx.source, [f"tendons[{i}]"])
        require(t["end"] <= backbone.length + 1e-12, tctx, "end",
                f"got {t['end']} m, must be within the backbone (0, {backbone.length}] m")
        require(t["min_tension"] <= t["max_tension"], tctx, "min_tension",
                f"got {t['min_tension']} N, must not exceed max_tension ({t['max_tension']} N)")
        if t["min_displacement"] is not None and t["max_displacement"] is not None:
            require(t["min_displacement"] < t["max_displacement"], tctx, "min_displacement",
                    f"got {t['min_displacement']} m, must be below max_displacement")
        tendons.append(Tendon(name=t["name"] or f"tendon_{i + 1}", **{k: v for k, v in t.items() if k != "name"}))
    names = [t.name for t in tendons]
    if len(set(names)) != len(names):
        raise ctx.fail("tendons", f"tendon names must be unique, got {names}")
    ids = [t.servo_id for t in tendons if t.servo_id is not None]
    if len(set(ids)) != len(ids):
        raise ctx.fail("tendons", f"servo_id values must be unique, got {ids}")
    disks = []
    for i, d in enumerate(data["disks"]):
        require(d["s"] <= backbone.length + 1e-12, Context(ctx.source, [f"disks[{i}]"]), "s",
                f"got {d['s']} m, must be within the backbone [0, {backbone.length}] m")
        disks.append(Disk(**d))
    effects = {k: v for k, v in data["effects"].items() if v is not None}
    return TendonRobot(
        name=data["name"], kind=data["kind"], description=data["description"], source=data["source"],
        gravity=tuple(data["gravity"]), raw=data, backbone=backbone, tendons=tuple(tendons),
        disks=tuple(sorted(disks, key=lambda d: d.s)), actuation=data["actuation"]["mode"],
        effects=effects, drive=dict(data["drive"]),
    )


KIND = KindSpec("tendon-rod", SCHEMA, _build,
                "elastic backbone with routed tendons (or a passive rod when no tendons)")


def with_tendons(robot: TendonRobot, tables: list[dict], name: str) -> TendonRobot:
    """``robot`` (renamed ``name``) with the tendons ``tables`` (description entries, the schema's
    defaults filling the rest) after its own, everything else shared: e.g. virtual tendons ending
    inside a section to split it into pieces (the diagnosis kernel), without a round trip through
    the description table."""
    from dataclasses import replace

    full = [{**{k: f.default for k, f in TENDON.items()}, **t} for t in tables]
    raw = dict(robot.raw, name=name, tendons=list(robot.raw.get("tendons", [])) + full)
    return replace(robot, name=name, raw=raw, tendons=robot.tendons + tuple(Tendon(**t) for t in full))
