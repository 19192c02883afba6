"""pcc-statics: closed forms, slack, convexity, sensitivities, gravity, and agreement with a shooting
solver of the same mechanics."""

import math

import numpy as np
import pytest

from robots.description import load_robot
from robots.errors import ModelInputError
from robots.models import get_model, model_names


@pytest.fixture(scope="module")
def v4():
    return load_robot("opencr-ftdcr-v4")


@pytest.fixture(scope="module")
def model(v4):
    return get_model("pcc-statics", v4)


@pytest.fixture(scope="module")
def rigid(v4):
    return get_model("pcc-statics", v4, axial=False)


def test_registered():
    assert "pcc-statics" in model_names()


def test_single_tendon_closed_form(v4, rigid):
    """One seg-1 tendon pulled, the others paid out (slack): the section bends by
    theta = k r q / (EI / L + k r^2), the distal sections stay straight."""
    q = 0.002
    u = np.full(9, -0.01)
    u[0] = q
    shape = rigid.forward(u)
    b = shape.info["state"]
    EI, L, k, r = v4.backbone.bending_stiffness, 0.06, 7000.0, 0.0045
    theta = k * r * q / (EI / L + k * r * r)
    assert math.hypot(b[0], b[1]) == pytest.approx(theta, rel=2e-3)   # smooth slack: k eps / 2 error
    assert abs(math.hypot(b[2], b[3])) < 1e-4 and abs(math.hypot(b[4], b[5])) < 1e-4
    T = np.array(shape.info["tensions"])
    assert T[0] == pytest.approx(k * (q - r * theta), rel=5e-3)
    assert np.all(T[1:] < 1e-4)                                         # slack tendons carry nothing
    # bends towards the pulled tendon (angle 0 in the description): +x
    assert shape.tip_position[0] > 0.05 and abs(shape.tip_position[1]) < 1e-6


def test_slack_error_bound(v4):
    """The smooth slack overestimates tension by at most k eps / 2 at the kink."""
    eps = 2e-5
    m = get_model("pcc-statics", v4, slack_width=eps, axial=False)
    T = m.tensions(np.zeros(9))        # straight, every tendon exactly at the kink
    assert np.all(T <= 7000.0 * eps / 2 + 1e-9) and np.all(T > 0)


def test_unique_equilibrium_from_any_start(model):
    rng = np.random.default_rng(3)
    U = rng.uniform(-0.004, 0.01, (20, 9))
    a = model.solve_batch(U)
    b = model.solve_batch(U, warm=rng.normal(0, 0.5, a.bend.shape) * np.tile([1, 1, 0], 3))
    assert a.converged.all() and b.converged.all()
    np.testing.assert_allclose(a.bend, b.bend, atol=1e-9)


def test_batch_matches_forward(model, v4):
    rng = np.random.default_rng(4)
    U = rng.uniform(-0.004, 0.01, (4, 9))
    res = model.solve_batch(U, stations=(0.03, v4.length))
    for i in range(4):
        shape = model.forward(U[i])
        np.testing.assert_allclose(res.positions[i, 1], shape.tip_position, atol=1e-12)
        np.testing.assert_allclose(res.rotations[i, 1], shape.tip_rotation, atol=1e-12)
        np.testing.assert_allclose(res.positions[i, 0], shape.position_at(0.03)[0], atol=2e-5)  # stations vs interp


def test_sensitivities_match_finite_differences(model, v4):
    rng = np.random.default_rng(5)
    U = rng.uniform(-0.004, 0.01, (3, 9))
    params = {"gravity": [1.0, -2.0, 9.0], "zero_offset": rng.normal(0, 5e-4, 9)}
    theta = model.pack(params)
    base = model.solve_batch(U, theta=theta, stations=(v4.length,), sensitivities=True)
    sl = model.param_slices()
    for name in ("bending_stiffness_scale", "tendon_stiffness", "tendon_angle_offset", "zero_offset",
                 "gravity", "axial_stiffness_scale", "routing_radius_scale", "tendon_hardening"):
        j = sl[name].start
        h = 1e-6 * max(1.0, abs(theta[j]))
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        if name == "tendon_hardening":
            tm[j] = theta[j]
        pp = model.solve_batch(U, theta=tp, warm=base.bend, stations=(v4.length,))
        pm = model.solve_batch(U, theta=tm, warm=base.bend, stations=(v4.length,))
        fd = (pp.positions - pm.positions) / (tp[j] - tm[j])
        fdR = (pp.rotations - pm.rotations) / (tp[j] - tm[j])
        scale = max(np.abs(fd).max(), 1e-9)
        assert np.abs(fd - base.d_positions[..., j]).max() < 1e-4 * scale + 1e-9, name
        assert np.abs(fdR - base.d_rotations[..., j]).max() < 1e-4 * max(np.abs(fdR).max(), 1e-9) + 1e-9, name


