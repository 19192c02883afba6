"""Pieces shared by every kind of description: the common top-level keys and a base dataclass
whose members answer what callers would otherwise learn by testing ``robot.kind`` or probing
attributes (each kind overrides what differs)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from robots.schema import Field

COMMON_KEYS = {
    "name": Field(str, doc="robot name; built-ins use the file stem"),
    "kind": Field(str, doc="which description schema applies"),
    "description": Field(str, required=False, default="", doc="one line for humans"),
    "source": Field(str, required=False, default="", doc="where the numbers come from"),
    "gravity": Field("vec3", required=False, default=[0.0, 0.0, 0.0], unit="m/s^2",
                     doc="gravity in the base frame (z along the backbone at the base)"),
}


@dataclass(frozen=True)
class RobotBase:
    """What every robot has: its name, kind and the validated table it was built from, and the
    kind-independent questions planners, datasets and diagnosis ask of it."""

    #: registry name of the cheap geometric model whose actuators (names, bounds) stand for this
    #: kind's displacement actuation when a dataset is checked; None where there is none
    kinematic_model: ClassVar[str | None] = None

    name: str
    kind: str
    description: str
    source: str
    gravity: tuple[float, float, float]
    raw: dict = field(repr=False, compare=False, default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The validated description (defaults filled in), suitable for JSON or TOML output."""
        return self.raw

    @property
    def length(self) -> float:
        """Backbone length at rest, m (each kind defines it)."""
        raise NotImplementedError(f"robot kind '{self.kind}' does not define its length")

    @property
    def stations(self) -> tuple[float, ...]:
        """Arc lengths (m, increasing) where the robot's state is worth sampling besides its
        markers: section ends (tendon terminations) and the tip."""
        return (float(self.length),)

    @property
    def has_mass(self) -> bool:
        """Whether the description gives backbone or disks a mass a gravity effect can act on
        (kinds whose model carries its own weight, e.g. pneumatic, say False)."""
        return False

    @property
    def drives_tendons(self) -> bool:
        """Whether the executor can drive it: per-tendon records with limits (``tendons``,
        ``tension_bounds()``, ``displacement_bounds()``)."""
        return False

    def actuator_names(self) -> list[str] | None:
        """The actuators' names as the description gives them; None where it does not name them
        (the model does)."""
        return None

    def summary(self) -> dict[str, Any]:
        """One row of ``crp robots list``: name, kind, description, length and what the kind adds."""
        return {"name": self.name, "kind": self.kind, "description": self.description, "length_m": self.length}

    def derived(self) -> dict[str, Any]:
        """Quantities derived from the description that ``crp robots show`` prints (empty: none)."""
        return {}
