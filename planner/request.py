"""A planning request: what the user (or a zenoh client) asks for, validated field by field."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

from planner.errors import RequestError

REQUEST_FORMAT = "crp-plan-request/1"
DEFAULT_MODEL = "cosserat"
OPTION_KEYS = {"refine": ("none", "dynamics")}
LIMIT_KEYS = ("min_tension", "max_tension", "max_tension_rate", "max_velocity", "max_acceleration",
              "max_displacement", "min_displacement")


def _number(data: dict, key: str, default, *, positive: bool = False, allow_none: bool = False) -> Any:
    value = data.get(key, default)
    if value is None and allow_none:
        return None
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise RequestError(f"{key}: got {value!r}, expected a finite number")
    if positive and value <= 0:
        raise RequestError(f"{key}: got {value!r}, expected a number > 0")
    return float(value)


@dataclass
class PlanRequest:
    robot: str
    path: dict
    model: str = "cosserat"
    duration: float | None = None
    rate: float = 100.0
    waypoints: int = 101
    limits: dict = field(default_factory=dict)
    model_options: dict = field(default_factory=dict)
    snapshots: int = 5
    options: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: Any) -> "PlanRequest":
        if not isinstance(data, dict):
            raise RequestError(f"request: expected a JSON object, got {type(data).__name__}")
        allowed = {f.name for f in fields(cls)} | {"format", "id"}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise RequestError(f"{unknown[0]}: unknown field; allowed: {', '.join(sorted(allowed))}")
        if data.get("format", REQUEST_FORMAT) != REQUEST_FORMAT:
            raise RequestError(f"format: got {data.get('format')!r}, expected '{REQUEST_FORMAT}'")
        robot = data.get("robot")
        if not isinstance(robot, str) or not robot:
            raise RequestError(f"robot: got {robot!r}, expected a robot name (see `crp robots list`)")
        path = data.get("path")
        if isinstance(path, str):
            path = {"preset": path}
        if not isinstance(path, dict):
            raise RequestError(f"path: got {path!r}, expected a path object or a preset name")
        model = data.get("model", DEFAULT_MODEL)
        if not isinstance(model, str):
            raise RequestError(f"model: got {model!r}, expected a model name")
        waypoints = data.get("waypoints", 101)
        if not isinstance(waypoints, int) or isinstance(waypoints, bool) or not 2 <= waypoints <= 20000:
            raise RequestError(f"waypoints: got {waypoints!r}, expected an integer in [2, 20000]")
        snapshots = data.get("snapshots", 5)
        if not isinstance(snapshots, int) or isinstance(snapshots, bool) or not 0 <= snapshots <= 100:
            raise RequestError(f"snapshots: got {snapshots!r}, expected an integer in [0, 100]")
        rate = _number(data, "rate", 100.0, positive=True)
        if rate > 10000:
            raise RequestError(f"rate: got {rate}, expected at most 10000 Hz")
        duration = _number(data, "duration", None, positive=True, allow_none=True)
        if duration is not None and duration > 3600:
            raise RequestError(f"duration: got {duration} s, expected at most 3600 s")
        limits = data.get("limits", {})
        if not isinstance(limits, dict):
            raise RequestError(f"limits: got {limits!r}, expected an object")
        for key, value in limits.items():
            if key not in LIMIT_KEYS:
                raise RequestError(f"limits.{key}: unknown limit; allowed: {', '.join(LIMIT_KEYS)}")
            values = value if isinstance(value, list) else [value]
            if not values or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                     for v in values):
                raise RequestError(f"limits.{key}: got {value!r}, expected a finite number or a list of them")
        options = data.get("model_options", {})
        if not isinstance(options, dict):
            raise RequestError(f"model_options: got {options!r}, expected an object")
        plan_options = data.get("options", {})
        if not isinstance(plan_options, dict):
            raise RequestError(f"options: got {plan_options!r}, expected an object")
        for key, value in plan_options.items():
            if key not in OPTION_KEYS:
                raise RequestError(f"options.{key}: unknown option; allowed: {', '.join(OPTION_KEYS)}")
            allowed = OPTION_KEYS[key]
            if allowed is not None and value not in allowed:
                raise RequestError(f"options.{key}: got {value!r}, expected one of {', '.join(allowed)}")
        return cls(robot=robot, path=path, model=model, duration=duration, rate=rate, waypoints=waypoints,
                   limits=dict(limits), model_options=dict(options), snapshots=snapshots, options=dict(plan_options))

    def to_dict(self) -> dict:
        return {"format": REQUEST_FORMAT, "robot": self.robot, "path": self.path, "model": self.model,
                "duration": self.duration, "rate": self.rate, "waypoints": self.waypoints,
                "limits": self.limits, "model_options": self.model_options, "snapshots": self.snapshots,
                "options": self.options}
