"""``hyperelastic``: a chamber whose wall stiffens or softens with stretch (Neo-Hookean or Gent
rather than the linear law of a model): the pressure acts as p (1 + c1 x + c2 x^2) with x = p / p_ref
the pressure relative to the largest command (pneumatic actuation only)."""

from __future__ import annotations

import numpy as np

from robots.effects.base import Effect, ModelState, SampleContext
from robots.models.base import ParamSpec


class Hyperelastic(Effect):
    name = "hyperelastic"
    summary = "nonlinear chamber law: pressure-dependent gain (pneumatic)"
    actuations = ("pressure",)
    order = 35
    rank = 80

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        return {"c1": ParamSpec(0.0, -0.5, 2.0, "1", doc="linear change of gain with pressure"),
                "c2": ParamSpec(0.0, -0.5, 2.0, "1", doc="quadratic change of gain with pressure")}

    def input(self, u: np.ndarray, ctx: SampleContext, p: dict, state: ModelState) -> np.ndarray:
        ref = max(float(np.max(ctx.span)), 1e-9)
        x = (u - ctx.rest) / ref
        return ctx.rest + (u - ctx.rest) * (1.0 + float(p["c1"]) * x + float(p["c2"]) * x * x)

    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        levels = float(features.get("amplitude_levels", 0))
        return (1.0, f"{levels:.0f} pressure levels") if levels >= 4 else (0.4, "few pressure levels")
