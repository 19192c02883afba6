"""A tracking rig's nuisance (planner.validation.rig_nuisance): coloured marker noise, a tracker
lag of a fraction of a sample and dropped markers. The noise floor holds under them and says how
it was obtained; empty marker cells are missing, not zero."""

from __future__ import annotations

import numpy as np
import pytest

from planner.datasets.format import read_dataset
from planner.diagnosis.context import prepare
from planner.diagnosis.noise import noise_floor
from planner.validation.diagnosis_generator import Case
from planner.validation.rig_nuisance import simulate_with_rig
from robots.description import load_robot


def _prepared(tmp_path, ar: float, lag: float, dropped: float, seed: int = 5):
    case = Case("none", (), seed=seed, steps=3)
    path = simulate_with_rig(case, tmp_path / f"rig-{ar}-{lag}", ar=ar, lag=lag, dropped=dropped)
    ds = read_dataset(path)
    return prepare(ds, load_robot(ds.resolve_robot()), ds.meta.actuation), case


@pytest.mark.parametrize("ar, lag", [(0.0, 0.0), (0.6, 0.3), (0.3, 0.1)])
def test_noise_floor_holds_under_coloured_noise_and_lag(tmp_path, ar, lag):
    prep, case = _prepared(tmp_path, ar, lag, 0.02)
    floor = noise_floor(prep)
    assert floor["method"] == "holds" and "maximum likelihood" in floor["how"]
    assert floor["value_m"] == pytest.approx(case.info["noise_floor_m"], rel=0.2)
    assert floor["candidates"]["holds"]["autocorrelation"] == pytest.approx(ar, abs=0.15)


def test_empty_marker_cells_are_missing(tmp_path):
    prep, case = _prepared(tmp_path, 0.0, 0.0, 0.04)
    Y = prep.ds.positions()
    lost = np.isnan(Y).any(axis=2)
    assert lost.mean() == pytest.approx(case.info["dropped"]) and 0.02 < lost.mean() < 0.06
    assert np.all(np.isnan(Y[lost]))                      # whole markers, never read as zero
    assert not np.any(Y[~lost] == 0.0)
