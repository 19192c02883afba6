"""Rotation helpers shared by the models, calibration and diagnosis: skew matrix, cross product,
rotation vector <-> matrix (exponential and logarithm of SO(3)).

One home so the formulas are written once; each keeps the exact floating-point expression its
callers used before (the ``small`` threshold included), so results do not move by a rounding.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np


def skew(w: Any) -> np.ndarray:
    """The 3x3 matrix K with K v = w x v."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def cross(a: Any, b: Any) -> np.ndarray:
    """Cross product along the last axis with broadcasting (np.cross is slow on small arrays)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.ndim == 1 and b.ndim == 1:
        return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def cross_sx(a: Any, b: Any) -> Any:
    """The same cross product on CasADi expressions (3-vectors)."""
    return ca.vertcat(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def rotvec_to_matrix(w: Any, small: float = 1e-8) -> np.ndarray:
    """Rodrigues' formula: the rotation matrix of rotation vector ``w``; below angle ``small`` the
    second-order series I + K + K^2/2."""
    w = np.asarray(w, dtype=float)
    th = float(np.linalg.norm(w))
    K = skew(w)
    if th < small:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / th**2 * K @ K


def rotvec_to_matrix_batch(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for a batch of rotation vectors (N, 3) -> (N, 3, 3)."""
    th = np.linalg.norm(w, axis=1)
    K = np.zeros((w.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    small = th < 1e-8
    a = np.where(small, 1.0, np.sin(th) / np.where(small, 1.0, th))
    b = np.where(small, 0.5, (1 - np.cos(th)) / np.where(small, 1.0, th) ** 2)
    return np.eye(3)[None] + a[:, None, None] * K + b[:, None, None] * (K @ K)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix, robust near 0 and pi."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    th = float(np.arccos(c))
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-8:
        return 0.5 * v
    if np.pi - th < 1e-6:
        w, V = np.linalg.eigh(0.5 * (R + R.T))
        axis = V[:, int(np.argmax(w))]
        return th * axis * (1.0 if axis @ v >= 0 else -1.0)
    return th / (2.0 * np.sin(th)) * v
