"""Tip paths as data: line, circle, square, S-shape, polyline and cubic spline, in 2-D or 3-D.

A path is built from a plain dict (JSON/TOML), e.g. ``{"type": "circle", "center": [-0.04, 0.04],
"radius": 0.04}``. Two-element points are in the base x-y plane with z left to the model (the
seed 001 formulation); three-element points constrain all axes. Paths are parametrised by
normalised arc length u in [0, 1], so equal steps in u are equal steps along the path.
The six demand paths of seed 001 are presets (:data:`PRESETS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy.interpolate import CubicSpline

from planner.errors import RequestError

TYPES = ("line", "circle", "square", "s-shape", "polyline", "spline")


@dataclass
class Path:
    """A tip path: dense ``points`` (M, 2 or 3) and an evaluator of the exact point at normalised
    arc length u (lines, circles and polygons are exact; splines are resampled finely)."""

    kind: str
    points: np.ndarray
    spec: dict = field(default_factory=dict)
    evaluator: Callable[[np.ndarray], np.ndarray] | None = field(default=None, repr=False)
    breaks: tuple[float, ...] = ()   # normalised arc lengths of corners (the tip must stop there)

    @property
    def dimension(self) -> int:
        return self.points.shape[1]

    @property
    def free_axes(self) -> tuple[int, ...]:
        return (2,) if self.dimension == 2 else ()

    @property
    def length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.points, axis=0), axis=1)))

    def at(self, u) -> np.ndarray:
        """Points at normalised arc lengths ``u`` (N,), padded to 3-D with NaN on free axes."""
        u = np.clip(np.atleast_1d(np.asarray(u, dtype=float)), 0.0, 1.0)
        pts = self.evaluator(u) if self.evaluator is not None else _polyline_at(self.points, u)
        if self.dimension == 2:
            pts = np.column_stack([pts, np.full(len(u), np.nan)])
        return pts

    def sample(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """(u, points) at ``count`` points equally spaced in arc length, plus the corners."""
        u = np.union1d(np.linspace(0.0, 1.0, count), np.asarray(self.breaks, dtype=float))
        return u, self.at(u)


def _polyline_at(points: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Exact arc-length interpolation along a polyline."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1] if cum[-1] > 0 else 1.0
    return np.column_stack([np.interp(u, cum / total, points[:, k]) for k in range(points.shape[1])])


def _point(spec: dict, key: str, default=None) -> np.ndarray:
    value = spec.get(key, default)
    if value is None:
        raise RequestError(f"path.{key}: missing; expected a point [x, y] or [x, y, z] in m")
    arr = np.asarray(value, dtype=float) if _is_numeric_list(value) else None
    if arr is None or arr.shape not in ((2,), (3,)) or not np.all(np.isfinite(arr)):
        raise RequestError(f"path.{key}: got {value!r}, expected a point [x, y] or [x, y, z] of finite numbers in m")
    return arr


def _is_numeric_list(value) -> bool:
    return isinstance(value, (list, tuple, np.ndarray)) and all(
        isinstance(v, (int, float, np.floating)) and not isinstance(v, bool) for v in value)


def _positive(spec: dict, key: str, default=None) -> float:
    value = spec.get(key, default)
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value <= 0:
        raise RequestError(f"path.{key}: got {value!r}, expected a positive number")
    return float(value)


def _points(spec: dict, key: str, minimum: int) -> np.ndarray:
    value = spec.get(key)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.ndim != 2 or arr.shape[1] not in (2, 3) or len(arr) < minimum or not np.all(np.isfinite(arr)):
        raise RequestError(f"path.{key}: expected at least {minimum} points [[x, y(, z)], ...] of finite numbers in m")
    return arr


def _corners(vertices: np.ndarray, min_turn_rad: float = 1e-6) -> tuple[float, ...]:
    """Normalised arc lengths of the interior vertices where a polyline turns."""
    seg = np.diff(vertices, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    keep = lengths > 0
    seg, lengths = seg[keep], lengths[keep]
    cum = np.cumsum(lengths)
    out = []
    for k in range(len(seg) - 1):
        c = float(np.dot(seg[k], seg[k + 1]) / (lengths[k] * lengths[k + 1]))
        if math.acos(max(-1.0, min(1.0, c))) > min_turn_rad:
            out.append(float(cum[k] / cum[-1]))
    return tuple(out)


def _densify(vertices: np.ndarray, per_edge: int = 100) -> np.ndarray:
    """Dense points along a polygon (for plots); evaluation stays exact through the vertices."""
    parts = [np.linspace(a, b, per_edge, endpoint=False) for a, b in zip(vertices[:-1], vertices[1:])]
    return np.vstack(parts + [vertices[-1:]])


def build_path(spec: dict[str, Any]) -> Path:
    """Validate a path spec and build the sampled path (clear error naming the field)."""
    if not isinstance(spec, dict):
        raise RequestError(f"path: expected an object with a 'type' ({', '.join(TYPES)}), got {type(spec).__name__}")
    if "preset" in spec:
        return preset(spec["preset"])
    kind = spec.get("type")
    breaks: tuple[float, ...] = ()
    if kind not in TYPES:
        raise RequestError(f"path.type: got {kind!r}, expected one of {', '.join(TYPES)} (or 'preset')")
    if kind == "line":
        start, end = _point(spec, "start"), _point(spec, "end")
        if start.shape != end.shape:
            raise RequestError("path.start and path.end must both be 2-D or both 3-D")
        pts = np.vstack([start, end])
    elif kind == "circle":
        center = _point(spec, "center")
        r = _positive(spec, "radius")
        a0 = float(spec.get("start_angle", -math.pi / 2))
        turns = float(spec.get("turns", 1.0))

        def circle_at(u, center=center, r=r, a0=a0, turns=turns):
            a = a0 + 2 * math.pi * turns * u
            pts = np.column_stack([center[0] + r * np.cos(a), center[1] + r * np.sin(a)])
            return np.column_stack([pts, np.full(len(a), center[2])]) if center.shape == (3,) else pts

        path = Path(kind, circle_at(np.linspace(0.0, 1.0, max(200, int(400 * turns)))), dict(spec), circle_at)
        return path
    elif kind == "square":
        corner = _point(spec, "corner")
        side = _positive(spec, "side")
        ex, ey = np.array([1.0, 0.0]), np.array([0.0, 1.0])
        sx = float(spec.get("sign_x", 1.0))
        verts2 = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], dtype=float)
        verts = corner[:2] + side * (verts2[:, :1] * sx * ex + verts2[:, 1:] * ey)
        if corner.shape == (3,):
            verts = np.column_stack([verts, np.full(len(verts), corner[2])])
        pts, breaks = _densify(verts), _corners(verts)
    elif kind == "s-shape":
        start = _point(spec, "start")
        dx, dy = float(spec.get("dx", 0.08)), float(spec.get("dy", 0.08))
        stages = int(spec.get("stages", 2))
        # staircase: alternate horizontal and vertical moves of dx/stages, dy/stages
        verts = [start[:2].copy()]
        for _ in range(stages):
            verts.append(verts[-1] + [dx / stages, 0.0])
            verts.append(verts[-1] + [0.0, dy / stages])
        verts = np.array(verts)
        if start.shape == (3,):
            verts = np.column_stack([verts, np.full(len(verts), start[2])])
        pts, breaks = _densify(verts), _corners(verts)
    elif kind == "polyline":
        verts = _points(spec, "points", 2)
        pts, breaks = _densify(verts), _corners(verts)
    else:  # spline
        way = _points(spec, "points", 2)
        d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(way, axis=0), axis=1))])
        if np.any(np.diff(d) <= 0):
            raise RequestError("path.points: consecutive spline waypoints must differ")
        spline = CubicSpline(d, way, bc_type="natural")
        pts = spline(np.linspace(0.0, d[-1], 2000 * len(way)))
    return Path(kind, np.asarray(pts, dtype=float), dict(spec), breaks=breaks)


# Seed 001's six demand paths in the top-left quadrant (x < 0, y > 0 in the seed001-tdcr frame),
# starting at the straight rest position. Durations are the paper's.
PRESETS: dict[str, dict[str, Any]] = {
    "horizontal": {"path": {"type": "line", "start": [0.0, 0.0], "end": [-0.08, 0.0]}, "duration": 20.0},
    "vertical": {"path": {"type": "line", "start": [0.0, 0.0], "end": [0.0, 0.08]}, "duration": 20.0},
    "diagonal": {"path": {"type": "line", "start": [0.0, 0.0], "end": [-0.08, 0.08]}, "duration": 20.0},
    "circle": {"path": {"type": "circle", "center": [-0.04, 0.04], "radius": 0.04, "start_angle": -math.pi / 4},
               "duration": 20.0},
    "square": {"path": {"type": "square", "corner": [0.0, 0.0], "side": 0.08, "sign_x": -1.0}, "duration": 40.0},
    "s-shape": {"path": {"type": "s-shape", "start": [0.0, 0.0], "dx": -0.08, "dy": 0.08, "stages": 2},
                "duration": 100.0},
}


def preset(name: str) -> Path:
    if name not in PRESETS:
        raise RequestError(f"path preset '{name}' unknown; presets: {', '.join(PRESETS)}")
    path = build_path(PRESETS[name]["path"])
    path.spec = {"preset": name, **PRESETS[name]["path"]}
    return path


def preset_duration(name: str) -> float:
    return float(PRESETS[name]["duration"])
