"""Registration of a model's base frame in the measurement frame, shared by calibration and
diagnosis: the closed-form Kabsch guess, markers placed through it, and the Jacobian columns of the
registration itself (rotation vector about the guess, translation, marker offsets along body axes).

A marker at arc length s with local offset ``o`` (body frame at s) is seen at
``R (p(s) + R_b(s) o) + t`` with ``R = rot(w) R0``; ``w`` is fitted about the Kabsch guess ``R0``.
"""

from __future__ import annotations

import math

import numpy as np

ROTATION_STEP = 1e-7   # rad, central differences of the rotation vector (no model solve needed)


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    w = np.asarray(w, dtype=float)
    th = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / th**2 * K @ K


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    c = max(-1.0, min(1.0, (np.trace(R) - 1) / 2))
    th = math.acos(c)
    if th < 1e-9:
        return np.zeros(3)
    if abs(th - math.pi) < 1e-6:
        w, V = np.linalg.eigh((R + R.T) / 2)
        return V[:, np.argmax(w)] * th
    return th / (2 * math.sin(th)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def kabsch(model_pts: np.ndarray, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Proper rotation R and translation t minimising |R x + t - y|^2 over point pairs."""
    mx, my = model_pts.mean(axis=0), measured.mean(axis=0)
    C = (measured - my).T @ (model_pts - mx)
    U, _, Vt = np.linalg.svd(C)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = U @ np.diag([1.0, 1.0, d]) @ Vt
    return R, my - R @ mx


def place_markers(P: np.ndarray, R: np.ndarray, local: np.ndarray, rotation: np.ndarray,
                  translation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Markers in the base frame (``body``) and in the measurement frame, (N, M, 3) each, from the
    backbone positions ``P`` (N, M, 3) and frames ``R`` (N, M, 3, 3) at the markers' arc lengths and
    their local offsets ``local`` (M, 3)."""
    body = P + np.einsum("nmab,mb->nma", R, local)
    return body, body @ rotation.T + translation


def through_registration(rotation: np.ndarray, dP: np.ndarray, dR: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Marker derivatives (N, M, 3, k) in the measurement frame from backbone derivatives at the
    markers, ``dP`` (N, M, 3, k) and ``dR`` (N, M, 3, 3, k)."""
    dbody = dP + np.einsum("nmabk,mb->nmak", dR, local)
    return np.einsum("ab,nmbk->nmak", rotation, dbody)


def registration_columns(body: np.ndarray, R: np.ndarray, w: np.ndarray, R0: np.ndarray, rotation: np.ndarray,
                         axes: list[int]) -> list[np.ndarray]:
    """Jacobian columns (N, M, 3, k) of the markers with respect to the rotation vector ``w``
    (central differences of the registration alone), the translation, and each marker's offset
    along the body ``axes`` at its arc length (none when ``axes`` is empty)."""
    N, M = body.shape[:2]
    w = np.asarray(w, dtype=float)
    Jr = np.empty((N, M, 3, 3))
    for k in range(3):
        h = np.zeros(3)
        h[k] = ROTATION_STEP
        Rp = rotvec_to_matrix(w + h) @ R0
        Rm = rotvec_to_matrix(w - h) @ R0
        Jr[..., k] = (body @ Rp.T - body @ Rm.T) / (2 * ROTATION_STEP)
    cols = [Jr, np.broadcast_to(np.eye(3), (N, M, 3, 3))]
    if axes:
        Jd = np.zeros((N, M, 3, M * len(axes)))
        frame = np.einsum("ab,nmbc->nmac", rotation, R)          # registration * body axes
        for j in range(M):
            for q, a in enumerate(axes):
                Jd[:, j, :, j * len(axes) + q] = frame[:, j, :, a]
        cols.append(Jd)
    return cols
