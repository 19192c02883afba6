"""``tendon_friction``: capstan friction in the tendon routing, switching with sliding direction.

A tendon wrapped through an angle beta on its routing transmits T e^(-mu beta) distally while it
slides in (pulled) and T e^(+mu beta) while it slides out (released); between the two it sticks.
The effect applies this as a *continuous attenuation* of the actuation the mechanics feels: the
transmitted load stays within the band [L e^(-m), L e^(+m)] of the actuator's load L and moves only
when pushed by its edges (a play operator in load space), with ``m = mu_base + mu * beta`` and beta
the tangent angle at the tendon's end from the model's last solve. The load is the tension under
tension control; under displacement control the band is on the command: pulling in, the drive must
also stretch the tendon by x (e^m - 1) more than the transmitted stretch x = T/k, releasing by
x (1 - e^-m) less (friction changes the shape of a displacement-driven robot only through the
tendon's compliance). Sliding sets in gradually along a
real routing (the disks nearest the drive slip first): ``spread`` averages five bands whose widths
are spread over (1 +- spread) (a Prandtl-Ishlinskii superposition), which rounds the corners of the
stick-slip transition.
"""

from __future__ import annotations

import numpy as np

from robots.effects.base import Effect, ModelState, SampleContext, play
from robots.models.base import ParamSpec


class TendonFriction(Effect):
    name = "tendon_friction"
    summary = "capstan attenuation of the tendon load, switching with the sliding direction (stick band)"
    actuations = ("tension", "displacement")
    order = 20
    rank = 20
    uses_state = True
    memory = True

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        return {"mu": ParamSpec(0.0, 0.0, 1.0, "1/rad", doc="capstan coefficient per radian the tendon wraps"),
                "mu_base": ParamSpec(0.0, 0.0, 0.5, "1", doc="mu * wrap of the routing at the straight pose"),
                "spread": ParamSpec(0.0, 0.0, 0.95, "1", doc="relative spread of the stick bands (gradual slip)")}

    def input(self, u: np.ndarray, ctx: SampleContext, p: dict, state: ModelState) -> np.ndarray:
        m = float(p["mu_base"]) + float(p["mu"]) * np.abs(state.wrap)
        load = np.maximum(u, 0.0) if ctx.actuation == "tension" else np.maximum(state.stretch, 0.0)
        sp = float(p.get("spread", 0.0))
        f = np.array([1.0] if sp == 0.0 else 1.0 + sp * np.linspace(-1.0, 1.0, 5))[:, None]
        m, load, u3 = m[:, None] * f, load[:, None], u[:, None]          # (N, bands, n): one pass
        if ctx.actuation == "tension":      # band on the actuator's tension itself
            lo = u3 - (1.0 - np.exp(-m)) * load
            hi = u3 + (np.exp(m) - 1.0) * load
        else:                               # band on the command, from the transmitted stretch x:
            lo = u3 - (np.exp(m) - 1.0) * load     # pulling: the drive stretches by x e^m
            hi = u3 + (1.0 - np.exp(-m)) * load    # releasing: by x e^-m
        return play(lo, hi, ctx.starts, ctx.rest).mean(axis=1)

    def identified(self, ok: dict[str, bool]) -> bool:
        return ok.get("mu", False) or ok.get("mu_base", False)

    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        return _hysteresis_excitation(features)


def _hysteresis_excitation(features: dict) -> tuple[float, str]:
    matched = int(features.get("matched_pairs", 0))
    if matched >= 20:
        return 1.0, f"{matched} loading/unloading pairs at matched commands"
    if matched > 0:
        return 0.5, f"only {matched} loading/unloading pairs at matched commands"
    return 0.0, "no unloading at commands also reached while loading (loading-only protocol)"
