"""The independent dynamics engine (PyElastica) behind seed001-paths' tracking claim: a short
replay (a held tension set, seconds) against the product's statics; the six full paths run in the
slow ``seed001-paths`` suite test."""

import numpy as np
import pytest

from robots.description import load_robot
from robots.models import get_model

pytest.importorskip("elastica")


def test_held_tensions_settle_on_the_product_statics():
    from planner.validation.elastica_replay import replay

    robot = load_robot("seed001-tdcr")
    u = np.array([0.2, 2.0, 0.2, 0.2])
    out = replay(robot, np.array([0.0, 0.01]), np.stack([u, u]), settle=0.3)
    ref = get_model("cosserat", robot, actuation="tension").forward(u).tip_position
    assert out["settings"]["engine"] == "PyElastica"
    # the seed001 tracking target is 1 % of the 0.113 m diagonal; the static agreement must sit well inside it
    assert np.linalg.norm(out["tips"][-1][:2] - ref[:2]) < 0.003 * 0.113


def test_time_scale_compresses_the_series():
    from planner.validation.elastica_replay import replay

    robot = load_robot("seed001-tdcr")
    u = np.array([0.2, 0.2, 0.2, 0.2])
    out = replay(robot, np.array([0.0, 0.1]), np.stack([u, u]), settle=0.05, time_scale=10.0)
    assert out["settings"]["time_scale"] == 10.0
    dt = out["settings"]["dt_s"]
    assert out["steps"] == int(round(0.05 / dt)) + int(round(0.01 / dt))      # 0.1 s played in 0.01 s


def test_kelvin_voigt_step_solves_the_implicit_system():
    """The block-tridiagonal solve of the Kelvin-Voigt step equals a dense solve of the same system."""
    from scipy.spatial.transform import Rotation

    from planner.validation.elastica_replay import _release_kernels

    rng = np.random.default_rng(0)
    n = 6
    Q = np.stack([Rotation.random(random_state=i).as_matrix() for i in range(n)], axis=2)
    omega = rng.normal(size=(3, n))
    before = omega.copy()
    J = np.stack([np.diag([1.0, 1.0, 2.0]) * rng.uniform(1, 2) for _ in range(n)], axis=2)
    B = np.stack([np.diag([3.0, 3.0, 2.0]) * rng.uniform(1, 2) for _ in range(n - 1)], axis=2)
    lv = rng.uniform(0.5, 1.0, n - 1)
    tau, dt = 0.3, 0.7
    _release_kernels()[1](Q, omega, J, B, lv, tau, dt)
    m = 3 * (n - 1)
    A, rhs = np.zeros((m, m)), np.zeros(m)
    for e in range(1, n):
        R = Q[:, :, e].T
        Jw = R @ J[:, :, e] @ R.T
        A[3 * (e - 1):3 * e, 3 * (e - 1):3 * e] += Jw
        rhs[3 * (e - 1):3 * e] = Jw @ (R @ before[:, e])
    for j in range(n - 1):
        R = Q[:, :, j + 1].T
        D = dt * tau * R @ B[:, :, j] @ R.T / lv[j]
        hi = 3 * j
        A[hi:hi + 3, hi:hi + 3] += D
        if j > 0:
            lo = 3 * (j - 1)
            A[lo:lo + 3, lo:lo + 3] += D
            A[hi:hi + 3, lo:lo + 3] -= D
            A[lo:lo + 3, hi:hi + 3] -= D
    x = np.linalg.solve(A, rhs)
    want = np.stack([Q[:, :, e] @ x[3 * (e - 1):3 * e] for e in range(1, n)], axis=1)
    assert np.allclose(omega[:, 1:], want, atol=1e-12)
    assert np.array_equal(omega[:, 0], before[:, 0])            # the clamped element stays put


def test_release_settles_on_the_arc_of_a_tip_couple():
    """A tip couple bends a weightless rod into a circular arc (curvature M / EI): the settled
    release state must sit on it, also on a coarse mesh (a discrete rod holds a constant curvature)."""
    from planner.validation.elastica_replay import release

    robot = load_robot("sorosim-tpu-rod")
    bb, L = robot.backbone, robot.length
    EI = bb.youngs_modulus * np.pi * bb.outer_radius**4 / 4
    M = 0.02
    out = release(robot, [(L, np.zeros(3), np.array([M, 0.0, 0.0]))], np.zeros(3), 0.003, np.array([0.0]),
                  n_elem=11, dt=4e-5)
    k = M / EI
    arc = np.array([0.0, -(1 - np.cos(k * L)) / k, np.sin(k * L) / k])
    assert np.linalg.norm(out["positions"][0, 0] - arc) < 1e-3 * L
