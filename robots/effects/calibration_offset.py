"""``calibration_offset``: actuator zero offsets (encoder zero of a tendon drive, load-cell or
pressure-sensor zero). One offset per section (tendons ending in the same section share it) when
the robot has at most three sections or chambers, else one common offset. Under displacement
control a negative offset is slack at zero command, a positive one pretension."""

from __future__ import annotations

import numpy as np

from robots.effects.base import Effect, ModelState, SampleContext
from robots.models.base import ParamSpec


def offset_groups(ctx: SampleContext) -> np.ndarray:
    """Group index of each actuator."""
    if ctx.section_of is not None and ctx.n_sections <= 3:
        sections = sorted(set(int(s) for s in ctx.section_of))
        return np.array([sections.index(int(s)) for s in ctx.section_of])
    if ctx.section_of is None and ctx.n <= 3:
        return np.arange(ctx.n)
    return np.zeros(ctx.n, dtype=int)


class CalibrationOffset(Effect):
    name = "calibration_offset"
    summary = "actuator zero offsets (per section, or one common offset)"
    order = 5
    rank = 70

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        groups = offset_groups(ctx)
        bound = max(0.25 * float(np.max(ctx.span)), 1e-9)
        unit = {"tension": "N", "displacement": "m", "pressure": "Pa"}[ctx.actuation]
        return {f"offset_{g + 1}": ParamSpec(0.0, -bound, bound, unit,
                                             doc=f"zero offset of actuators {np.flatnonzero(groups == g) + 1}")
                for g in range(int(groups.max()) + 1)}

    def input(self, u: np.ndarray, ctx: SampleContext, p: dict, state: ModelState) -> np.ndarray:
        groups = offset_groups(ctx)
        z = np.array([float(p[f"offset_{g + 1}"]) for g in groups])
        return u + z[None, :]

    def identified(self, ok: dict[str, bool]) -> bool:
        return any(ok.values())

    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        frac = float(features.get("near_zero_fraction", 0.0))
        if frac > 0.02:
            return 1.0, f"{100 * frac:.0f} % of samples near zero command"
        return 0.6, "few samples near zero command"
