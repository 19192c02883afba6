"""No hidden assumptions in the diagnosis's nominal model: a description without tendon stiffness
is inextensible in pcc-statics (and says so), tendon_elasticity reaches any real compliance, and
the kernel's compliance derivative is the exact one."""

from __future__ import annotations

import numpy as np

from planner.diagnosis.report import text_report
from planner.fitting.kernels import PccKernel, series_stiffness
from robots.description import load_robot
from robots.effects import get_effect
from robots.effects.base import SampleContext
from robots.models import get_model
from robots.models.pcc_statics import RIGID_TENDON_STIFFNESS, description_assumptions


def test_missing_tendon_stiffness_is_an_inextensible_reported_assumption():
    robot = load_robot("seed001-tdcr")                    # no tendon stiffness in the description
    model = get_model("pcc-statics", robot, jit=False)
    assert np.all(model.tendon_stiffness_nominal() == RIGID_TENDON_STIFFNESS)
    assert model.eps <= 1.0 / RIGID_TENDON_STIFFNESS     # micrometre slack smoothing for a rigid tendon
    assert model.parameters()["tendon_stiffness"].lower <= 100.0   # a calibration still reaches real tendons
    what = [a["what"] for a in model.assumptions()]
    assert any(w.startswith("inextensible tendons") for w in what)
    assert all({"what", "why", "changes"} <= set(a) for a in model.assumptions())


def test_described_tendon_stiffness_changes_nothing():
    robot = load_robot("opencr-ftdcr-v4")                 # 7000 N/m described
    model = get_model("pcc-statics", robot, jit=False)
    assert model.eps == 2e-5
    assert np.allclose(model.tendon_stiffness_nominal(), 7000.0)
    assert not any(a["what"].startswith("inextensible") for a in description_assumptions(robot))


def test_series_compliance_reaches_a_real_tendon_from_rigid_and_from_described():
    assert np.isclose(series_stiffness(np.array([RIGID_TENDON_STIFFNESS]), 2e-4)[0], 1.0 / (2e-4 + 1e-6))
    assert np.isclose(series_stiffness(np.array([1e7]), 2e-4)[0], 1.0 / (2e-4 + 1e-7))   # issue 14's stiff case
    assert series_stiffness(np.array([3000.0]), -1.0)[0] == RIGID_TENDON_STIFFNESS      # capped at rigid
    u = np.zeros((4, 2))
    for described, lower in ((np.zeros(2), 0.0), (np.full(2, 1 / 3000.0), -0.9 / 3000.0)):
        ctx = SampleContext("displacement", u, np.arange(4.0), np.array([0]), np.zeros(2), np.full(2, 1e-3), 0.2,
                            tendon_compliance=described)
        spec = get_effect("tendon_elasticity").parameters(ctx)["compliance"]
        assert spec.nominal == 0.0 and np.isclose(spec.lower, lower) and spec.upper == 1e-3


def test_kernel_compliance_derivative_matches_finite_differences():
    robot = load_robot("seed001-tdcr")
    kernel = PccKernel(robot, "displacement", [robot.length / 2, robot.length])
    rng = np.random.default_rng(1)
    U = rng.uniform(0.0, 2e-3, (3, robot.n_tendons))
    values = {"stiffness_scale": np.ones(robot.n_sections), "tendon_compliance": 2e-4}
    out = kernel.evaluate(U, None, values, jacobian=True)
    h = 1e-8
    up = kernel.evaluate(U, None, {**values, "tendon_compliance": 2e-4 + h}).P
    dn = kernel.evaluate(U, None, {**values, "tendon_compliance": 2e-4 - h}).P
    fd = (up - dn) / (2 * h)
    assert np.allclose(out.dP["tendon_compliance"][..., 0], fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())


def test_text_report_lists_the_assumptions():
    a = {"what": "inextensible tendons", "why": "no stiffness given", "changes": "tendon_elasticity finds it"}
    lines = _minimal_report_lines([a])
    assert "  - inextensible tendons (no stiffness given); if wrong: tendon_elasticity finds it" in lines


def _minimal_report_lines(assumptions: list[dict]) -> list[str]:
    loc = {"by_marker": {}, "by_direction": {}, "by_mount": {}, "by_command": {"bins": []},
           "over_time": {"holds": {}}, "rigid_share": 0.0}
    d = {"model": {"kernel": "pcc-statics", "actuation": "displacement"}, "verdict": "no-gap", "verdict_reason": "",
         "split": {"how": "", "samples": {}},
         "baseline": {"noise_floor_m": 1e-4, "noise_floor_method": "holds", "noise_floor_samples": 1,
                      "noise_floor_how": "",
                      "declared_effects": [], "train_rmse_m": 1e-4, "val_rmse_m": 1e-4, "heldout_rmse_m": 1e-4,
                      "gap_ratio": 1.0, "lack_of_fit": {"p_value": 0.5}},
         "effects": [], "residual_rmse_m": 1e-4, "remaining": {"ratio_to_floor": 1.0}, "attainable_gap_closed_pct": 0,
         "localization": loc, "rig": {"delay_samples": 0.0},
         "coverage": {"rating": "good", "problems": [], "not_excited": []}, "candidates": [],
         "not_applicable": {}, "assumptions": assumptions}
    return text_report(d).splitlines()
