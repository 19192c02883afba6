"""n-link PRB model of tendon-driven rods (Rao et al. 2021) and the serial-chain statics engine."""

import math

import numpy as np
import pytest

from planner.validation.suites.prbm import fully_constrained_tip
from robots.description import load_dict, load_robot
from robots.errors import ModelInputError
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.constant_curvature import Arc, backbone_from_arcs
from robots.models.loads import Loads


def rao_robot(ei_scale: float = 1.0):
    """The two-segment TDCR of Rao et al. 2021, Table 3 (antagonistic pairs in the xz plane)."""
    L = 0.05
    tendons = [{"name": f"t{k + 1}", "offset": 0.008, "angle": a, "end": e, "max_tension": 500.0}
               for k, (a, e) in enumerate([(0.0, L), (math.pi, L), (0.0, 2 * L), (math.pi, 2 * L)])]
    return load_dict({"name": "rao2021", "kind": "tendon-rod", "gravity": [0.0, 0.0, 0.0],
                      "backbone": {"length": 2 * L, "outer_radius": 0.0004, "youngs_modulus": 2.11e11 * ei_scale,
                                   "density": 7800.0},
                      "tendons": tendons})


def test_single_section_converges_to_constant_curvature():
    robot = load_robot("seed001-tdcr")
    u = np.array([3.0, 0.2, 0.2, 0.2])
    ref = fully_constrained_tip(robot, u)
    errors = []
    for n in (5, 10, 20):
        shape = get_model("prbm", robot, gravity=False, disks_per_section=n).forward(u)
        errors.append(np.linalg.norm(shape.tip_position - ref) / robot.length)
    assert errors[0] > errors[1] > errors[2]      # partially constrained tendons -> FC as n grows
    assert errors[2] < 0.003


def test_rao_scenario_ten_disks_within_half_percent():
    robot = rao_robot()
    EI = robot.backbone.bending_stiffness
    TM = (math.pi / 2) * EI / (3 * 0.008 * 0.05)          # Rao eq. (55), 90 deg tip angle
    model = get_model("prbm", robot, disks_per_section=10)
    worst = 0.0
    for u in ([TM, 0, TM, 0], [0, TM, 0, TM], [0, 0, TM, 0], [TM, 0, 0, TM]):
        tip = model.forward(np.array(u, float)).tip_position
        worst = max(worst, np.linalg.norm(tip - fully_constrained_tip(robot, np.array(u, float))) / robot.length)
    assert worst < 0.005


def test_one_r_pattern_pure_moment_is_an_arc():
    robot = rao_robot()
    EI = robot.backbone.bending_stiffness
    M = 0.5 * EI / robot.length
    model = get_model("prbm", robot, disks_per_section=10, pattern="1r")
    shape = model.forward(np.zeros(4), loads=Loads.tip(robot.length, moment=(0.0, M, 0.0)))
    arc = backbone_from_arcs([Arc(M / EI * robot.length, 0.0, robot.length)], 1).tip_position
    assert np.linalg.norm(shape.tip_position - arc) < 2e-4 * robot.length
    # the tip rotation is the sum of the joint rotations: 0.5 rad about y
    assert math.isclose(math.atan2(shape.tip_tangent[0], shape.tip_tangent[2]), 0.5, rel_tol=1e-9)


def test_chain_jacobian_matches_finite_differences():
    robot = load_robot("seed001-tdcr")
    model = get_model("prbm", robot, disks_per_section=2)
    u = np.array([3.0, 0.2, 1.0, 0.2])
    loads = Loads.tip(robot.length, force=(0.3, 0.2, -0.1), moment=(0.01, 0.02, 0.005))
    cl = model._chain_loads(u, loads, None, 1.0)
    K = model.stiffness()
    q = np.random.default_rng(1).normal(0.0, 0.1, model.chain.n)
    J = model.chain.evaluate(q, K, cl).J
    h = 1e-6
    fd = np.column_stack([(model.chain.evaluate(q + h * e, K, cl, False).r
                           - model.chain.evaluate(q - h * e, K, cl, False).r) / (2 * h) for e in np.eye(model.chain.n)])
    assert np.max(np.abs(J - fd)) < 1e-8 * np.max(np.abs(fd))


def test_tip_jacobian_and_inverse():
    robot = load_robot("seed001-tdcr")
    model = get_model("prbm", robot, gravity=False)
    u = np.array([2.0, 1.0, 0.5, 0.5])
    J = model.tip_jacobian(u)
    h = 1e-5
    fd = np.column_stack([(model.tip(u + h * e) - model.tip(u - h * e)) / (2 * h) for e in np.eye(4)])
    assert np.allclose(J, fd, atol=1e-6 * np.abs(fd).max())
    target = model.tip(np.array([2.0, 1.0, 0.2, 0.2]))
    res = model.inverse(TipTarget(target, free_axes=(2,)))
    assert res.status == "ok"
    assert res.tip_error < 1e-8
    assert np.all(res.actuation >= 0.2 - 1e-12)
    # minimum effort: the tendons opposite the bend stay at their preload
    assert res.actuation[2] == pytest.approx(0.2) and res.actuation[3] == pytest.approx(0.2)
    far = model.inverse(TipTarget([0.25, 0.0, 0.0], free_axes=(2,)))
    assert far.status == "unreachable" and far.tip_error > 0.01


