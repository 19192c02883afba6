"""The rotation helpers of robots.models.so3: the exponential and logarithm invert each other,
the batch and single forms agree, the cross product is the usual one."""

import math

import numpy as np
import pytest

from robots.models.so3 import cross, matrix_to_rotvec, rotvec_to_matrix, rotvec_to_matrix_batch, skew

RNG = np.random.default_rng(7)


def test_skew_is_the_cross_product_matrix():
    a, b = RNG.normal(size=3), RNG.normal(size=3)
    assert np.allclose(skew(a) @ b, np.cross(a, b), atol=1e-15)
    assert np.array_equal(cross(a, b), cross(a[None], b[None])[0])
    A, B = RNG.normal(size=(4, 5, 3)), RNG.normal(size=(4, 5, 3))
    assert np.allclose(cross(A, B), np.cross(A, B), atol=1e-15)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-3, 0.7, 2.5, math.pi - 1e-7])
def test_exp_and_log_invert_each_other(angle):
    axis = RNG.normal(size=3)
    w = angle * axis / np.linalg.norm(axis)
    R = rotvec_to_matrix(w)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(matrix_to_rotvec(R), w, atol=1e-6 if angle > 3 else 1e-12)
    assert np.allclose(rotvec_to_matrix_batch(w[None])[0], R, atol=1e-15)