def test_gravity_matches_the_ritz_solution():
    """One section, no tendon tension, uniform lateral gravity: the arc minimising the energy
    has theta = w L^3 / (6 EI) for small theta (w = weight per length)."""
    robot = load_robot("seed001-tdcr")
    m = get_model("pcc-statics", robot, axial=False)
    if m.m != 1:
        pytest.skip("seed001-tdcr is expected to have one section")
    mass = sum(d.mass for d in robot.disks) + robot.backbone.mass_per_length * robot.length
    g = 0.01   # m/s^2, small so theta stays small
    low = np.array([t.min_displacement if t.min_displacement is not None else -t.max_displacement
                    for t in robot.tendons])
    shape = m.forward(np.maximum(np.full(robot.n_tendons, -0.002), low), params={"gravity": [g, 0.0, 0.0]})
    w = mass * g / robot.length
    theta = w * robot.length ** 3 / (6 * robot.backbone.bending_stiffness)
    b = shape.info["state"]
    assert b[0] == pytest.approx(theta, rel=0.03)   # Gauss quadrature of evenly spaced disks ~ uniform
    assert abs(b[1]) < 1e-9 * max(1, theta)


def test_axial_compression_from_common_mode_pull(v4):
    m = get_model("pcc-statics", v4)
    soft = {"axial_stiffness_scale": [1e-3] * 3}
    shape = m.forward(np.full(9, 0.001), params=soft)
    c = np.array(shape.info["state"])[2::3]
    assert np.all(c > 0)                                # all sections shorten
    assert shape.tip_position[2] < v4.length - 1e-4 and abs(shape.tip_position[0]) < 1e-6


def test_parameters_and_errors(model):
    specs = model.parameters()
    assert {"bending_stiffness_scale", "tendon_stiffness", "tendon_angle_offset", "zero_offset", "pretension",
            "gravity"} <= set(specs)
    for spec in specs.values():
        nominal = np.broadcast_to(np.asarray(spec.nominal, float), (spec.size,))
        assert np.all(nominal >= spec.lower) and np.all(nominal <= spec.upper)
    with pytest.raises(ModelInputError, match="no parameter 'stiffness'"):
        model.forward(np.zeros(9), params={"stiffness": 1.0})
    with pytest.raises(ModelInputError, match="expected 9"):
        model.forward(np.zeros(3))
    with pytest.raises(ModelInputError, match="allowed range"):
        model.forward(np.full(9, 0.5))


def test_calibrated_description_round_trip(v4, model, tmp_path):
    """Folding fitted values into a description and passing the rest reproduces the shape."""
    from planner.fitting.output import description_to_toml

    params = {"bending_stiffness_scale": [1.3, 0.9, 1.1], "tendon_angle_offset": np.linspace(-0.05, 0.05, 9),
              "tendon_stiffness": [6000.0, 7000.0, 8000.0], "zero_offset": np.full(9, 2e-4),
              "gravity": [0.0, 1.0, -9.0], "axial_stiffness_scale": [0.5, 1.0, 2.0]}
    raw, rest = model.calibrated_description(params)
    path = tmp_path / "cal.toml"
    path.write_text(description_to_toml(raw, ["test"]))
    robot2 = load_robot(path)
    m2 = get_model("pcc-statics", robot2)
    u = np.array([0.004, -0.002, 0.0, 0.003, 0.0, -0.001, 0.002, 0.001, 0.0])
    np.testing.assert_allclose(m2.forward(u, params=rest).tip_position, model.forward(u, params=params).tip_position,
                               atol=1e-10)


def test_shooting_baseline_agrees(v4):
    """The bench's shooting baseline solves the same mechanics (no gravity, inextensible)."""
    from planner.bench.benches.calibrate import ShootingModel

    m = get_model("pcc-statics", v4, axial=False)
    params = {"zero_offset": np.full(9, 1e-4)}
    u = np.array([0.004, -0.002, 0.0, 0.003, 0.0, -0.001, 0.002, 0.001, 0.0])
    p, _, T = ShootingModel(v4, params).solve(u)
    res = m.solve_batch(u[None], params, stations=(v4.length,))
    assert np.linalg.norm(p - res.positions[0, 0]) < 1e-8
    np.testing.assert_allclose(T, res.tension[0], atol=1e-6)
