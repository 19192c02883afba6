"""Registration of a model's base frame in the measurement frame, shared by calibration and
diagnosis: the closed-form Kabsch guess, markers placed through it, and the Jacobian columns of the
registration itself (rotation vector about the guess, translation, marker offsets along body axes).

A marker at arc length s with local offset ``o`` (body frame at s) is seen at
``R (p(s) + R_b(s) o) + t`` with ``R = rot(w) R0``; ``w`` is fitted about the Kabsch guess ``R0``.
Rotation vectors are :mod:`robots.models.so3`'s.
"""

from __future__ import annotations

import numpy as np

from robots.models.so3 import rotvec_to_matrix

ROTATION_STEP = 1e-7   # rad, central differences of the rotation vector (no model solve needed)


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


def fractional_delay(u: np.ndarray, delay: float, starts: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """The commands a tracker lagging by ``delay`` samples (0 to 1) pairs with each measurement: the
    pose of (1 - delay) u_k + delay u_(k-1) (linear interpolation along each trial, which starts
    from ``rest``). Fitted with the registration, a rig's timing misalignment is not taken for a
    slow response (creep)."""
    if delay == 0.0:
        return u
    prev = np.vstack([u[:1], u[:-1]])
    prev[np.asarray(starts, dtype=int)] = rest
    return (1.0 - delay) * u + delay * prev
