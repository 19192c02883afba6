"""The :class:`~robots.effects.base.SampleContext` of a dataset: rows grouped by trial in time
order, what effects may know about them (rest, ranges, mounts' gravity, the tendons' layout).
Input effects in a calibration and every model of the diagnosis read it."""

from __future__ import annotations

import numpy as np

from planner.datasets.format import Dataset
from robots.effects.base import SampleContext

MIN_TRIALS = 6


def _chunk_trials(ds: Dataset) -> Dataset:
    """Too few trials to split by whole trials (one long run): cut each run into contiguous
    pieces, each then treated as a trial that starts from rest (a compromise the report states)."""
    from dataclasses import replace

    from planner.datasets.format import Trial

    trials = ds.trial_ids()
    per = int(np.ceil(MIN_TRIALS / max(1, len(trials))))
    new = np.empty(len(ds), dtype=object)
    meta_trials = []
    for tid in trials:
        rows = np.flatnonzero(ds.trial == tid)
        info = ds.trial_info(tid)
        for k, piece in enumerate(np.array_split(rows, per)):
            if piece.size:
                new[piece] = f"{tid}#{k + 1}"
                meta_trials.append(Trial(f"{tid}#{k + 1}", split=info.split, pattern=info.pattern, label=info.label))
    out = ds.subset(np.arange(len(ds)))
    out.trial = new
    out.meta = replace(ds.meta, trials=tuple(meta_trials))
    return out


def trial_blocks(ds: Dataset) -> tuple[Dataset, bool]:
    """``ds`` reordered by trial (time order within each); a dataset of fewer than 3 trials (and
    at least 30 rows) is cut into pieces (:func:`_chunk_trials`). Returns it and whether it was cut."""
    ds = ds.subset(ds.trial_order())
    chunked = len(ds.trial_ids()) < 3 and len(ds) >= 30
    return (_chunk_trials(ds) if chunked else ds), chunked


def trial_index(ds: Dataset) -> np.ndarray:
    """(N,) index of each row's trial in ``ds.trial_ids()``."""
    rank = {tid: k for k, tid in enumerate(ds.trial_ids())}
    return np.array([rank[str(t)] for t in ds.trial])


def sample_context(ds: Dataset, robot, actuation: str) -> SampleContext:
    """The effects' context of ``ds`` (rows grouped by trial, as :func:`trial_blocks` leaves them)."""
    index = trial_index(ds)
    starts = np.flatnonzero(np.r_[True, index[1:] != index[:-1]])
    U = np.asarray(ds.act, dtype=float)
    N, n = U.shape
    if actuation == "displacement":
        rest = np.zeros(n)
    else:
        rest = np.clip(np.min(U, axis=0), 0.0, None)
    span = np.max(np.abs(U - rest), axis=0)
    span = np.where(span > 0, span, max(float(span.max()), 1e-9))
    section_of = tendon_end = section_ends = compliance = None
    n_sections = 1
    if robot.drives_tendons and robot.n_tendons == n:
        section_of = np.array([robot.tendon_section(i) for i in range(n)])
        n_sections = int(robot.n_sections)
        tendon_end = np.array([t.end for t in robot.tendons], dtype=float)
        section_ends = np.array(robot.section_ends, dtype=float)
        default = robot.effects.get("tendon_stiffness")
        stiffness = [t.stiffness if t.stiffness is not None else default for t in robot.tendons]
        compliance = np.array([0.0 if k is None else 1.0 / k for k in stiffness])
    gravity = ds.gravity_per_sample()
    known = gravity is not None
    if gravity is None:
        g_desc = np.asarray(robot.gravity, dtype=float)
        if np.linalg.norm(g_desc) > 0:
            gravity, known = np.tile(g_desc, (N, 1)), True
    return SampleContext(actuation, U, np.asarray(ds.t, float), starts, rest, span, float(robot.length),
                         section_of, n_sections, tendon_end, section_ends, gravity, known, robot.has_mass, compliance)
