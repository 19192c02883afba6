"""Reader for the ARM-Lab 3-cable single-segment grid (``../shared/data/armlab-3cable/Dataset.txt``,
MIT), converted to ``crp-dataset/1``.

The source is 30 000 rows ``a1, a2, a3, x, y, z``: cable shortenings as 0-100 (= 0-10 mm) and the
tracked tip position in mm in the tracker frame, recorded as one ordered sweep with at most two
cables pulled at a time: first ``a1 = 0`` with ``a2`` stepping 0..100 and ``a3`` swept 0..100 for each
``a2``; then for each ``a1`` = 1..99 a sweep of ``a3`` (``a2 = 0``) and one of ``a2`` (``a3 = 0``).
There are no timestamps and no repeated commands.

Conversion:

* shortening ``a / 100 * 10 mm`` -> m (positive = shortened), mm -> m, tracker frame kept;
* **trials** are the sweep lines (a new line starts wherever the command jumps by more than one
  step or changes which cable is swept); ``t`` is the row index in s (the source has no clock);
* **held-out subset**: lines are keyed by their *outer* value (``a2`` for the ``a1 = 0`` lines,
  ``a1`` for the others) and grouped in blocks of ten outer steps (1 mm of cable); every third block
  (outer value // 10 = 1, 4, 7) is held out (``split = "test"``), the rest is ``train``. Whole lines,
  interleaved over the workspace, never random rows of one line;
* **cable angles**: the source gives none. The reader measures the direction in which each cable
  alone moves the tip (train lines only), checks they are about 120 degrees apart and sets the
  description's angles 0, +-120, +-240 so the order matches the data's handedness;
* **robot**: no description is published, so the reader writes ``robot.toml`` into the dataset with
  assumed values (marked ``# assumed``): length 0.11 m (a circular-arc locus through each
  single-cable line fits effective lengths of 100-130 mm, marker stalk included), routing radius
  5 mm (10 mm of cable bends the tip about 1.3-1.7 rad), a soft backbone that compresses axially
  (pulling two cables by the same amount bends the tip no further than pulling one: the common
  mode shortens the backbone), 20 g of disks. Calibration fits stiffnesses, routing radius, zero
  offsets and the registration; the length is not identifiable separately from the marker stalk
  (train fits with 0.09, 0.11 and 0.13 m differ by 0.01 mm).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from planner.datasets.format import Dataset, DatasetError, Marker, Meta, Trial

STEP_M = 1e-4          # one source unit = 0.1 mm of cable
HELD_OUT_BLOCKS = (1, 4, 7)
BLOCK = 10


def read_grid(path: Path) -> np.ndarray:
    try:
        data = np.loadtxt(path, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: cannot read the ARM-Lab grid: {exc}") from None
    if data.shape[1] != 6:
        raise DatasetError(f"{path}: {data.shape[1]} columns, expected 6 (a1, a2, a3, x, y, z)")
    a = data[:, :3]
    if np.any(a < 0) or np.any(a > 100):
        r = int(np.argwhere((a < 0) | (a > 100))[0][0])
        raise DatasetError(f"{path}: line {r + 1}: cable command {a[r].tolist()} outside 0..100")
    return data


def sweep_lines(a: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) row ranges of the sweep lines: a line continues while exactly one cable steps
    forward by one grid step (or two: each ``a2`` sweep of the ``a1 > 0`` part skips the single value
    ``a2 = 2 a1 + 1``) and it is the same cable as on the previous step."""
    lines = []
    start = 0
    prev_axis = None
    for r in range(1, len(a) + 1):
        if r < len(a):
            d = a[r] - a[r - 1]
            single = np.count_nonzero(d) == 1 and d[np.flatnonzero(d)[0]] in (1, 2)
            axis = int(np.flatnonzero(d)[0]) if single else None
            if single and (prev_axis is None or axis == prev_axis):
                prev_axis = axis
                continue
        lines.append((start, r))
        start, prev_axis = r, None
    return lines


def _outer_value(cmd: np.ndarray, swept: int | None) -> int:
    """The value that stays fixed along a line and orders the lines: a2 in the a1 = 0 part, else a1."""
    if cmd[0] == 0:
        return int(cmd[1]) if swept != 1 else int(cmd[2])
    return int(cmd[0])


