"""What the diagnosis works out from a dataset before fitting anything: rows grouped by trial in
time order, the :class:`~robots.effects.base.SampleContext` effects read, and the protocol facts
that say which effects the data can reveal (reversals at matched commands, holds, mounts, ...).
Nothing here reads which effect is present or the motion direction: both come from the commands."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.datasets.format import Dataset, DatasetError
from planner.fitting.context import sample_context, trial_blocks, trial_index
from robots.effects.base import SampleContext, motion_direction

HOLD_TOL = 2.5e-3    # a command change below this share of the actuator's range is a hold (measured
                     # servo positions jitter by an encoder count)
MATCH_TOL = 0.03     # commands within this share of the range are "the same command"


@dataclass
class Prepared:
    """A dataset reordered by trial, with everything derived from its commands."""

    ds: Dataset                        # reordered copy
    ctx: SampleContext
    trial_index: np.ndarray            # (N,) int, index into trials
    trials: list[str]
    direction: np.ndarray              # (N,) +1 loading, -1 unloading, 0 at rest (memory kept through holds)
    moving: np.ndarray                 # (N,) "loading" | "unloading" | "hold"
    dominant: np.ndarray               # (N,) actuator with the largest normalised command
    magnitude: np.ndarray              # (N,) largest normalised command
    hold_runs: list[tuple[int, int]]   # [start, stop) rows of commands held for >= 3 samples
    features: dict = field(default_factory=dict)
    mount: np.ndarray | None = None    # (N,) mount id per sample (or None)


def prepare(ds: Dataset, robot, actuation: str) -> Prepared:
    ds, chunked = trial_blocks(ds)
    trials = ds.trial_ids()
    index = trial_index(ds)
    ctx = sample_context(ds, robot, actuation)
    U, starts, rest, span = ctx.u, ctx.starts, ctx.rest, ctx.span
    N = ctx.N
    # motion direction from the command sequence
    tol = HOLD_TOL * span
    d_act = motion_direction(U, starts, rest, tol)
    # the load comes from pulls (a paid-out tendon is slack): positive part, per actuator range
    pos = np.clip(U - rest, 0.0, None)
    pos_span = np.max(pos, axis=0)
    pos_span = np.where(pos_span > 0, pos_span, span)
    norm = pos / pos_span
    dominant = np.argmax(norm, axis=1)
    magnitude = norm[np.arange(N), dominant]
    direction = d_act[np.arange(N), dominant] * np.sign(U[np.arange(N), dominant] - rest[dominant] + 1e-300)
    direction[magnitude < MATCH_TOL] = 0.0
    step = np.zeros(N)
    step[1:] = np.max(np.abs(np.diff(U, axis=0)) / span, axis=1)
    step[starts] = np.inf
    moving = np.where(step <= HOLD_TOL, "hold", np.where(direction >= 0, "loading", "unloading")).astype(object)
    moving[starts] = np.where(direction[starts] >= 0, "loading", "unloading")
    hold_runs = _hold_runs(step, starts, N)
    prep = Prepared(ds, ctx, index, trials, direction, moving, dominant, magnitude, hold_runs,
                    mount=None if ds.mount is None else np.asarray(ds.mount, dtype=object))
    prep.features = protocol_features(prep)
    prep.features["trials_cut_into_pieces"] = bool(chunked)
    return prep


def _hold_runs(step: np.ndarray, starts: np.ndarray, N: int, min_len: int = 3) -> list[tuple[int, int]]:
    runs = []
    k = 0
    is_start = np.zeros(N, dtype=bool)
    is_start[starts] = True
    while k < N:
        j = k + 1
        while j < N and not is_start[j] and step[j] <= HOLD_TOL:
            j += 1
        if j - k >= min_len:
            runs.append((k, j))
        k = j
    return runs


def matched_pairs(prep: Prepared, rows: np.ndarray | None = None, limit: int = 2000) -> np.ndarray:
    """(k, 2) pairs (loading row, unloading row) with the same dominant actuator and commands within
    MATCH_TOL of its range (same mount): the loading-vs-unloading comparison at matched commands."""
    from scipy.spatial import cKDTree

    rows = np.arange(len(prep.direction)) if rows is None else np.asarray(rows)
    U = prep.ctx.u / prep.ctx.span
    out = []
    mounts = prep.mount if prep.mount is not None else np.zeros(len(prep.direction), dtype=object)
    load = rows[(prep.direction[rows] > 0)]
    unload = rows[(prep.direction[rows] < 0)]
    if load.size == 0 or unload.size == 0:
        return np.zeros((0, 2), dtype=int)
    tree = cKDTree(U[unload])
    dist, idx = tree.query(U[load], k=1, distance_upper_bound=MATCH_TOL * np.sqrt(U.shape[1]))
    for a, (dd, j) in enumerate(zip(dist, idx)):
        if not np.isfinite(dd):
            continue
        i, b = load[a], unload[j]
        if prep.dominant[i] == prep.dominant[b] and mounts[i] == mounts[b] and \
                np.max(np.abs(U[i] - U[b])) <= MATCH_TOL:
            out.append((i, b))
    out = np.array(out, dtype=int).reshape(-1, 2)
    if len(out) > limit:
        out = out[np.linspace(0, len(out) - 1, limit).astype(int)]
    return out


def speed_spread(ctx) -> float:
    """90th / 10th percentile of the command speed (largest actuator, per unit range and second)
    over moving samples, never across a trial start: rate-dependent effects need several speeds to
    be told from offsets along the path (0 with fewer than 10 moving samples)."""
    U = (ctx.u - ctx.rest) / ctx.span
    change, dt = np.max(np.abs(np.diff(U, axis=0)), axis=1), np.diff(ctx.t)
    within = np.ones(len(change), dtype=bool)
    within[np.asarray(ctx.starts, dtype=int)[np.asarray(ctx.starts) > 0] - 1] = False
    keep = within & (change > HOLD_TOL) & (dt > 0)
    speed = change[keep] / dt[keep]
    return float(np.percentile(speed, 90) / np.percentile(speed, 10)) if speed.size >= 10 else 0.0


def protocol_features(prep: Prepared) -> dict:
    """Protocol facts for coverage: what the commands and mounts exercised."""
    ctx = prep.ctx
    U = (ctx.u - ctx.rest) / ctx.span
    pairs = matched_pairs(prep)
    holds = prep.hold_runs
    hold_durations = [float(ctx.t[b - 1] - ctx.t[a]) for a, b in holds]
    gdirs = 0
    if ctx.gravity is not None:
        g = ctx.gravity / np.maximum(np.linalg.norm(ctx.gravity, axis=1, keepdims=True), 1e-12)
        uniq: list[np.ndarray] = []
        for v in np.unique(np.round(g, 6), axis=0):
            if all(np.dot(v, w) < np.cos(np.radians(10)) for w in uniq):
                uniq.append(v)
        gdirs = len(uniq)
    pulled = np.sum(U > 0.3, axis=1)
    levels = np.unique(np.round(prep.magnitude[prep.moving == "hold"] / 0.05)) if len(holds) else \
        np.unique(np.round(prep.magnitude / 0.05))
    loading = int(np.sum(prep.direction > 0))
    unloading = int(np.sum(prep.direction < 0))
    return {
        "samples": int(ctx.N), "trials": int(len(prep.trials)),
        "loading_samples": loading, "unloading_samples": unloading,
        "matched_pairs": int(len(pairs)),
        "holds": int(len(holds)), "hold_samples": int(sum(b - a for a, b in holds)),
        "longest_hold_s": float(max(hold_durations)) if hold_durations else 0.0,
        "mounts": int(len(set(prep.mount))) if prep.mount is not None else 1,
        "gravity_directions": int(gdirs), "gravity_known": bool(ctx.gravity_known),
        "near_zero_fraction": float(np.mean(prep.magnitude < 0.05)),
        "co_pull_fraction": float(np.mean(pulled >= 2)),
        "amplitude_levels": int(levels.size),
        "speed_spread": speed_spread(ctx),
        "duration_s": float(sum(ctx.t[b - 1] - ctx.t[a] for a, b in ctx.segments())),
    }


def check_dataset(ds: Dataset, robot, kernel) -> None:
    if ds.n_actuators != kernel.n:
        raise DatasetError(f"dataset has {ds.n_actuators} actuation columns (act_1..act_{ds.n_actuators}) but robot "
                           f"'{robot.name}' has {kernel.n} actuators")
    length = float(robot.length)
    for m in ds.meta.markers:
        if m.s > length + 1e-9:
            raise DatasetError(f"meta.toml: marker '{m.name}': s = {m.s} m lies beyond the robot's length {length} m")
