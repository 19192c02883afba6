"""Readers for the SoRoSim reference solutions in ../shared/data/sorosim-reference.

Statics CSV: two header rows (labels; normalised arc length per segment), then six rows per shape
(EulX, EulY, EulZ, Px, Py, Pz) with columns gravity, mid_wrench, tip_wrench and 14 stations
(two segments x 7 Gauss points incl. ends). The gravity column holds g in its P rows; a wrench
column holds the moment in its Eul rows and the force in its P rows (SoRoSim's [m; f] order),
both in the global (file) frame. The file frame has the rod along +x; the product's base frame
has it along +z: v_base = FILE_TO_BASE v_file (the README's file_to_mujoco matrix).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FILE_TO_BASE = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
ROD_FILES = {"steel": ("SpringSteelRodMuJoCo", "sorosim-steel-rod"), "tpu": ("TPURodMuJoCo", "sorosim-tpu-rod")}


@dataclass
class StaticCase:
    gravity: np.ndarray        # (3,) base frame
    mid_force: np.ndarray
    mid_moment: np.ndarray
    tip_force: np.ndarray
    tip_moment: np.ndarray
    positions: np.ndarray      # (14, 3) base frame, m


def station_arc_lengths(normalised: np.ndarray, length: float) -> np.ndarray:
    """The 14 stations: each half of the rod is one segment."""
    half = length / 2
    return np.concatenate([normalised[:7] * half, half + normalised[7:] * half])


def read_statics(path: Path) -> tuple[np.ndarray, list[StaticCase]]:
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    arcl = np.array([float(v) for v in rows[1][4:]])
    cases = []
    data = rows[2:]
    for k in range(0, len(data) - 5, 6):
        block = np.array([[float(v) for v in r[1:]] for r in data[k:k + 6]])
        M = FILE_TO_BASE
        cases.append(StaticCase(
            gravity=M @ block[3:6, 0], mid_force=M @ block[3:6, 1], mid_moment=M @ block[0:3, 1],
            tip_force=M @ block[3:6, 2], tip_moment=M @ block[0:3, 2], positions=(M @ block[3:6, 3:]).T))
    return arcl, cases


@dataclass
class ReleaseCase:
    """A SoRoSim tip-release test: the rod held statically by mid and tip wrenches under gravity,
    released at t = 0, with the mid-point and tip positions over time (base frame, m)."""

    damping: float             # Kelvin-Voigt time constant, s (bending viscosity / E)
    gravity: np.ndarray        # (3,)
    mid_force: np.ndarray
    mid_moment: np.ndarray
    tip_force: np.ndarray
    tip_moment: np.ndarray
    times: np.ndarray          # (N,) s
    mid: np.ndarray            # (N, 3)
    tip: np.ndarray            # (N, 3)


def read_release(path: Path) -> ReleaseCase:
    """Dynamics txt (13 tab-separated columns). Line 1: damping in column 0, gravity in the last
    three; line 2: holding wrenches, mid [m; f] in columns 1-6 and tip [m; f] in 7-12 (SoRoSim
    order, file frame); then per row time, mid pose (3 angles, 3 positions), tip pose. Frames
    and units were checked against the data: the statics of line 2's wrenches reproduce the t = 0
    row to 0.1 mm, and the decay rates match zeta = damping * omega / 2 (stiffness-proportional
    bending damping with this time constant)."""
    data = np.loadtxt(path)
    M = FILE_TO_BASE
    rows = data[2:]
    return ReleaseCase(
        damping=float(data[0, 0]), gravity=M @ data[0, 10:13],
        mid_moment=M @ data[1, 1:4], mid_force=M @ data[1, 4:7],
        tip_moment=M @ data[1, 7:10], tip_force=M @ data[1, 10:13],
        times=rows[:, 0], mid=(M @ rows[:, 4:7].T).T, tip=(M @ rows[:, 10:13].T).T)
