"""``gravity``: the weight of the backbone and disks, which a bare model leaves out.

The robot description gives the masses; the mounts of the dataset (``[[mounts]]`` in meta.toml) give
the direction of gravity in the base frame per sample. The effect fits one *weight scale* w >= 0
(w = 1: the described masses under 9.81 m/s^2 along each mount's gravity; w absorbs a wrong mass).
Without any known direction (no mounts, no gravity in the description) it fits the gravity vector
itself in the base frame (3 parameters).
"""

from __future__ import annotations

import numpy as np

from robots.effects.base import Effect, SampleContext
from robots.models.base import ParamSpec


class Gravity(Effect):
    name = "gravity"
    summary = "weight of the body (scale >= 0 of the described masses; direction from the mounts)"
    order = 0
    rank = 10
    model_roles = ("gravity",)
    protocol_problem = True       # seen only through the mounts' directions

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        if ctx.gravity_known:
            return {"weight_scale": ParamSpec(0.0, 0.0, 5.0, "1", doc="described weight x this (1 = as described)")}
        return {f"g{a}": ParamSpec(0.0, -30.0, 30.0, "m/s^2", doc=f"gravity along base {a} (no mount gives it)")
                for a in "xyz"}

    def applicable(self, ctx: SampleContext) -> str | None:
        reason = super().applicable(ctx)
        if reason:
            return reason
        if not ctx.has_mass:
            return "the robot description gives the body no mass"
        return None

    def model(self, ctx: SampleContext, p: dict) -> dict:
        N = ctx.N
        if ctx.gravity_known:
            g = np.asarray(ctx.gravity, dtype=float)
            return {"gravity": (float(p["weight_scale"]) * g, g[:, :, None].copy())}
        vec = np.array([float(p["gx"]), float(p["gy"]), float(p["gz"])])
        return {"gravity": (np.tile(vec, (N, 1)), np.broadcast_to(np.eye(3), (N, 3, 3)).copy())}

    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        if not ctx.has_mass:
            return 0.0, "no mass in the description"
        mounts = int(features.get("gravity_directions", 0))
        if not ctx.gravity_known:
            return 0.4, "no mount gives gravity's direction: it is fitted, and trades off against the registration"
        if mounts >= 2:
            return 1.0, f"{mounts} mounting directions"
        return 0.5, "one mounting direction only: the weight partly trades off against stiffness and registration"
