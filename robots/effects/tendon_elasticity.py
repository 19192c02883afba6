"""``tendon_elasticity``: the tendons (and drives) stretch under load, so a commanded displacement
is not all turned into bending. Under displacement control a linear compliance trades off against
the backbone stiffness the nominal model fits; what remains visible is the stiffness of the
tendons *relative* to the description (``stiffness_scale``, seen through multi-section coupling and
gravity) and its stiffening with stretch (``hardening``: T = k x (1 + h x), the toe region of a
cable)."""

from __future__ import annotations

import numpy as np

from robots.effects.base import Effect, SampleContext
from robots.models.base import ParamSpec


class TendonElasticity(Effect):
    name = "tendon_elasticity"
    summary = "tendon/drive compliance relative to the description and its stiffening with stretch"
    actuations = ("displacement",)
    order = 30
    rank = 30
    model_roles = ("tendon_stiffness_scale", "tendon_hardening")

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        return {"stiffness_scale": ParamSpec(1.0, 0.05, 20.0, "1", doc="tendon stiffness / described"),
                "hardening": ParamSpec(0.0, 0.0, 3000.0, "1/m", doc="stiffening per m of stretch")}

    def model(self, ctx: SampleContext, p: dict) -> dict:
        one = np.ones((1, 2))
        return {"tendon_stiffness_scale": (np.array(float(p["stiffness_scale"])), one * [1.0, 0.0]),
                "tendon_hardening": (np.array(float(p["hardening"])), one * [0.0, 1.0])}

    def identified(self, ok: dict[str, bool]) -> bool:
        # the scale may trade off exactly against the backbone stiffness (a gauge): one suffices
        return any(ok.values())

    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        levels = float(features.get("amplitude_levels", 0))
        if levels >= 4:
            return 1.0, f"{levels:.0f} command amplitude levels"
        return 0.5, "few command amplitude levels"
