"""The EC model of seed 000: the tests the foundation issue names."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.description import load_robot
from robots.errors import ModelInputError
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.constant_curvature import Arc
from robots.models.ec import ec_matrix, ec_retractions, straight_preload_fraction

T3 = [0.0, 2 * math.pi / 3, 4 * math.pi / 3]


def test_matrix_matches_paper_eq14():
    phi = 0.37
    A = ec_matrix(phi, T3)
    expected = np.array([
        [math.cos(phi), math.cos(2 * math.pi / 3 - phi), math.cos(4 * math.pi / 3 - phi)],
        [-math.sin(phi), math.sin(2 * math.pi / 3 - phi), math.sin(4 * math.pi / 3 - phi)],
        [1.0, 1.0, 1.0]])
    np.testing.assert_allclose(A, expected, atol=1e-15)


def test_midplane_two_tendons_retract_equally_third_not():
    dl = ec_retractions(math.radians(60), 1.0, 0.01, 1.0, T3)
    assert dl[0] == pytest.approx(dl[1], abs=1e-15)
    assert dl[0] == pytest.approx(0.01, rel=1e-12)
    assert dl[2] == pytest.approx(0.0, abs=1e-15)


def test_straight_all_retract_two_thirds():
    dl = ec_retractions(1.234, 0.0, 0.03, 1.0, T3)
    np.testing.assert_allclose(dl, 0.02, rtol=1e-12)
    assert straight_preload_fraction(3) == pytest.approx(2 / 3)


@settings(max_examples=300, deadline=None)
@given(phi=st.floats(-2 * math.pi, 2 * math.pi), frac=st.floats(0.0, 1.0),
       n=st.integers(3, 8), mode=st.sampled_from(["constant-compression", "max-workspace"]))
def test_alpha_one_never_pays_out(phi, frac, n, mode):
    angles = [2 * math.pi * j / n for j in range(n)]
    dl = ec_retractions(phi, frac, 1.0, 1.0, angles, mode)
    assert np.min(dl) >= -1e-12


def test_alpha_below_one_can_pay_out():
    # the property above is not vacuous: a small alpha lets the far tendon extend
    dl = ec_retractions(math.radians(60), 1.0, 1.0, 0.2, T3)
    assert dl.min() < -0.1


@settings(max_examples=100, deadline=None)
@given(theta=st.floats(0.0, math.pi / 2), phi=st.floats(-math.pi, math.pi))
def test_alpha_zero_is_cc_inverse_kinematics(theta, phi):
    robot = load_robot("seed001-tdcr")
    ec = get_model("ec", robot, alpha=0.0, theta_max=math.pi / 2)
    cc = get_model("cc", robot)
    arcs = [Arc.from_angles(theta, phi, robot.length)]
    np.testing.assert_allclose(ec.retractions(arcs), cc.displacements_from_arcs(arcs), atol=1e-12)


def test_ec_inverse_tip_pitch_and_plane():
    robot = load_robot("seed001-tdcr")
    ec = get_model("ec", robot, alpha=1.0, theta_max=math.pi / 2)
    res = ec.inverse(TipTarget([-0.03, 0.05, 0.0], free_axes=(2,)))
    assert res.status == "ok" and res.actuation.min() >= -1e-12
    # forward (compression read from the common mode) keeps the bending plane
    shape = ec.forward(res.actuation)
    tip = shape.tip_position
    assert math.atan2(tip[1], tip[0]) == pytest.approx(math.atan2(0.05, -0.03), abs=1e-9)


def test_pitch_beyond_envelope_is_rejected():
    robot = load_robot("seed001-tdcr")
    ec = get_model("ec", robot, theta_max=0.2)
    with pytest.raises(ModelInputError, match="exceeds theta_max"):
        ec.retractions([Arc.from_angles(0.5, 0.0, robot.length)])


def test_bad_alpha():
    with pytest.raises(ModelInputError, match="alpha"):
        get_model("ec", load_robot("seed001-tdcr"), alpha=1.5)
