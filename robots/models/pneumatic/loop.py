"""A straightforward numpy implementation of the same discrete VC model, section by section with
4x4 homogeneous transforms (T_b T_sh T_tor, Appendix 2), the way the paper's MATLAB code is
described.

It exists for two reasons: it is the baseline the ``soft`` benchmark measures in the same run,
and it is an independent transcription of the equations the CasADi kernel
(:mod:`robots.models.pneumatic.kernel`) must reproduce to rounding error (tests compare them).
Loads use the same lumping onto nodes; base-frame loads use the same unknown tip orientation,
solved here by Newton's method with a finite-difference Jacobian.
"""

from __future__ import annotations

import math

import numpy as np

from robots.errors import ModelInputError
from robots.models.pneumatic.laws import ChamberLaw
from robots.models.pneumatic.section import SectionConstants
from robots.models.so3 import cross, matrix_to_rotvec, rotvec_to_matrix


def _hat(s: float, si: float, h: float) -> float:
    return max(0.0, 1.0 - abs(s - si) / h)


def _hat_integral(s: float, si: float, h: float) -> float:
    u = min(max((s - si) / h, -1.0), 1.0)
    return h * (0.5 * (u + 1.0) ** 2 if u < 0 else 1.0 - 0.5 * (1.0 - u) ** 2)


def node_loads(n: int, length: float, PB, PL, DB) -> tuple[np.ndarray, np.ndarray]:
    """(base, local) node wrenches (n+1, 6) from point loads (k, 7) and distributed loads (k, 8)."""
    h = length / n
    base = np.zeros((n + 1, 6))
    local = np.zeros((n + 1, 6))
    for i in range(n + 1):
        si = i * h
        for row in PB:
            base[i] += _hat(row[0], si, h) * np.asarray(row[1:7])
        for row in DB:
            base[i] += (_hat_integral(row[1], si, h) - _hat_integral(row[0], si, h)) * np.asarray(row[2:8])
        for row in PL:
            local[i] += _hat(row[0], si, h) * np.asarray(row[1:7])
    return base, local