def cable_directions(a: np.ndarray, p: np.ndarray, train_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tip-displacement direction of each cable pulled alone (train rows only) and the robot
    axis (base -> tip) in the tracker frame: the pull directions all tilt back towards the base
    (the tip rises as it bends), so the axis points against their mean."""
    rest_rows = [r for r in train_rows if np.count_nonzero(a[r]) <= 1 and a[r].max() <= 2]
    if not rest_rows:
        raise DatasetError("ARM-Lab grid: no near-zero command in the train lines to take the rest pose from")
    rest = p[rest_rows].mean(axis=0)
    dirs = []
    for c in range(3):
        rows = [r for r in train_rows if a[r, c] >= 30 and np.count_nonzero(np.delete(a[r], c)) == 0]
        if not rows:
            raise DatasetError(f"ARM-Lab grid: no train rows with cable a{c + 1} pulled alone")
        d = p[rows].mean(axis=0) - rest
        dirs.append(d / np.linalg.norm(d))
    dirs = np.array(dirs)
    mean = dirs.mean(axis=0)
    axis = -mean / np.linalg.norm(mean)
    return dirs, axis


def convert(path: Path, length: float = 0.11, routing_radius: float = 0.005) -> tuple[Dataset, str]:
    """Read ``Dataset.txt``; return the dataset and the text of its ``robot.toml``."""
    data = read_grid(path)
    a, p = data[:, :3], data[:, 3:] / 1000.0
    lines = sweep_lines(a)
    trials, trial_col = [], np.empty(len(a), dtype=object)
    split_of_row = np.empty(len(a), dtype=object)
    for start, stop in lines:
        cmd = a[start]
        swept = int(np.flatnonzero(a[start + 1] - a[start])[0]) if stop - start > 1 else None
        outer = _outer_value(cmd, swept)
        split = "test" if (outer // BLOCK) in HELD_OUT_BLOCKS else "train"
        sweep = f"a{swept + 1}" if swept is not None else "none"
        fixed = ",".join(f"a{c + 1}={int(cmd[c])}" for c in range(3) if c != swept)
        tid = f"line{len(trials):03d}:{sweep}@{fixed}"
        pair = "a2-a3" if cmd[0] == 0 else ("a1-a3" if swept == 2 else "a1-a2")
        trials.append(Trial(tid, split=split, pattern=f"sweep {sweep} ({pair} sector)",
                            description=f"rows {start + 1}-{stop} of Dataset.txt; outer value {outer}"))
        trial_col[start:stop] = tid
        split_of_row[start:stop] = split
    train_rows = np.flatnonzero(split_of_row == "train")
    dirs, axis = cable_directions(a, p, train_rows)
    # lateral directions about the axis; handedness of the order a1 -> a2 -> a3
    lateral = dirs - np.outer(dirs @ axis, axis)
    lateral /= np.linalg.norm(lateral, axis=1, keepdims=True)
    e1 = lateral[0]
    e2 = np.cross(axis, e1)
    ang = np.array([math.atan2(v @ e2, v @ e1) for v in lateral])
    steps = np.degrees((np.diff(ang) + math.pi) % (2 * math.pi) - math.pi)
    if not np.all(np.abs(np.abs(steps) - 120.0) < 25.0) or np.sign(steps[0]) != np.sign(steps[1]):
        raise DatasetError(f"{path}: the three cables move the tip {np.round(steps, 1).tolist()} degrees apart; "
                           "expected about 120 degrees (three evenly spaced cables)")
    handed = 1.0 if steps[0] > 0 else -1.0
    angles = [0.0, handed * 2 * math.pi / 3, handed * 4 * math.pi / 3]
    angles = [a_ % (2 * math.pi) for a_ in angles]
    act = a * STEP_M
    meta = Meta(
        robot="robot.toml", actuation="displacement",
        markers=(Marker("tip", float(length)),), trials=tuple(trials), name="armlab-3cable",
        description="ARM-Lab 3-cable single-segment robot: ordered grid sweep of cable shortenings with tracked tip "
                    "positions; interleaved blocks of whole sweep lines held out",
        source=f"{path} (ARM-Lab, MIT)",
        actuators=("cable_1", "cable_2", "cable_3"),
        provenance={
            "positions_frame": "tracker frame (not registered to the base)",
            "command_scale": "source 0..100 = 0..10 mm of cable shortening",
            "time": "t is the row index in s (no timestamps in the source)",
            "held_out": f"lines whose outer value (a2 where a1 = 0, else a1) // {BLOCK} is in {list(HELD_OUT_BLOCKS)}",
            "cable_step_deg": [round(float(s), 1) for s in steps],
            "axis_in_tracker_frame": [round(float(v), 4) for v in axis],
        },
    )
    N = len(a)
    ds = Dataset(meta, np.arange(N), trial_col, np.arange(N, dtype=float), act, {"tip": p})
    return ds, robot_toml(length, routing_radius, angles)


def robot_toml(length: float, routing_radius: float, angles: list[float]) -> str:
    lines = [
        'name = "armlab-3cable"',
        'kind = "tendon-rod"',
        'description = "ARM-Lab 3-cable single-segment continuum robot (geometry assumed; see the dataset provenance)"',
        'source = "../shared/data/armlab-3cable (ARM-Lab, MIT); no published geometry: values below are assumed"',
        "gravity = [0.0, 0.0, 0.0]   # unknown mounting: calibration fits it",
        "",
        "[backbone]",
        f"length = {length!r}          # m; assumed: circular-arc fits of the single-cable lines give 100-130 mm",
        "outer_radius = 0.0005      # m; assumed: unknown (EI and EA are scaled by calibration)",
        "inner_radius = 0.0",
        "youngs_modulus = 1e+09     # Pa; assumed: soft backbone (calibration scales EI)",
        "axial_modulus = 2e+06      # Pa; assumed: pulling two cables bends no more than pulling one, so the "
        "common-mode pull compresses the backbone (calibration scales EA)",
        "poisson_ratio = 0.3",
        "density = 1200             # kg/m^3; assumed: polymer",
        "",
        "[actuation]",
        'mode = "displacement"      # cable shortening, 0..10 mm',
    ]
    for i, ang in enumerate(angles):
        lines += [
            "",
            "[[tendons]]",
            f'name = "cable_{i + 1}"',
            f"offset = {routing_radius!r}      # m; assumed: 10 mm of cable bends the tip 1.3-1.7 rad",
            f"angle = {ang!r}   # rad, order matched to the data's handedness",
            f"end = {length!r}",
            "max_tension = 50.0         # N; assumed: not published",
            "max_displacement = 0.0101  # m (the grid reaches 10 mm)",
            "min_displacement = -0.001",
            "stiffness = 100000.0       # N/m; assumed: stiff cables",
        ]
    n_disks = 10
    for j in range(1, n_disks + 1):
        lines += ["", "[[disks]]", f"s = {length * j / n_disks!r}", "mass = 0.002   # kg; assumed: 20 g of disks",
                  "radius = 0.01"]
    return "\n".join(lines) + "\n"
