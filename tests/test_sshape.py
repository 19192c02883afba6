"""Seed 002 S-shaped backbone: description checks, PRB geometry against eqs. (3)-(16), Algorithm 1,
inverse, and the sshape validation suite."""

import math

import numpy as np
import pytest

from robots.description import load_dict, load_robot
from robots.errors import DescriptionError, ModelInputError
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.sshape_prbm import bending_angles, chord_lengths, identify_spring_constant


@pytest.fixture(scope="module")
def model():
    return get_model("sshape-prbm", load_robot("seed002-sshape-ii"))


def _holes(shape, key):
    return np.array(shape.info[key])[:, [0, 2]]


@pytest.mark.parametrize("side", [1, -1])
def test_hole_distances_are_eq16_and_angles_eq14(model, side):
    u = [2.0, 0.0] if side > 0 else [0.0, 2.0]
    shape = model.forward(u)
    theta = np.array(shape.info["bending_angles"])
    s = np.linalg.norm(np.diff(_holes(shape, "holes_a" if side > 0 else "holes_b"), axis=0), axis=1)
    assert np.allclose(s, chord_lengths(theta, model.R, model.a, model.b, side), atol=1e-14)
    # the paper's printed form of eq. (16) for tendon a
    if side > 0:
        odd = np.arange(model.N) % 2 == 0
        printed = np.where(odd, 2 * model.R * np.sqrt(1 + np.sin(theta)) + 2 * (model.b - model.R) * np.sin(theta / 2),
                           2 * model.R * np.sqrt(1 - np.sin(theta)) - 2 * (model.a - model.R) * np.sin(theta / 2))
        assert np.allclose(s, printed, atol=1e-14)
    assert np.allclose(theta, bending_angles(model.R, model.a, model.b, model.N, 2.0, model.K, side), atol=1e-12)
    assert side * shape.info["tip_angle"] > 0.2


def test_tendon_kink_force_is_eq3_and_chord_direction_eq9(model):
    F = 2.5
    shape = model.forward([F, 0.0])
    theta = np.array(shape.info["bending_angles"])
    P = _holes(shape, "holes_a")
    alpha = np.cumsum(theta)
    for i in range(1, model.N):      # links 1..N-1 (eqs. 3, 4)
        prev, nxt = P[i - 1] - P[i], P[i + 1] - P[i]
        net = F * (prev / np.linalg.norm(prev) + nxt / np.linalg.norm(nxt))
        phi = math.pi / 2 - 0.25 * (theta[i] + theta[i - 1])
        assert np.linalg.norm(net) == pytest.approx(2 * F * math.cos(phi), rel=1e-10)
    # chord P_{i-1} -> P_i along alpha_i - theta_i / 2 (paper frame: (sin, cos) in (x, z))
    for i in range(1, model.N + 1):
        d = P[i] - P[i - 1]
        ang = alpha[i - 1] - theta[i - 1] / 2
        assert np.allclose(d / np.linalg.norm(d), [math.sin(ang), math.cos(ang)], atol=1e-12)


def test_identification_recovers_K(model):
    forces = [1.0, 2.0, 3.0]
    clean = np.array([model.angles(f) for f in forces])
    exact = identify_spring_constant(model, forces, clean)
    assert exact.params["spring_constant"] == pytest.approx(model.K, rel=1e-8)
    assert exact.identifiable["spring_constant"]
    noisy = clean + np.random.default_rng(7).normal(0.0, math.radians(0.5), clean.shape)
    res = identify_spring_constant(model, forces, noisy)
    err = res.params["spring_constant"] - model.K
    assert abs(err) < 3.5 * res.std_errors["spring_constant"]
    assert 0.002 < res.std_errors["spring_constant"] / model.K < 0.05
    with pytest.raises(ModelInputError, match="shape"):
        identify_spring_constant(model, forces, clean[:, :3])


def test_params_change_the_stiffness_without_rebuilding(model):
    a1 = np.sum(model.angles(2.0))
    a2 = np.sum(model.angles(2.0, params={"spring_constant": 2 * model.K}))
    assert a2 == pytest.approx(a1 / 2, rel=0.05)
    with pytest.raises(ModelInputError, match="spring_constant"):
        model.forward([1.0, 0.0], params={"spring_constant": -1.0})


def test_inverse_tip_angle_and_point(model):
    res = model.inverse_tip_angle(-0.4)
    assert res.status == "ok" and res.actuation[0] == 0.0 and res.actuation[1] > 0
    assert res.shape.info["tip_angle"] == pytest.approx(-0.4, abs=1e-9)
    beyond = model.inverse_tip_angle(1.5)
    assert beyond.status == "unreachable" and "self-contact" in beyond.message
    target = model.forward([1.7, 0.0]).tip_position
    res = model.inverse(TipTarget(target))
    assert res.status == "ok" and res.actuation[0] == pytest.approx(1.7, rel=1e-6)


def test_bending_is_monotone_up_to_self_contact(model):
    fc = model.contact_force()
    assert 0.5 < fc < model.actuator_bounds()[1][0]
    tips = [np.sum(model.angles(f)) for f in np.linspace(0.0, fc, 15)]
    assert np.all(np.diff(tips) > 0)
    assert np.min(model.line_gaps(model.angles(fc))) == pytest.approx(0.0, abs=1e-9)
    assert np.min(model.line_gaps(model.angles(0.9 * fc))) > 0


def test_beam_estimate_and_description_errors():
    robot = load_robot("seed002-sshape-i")
    bb = robot.backbone
    L = math.pi * bb["R"] + bb["a"] + bb["b"] - 2 * bb["R"]
    assert robot.spring_constant == pytest.approx(bb["youngs_modulus"] * bb["thickness"] * bb["line_width"]**3 / 12 / L)
    base = {"name": "x", "kind": "sshape-prbm", "tendon": {"max_tension": 10.0},
            "backbone": {"R": 0.002, "a": 0.013, "b": 0.003, "pivots": 6}}
    with pytest.raises(DescriptionError, match="hole_distance"):
        load_dict({**base, "backbone": {**base["backbone"], "hole_distance": 0.012}})
    with pytest.raises(DescriptionError, match="backbone.b"):
        load_dict({**base, "backbone": {**base["backbone"], "b": 0.0015}})
    with pytest.raises(DescriptionError, match="spring_constant"):
        load_dict(base).spring_constant
    given = load_dict({**base, "backbone": {**base["backbone"], "spring_constant": 0.3}})
    assert get_model("sshape-prbm", given).K == 0.3


@pytest.mark.slow
def test_sshape_suite_quick():
    from planner.validation import get_suite

    result = get_suite("sshape").run(quick=True)
    assert result["suite"] == "sshape"
    names = [c["name"] for c in result["cases"]]
    assert any("Fig. 7b" in n for n in names) and any("monotone" in n or "tip-angle" in n for n in names)
    trend = {c["name"][:8]: c for c in result["cases"] if c["name"].startswith("Fig. 7")}
    assert all(c["pass"] for c in trend.values())
