"""The trajectory a plan produces, and its versioned file formats.

Field names follow ROS ``trajectory_msgs/JointTrajectory``: ``joint_names`` and per-point
``time_from_start``, ``positions`` (tendon displacements, m, positive = shortened, or chamber
pressures), ``velocities``, ``accelerations`` and ``efforts`` (tendon tensions, N). Beside them:
the planned and model-predicted tip, predicted backbone shapes at chosen times, the limits the
plan honours and planning metadata. The checksum is SHA-256 over the canonical JSON of everything
except ``meta``, so an executor can tell a trajectory from a tampered one (see docs/trajectory.md).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import RequestError
from planner.fileio import atomic_write_json, atomic_write_text

FORMAT = "crp-trajectory/1"


def _json_list(a: np.ndarray | None):
    if a is None:
        return None
    return [[None if not math.isfinite(v) else float(v) for v in row] for row in np.asarray(a, dtype=float)]


@dataclass
class Trajectory:
    robot: str
    model: str
    actuation: str                     # what the motors command: "displacement" | "tension" | "pressure"
    joint_names: list[str]
    time: np.ndarray                   # (N,)
    positions: np.ndarray | None       # (N, n)
    velocities: np.ndarray | None
    accelerations: np.ndarray | None
    efforts: np.ndarray | None         # (N, n) tensions, N
    effort_rates: np.ndarray | None
    tip_planned: np.ndarray            # (N, 3), NaN on free axes
    tip_predicted: np.ndarray          # (N, 3)
    shapes: list[dict] = field(default_factory=list)  # [{"time": t, "s": [...], "positions": [[...]]}]
    limits: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return float(self.time[-1]) if len(self.time) else 0.0

    @property
    def commanded(self) -> np.ndarray:
        """The values the motors are driven with: efforts for tension control, else positions."""
        return self.efforts if self.actuation == "tension" else self.positions

    # -- JSON --------------------------------------------------------------------------------
    def content(self) -> dict[str, Any]:
        points = []
        for k, t in enumerate(self.time):
            point = {"time_from_start": float(t)}
            for key, arr in (("positions", self.positions), ("velocities", self.velocities),
                             ("accelerations", self.accelerations), ("efforts", self.efforts),
                             ("effort_rates", self.effort_rates)):
                if arr is not None:
                    point[key] = [float(v) for v in arr[k]]
            points.append(point)
        return {
            "format": FORMAT, "robot": self.robot, "model": self.model, "actuation": self.actuation,
            "joint_names": list(self.joint_names), "points": points,
            "tip": {"planned": _json_list(self.tip_planned), "predicted": _json_list(self.tip_predicted)},
            "shapes": self.shapes, "limits": self.limits,
        }

    def checksum(self) -> str:
        return checksum_of(self.content())

    def to_dict(self) -> dict[str, Any]:
        data = self.content()
        data["checksum"] = checksum_of(data)
        data["meta"] = self.meta
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Trajectory":
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            got = data.get("format") if isinstance(data, dict) else data
            raise RequestError(f"trajectory: 'format' must be '{FORMAT}', got {got!r}")
        try:
            points = data["points"]
            names = list(data["joint_names"])

            def column(key):
                if not points or key not in points[0]:
                    return None
                return np.array([p[key] for p in points], dtype=float).reshape(len(points), len(names))

            def tip(key):
                rows = data.get("tip", {}).get(key)
                if rows is None:
                    return np.full((len(points), 3), np.nan)
                return np.array([[np.nan if v is None else v for v in r] for r in rows], dtype=float)

            traj = cls(robot=data["robot"], model=data.get("model", ""), actuation=data["actuation"],
                       joint_names=names, time=np.array([p["time_from_start"] for p in points], dtype=float),
                       positions=column("positions"), velocities=column("velocities"),
                       accelerations=column("accelerations"), efforts=column("efforts"),
                       effort_rates=column("effort_rates"), tip_planned=tip("planned"),
                       tip_predicted=tip("predicted"), shapes=data.get("shapes", []),
                       limits=data.get("limits", {}), meta=data.get("meta", {}))
        except (KeyError, TypeError, ValueError) as exc:
            raise RequestError(f"trajectory: malformed ({type(exc).__name__}: {exc})") from None
        for key in ("positions", "efforts"):
            arr = getattr(traj, key)
            if arr is not None and not np.all(np.isfinite(arr)):
                k, i = np.argwhere(~np.isfinite(arr))[0]
                raise RequestError(f"trajectory: points[{k}].{key}[{i}] is {data['points'][k][key][i]!r}; "
                                   "expected a finite number")
        if "checksum" in data and data["checksum"] != traj.checksum():
            raise RequestError("trajectory: checksum mismatch (the file was altered or truncated)")
        return traj

    # -- files -------------------------------------------------------------------------------
    def write_json(self, path: str | Path) -> Path:
        return atomic_write_json(path, self.to_dict())

    def csv_text(self) -> str:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        header = ["time_from_start"]
        header += [f"tip_planned_{a}" for a in "xyz"] + [f"tip_predicted_{a}" for a in "xyz"]
        columns = [self.time[:, None], self.tip_planned, self.tip_predicted]
        for key, arr in (("position", self.positions), ("velocity", self.velocities),
                         ("acceleration", self.accelerations), ("effort", self.efforts),
                         ("effort_rate", self.effort_rates)):
            if arr is not None:
                header += [f"{name}_{key}" for name in self.joint_names]
                columns.append(arr)
        buf.write(f"# {FORMAT} robot={self.robot} model={self.model} actuation={self.actuation} "
                  f"checksum={self.checksum()}\n")
        writer.writerow(header)
        table = np.hstack(columns)
        for row in table:
            writer.writerow(["" if not math.isfinite(v) else repr(float(v)) for v in row])
        return buf.getvalue()

    def write_csv(self, path: str | Path) -> Path:
        return atomic_write_text(path, self.csv_text())


def checksum_of(content: dict[str, Any]) -> str:
    body = {k: v for k, v in content.items() if k not in ("checksum", "meta", "signature")}
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def read_trajectory(path: str | Path) -> Trajectory:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise RequestError(f"{path}: no such trajectory file") from None
    except json.JSONDecodeError as exc:
        raise RequestError(f"{path}: not valid JSON ({exc})") from None
    return Trajectory.from_dict(data)
