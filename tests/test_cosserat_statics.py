"""Cosserat statics, each check against something the model was not built from."""

import numpy as np
import pytest

from planner.validation.suites import cosserat_statics as checks
from robots.description import load_robot
from robots.errors import ModelInputError
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.loads import Loads, PointLoad


@pytest.fixture(scope="module")
def tdcr():
    return get_model("cosserat", load_robot("seed001-tdcr"))


def test_kirchhoff_is_exactly_constant_curvature():
    assert checks.cc_agreement(sets=3) < 1e-6


def test_collocation_matches_scipy_shooting():
    assert checks.shooting_agreement(sets=2) < 1e-6


@pytest.mark.slow
def test_collocation_matches_scipy_shooting_50_sets():
    assert checks.shooting_agreement(sets=50) < 1e-6


def test_default_discretisation_below_a_micrometre():
    assert checks.default_error() < 1e-6  # m, i.e. 1e-3 mm


def test_convergence_with_refinement():
    rows = checks.convergence_table(degrees=(1,))
    errors = [r["tip_error_mm"] for r in rows]
    assert errors[0] > errors[1] > errors[2]  # first-order scheme converges with refinement


def test_inverse_roundtrip_and_bounds():
    inv = checks.inverse_roundtrip(targets=4)
    assert inv["ok"] == inv["targets"]
    assert inv["worst_m"] < 1e-6
    assert inv["min_tension"] >= inv["preload"] - 1e-12 and inv["max_tension"] <= inv["limit"] + 1e-12


def test_gravity_sags_the_unactuated_rod(tdcr):
    lo, _ = tdcr.actuator_bounds()
    tip = tdcr.tip(lo)
    assert tip[1] < -1e-3  # gravity is -y for seed001-tdcr
    # Euler-Bernoulli estimate of the weight of rod + disks gives the order of magnitude
    assert abs(tip[1]) < 0.02


def test_tip_load_matches_small_deflection_beam():
    robot = load_robot("sorosim-steel-rod")
    model = get_model("cosserat", robot, gravity=False)
    F = 1e-3  # N, small: linear theory holds
    tip = model.tip([], loads=Loads.tip(robot.length, force=(F, 0, 0)))
    expected = F * robot.length**3 / (3 * robot.backbone.bending_stiffness)
    assert tip[0] == pytest.approx(expected, rel=2e-3)


def test_compressible_backbone_shortens_under_tension():
    robot = load_robot("seed000-hose")
    full = get_model("cosserat", robot, actuation="tension", gravity=False)
    stiff = get_model("cosserat", robot, actuation="tension", gravity=False, variant="kirchhoff")
    tau = np.full(6, 100.0)
    assert full.tip(tau)[2] < robot.length - 0.01  # tens of mm of axial compression
    assert stiff.tip(tau)[2] == pytest.approx(robot.length, abs=1e-9)


def test_tendon_displacements_match_geometry_for_pure_bending():
    robot = load_robot("seed001-tdcr")
    model = get_model("cosserat", robot, variant="kirchhoff", gravity=False)
    tau = np.array([0.2, 2.0, 0.2, 0.2])
    dl = np.array(model.forward(tau).info["tendon_displacements"])
    assert dl[1] > 0 > dl[3] and dl[1] == pytest.approx(-dl[3], rel=1e-9)


def test_unreachable_target_reports_distance(tdcr):
    res = tdcr.inverse(TipTarget([0.3, 0.0, 0.0], free_axes=(2,)))
    assert res.status == "unreachable" and res.tip_error > 0.05
    assert "mm from the target" in res.message
    lo, hi = tdcr.actuator_bounds()
    assert np.all(res.actuation >= lo) and np.all(res.actuation <= hi)


def test_point_load_anywhere_and_follower_free():
    robot = load_robot("sorosim-tpu-rod")
    model = get_model("cosserat", robot, gravity=False)
    mid = model.tip([], loads=Loads(points=(PointLoad(0.2, (0.0, 0.05, 0.0)),)))
    tip = model.tip([], loads=Loads(points=(PointLoad(0.4, (0.0, 0.05, 0.0)),)))
    assert 0 < mid[1] < tip[1]


@pytest.mark.parametrize("tensions, match", [
    ([1.0, 1.0], "expected 4 tension values"),
    ([1.0, -1.0, 1.0, 1.0], r"tendon_2 is -1 N, allowed range is \[0.2, 9\] N"),
    ([1.0, 1.0, 99.0, 1.0], r"tendon_3 is 99 N, allowed range"),
    ([1.0, float("nan"), 1.0, 1.0], "tendon_2 is nan"),
])
def test_bad_tensions(tdcr, tensions, match):
    with pytest.raises(ModelInputError, match=match):
        tdcr.forward(tensions)


def test_load_outside_rod(tdcr):
    with pytest.raises(ModelInputError, match=r"outside the body \[0, 0.227\] m"):
        tdcr.forward([0.2] * 4, loads=Loads(points=(PointLoad(0.5, (0, 0, 1.0)),)))


def test_sorosim_statics_spread_shapes(shared):
    """20 shapes per rod drawn across all 500 (not the first 20), each within the suite's max target."""
    from planner.validation.suites.sorosim_statics import TARGET_MAX, rod_errors, shape_indices
    for rod in ("steel", "tpu"):
        assert shape_indices(rod, 20)[-1] == 499
        errors, L = rod_errors(rod, limit=20)
        assert 100 * errors.max() / L <= TARGET_MAX


def test_sorosim_statics_worst_steel_shape_is_rounding(shared):
    """Steel shape 199, the one over target: its loads moved within their printed rounding bring it
    well inside the target (the explanation the suite reports)."""
    from planner.validation.suites.sorosim_statics import TARGET_MAX, rod_errors, rounding_check
    errors, L = rod_errors("steel", indices=[199])
    assert 100 * errors[0] / L > TARGET_MAX
    assert rounding_check("steel", 199) < 0.5 * TARGET_MAX


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="steel shape 199 of 500 sits at 0.1005 % (target 0.1 %): the reference "
                   "prints its loads to 4 decimals and within that rounding the shape reaches ~0.04 %; the product "
                   "is converged in its own discretisation there")
def test_sorosim_statics_full(shared):
    from planner.validation.suites.sorosim_statics import run
    result = run()
    assert result["pass"], [c for c in result["cases"] if not c["pass"]]


@pytest.mark.slow
def test_sorosim_statics_full_tpu_and_means(shared):
    from planner.validation.suites.sorosim_statics import run
    result = run()
    by_name = {c["name"]: c for c in result["cases"]}
    assert all(by_name[n]["pass"] for n in by_name if n != "steel rod: max position error")


def test_sqp_inverse_matches_ipopt_nlp(capfd):
    """The fast SQP and one IPOPT NLP over all unknowns find the same minimum-effort tensions."""
    robot = load_robot("seed001-tdcr")
    sqp, nlp = get_model("cosserat", robot), get_model("cosserat", robot)
    for tip in ([-0.03, 0.05, 0.0], [0.02, -0.01, 0.0]):
        a = sqp.inverse(TipTarget(tip, free_axes=(2,)))
        b = nlp.inverse(TipTarget(tip, free_axes=(2,)), method="ipopt")
        assert a.status == b.status == "ok"
        np.testing.assert_allclose(a.actuation, b.actuation, atol=1e-6)
    assert "Ipopt" not in capfd.readouterr().out  # no banner on stdout (it would break --json)
