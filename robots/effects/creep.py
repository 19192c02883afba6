"""``creep``: viscoelastic drift. After a change of command the robot keeps moving the same way
for a while (backbone or tendon creep). Real polymers, sheaths and silicone do not relax with one
time constant but with a spectrum of them (a Maxwell chain): the actuation the mechanics feels is
the command plus a share ``amplitude`` of its lag through a *box spectrum* of first-order lags
whose time constants are spread log-uniformly over ``breadth`` decades either side of ``tau``
(``CHAIN`` elements of equal weight). Over that range the response grows about linearly in log
time (the log-time creep of polymers); ``breadth`` = 0 is the single exponential. Each trial starts
from rest.

Confusions: a tracker lagging the commands also looks like a slow response, but it only shifts the
samples (the nominal fit's ``reg_delay``) and never keeps the robot moving during a hold; a
viscous drive (``drive_damping``) lags *behind* the command and approaches it from below, creep
overshoots it (``amplitude`` > 0): holds after fast and slow ramps separate them."""

from __future__ import annotations

import math

import numpy as np

from robots.effects.base import Effect, ModelState, SampleContext, low_pass
from robots.models.base import ParamSpec

CHAIN = 5            # lags in the box spectrum
BREADTH = 1.0        # decades either side of tau, at most
START_BREADTH = 0.5  # the nominal spread (with amplitude 0 it changes nothing; at 0 its derivative vanishes)


def _tau_bounds(ctx: SampleContext) -> tuple[float, float]:
    step = ctx.sample_step
    durations = [float(ctx.t[b - 1] - ctx.t[a]) for a, b in ctx.segments() if b - a > 1]
    longest = max(durations) if durations else 10.0 * step
    return max(0.5 * step, 1e-3), max(2.0 * longest, 5.0 * step)


def spectrum(tau: float, breadth: float) -> np.ndarray:
    """The chain's time constants (s): log-uniform over tau 10^(+-breadth)."""
    return tau * 10.0 ** (breadth * np.linspace(-1.0, 1.0, CHAIN))


class Creep(Effect):
    name = "creep"
    summary = "viscoelastic drift: command plus a share of its lag through a spectrum of time constants"
    order = 40
    rank = 60
    memory = True

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        lo, hi = _tau_bounds(ctx)
        return {"amplitude": ParamSpec(0.0, 0.0, 1.0, "1", doc="final extra response per unit of command"),
                "tau": ParamSpec(math.sqrt(lo * hi), lo, hi, "s", doc="central creep time constant"),
                "breadth": ParamSpec(START_BREADTH, 0.0, BREADTH, "decades",
                                     doc="half-width of the log-uniform spectrum of time constants")}

    def calibration_start(self, name: str, spec: ParamSpec) -> float:
        """The amplitude starts at 5 % (at zero the time constant is invisible)."""
        return 0.05 if name == "amplitude" else spec.nominal

    def screen_starts(self, ctx: SampleContext) -> list[dict]:
        """tau is invisible while amplitude = 0: screening tries a few time constants."""
        lo, hi = _tau_bounds(ctx)
        return [{"amplitude": 0.0, "tau": float(t)} for t in np.geomspace(lo * 2.0, hi / 2.0, 4)]

    def identified(self, ok: dict[str, bool]) -> bool:
        """The amplitude must be pinned down, and the time scale: the central time constant, or for
        a broad spectrum (whose centre is loose: it trades off against the spread) the spread."""
        return ok.get("amplitude", False) and (ok.get("tau", False) or ok.get("breadth", False))

    def input(self, u: np.ndarray, ctx: SampleContext, p: dict, state: ModelState) -> np.ndarray:
        a = float(p["amplitude"])
        if a == 0.0:
            return u
        taus = spectrum(float(p["tau"]), float(p.get("breadth", 0.0)))[:, None]     # (CHAIN, 1): one pass
        lag = low_pass((u - ctx.rest)[:, None], ctx.t, taus, ctx.starts, 0.0).mean(axis=1)
        return u + a * lag

    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        holds = int(features.get("holds", 0))
        longest = float(features.get("longest_hold_s", 0.0))
        if holds >= 3 and longest > 0:
            return 1.0, f"{holds} holds, longest {longest:.3g} s"
        if holds:
            return 0.6, f"{holds} hold(s) only"
        return 0.2, "no holds: creep shows only as a rate-dependent lag"
