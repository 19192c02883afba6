"""``creep``: viscoelastic drift. After a change of command the robot keeps moving the same way
for a while (backbone or tendon creep). The actuation the mechanics feels is the command plus a
share ``amplitude`` of its first-order lag with time constant ``tau`` (a single exponential
kernel; each trial starts from rest)."""

from __future__ import annotations

import math

import numpy as np

from robots.effects.base import Effect, ModelState, SampleContext, low_pass
from robots.models.base import ParamSpec


def _tau_bounds(ctx: SampleContext) -> tuple[float, float]:
    dt = np.diff(ctx.t)
    dt = dt[dt > 0]
    step = float(np.median(dt)) if dt.size else 1.0
    durations = [float(ctx.t[b - 1] - ctx.t[a]) for a, b in ctx.segments() if b - a > 1]
    longest = max(durations) if durations else 10.0 * step
    return max(0.5 * step, 1e-3), max(2.0 * longest, 5.0 * step)


class Creep(Effect):
    name = "creep"
    summary = "viscoelastic drift: command plus a share of its exponential lag"
    order = 40
    rank = 60
    memory = True

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        lo, hi = _tau_bounds(ctx)
        return {"amplitude": ParamSpec(0.0, 0.0, 1.0, "1", doc="final extra response per unit of command"),
                "tau": ParamSpec(math.sqrt(lo * hi), lo, hi, "s", doc="creep time constant")}

    def calibration_start(self, name: str, spec: ParamSpec) -> float:
        """The amplitude starts at 5 % (at zero the time constant is invisible)."""
        return 0.05 if name == "amplitude" else spec.nominal

    def screen_starts(self, ctx: SampleContext) -> list[dict]:
        """tau is invisible while amplitude = 0: screening tries a few time constants."""
        lo, hi = _tau_bounds(ctx)
        return [{"amplitude": 0.0, "tau": float(t)} for t in np.geomspace(lo * 2.0, hi / 2.0, 4)]

    def input(self, u: np.ndarray, ctx: SampleContext, p: dict, state: ModelState) -> np.ndarray:
        a = float(p["amplitude"])
        if a == 0.0:
            return u
        lag = low_pass(u - ctx.rest, ctx.t, float(p["tau"]), ctx.starts, np.zeros(ctx.n))
        return u + a * lag

    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        holds = int(features.get("holds", 0))
        longest = float(features.get("longest_hold_s", 0.0))
        if holds >= 3 and longest > 0:
            return 1.0, f"{holds} holds, longest {longest:.3g} s"
        if holds:
            return 0.6, f"{holds} hold(s) only"
        return 0.2, "no holds: creep shows only as a rate-dependent lag"
