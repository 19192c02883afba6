"""``tendon_elasticity``: the tendons (and drives) stretch under load, so a commanded displacement
is not all turned into bending. The effect adds an absolute ``compliance`` (m/N) in series with
the described tendon's: a description without tendon stiffness is inextensible in the nominal
model, and 0 to 1e-3 m/N covers every real tendon and drive (a 1 mm steel cable of 0.3 m is about
1e-5 m/N, a polymer line with a spool tens of times more); a negative compliance (down to rigid)
stiffens a tendon described too soft. Under displacement control a linear compliance partly
trades off against the backbone stiffness the nominal model fits; what stays visible is its share
of each section's response (seen through multi-section coupling, compression and gravity) and its
stiffening with stretch (``hardening``: T = k x (1 + h x), the toe region of a cable)."""

from __future__ import annotations

import numpy as np

from robots.effects.base import Effect, SampleContext
from robots.models.base import ParamSpec

MAX_COMPLIANCE = 1e-3     # m/N: a 1000 N/m tendon and drive, softer than any the library meets


class TendonElasticity(Effect):
    name = "tendon_elasticity"
    summary = "tendon/drive compliance (absolute, in series with the described tendon) and its stiffening with stretch"
    actuations = ("displacement",)
    order = 30
    rank = 30
    model_roles = ("tendon_compliance", "tendon_hardening")

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        described = ctx.tendon_compliance
        stiffen = 0.9 * float(np.min(described)) if described is not None and described.size else 0.0
        return {"compliance": ParamSpec(0.0, -stiffen, MAX_COMPLIANCE, "m/N",
                                        doc="compliance added in series to the described tendon's"),
                "hardening": ParamSpec(0.0, 0.0, 3000.0, "1/m", doc="stiffening per m of stretch")}

    def model(self, ctx: SampleContext, p: dict) -> dict:
        one = np.ones((1, 2))
        return {"tendon_compliance": (np.array(float(p["compliance"])), one * [1.0, 0.0]),
                "tendon_hardening": (np.array(float(p["hardening"])), one * [0.0, 1.0])}

    def identified(self, ok: dict[str, bool]) -> bool:
        # the compliance may trade off exactly against the backbone stiffness (a gauge): one suffices
        return any(ok.values())

    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        levels = float(features.get("amplitude_levels", 0))
        if levels >= 4:
            return 1.0, f"{levels:.0f} command amplitude levels"
        return 0.5, "few command amplitude levels"
