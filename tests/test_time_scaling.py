"""TOPPRA time parametrisation: limits hold on every sample, durations are honoured, infeasible
requests say how fast the path can go."""

import numpy as np
import pytest

from solvers.errors import InfeasibleError
from solvers.time_scaling import time_parametrize

S = np.linspace(0.0, 1.0, 101)
Q = np.column_stack([0.01 * np.sin(2 * np.pi * S), 0.01 * (1 - np.cos(2 * np.pi * S))])
V, A = np.array([0.01, 0.02]), np.array([0.05, 0.05])


def test_time_optimal_respects_limits():
    law = time_parametrize(S, Q, V, A, rate=200.0)
    assert np.all(np.abs(law.qd) <= V * (1 + 1e-6))
    assert np.all(np.abs(law.qdd) <= A * (1 + 1e-6))
    fd = np.diff(law.q, axis=0) / np.diff(law.t)[:, None]
    assert np.all(np.abs(fd) <= V * (1 + 1e-6))
    # time-optimal: some limit is active somewhere
    assert max(np.max(np.abs(law.qd) / V), np.max(np.abs(law.qdd) / A)) > 0.95
    np.testing.assert_allclose(law.q[0], Q[0], atol=1e-12)
    np.testing.assert_allclose(law.q[-1], Q[-1], atol=1e-9)


def test_requested_duration_is_met_and_uniform():
    law = time_parametrize(S, Q, V, A, duration=30.0, rate=100.0)
    assert law.duration == pytest.approx(30.0, rel=1e-9)
    assert len(law.t) == 3001
    speed = np.gradient(law.s, law.t)
    # capped path speed: flat in the middle of the motion
    mid = speed[len(speed) // 4: 3 * len(speed) // 4]
    assert mid.max() - mid.min() < 0.05 * mid.max()


def test_too_short_duration_reports_fastest():
    fastest = time_parametrize(S, Q, V, A).duration
    with pytest.raises(InfeasibleError) as err:
        time_parametrize(S, Q, V, A, duration=0.5 * fastest)
    assert err.value.constraint == "duration"
    assert err.value.closest["duration_s"] == pytest.approx(fastest, rel=1e-3)


def test_coordinates_of_very_different_ranges():
    # a 0.7 mm stroke beside 1e-16 noise once made toppra find no time law at all
    s = np.linspace(0.0, 1.0, 101)
    rng = np.random.default_rng(0)
    q = np.column_stack([7e-4 * s + 1e-6 * s**2, 1e-16 * rng.normal(size=s.size), -7e-4 * s])
    law = time_parametrize(s, q, [0.01] * 3, [0.1] * 3)
    assert law.duration > 0
    assert np.all(np.abs(law.qd[:, 0]) <= 0.01 * (1 + 1e-6))
    np.testing.assert_allclose(law.q[-1, 0], q[-1, 0], rtol=1e-9)


def test_a_corner_is_passed_at_rest_and_never_cut():
    """An L-shaped actuator path (a kink at s = 0.5): with the corner as a break the law stops there,
    every sample stays within the limits and on the two straight legs (a single spline through
    the kink would round it off)."""
    s = np.linspace(0.0, 1.0, 41)
    leg = np.minimum(s, 0.5)
    q = np.column_stack([0.02 * leg, 0.02 * np.maximum(s - 0.5, 0.0)])
    law = time_parametrize(s, q, [0.01, 0.01], [0.02, 0.02], breaks=[0.5], rate=500.0)
    corner = int(np.argmin(np.abs(law.s - 0.5)))
    assert np.max(np.abs(law.qd[corner])) < 2e-4 and law.s[corner] == pytest.approx(0.5, abs=1e-3)
    assert np.all(np.abs(law.qd) <= 0.01 * (1 + 1e-6)) and np.all(np.abs(law.qdd) <= 0.02 * (1 + 1e-6))
    # on the legs: one coordinate moves at a time
    assert np.max(np.minimum(np.abs(law.q[:, 0] - 0.01), np.abs(law.q[:, 1]))) < 1e-9
    with pytest.raises(ValueError, match="not a grid point"):
        time_parametrize(s, q, [0.01, 0.01], [0.02, 0.02], breaks=[0.501])
    # a requested duration is shared by the pieces
    slow = time_parametrize(s, q, [0.01, 0.01], [0.02, 0.02], breaks=[0.5], duration=10.0)
    assert slow.duration == pytest.approx(10.0, rel=1e-9)
    assert slow.s[np.searchsorted(slow.t, 5.0)] == pytest.approx(0.5, abs=0.02)
