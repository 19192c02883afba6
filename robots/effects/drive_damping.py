"""``drive_damping``: viscous damping of the drive, a rate-dependent lag of the actuation.

The transmission between the motor and the robot (gearbox, lead screw, a tendon sliding in its
sheath) resists motion with a force proportional to its speed, F = b v. In series with the
drive's compliance k (the tendon's, or the torque loop's) the actuation the robot feels follows the
command through a first-order lag, y + (b / k) dy/dt = u: the time constant ``tau`` = b / k. While
the command moves the robot trails it by about ``tau`` times the command speed (under displacement
control a displacement, under tension control a tension short of the command), and during a hold
it catches up from below and stops. Each trial starts from rest.

Confusions: a tracker lagging the command stream (the nominal fit's ``reg_delay``) also trails
by the command speed times a constant, but it only shifts the samples: a step command shows a
shifted step, a damped drive an exponential approach, and only the damped drive's lag is the same
in seconds at every sample rate. ``creep`` keeps moving *beyond* the command during holds; a damped
drive approaches it from behind. Ramps at two speeds with holds after them separate all three.
Only a protocol whose commands move at different speeds tells a rate-dependent lag from a
constant offset along the path (the coverage rates it by the spread of command speeds)."""

from __future__ import annotations

import numpy as np

from robots.effects.base import Effect, ModelState, SampleContext, low_pass
from robots.models.base import ParamSpec

MAX_STEPS = 8.0      # the longest lag considered, in sample intervals
SPEED_SPREAD = 2.0   # the command speeds (90th / 10th percentile while moving) must differ this much


class DriveDamping(Effect):
    name = "drive_damping"
    summary = "viscous damping of the drive: the actuation lags the command by tau x its speed"
    actuations = ("tension", "displacement")
    order = 15
    rank = 65
    memory = True

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        return {"tau": ParamSpec(0.0, 0.0, MAX_STEPS * ctx.sample_step, "s",
                                 doc="drive time constant b / k (damping over drive stiffness)")}

    def input(self, u: np.ndarray, ctx: SampleContext, p: dict, state: ModelState) -> np.ndarray:
        tau = float(p["tau"])
        if tau == 0.0:
            return u
        return ctx.rest + low_pass(u - ctx.rest, ctx.t, tau, ctx.starts, np.zeros(ctx.n))

    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        spread = float(features.get("speed_spread", 0.0))
        if spread >= SPEED_SPREAD:
            return 1.0, f"command speeds spread {spread:.3g} x (90th / 10th percentile while moving)"
        if spread > 0:
            return 0.5, (f"command speeds spread only {spread:.3g} x: a drive lag trades off against the tracker's "
                         "delay and the stiffness")
        return 0.0, "the commands never move"
