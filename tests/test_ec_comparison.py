"""Seed 000's experiment in simulation: the orderings and slack claims hold (quick: 24 planes)."""

import math

import numpy as np

from planner.validation.suites import ec_comparison
from robots.description import load_robot
from robots.models import get_model
from robots.models.base import TipTarget


def test_ec_comparison_quick():
    result = ec_comparison.run(quick=True)
    failed = [c["name"] for c in result["cases"] if not c["pass"]]
    assert not failed, failed
    assert result["planner"]["pitch_p2p_deg"] < 0.1 * result["ec"]["pitch_p2p_deg"]
    assert result["preload"]["planner_straight_retraction_m"] < result["preload"]["ec_rule_straight_retraction_m"]


def test_direction_target_sets_pitch_and_plane():
    robot = load_robot("seed000-hose")
    model = get_model("cosserat", robot, actuation="tension", gravity=False)
    lo, hi = np.zeros(6), np.zeros(6)
    lo[3:], hi[3:] = 1.0, 400.0
    theta, phi = math.radians(30), math.radians(200)
    d = [math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)]
    res = model.inverse(TipTarget([0, 0, 0], free_axes=(0, 1, 2), direction=d), bounds=(lo, hi))
    assert res.status == "ok"
    t = res.shape.tip_tangent
    assert math.degrees(math.acos(t[2])) == pytest_approx(30.0)
    assert np.all(res.actuation[:3] == 0.0) and res.actuation[3:].min() >= 1.0 - 1e-12


def pytest_approx(x):
    import pytest
    return pytest.approx(x, abs=1e-6)
