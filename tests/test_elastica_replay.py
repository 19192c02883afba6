"""The independent dynamics engine (PyElastica) behind seed001-paths' tracking claim: a short
replay (a held tension set, seconds) against the product's statics; the six full paths run in the
slow ``seed001-paths`` suite test."""

import numpy as np
import pytest

from robots.description import load_robot
from robots.models import get_model

pytest.importorskip("elastica")


def test_held_tensions_settle_on_the_product_statics():
    from planner.validation.elastica_replay import replay

    robot = load_robot("seed001-tdcr")
    u = np.array([0.2, 2.0, 0.2, 0.2])
    out = replay(robot, np.array([0.0, 0.01]), np.stack([u, u]), settle=0.3)
    ref = get_model("cosserat", robot, actuation="tension").forward(u).tip_position
    assert out["settings"]["engine"] == "PyElastica"
    # the seed001 tracking target is 1 % of the 0.113 m diagonal; the static agreement must sit well inside it
    assert np.linalg.norm(out["tips"][-1][:2] - ref[:2]) < 0.003 * 0.113


def test_time_scale_compresses_the_series():
    from planner.validation.elastica_replay import replay

    robot = load_robot("seed001-tdcr")
    u = np.array([0.2, 0.2, 0.2, 0.2])
    out = replay(robot, np.array([0.0, 0.1]), np.stack([u, u]), settle=0.05, time_scale=10.0)
    assert out["settings"]["time_scale"] == 10.0
    dt = out["settings"]["dt_s"]
    assert out["steps"] == int(round(0.05 / dt)) + int(round(0.01 / dt))      # 0.1 s played in 0.01 s
