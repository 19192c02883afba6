"""Actuator limits of a plan: the robot description's, overridden per request.

A plan moves two channels per tendon: tension (N) and displacement (m, + = shortened). Which one
the motors command is the robot's ``actuation``; both are constrained whenever the model knows
them: tension within [min_tension (preload), max_tension] and |d tension/dt| <= max_tension_rate;
displacement within [min_displacement, max_displacement], |velocity| <= max_velocity,
|acceleration| <= max_acceleration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.errors import RequestError
from planner.request import PlanRequest


@dataclass
class ChannelLimits:
    """Limits of one channel for every tendon (inf where the description gives none)."""

    name: str           # "tension" | "displacement" | "pressure"
    unit: str
    lower: np.ndarray
    upper: np.ndarray
    rate: np.ndarray
    accel: np.ndarray

    def to_dict(self) -> dict:
        def clean(a):
            return [None if not np.isfinite(v) else float(v) for v in a]
        return {"lower": clean(self.lower), "upper": clean(self.upper), "rate": clean(self.rate),
                "accel": clean(self.accel), "unit": self.unit}


def _override(request: PlanRequest, key: str, default: np.ndarray) -> np.ndarray:
    if key not in request.limits:
        return default
    value = np.asarray(request.limits[key], dtype=float).reshape(-1)
    if value.size == 1:
        return np.full(default.shape, float(value[0]))
    if value.size != default.size:
        raise RequestError(f"limits.{key}: got {value.size} values, expected 1 or {default.size}")
    return value


def _attr(robot, attr: str) -> np.ndarray:
    return np.array([np.inf if getattr(t, attr) is None else float(getattr(t, attr)) for t in robot.tendons])


def tension_limits(robot, request: PlanRequest) -> ChannelLimits:
    lo = _override(request, "min_tension", _attr(robot, "min_tension"))
    hi = _override(request, "max_tension", _attr(robot, "max_tension"))
    if np.any(lo < 0):
        raise RequestError(f"limits.min_tension: got {lo.min()} N, a tendon cannot push (allowed >= 0)")
    if np.any(lo > hi):
        raise RequestError("limits.min_tension: the preload exceeds max_tension for some tendon")
    rate = _override(request, "max_tension_rate", _attr(robot, "max_tension_rate"))
    return ChannelLimits("tension", "N", lo, hi, rate, np.full(lo.shape, np.inf))


def displacement_limits(robot, request: PlanRequest) -> ChannelLimits:
    lo, hi = robot.displacement_bounds()
    lo = _override(request, "min_displacement", lo)
    hi = _override(request, "max_displacement", hi)
    if np.any(lo >= hi):
        raise RequestError("limits.min_displacement: must be below max_displacement")
    v = _override(request, "max_velocity", _attr(robot, "max_velocity"))
    a = _override(request, "max_acceleration", _attr(robot, "max_acceleration"))
    return ChannelLimits("displacement", "m", lo, hi, v, a)


def model_limits(model, robot, request: PlanRequest) -> ChannelLimits:
    """Limits of the channel the model is solved in (its actuation)."""
    if model.actuation == "tension":
        return tension_limits(robot, request)
    if model.actuation == "displacement":
        return displacement_limits(robot, request)
    lo, hi = model.actuator_bounds()
    inf = np.full(lo.shape, np.inf)
    return ChannelLimits(model.actuation, model.unit, lo, hi, inf, inf)
