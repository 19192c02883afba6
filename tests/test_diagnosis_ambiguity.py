"""Honest ambiguity: a rival that explains the validation data as well as the accepted candidate
(within the bootstrap spread over trials) is named beside it, with the experiment that would
separate them."""

from __future__ import annotations

import numpy as np

from planner.diagnosis.identify import ambiguous_with
from planner.diagnosis.report import separating_experiment


def test_a_rival_within_the_bootstrap_spread_is_ambiguous_a_worse_one_is_not():
    rng = np.random.default_rng(0)
    trials = np.repeat(np.arange(10), 20)
    best = rng.normal(0, 1e-4, (200, 2, 3))
    # as good overall: better on half the trials, worse on the other half
    equal = best * np.where(trials % 2 == 0, 1.05, 0.95)[:, None, None]
    worse = rng.normal(0, 3e-4, (200, 2, 3))
    assert ambiguous_with(best, [("tendon_friction", equal), ("creep", worse)], trials) == ["tendon_friction"]


def test_separating_experiment_names_the_protocol():
    assert "two load levels" in separating_experiment(["backlash", "tendon_friction"])
    assert "two load levels" in separating_experiment(["tendon_friction", "backlash"])
    assert "excites gravity but not creep" in separating_experiment(["gravity", "creep"])
    assert separating_experiment(["backlash"]) is None
