"""Seed 004 subsegment statics: spring laws, the chain equilibrium, capstan friction, gravity,
the static-to-kinematic map and the description checks."""

import copy

import numpy as np
import pytest

from robots.description import load_dict, load_robot
from robots.description.subsegment import spring_axial_stiffness, spring_bending_stiffness
from robots.errors import DescriptionError, ModelInputError
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.subsegment import StaticToKinematicMap, equivalent_rod_description, universal_joint_angles


@pytest.fixture(scope="module")
def robot():
    return load_robot("seed004-tdqcr")


def _u(model, **tensions):
    u = model.rest_actuation()
    for k, v in tensions.items():
        u[model.actuator_names().index(k)] = v
    return u


def test_spring_laws():
    spring = {"wire_diameter": 0.001, "coil_diameter": 0.008, "active_coils": 12}
    E, nu = 190e9, 0.35
    G = E / 2 / 1.35
    assert spring_axial_stiffness(spring, E, nu) == pytest.approx(G * 1e-12 / (8 * 0.008**3 * 12))
    # bending and torsion of the wire over n coils: theta = 32 M D n (1 + E / 2G) / (E d^4)
    assert 1 / spring_bending_stiffness(spring, E, nu) == pytest.approx(32 * 0.008 * 12 * (1 + E / (2 * G))
                                                                        / (E * 1e-12))


def test_small_bend_matches_joint_stiffness(robot):
    """One tendon, no gravity, no friction, small tension: every subsegment of the section bends by
    about T r cos(theta/2) / k_joint (the chord moment over the spring stiffness)."""
    model = get_model("subsegment", robot, mu=0.0, gravity=False)
    T = 0.5
    theta = np.array(model.forward(_u(model, t12=T)).info["subsegment_angles"])
    r = robot.sections[0]["tendon_offset"]
    expected = np.array([T * r / robot.joint_bending_stiffness(0, i) for i in range(5)])
    assert np.allclose(theta[:5], expected, rtol=0.02)
    assert np.all(theta[5:] < 1e-9)


def test_chain_jacobian_without_friction(robot):
    model = get_model("subsegment", robot, mu=0.0)
    cl = model._chain_loads(_u(model, t12=5.0, t22=3.0), None, None, None, "none")
    q = np.random.default_rng(3).normal(0, 0.1, model.chain.n)
    K = model._k_lateral
    J = model.chain.evaluate(q, K, cl).J
    h = 1e-6
    fd = np.column_stack([(model.chain.evaluate(q + h * e, K, cl, False).r
                           - model.chain.evaluate(q - h * e, K, cl, False).r) / (2 * h) for e in np.eye(model.chain.n)])
    assert np.max(np.abs(J - fd)) < 1e-7 * np.max(np.abs(fd))


def test_capstan_attenuation_along_the_tendon(robot):
    model = get_model("subsegment", robot, gravity=False)
    shape = model.forward(_u(model, t22=6.0))
    k = model.actuator_names().index("t22")
    T = np.array(shape.info["segment_tensions"][k])
    W = np.cumsum(shape.info["wraps"][k])
    assert len(T) == 10
    assert np.allclose(T, 6.0 * np.exp(-robot.friction_coefficient * W))
    released = model.forward(_u(model, t22=6.0), sliding="release")
    assert np.all(np.diff(released.info["segment_tensions"][k]) > 0)
    frictionless = get_model("subsegment", robot, mu=0.0, gravity=False).forward(_u(model, t22=6.0))
    assert frictionless.info["section_angles"][1] > shape.info["section_angles"][1]
    assert released.info["section_angles"][1] > frictionless.info["section_angles"][1]


def test_gravity_and_mounting(robot):
    upright = get_model("subsegment", robot)
    rest = upright.forward(upright.rest_actuation())
    assert np.allclose(rest.tip_position, [0, 0, robot.length], atol=1e-9)     # stands straight
    # mounted horizontally (gravity along -x of the base frame): the arm sags towards -x
    sideways = get_model("subsegment", robot).forward(upright.rest_actuation(), gravity=(-9.81, 0.0, 0.0))
    assert sideways.tip_position[0] < -0.01
    # bending towards +x under gravity bends further than without
    u = _u(upright, t12=8.0)
    assert upright.forward(u).tip_position[0] > get_model("subsegment", robot, gravity=False).forward(u).tip_position[0]


