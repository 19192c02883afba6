"""What the executor allows, read from ITS OWN robot description (never from the trajectory), and
the whole-trajectory check every received trajectory passes before it can be played.

A trajectory is rejected whole, with one line naming the joint, the time, the value and the
allowed range, when any sample breaks: the actuator range (tension in [min_tension (preload),
max_tension] so no tendon goes slack, or displacement in [min_displacement, max_displacement]),
the rate (finite differences between samples: tension rate, or tendon velocity) or the
acceleration (second differences, including starting and ending at rest), the duration, the
sample spacing, or when it is for another robot, actuation or set of joints.

Finite differences are what a linear interpolation between samples actually commands, so a
trajectory that passes is played within these limits by construction.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.errors import RequestError
from planner.trajectory import Trajectory


class Rejected(Exception):
    """A trajectory the executor will not play. ``reason``: malformed, robot, actuation, joints,
    time, range, rate, acceleration, duration, stale, unsigned, bad_signature, checksum_mismatch,
    busy."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def _vec(robot, attr: str, default: float) -> np.ndarray:
    return np.array([default if getattr(t, attr) is None else float(getattr(t, attr)) for t in robot.tendons])


@dataclass
class ExecutorLimits:
    robot: str
    actuation: str
    names: list[str]
    lower: np.ndarray
    upper: np.ndarray
    rate: np.ndarray                    # m/s or N/s per actuator (inf: none)
    accel: np.ndarray                   # m/s^2 (inf: none; tension control has none)
    unit: str = "m"
    max_duration_s: float = 3600.0
    max_gap_s: float = 0.5
    rel_tol: float = 1e-6
    extra: dict = field(default_factory=dict)

    @classmethod
    def from_robot(cls, robot: Any, actuation: str, **overrides: Any) -> "ExecutorLimits":
        """Limits of ``robot`` (a loaded description) for motors commanding ``actuation``."""
        if not robot.drives_tendons:
            raise RequestError(f"executor: robot '{robot.name}' (kind {robot.kind}) has no tendons; "
                               "the executor drives tendon robots")
        names = [t.name for t in robot.tendons]
        if actuation == "tension":
            lo, hi = robot.tension_bounds()
            lim = cls(robot.name, actuation, names, lo.astype(float), hi.astype(float),
                      _vec(robot, "max_tension_rate", np.inf), np.full(len(names), np.inf), unit="N")
        elif actuation == "displacement":
            lo, hi = robot.displacement_bounds()
            lim = cls(robot.name, actuation, names, lo.astype(float), hi.astype(float),
                      _vec(robot, "max_velocity", np.inf), _vec(robot, "max_acceleration", np.inf), unit="m")
        else:
            raise RequestError(f"executor: actuation {actuation!r} unsupported; allowed: tension, displacement")
        for key, value in overrides.items():
            if value is not None:
                setattr(lim, key, value)
        return lim

    def describe(self) -> dict:
        def clean(a):
            return [None if not np.isfinite(v) else float(v) for v in a]

        return {"robot": self.robot, "actuation": self.actuation, "names": self.names, "unit": self.unit,
                "lower": clean(self.lower), "upper": clean(self.upper), "rate": clean(self.rate),
                "acceleration": clean(self.accel), "max_duration_s": self.max_duration_s, "max_gap_s": self.max_gap_s}

    def clamp(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.lower, self.upper)

    def in_range(self, q: np.ndarray) -> bool:
        tol = self._tol(self.upper - self.lower)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def _tol(self, scale) -> np.ndarray:
        scale = np.where(np.isfinite(scale), np.abs(scale), 1.0)
        return self.rel_tol * np.maximum(scale, 1e-12)

    # -- whole-trajectory check -------------------------------------------------------------
    def validate(self, data: Any) -> Trajectory:
        """A trajectory dict -> Trajectory, or Rejected naming the first violation."""
        try:
            traj = Trajectory.from_dict(data)
        except RequestError as exc:
            raise Rejected("malformed", str(exc)) from None
        if traj.robot != self.robot:
            raise Rejected("robot", f"trajectory is for robot '{traj.robot}', this executor drives '{self.robot}'")
        if traj.actuation != self.actuation:
            raise Rejected("actuation",
                           f"trajectory commands {traj.actuation}, this robot's motors command {self.actuation}")
        if list(traj.joint_names) != self.names:
            raise Rejected("joints", f"joint_names {traj.joint_names} differ from this robot's tendons {self.names}")
        q = traj.commanded
        t = traj.time
        if q is None:
            field_name = "efforts" if self.actuation == "tension" else "positions"
            raise Rejected("malformed", f"trajectory has no {field_name} for {self.actuation} control")
        if t.size < 2:
            raise Rejected("time", f"trajectory has {t.size} point(s), expected at least 2")
        if not np.all(np.isfinite(t)) or abs(t[0]) > 1e-9:
            raise Rejected("time", f"time_from_start must be finite and start at 0, got {t[0]!r}")
        dt = np.diff(t)
        if np.any(dt <= 0):
            k = int(np.flatnonzero(dt <= 0)[0])
            raise Rejected("time",
                           f"time_from_start must increase: t[{k + 1}] = {t[k + 1]:.6g} s after t[{k}] = {t[k]:.6g} s")
        if t[-1] > self.max_duration_s:
            raise Rejected("duration",
                           f"duration {t[-1]:.6g} s exceeds this executor's maximum {self.max_duration_s:g} s")
        if np.max(dt) > self.max_gap_s:
            k = int(np.argmax(dt))
            raise Rejected("time",
                           f"samples {dt[k]:.3g} s apart at t = {t[k]:.4g} s; at most {self.max_gap_s:g} s allowed")
        if not np.all(np.isfinite(q)):
            k, i = np.argwhere(~np.isfinite(q))[0]
            raise Rejected("range", f"{self.names[i]}: value {q[k, i]} at t = {t[k]:.4g} s is not finite")
        span = self.upper - self.lower
        tol = self._tol(span)
        for i, name in enumerate(self.names):
            for bad, bound, word in ((q[:, i] < self.lower[i] - tol[i], self.lower[i], "below"),
                                     (q[:, i] > self.upper[i] + tol[i], self.upper[i], "above")):
                if np.any(bad):
                    k = int(np.flatnonzero(bad)[0])
                    what = "tension" if self.actuation == "tension" else "displacement"
                    raise Rejected("range", f"{name}: {what} {q[k, i]:.6g} {self.unit} at t = {t[k]:.4g} s is "
                                            f"{word} the allowed range [{self.lower[i]:.6g}, {self.upper[i]:.6g}] "
                                            f"{self.unit}")
        v = np.diff(q, axis=0) / dt[:, None]
        rate_unit = f"{self.unit}/s"
        for i, name in enumerate(self.names):
            limit = self.rate[i]
            if np.isfinite(limit):
                bad = np.abs(v[:, i]) > limit * (1 + self.rel_tol) + 1e-12
                if np.any(bad):
                    k = int(np.flatnonzero(bad)[0])
                    what = "tension rate" if self.actuation == "tension" else "velocity"
                    raise Rejected("rate", f"{name}: {what} {v[k, i]:.6g} {rate_unit} between t = {t[k]:.4g} and "
                                           f"{t[k + 1]:.4g} s exceeds the limit {limit:.6g} {rate_unit}")
        if np.any(np.isfinite(self.accel)):
            # velocities of the segments, with the robot at rest before the start and after the end
            vz = np.vstack([np.zeros((1, q.shape[1])), v, np.zeros((1, q.shape[1]))])
            span_t = np.concatenate([[dt[0] / 2], (dt[1:] + dt[:-1]) / 2, [dt[-1] / 2]])
            a = np.diff(vz, axis=0) / span_t[:, None]
            for i, name in enumerate(self.names):
                limit = self.accel[i]
                if np.isfinite(limit):
                    bad = np.abs(a[:, i]) > limit * (1 + self.rel_tol) + 1e-12
                    if np.any(bad):
                        k = int(np.flatnonzero(bad)[0])
                        raise Rejected("acceleration", f"{name}: acceleration {a[k, i]:.6g} {self.unit}/s^2 at t = "
                                                       f"{t[min(k, len(t) - 1)]:.4g} s exceeds the limit {limit:.6g} "
                                                       f"{self.unit}/s^2 (trajectories start and end at rest)")
        return traj
