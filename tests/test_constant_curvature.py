"""CC kinematics: straight at zero, forward after inverse is the identity, closed-form geometry."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.description import load_robot
from robots.errors import ModelInputError
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.constant_curvature import Arc, arc_pose, backbone_from_arcs


@pytest.fixture(scope="module")
def tdcr():
    return get_model("cc", load_robot("seed001-tdcr"))


@pytest.mark.parametrize("name", ["seed001-tdcr", "seed000-hose", "opencr-ftdcr-v4"])
def test_zero_displacement_is_straight(name):
    model = get_model("cc", load_robot(name))
    shape = model.forward(np.zeros(model.n_actuators))
    np.testing.assert_allclose(shape.positions[:, :2], 0.0, atol=1e-15)
    assert shape.tip_position[2] == pytest.approx(model.robot.length, abs=1e-15)


def test_arc_geometry_quarter_circle():
    # a quarter circle of length L in the x-z plane ends at (R, 0, R) with R = 2L/pi, tangent +x
    L = 0.3
    p, R = arc_pose(Arc.from_angles(math.pi / 2, 0.0, L), 1.0)
    np.testing.assert_allclose(p, [2 * L / math.pi, 0.0, 2 * L / math.pi], atol=1e-15)
    np.testing.assert_allclose(R[:, 2], [1.0, 0.0, 0.0], atol=1e-15)


def test_pulling_one_tendon_bends_towards_it(tdcr):
    u = np.zeros(4)
    u[1] = 0.002  # tendon 2 at +y
    tip = tdcr.forward(u).tip_position
    assert tip[1] > 0.0 and abs(tip[0]) < 1e-12


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 2.0), st.floats(-math.pi, math.pi))
def test_inverse_then_forward_identity_single_section(theta, phi):
    model = get_model("cc", load_robot("seed001-tdcr"))
    arc = Arc.from_angles(theta, phi, model.robot.length)
    tip = arc_pose(arc, 1.0)[0]
    res = model.inverse(TipTarget(tip))
    assert res.status == "ok"
    np.testing.assert_allclose(model.forward(res.actuation).tip_position, tip, atol=1e-9)
    res_xy = model.inverse(TipTarget(tip, free_axes=(2,)))
    np.testing.assert_allclose(model.forward(res_xy.actuation).tip_position, tip, atol=1e-9)


def test_arcs_displacements_roundtrip_multisection():
    model = get_model("cc", load_robot("opencr-ftdcr-v4"))
    rng = np.random.default_rng(1)
    for _ in range(50):
        arcs = [Arc(*rng.uniform(-1, 1, 2), ell) for ell in model.geometry.lengths]
        u = model.displacements_from_arcs(arcs)
        back, residual = model.arcs_from_displacements(u)
        assert residual < 1e-12
        for a, b in zip(arcs, back):
            assert abs(a.bx - b.bx) < 1e-9 and abs(a.by - b.by) < 1e-9


def test_multisection_inverse_tip(tmp_path):
    model = get_model("cc", load_robot("opencr-ftdcr-v4"))
    arcs = [Arc(0.3, -0.2, ell) for ell in model.geometry.lengths]
    tip = backbone_from_arcs(arcs).tip_position
    res = model.inverse(TipTarget(tip))
    assert res.status == "ok"
    np.testing.assert_allclose(model.forward(res.actuation).tip_position, tip, atol=1e-9)


def test_unreachable_returns_closest(tdcr):
    res = tdcr.inverse(TipTarget([0.5, 0.0, 0.0], free_axes=(2,)))
    assert res.status == "unreachable"
    assert res.tip_error == pytest.approx(0.5 - 0.7246 * 0.227, abs=1e-3)


def test_extensible_common_mode_is_shortening():
    model = get_model("cc", load_robot("seed001-tdcr"), extensible=True)
    shape = model.forward(np.full(4, 0.001))
    assert shape.tip_position[2] == pytest.approx(0.226, abs=1e-12)


def test_bad_actuation_messages(tdcr):
    with pytest.raises(ModelInputError, match="expected 4 displacement values"):
        tdcr.forward([0.0, 0.0])
    with pytest.raises(ModelInputError, match="tendon_2.*nan"):
        tdcr.forward([0.0, float("nan"), 0.0, 0.0])
    with pytest.raises(ModelInputError, match=r"tendon_1.*allowed range is \[-0.03, 0.03\]"):
        tdcr.forward([0.5, 0.0, 0.0, 0.0])