def test_nss_jump_and_distal_decrease(robot):
    """Seed 004, Fig. 15a: within each stiffness group the bend falls distally; it jumps at the
    first soft subsegment."""
    model = get_model("subsegment", robot)
    theta = np.array(model.forward(_u(model, t12=10.0)).info["subsegment_angles"])[:5]
    assert theta[2] > 1.5 * theta[1]
    assert theta[0] > theta[1] and theta[2] > theta[3] > theta[4]


def test_static_to_kinematic_map(robot):
    model = get_model("subsegment", robot)
    smap = StaticToKinematicMap.build(model, tensions=np.linspace(0.5, 15.0, 12))
    shape = model.forward(_u(model, t12=9.1))
    Theta = shape.info["section_angles"]
    q = smap.joint_coordinates(Theta, (0.0, 0.0))
    assert np.allclose(model.subsegment_angles_of(q)[0][:5], shape.info["subsegment_angles"][:5], atol=2e-3)
    dl = smap.tendon_displacements(Theta, (0.0, 0.0))
    k = model.actuator_names().index("t12")
    assert dl[k] == pytest.approx(shape.info["tendon_displacements"][k], rel=0.02)
    assert dl[model.actuator_names().index("t14")] < 0           # the antagonist pays out
    with pytest.raises(ModelInputError, match="outside the mapped range"):
        smap.subsegment_angles_for(0, 10.0)
    a, b = universal_joint_angles(0.3, 1.0)
    z = model.configuration([0.3] + [0.0] * 9, [1.0] * 10)
    assert np.allclose(z[:2], (a, b))


def test_inverse_and_jacobian(robot):
    model = get_model("subsegment", robot)
    u = _u(model, t12=6.0, t22=4.0)
    J = model.tip_jacobian(u)
    h = 1e-4
    k = model.actuator_names().index("t12")
    e = np.zeros(8)
    e[k] = h
    fd = (model.forward(u + e).tip_position - model.forward(u - e).tip_position) / (2 * h)
    assert np.allclose(J[:, k], fd, atol=1e-4 * np.abs(fd).max())
    target = model.forward(u).tip_position
    res = model.inverse(TipTarget(target, free_axes=(2,)), tol=1e-7)
    assert res.status == "ok"
    assert np.all(res.actuation >= 0)


def test_equivalent_rod_and_description_errors(robot):
    with pytest.raises(ModelInputError, match="NSS"):
        equivalent_rod_description(robot)
    raw = copy.deepcopy(robot.raw)
    for sec in raw["sections"]:
        sec["springs"] = [sec["springs"][0]]
    rod = load_dict(equivalent_rod_description(load_dict(raw)))
    assert rod.backbone.bending_stiffness == pytest.approx(robot.joint_bending_stiffness(0, 0) * 0.05)
    bad = copy.deepcopy(robot.raw)
    bad["sections"][0]["springs"] = bad["sections"][0]["springs"][:2]
    with pytest.raises(DescriptionError, match="springs"):
        load_dict(bad)
    bad = copy.deepcopy(robot.raw)
    bad["sections"][1]["tendon_offset"] = 0.05
    with pytest.raises(DescriptionError, match="tendon_offset"):
        load_dict(bad)
    with pytest.raises(ModelInputError, match="sliding"):
        get_model("subsegment", robot, sliding="sideways")


@pytest.mark.slow
def test_tdqcr_suite_passes():
    from planner.validation import get_suite

    result = get_suite("tdqcr").run(quick=True)
    failed = [c["name"] for c in result["cases"] if not c["pass"]]
    assert not failed


def test_chain_jacobian_with_friction(robot):
    model = get_model("subsegment", robot)
    for sliding in ("pull", "release"):
        cl = model._chain_loads(_u(model, t12=5.0, t22=3.0), None, None, None, sliding)
        q = np.random.default_rng(4).normal(0, 0.1, model.chain.n)
        K = model._k_lateral
        J = model.chain.evaluate(q, K, cl).J
        h = 1e-6
        fd = np.column_stack([(model.chain.evaluate(q + h * e, K, cl, False).r
                               - model.chain.evaluate(q - h * e, K, cl, False).r) / (2 * h)
                              for e in np.eye(model.chain.n)])
        assert np.max(np.abs(J - fd)) < 1e-6 * np.max(np.abs(fd))


def test_joint_configuration_round_trip(robot):
    model = get_model("subsegment", robot)
    theta = np.linspace(0.05, 0.5, 10)
    phi = np.linspace(-2.5, 2.5, 10)
    got_theta, got_phi = model.subsegment_angles_of(model.configuration(theta, phi))
    assert np.allclose(got_theta, theta, atol=1e-12) and np.allclose(got_phi, phi, atol=1e-12)
