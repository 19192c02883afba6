"""Pieces shared by every kind of description: the common top-level keys and a base dataclass."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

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
    """What every robot has: its name, kind and the validated table it was built from."""

    name: str
    kind: str
    description: str
    source: str
    gravity: tuple[float, float, float]
    raw: dict = field(repr=False, compare=False, default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The validated description (defaults filled in), suitable for JSON or TOML output."""
        return self.raw
