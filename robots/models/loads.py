"""External loads on a backbone, shared by every model that accepts them.

All vectors are in the base frame (N, N m, N/m). A point load acts at arc length ``s``; a
distributed load acts uniformly on [s0, s1] (default: the whole body). Gravity is not a load here:
models take it from the robot description (and calibration may scale it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robots.errors import ModelInputError


@dataclass(frozen=True)
class PointLoad:
    s: float
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    moment: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class DistributedLoad:
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)    # N/m
    moment: tuple[float, float, float] = (0.0, 0.0, 0.0)   # N m / m
    s0: float = 0.0
    s1: float | None = None                                # None = to the tip


@dataclass(frozen=True)
class Loads:
    points: tuple[PointLoad, ...] = ()
    distributed: tuple[DistributedLoad, ...] = ()

    def check(self, length: float, where: str = "") -> "Loads":
        """Reject loads outside the body or with non-finite components, naming the value and range."""
        prefix = f"{where}: " if where else ""
        for i, p in enumerate(self.points):
            if not np.isfinite(p.s) or not 0.0 <= p.s <= length + 1e-12:
                raise ModelInputError(f"{prefix}point load {i + 1} at s = {p.s} m "
                                      f"is outside the body [0, {length:g}] m")
            if not np.all(np.isfinite(np.r_[p.force, p.moment])):
                raise ModelInputError(f"{prefix}point load {i + 1} has a non-finite component")
        for i, d in enumerate(self.distributed):
            s1 = length if d.s1 is None else d.s1
            if not (0.0 <= d.s0 < s1 <= length + 1e-12):
                raise ModelInputError(f"{prefix}distributed load {i + 1} on [{d.s0}, {s1}] m "
                                      f"must lie within [0, {length:g}] m")
            if not np.all(np.isfinite(np.r_[d.force, d.moment])):
                raise ModelInputError(f"{prefix}distributed load {i + 1} has a non-finite component")
        return self

    @classmethod
    def tip(cls, length: float, force=(0.0, 0.0, 0.0), moment=(0.0, 0.0, 0.0)) -> "Loads":
        return cls(points=(PointLoad(length, tuple(force), tuple(moment)),))

    @property
    def empty(self) -> bool:
        return not self.points and not self.distributed


def parse_load(text: str, length: float) -> PointLoad:
    """CLI form 'fx,fy,fz@s' (N at m) or 'fx,fy,fz,mx,my,mz@s' -> PointLoad, with clear errors."""
    body, _, at = text.partition("@")
    try:
        values = [float(v) for v in body.split(",")]
        s = float(at) if at else length
    except ValueError:
        raise ModelInputError(f"--load {text!r}: expected 'fx,fy,fz@s' (N at m) or 'fx,fy,fz,mx,my,mz@s'") from None
    if len(values) not in (3, 6):
        raise ModelInputError(f"--load {text!r}: expected 3 force or 6 force+moment components, got {len(values)}")
    load = PointLoad(s, tuple(values[:3]), tuple(values[3:]) if len(values) == 6 else (0.0, 0.0, 0.0))
    Loads(points=(load,)).check(length, "--load")
    return load