class LoopModel:
    """Tip-to-base recursion with plain numpy per section."""

    def __init__(self, sc: SectionConstants, law: ChamberLaw, n: int) -> None:
        self.sc, self.law, self.n = sc, law, n

    def _stretch(self, sigma: np.ndarray, E: float) -> np.ndarray:
        if self.law.name == "hooke":        # eq. (4) in closed form, as anyone would write it
            return 1.0 + sigma / E
        return self.law.stretch(sigma, E)

    def sweep(self, p, E, nu, base, local, omega):
        """One tip-to-base pass: relative transforms T_i (frame i -> i+1), node wrenches, g."""
        sc, n = self.sc, self.n
        p = np.asarray(p, dtype=float)
        xi0 = sc.length / n
        G = E / (2.0 * (1.0 + nu))
        Rtip = rotvec_to_matrix(omega, small=1e-10)
        m_act = sc.actuation_moment(p)
        kb_inv = np.linalg.inv(E * sc.bending)
        Q = np.eye(3)
        F = local[n, :3] + Q.T @ Rtip.T @ base[n, :3]
        M = local[n, 3:] + Q.T @ Rtip.T @ base[n, 3:]
        T = [None] * n
        wrench = [None] * (n + 1)
        wrench[n] = np.concatenate((F, M))
        extra = [None] * n
        for i in range(n - 1, -1, -1):
            sigma = sc.stress_factor * p + F[2] / sc.area
            lam = self._stretch(sigma, E)
            ds = xi0 * float(sc.weights @ lam)
            Mt = M + cross((0.0, 0.0, ds / 2.0), F) + m_act
            kxy = kb_inv @ Mt[:2]
            w = np.array([kxy[0] * ds, kxy[1] * ds, 0.0])
            theta = math.hypot(w[0], w[1])
            Rb = rotvec_to_matrix(w, small=1e-10)
            if theta < 1e-10:
                rho = np.array([0.0, 0.0, ds])
            else:
                direction = np.array([w[1], -w[0], 0.0]) / theta
                rho = ds * ((1.0 - math.cos(theta)) / theta * direction + np.array([0.0, 0.0, math.sin(theta) / theta]))
            Tb = np.eye(4)
            Tb[:3, :3], Tb[:3, 3] = Rb, rho
            Tsh = np.eye(4)
            Tsh[:3, 3] = sc.shear_form_factor * xi0 / (sc.area * G) * np.array([F[0], F[1], 0.0])
            alpha = Mt[2] * xi0 / (G * sc.polar)
            Ttor = np.eye(4)
            Ttor[:3, :3] = rotvec_to_matrix(np.array([0.0, 0.0, alpha]), small=1e-10)
            Ti = Tb @ Tsh @ Ttor
            R, r = Ti[:3, :3], Ti[:3, 3]
            F = R @ F
            M = R @ M + cross(r, F)
            Q = Q @ R.T
            F = F + local[i, :3] + Q.T @ Rtip.T @ base[i, :3]
            M = M + local[i, 3:] + Q.T @ Rtip.T @ base[i, 3:]
            T[i] = Ti
            wrench[i] = np.concatenate((F, M))
            extra[i] = (kxy, alpha / xi0, ds, lam)
        g = matrix_to_rotvec(Rtip @ Q)
        return T, wrench, extra, g, Q, m_act

    def forward(self, p, E, nu, PB=(), PL=(), DB=(), tol: float = 1e-13, max_iter: int = 50) -> dict:
        """Shape for pressures ``p`` and loads (same row layout as the kernel)."""
        sc, n = self.sc, self.n
        base, local = node_loads(n, sc.length, PB, PL, DB)
        omega = np.zeros(3)
        if np.any(base):
            T, _, _, g, Q, _ = self.sweep(p, E, nu, base, local, omega)
            omega = matrix_to_rotvec(Q.T)
            for _ in range(max_iter):
                T, wrench, extra, g, Q, m_act = self.sweep(p, E, nu, base, local, omega)
                gn = float(np.linalg.norm(g))
                if gn <= tol:
                    break
                J = np.zeros((3, 3))
                h = 1e-7
                for k in range(3):
                    d = omega.copy()
                    d[k] += h
                    J[:, k] = (self.sweep(p, E, nu, base, local, d)[3] - g) / h
                step = np.linalg.lstsq(J, g, rcond=None)[0]
                t = 1.0
                while t > 1e-4:   # backtrack until the residual decreases
                    if np.linalg.norm(self.sweep(p, E, nu, base, local, omega - t * step)[3]) < gn:
                        break
                    t *= 0.5
                omega = omega - t * step
            else:
                raise ModelInputError("loop model: tip orientation did not converge")
        T, wrench, extra, g, Q, m_act = self.sweep(p, E, nu, base, local, omega)
        # chain from the base (eq. 19)
        Tk = np.eye(4)
        pos = [Tk[:3, 3].copy()]
        rot = [Tk[:3, :3].copy()]
        forces = [wrench[0][:3]]
        moments = [wrench[0][3:] + m_act]
        for i in range(n):
            Tk = Tk @ T[i]
            pos.append(Tk[:3, 3].copy())
            rot.append(Tk[:3, :3].copy())
            forces.append(Tk[:3, :3] @ wrench[i + 1][:3])
            moments.append(Tk[:3, :3] @ (wrench[i + 1][3:] + m_act))
        return {"positions": np.array(pos), "rotations": np.array(rot), "forces": np.array(forces),
                "moments": np.array(moments),
                "curvature": np.array([[*e[0], e[1]] for e in extra]),
                "ds": np.array([e[2] for e in extra]), "stretch": np.array([e[3] for e in extra]), "g": g}
