"""``backlash``: an additive dead band in the drive. Under displacement control it is play (gears,
couplings, a slack loop of tendon): the tendon follows the motor only after the motor has taken up
a dead band of half-width ``width`` (m) since its last reversal (the play operator). Under tension
control it is the dead band of an open-loop torque-controlled motor with gearbox friction: the
transmitted tension moves only once the commanded one has changed by ``width`` (N) since the last
reversal, the same width at every load (``tendon_friction``'s capstan band instead grows with the
tension and the wrap: the report's band-versus-load feature tells them apart). Real drives engage
gradually: ``spread`` averages five plays with half-widths spread uniformly over width
(1 +- spread) (a Prandtl-Ishlinskii superposition), which rounds the corners of the dead band."""

from __future__ import annotations

import numpy as np

from robots.effects.base import Effect, ModelState, SampleContext, play
from robots.effects.tendon_friction import _hysteresis_excitation
from robots.models.base import ParamSpec

PLAYS = 5


class Backlash(Effect):
    name = "backlash"
    summary = "dead band in each drive (play operator, optionally with rounded engagement)"
    actuations = ("displacement", "tension")
    order = 10
    memory = True
    rank = 50

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        wmax = max(0.2 * float(np.max(ctx.span)), 1e-6)
        unit = "N" if ctx.actuation == "tension" else "m"
        return {"width": ParamSpec(0.0, 0.0, wmax, unit, doc="mean half-width of the dead band"),
                "spread": ParamSpec(0.0, 0.0, 0.95, "1", doc="relative spread of the half-widths (rounded engagement)")}

    def calibration_start(self, name: str, spec: ParamSpec) -> float:
        """A play width starts at a tenth of its range (at zero its derivative is one-sided)."""
        return 0.1 * float(spec.upper) if name == "width" else spec.nominal

    def input(self, u: np.ndarray, ctx: SampleContext, p: dict, state: ModelState) -> np.ndarray:
        w, sp = float(p["width"]), float(p["spread"])
        if sp == 0.0:
            return play(u - w, u + w, ctx.starts, ctx.rest)
        wk = (w * (1.0 + sp * np.linspace(-1.0, 1.0, PLAYS)))[:, None]           # (PLAYS, 1): one pass
        return play(u[:, None] - wk, u[:, None] + wk, ctx.starts, ctx.rest).mean(axis=1)

    def identified(self, ok: dict[str, bool]) -> bool:
        return ok.get("width", False)

    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        return _hysteresis_excitation(features)
