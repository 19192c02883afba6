"""Train / validation / test by whole trials (never rows of one run: neighbouring samples of a run
are nearly copies of each other, and effects with memory need whole runs).

The dataset's own split is kept where it has one: its ``test`` trials stay test; with only
``train`` and ``val`` (as in published recordings), its ``val`` becomes the untouched test split and
a quarter of its train trials (stratified) the validation split. Without any split the trials are
dealt 60/20/20, stratified by motion pattern and mount so that each split sees every kind of run.
"""

from __future__ import annotations

import hashlib

import numpy as np

from planner.datasets.format import DatasetError
from planner.diagnosis.context import Prepared


def _stratum(prep: Prepared, tid: str) -> str:
    info = prep.ds.trial_info(tid)
    rows = np.flatnonzero(prep.trial_index == prep.trials.index(tid))
    mount = str(prep.mount[rows[0]]) if prep.mount is not None and rows.size else ""
    return f"{info.pattern or ''}|{mount}"


def _deal(trials: list[str], prep: Prepared, shares: tuple[str, ...]) -> dict[str, str]:
    """Deterministic stratified assignment: within each stratum (sorted by a hash of the id),
    trials are dealt in the repeating order ``shares``."""
    groups: dict[str, list[str]] = {}
    for tid in trials:
        groups.setdefault(_stratum(prep, tid), []).append(tid)
    out = {}
    offset = 0
    for key in sorted(groups):
        members = sorted(groups[key], key=lambda t: hashlib.sha1(t.encode()).hexdigest())
        for k, tid in enumerate(members):
            out[tid] = shares[(k + offset) % len(shares)]
        offset += len(members)
    return out


def split_trials(prep: Prepared) -> tuple[dict[str, str], str]:
    """trial id -> "train" | "val" | "test", and a sentence saying how."""
    given = {tid: prep.ds.trial_info(tid).split for tid in prep.trials}
    have = {s for s in given.values() if s}
    if len(prep.trials) < 3:
        raise DatasetError(f"dataset has {len(prep.trials)} trial(s); the diagnosis splits whole trials into "
                           "train / validation / test and needs at least 3 (record each run as its own trial)")
    if {"train", "val", "test"} <= have:
        return {t: s or "train" for t, s in given.items()}, "the dataset's own train/val/test split"
    if "train" in have and ("val" in have or "test" in have):
        held = "test" if "test" in have else "val"
        train = [t for t, s in given.items() if s != held]
        dealt = _deal(train, prep, ("train", "train", "val", "train"))
        out = {t: ("test" if s == held else dealt[t]) for t, s in given.items()}
        if "val" not in out.values():
            out[train[-1]] = "val"
        return out, (f"the dataset's '{held}' trials as the untouched test split; validation = a stratified quarter "
                     "of its train trials")
    dealt = _deal(prep.trials, prep, ("train", "val", "train", "test", "train"))
    for need in ("val", "test"):
        if need not in dealt.values():
            tid = next(t for t, s in dealt.items() if s == "train")
            dealt[tid] = need
    return dealt, "whole trials dealt 60/20/20, stratified by motion pattern and mount"


def split_rows(prep: Prepared, assignment: dict[str, str]) -> dict[str, np.ndarray]:
    labels = np.array([assignment[prep.trials[k]] for k in prep.trial_index])
    return {s: np.flatnonzero(labels == s) for s in ("train", "val", "test")}
