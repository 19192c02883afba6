"""seed001-paths' quick subset: a windowed path plans only its first part and still meets the
suite's forward-replay target (the full suite runs in tests/test_inverse_dynamics.py, slow)."""

import pytest

from planner.validation.suites import seed001_paths as suite
from robots.description import load_robot


def test_window_plans_the_first_part_and_meets_the_replay_target():
    robot = load_robot("seed001-tdcr")
    r = suite.path_check(robot, "s-shape", refine=suite.QUICK_REFINE, window=0.02)
    assert r["window"] == 0.02
    assert r["duration_s"] == pytest.approx(2.0)
    assert r["replay_dt_s"] == pytest.approx(0.01 / suite.QUICK_REFINE)
    assert r["max_error_pct"] <= suite.TARGET_PCT
    assert r["min_tension_N"] >= r["preload_N"]


def test_quick_subset_is_drawn_across_the_paths():
    from planner.validation import spread

    quick = spread(suite.PATHS, 3)
    assert quick[0] == suite.PATHS[0] and quick[-1] == suite.PATHS[-1]
    assert set(suite.QUICK_WINDOW) <= set(quick)
    # a window ends the s-shape at a corner, where the rest-to-rest time law is at rest
    assert suite.QUICK_WINDOW["s-shape"] in (0.25, 0.5, 0.75)
