"""The QP fast path (solvers/qp.py): exactness against a reference bounded least-squares solver,
one OSQP object across solves, bounds honoured, and re-targeting a real model's tip."""

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from robots.description import load_robot
from robots.models import get_model
from solvers.errors import SolverError
from solvers.qp import CorrectionQP, QPBounds, correct


def test_matches_bounded_least_squares_and_keeps_one_osqp_object():
    rng = np.random.default_rng(1)
    qp = CorrectionQP(4, reg=0.0)
    solver = qp._solver
    for _ in range(50):
        J = rng.normal(size=(3, 4)) * 7.0
        e = rng.normal(size=3) * 1e-3
        lo = -np.abs(rng.normal(size=4)) * 5e-5
        hi = np.abs(rng.normal(size=4)) * 5e-5
        res = qp.solve(J, e, lo, hi)
        ref = lsq_linear(J, e, bounds=(lo, hi), method="bvls", tol=1e-14)
        assert np.all(res.du >= lo) and np.all(res.du <= hi)
        cost, ref_cost = np.linalg.norm(J @ res.du - e), np.linalg.norm(J @ ref.x - e)
        assert cost <= ref_cost + 1e-7 * np.linalg.norm(e)
    assert qp._solver is solver and qp.setups == 1 and qp.solves == 50


def test_unconstrained_solution_is_the_regularised_least_squares():
    rng = np.random.default_rng(2)
    J = rng.normal(size=(3, 5))
    e = rng.normal(size=3)
    qp = CorrectionQP(5, reg=1e-3)
    res = qp.solve(J, e, -np.full(5, 1e3), np.full(5, 1e3))
    s2 = np.mean(np.linalg.norm(J, axis=0) ** 2)
    exact = np.linalg.solve(J.T @ J + 1e-3 * s2 * np.eye(5), J.T @ e)
    assert np.allclose(res.du, exact, atol=1e-7)


def test_weights_ignore_free_axes():
    J = np.eye(3)[:, :2].copy()
    qp = CorrectionQP(2, reg=0.0)
    res = qp.solve(J, np.array([1.0, 2.0, 0.0]), -np.full(2, 10.0), np.full(2, 10.0), weights=[1, 0, 1])
    assert res.du[0] == pytest.approx(1.0, abs=1e-7) and abs(res.du[1]) < 1e-7


def _qp_cases():
    """The QPs of the tests above: (J, e, lower, upper, weights, reg)."""
    rng = np.random.default_rng(1)
    for _ in range(10):
        yield (rng.normal(size=(3, 4)) * 7.0, rng.normal(size=3) * 1e-3, -np.abs(rng.normal(size=4)) * 5e-5,
               np.abs(rng.normal(size=4)) * 5e-5, None, 0.0)
    rng = np.random.default_rng(2)
    yield rng.normal(size=(3, 5)), rng.normal(size=3), -np.full(5, 1e3), np.full(5, 1e3), None, 1e-3
    yield np.eye(3)[:, :2].copy(), np.array([1.0, 2.0, 0.0]), -np.full(2, 10.0), np.full(2, 10.0), [1, 0, 1], 0.0


def _qpsolvers_names():
    import qpsolvers

    return ["qpsolvers:osqp"] + [name for name in qpsolvers.available_solvers if name != "osqp"]


@pytest.mark.parametrize("qp_solver", _qpsolvers_names())
def test_qpsolvers_path_gives_the_kept_alive_osqp_solution(qp_solver):
    for J, e, lo, hi, w, reg in _qp_cases():
        kept = CorrectionQP(J.shape[1], reg=reg).solve(J, e, lo, hi, w)
        qp = CorrectionQP(J.shape[1], reg=reg, qp_solver=qp_solver)
        other = qp.solve(J, e, lo, hi, w)
        assert qp.setups == qp.solves == 1 and other.info["qpsolvers_solver"] == qp_solver.removeprefix("qpsolvers:")
        assert np.all(other.du >= lo) and np.all(other.du <= hi)
        assert np.allclose(other.du, kept.du, rtol=0.0, atol=1e-7 * max(np.abs(kept.du).max(), 1e-12)), qp_solver


def test_correct_through_qpsolvers_retargets_the_cc_tip_like_osqp():
    model = get_model("cc", load_robot("seed001-tdcr"))
    u = np.array([0.002, 0.001, -0.002, -0.001])
    target = model.tip(u) + np.array([5e-3, -2.5e-3, np.nan])
    lo, hi = model.actuator_bounds()
    kept = correct(model, u, target, QPBounds(lo, hi), iterations=3)
    other = correct(model, u, target, QPBounds(lo, hi), iterations=3, qp_solver="qpsolvers:osqp")
    assert np.allclose(other.u, kept.u, rtol=0.0, atol=1e-9) and other.error_after < 1e-6


def test_unknown_qp_solver_is_refused_with_the_available_ones():
    with pytest.raises(SolverError, match="available: osqp"):
        CorrectionQP(2, qp_solver="no-such-solver")


def test_bad_inputs_fail_with_a_clear_message():
    qp = CorrectionQP(2)
    with pytest.raises(SolverError, match="shape"):
        qp.solve(np.ones((3, 3)), np.ones(3), np.zeros(2), np.ones(2))
    with pytest.raises(SolverError, match="empty"):
        qp.solve(np.ones((3, 2)), np.ones(3), np.array([0.0, 1.0]), np.array([1.0, 0.0]))
    with pytest.raises(SolverError, match="NaN"):
        qp.solve(np.full((3, 2), np.nan), np.ones(3), np.zeros(2), np.ones(2))


@pytest.mark.parametrize("distance", [1e-3, 5e-3, 1e-2])
def test_correct_retargets_the_cc_tip(distance):
    model = get_model("cc", load_robot("seed001-tdcr"))
    u = np.array([0.002, 0.001, -0.002, -0.001])
    target = model.tip(u) + np.array([distance, -0.5 * distance, np.nan])  # z free, as the planner plans
    lo, hi = model.actuator_bounds()
    one = correct(model, u, target, QPBounds(lo, hi))
    three = correct(model, u, target, QPBounds(lo, hi), iterations=3)
    assert one.error_before == pytest.approx(np.hypot(distance, 0.5 * distance))
    assert one.error_after < 0.05 * one.error_before
    assert three.error_after < 1e-6 and three.error_after <= one.error_after


def test_correct_respects_step_bounds():
    model = get_model("cc", load_robot("seed001-tdcr"))
    u = np.zeros(4)
    lo, hi = model.actuator_bounds()
    bounds = QPBounds.from_rate(lo, hi, rate=0.01, dt=0.01)   # 0.1 mm per step
    res = correct(model, u, model.tip(u) + np.array([0.01, 0.0, np.nan]), bounds, iterations=3)
    assert np.all(np.abs(res.du) <= 1e-4 + 1e-12)
    assert res.error_after < res.error_before