def test_gravity_sags_and_bending_scale_stiffens():
    robot = load_robot("seed001-tdcr")          # gravity -y in the base frame
    model = get_model("prbm", robot)
    rest = model.forward(model.rest_actuation())
    assert rest.tip_position[1] < -1e-3
    u = np.array([3.0, 0.2, 0.2, 0.2])
    soft = get_model("prbm", robot, gravity=False)
    x1 = soft.forward(u).tip_position[0]
    x2 = soft.forward(u, params={"bending_scale": 2.0}).tip_position[0]
    assert 0.3 * x1 < x2 < 0.6 * x1
    assert "bending_scale" in soft.parameters()


def test_tendon_displacements_match_cc_geometry_for_many_disks():
    robot = load_robot("seed001-tdcr")
    model = get_model("prbm", robot, gravity=False, disks_per_section=20)
    u = np.array([3.0, 0.2, 0.2, 0.2])
    shape = model.forward(u)
    dl = np.array(shape.info["tendon_displacements"])
    theta = (3.0 - 0.2) * 0.008 * robot.length / robot.backbone.bending_stiffness
    # CC geometry: dl_i = r theta cos(angle_i)
    expected = 0.008 * theta * np.cos([0.0, math.pi / 2, math.pi, 3 * math.pi / 2])
    assert np.allclose(dl, expected, atol=0.03 * abs(expected).max())


def test_clear_errors():
    robot = load_robot("seed001-tdcr")
    with pytest.raises(ModelInputError, match="pattern"):
        get_model("prbm", robot, pattern="5r")
    with pytest.raises(ModelInputError, match="disks_per_section"):
        get_model("prbm", robot, disks_per_section=0)
    model = get_model("prbm", robot)
    with pytest.raises(ModelInputError, match="tendon_1"):
        model.forward([20.0, 0.2, 0.2, 0.2])
    with pytest.raises(ModelInputError, match="unknown parameter"):
        model.forward(model.rest_actuation(), params={"stiffness": 1.0})
    with pytest.raises(ModelInputError, match="kind"):
        get_model("prbm", load_robot("seed004-tdqcr"))


def test_fully_constrained_tendons_match_cosserat_in_3d():
    """tendons="continuous" carries the Rucker-Webster tendon moments: out-of-plane bends converge
    to the Cosserat rod at second order (the twist-free joint split)."""
    robot = load_robot("seed001-tdcr")
    u = np.array([5.0, 3.0, 0.2, 0.2])
    ref = fully_constrained_tip(robot, u)
    errors = [np.linalg.norm(get_model("prbm", robot, gravity=False, disks_per_section=n, tendons="continuous",
                                       pattern="1r").forward(u).tip_position - ref) / robot.length for n in (10, 20)]
    assert errors[1] < 0.35 * errors[0] and errors[1] < 5e-4
    model = get_model("prbm", robot, gravity=False, disks_per_section=10, tendons="continuous")
    shape = model.forward(u)
    dl = np.array(shape.info["tendon_displacements"])
    assert dl[0] > 0 and dl[1] > 0 and dl[2] < 0 and dl[3] < 0
    with pytest.raises(ModelInputError, match="tendon path"):
        get_model("prbm", robot, tendons="helical")


def test_strongly_loaded_rod_returns_the_stable_branch():
    """A soft rod with a transverse tip force and tendons on both sides: Newton from the straight
    rod can converge to a folded, unstable equilibrium; the model must return the stable one the
    Cosserat rod finds."""
    from planner.validation.suites.prbm import rao_robot_description, rao_tension_sets

    robot = load_dict(rao_robot_description(0.1))
    u = rao_tension_sets(robot)[5]
    loads = Loads.tip(robot.length, force=(0.0, 0.5, 0.0))
    shape = get_model("prbm", robot, disks_per_section=10).forward(u, loads=loads)
    assert shape.info["stable"]
    ref = get_model("cosserat", robot, actuation="tension", gravity=False).forward(u, loads=loads).tip_position
    assert np.linalg.norm(shape.tip_position - ref) < 0.005 * robot.length


@pytest.mark.slow
def test_prbm_suite_quick_passes():
    from planner.validation import get_suite

    result = get_suite("prbm").run(quick=True)
    assert [c["name"] for c in result["cases"] if not c["pass"]] == []


@pytest.mark.slow
def test_bench_prbm_shape():
    from planner.bench import get_bench

    result = get_bench("prbm").run(repeats=3)
    assert result["bench"] == "prbm" and result["figures"] and result["ratios"]
    assert all(f["n"] >= 3 and f["median"] > 0 for f in result["figures"])
    assert any("cosserat" in r["name"] for r in result["ratios"])
