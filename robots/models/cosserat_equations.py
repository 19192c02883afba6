"""The Cosserat rod with Rucker-Webster tendon coupling, written once as symbolic residuals.

Formulation (seed 001 eqs. 1-16, Rucker & Webster 2011, in the equivalent *total cross-section
wrench* form): n and m are the internal force and moment of the whole cross-section, backbone
plus the tendons running through it, in the base frame. Then only external loads appear in the
equilibrium equations,

    p' = R v,   R' = R [u]x,   n' = -f_ext - rho A g,   m' = -p' x n - l_ext,

and the tendons enter through the constitutive relation, as algebraic equations in the body-frame
strains v, u (no matrix inverse, symbolic or numeric):

    R^T n = K_se (v - e3) + sum_i tau_i t_i,    R^T m = K_bt u + sum_i tau_i r_i x t_i,
    t_i = (v + u x r_i + r_i') / |v + u x r_i + r_i'|     (unit tangent of tendon i, body frame)

summed over the tendons present at s. The total wrench is continuous where a tendon terminates
(its pull on the last disk is internal), and jumps only at external point loads and disk weights.
The Kirchhoff variant fixes v = e3 and drops the force relation (n is then a reaction).

Everything is non-dimensionalised with the rod length L0 and the bending stiffness EI0 of the
first section (force F0 = EI0 / L0^2, moment M0 = EI0 / L0): s~ = s/L0, p~ = p/L0, n~ = n/F0,
m~ = m/M0, u~ = u L0. Parameters stay in SI units; the scaling lives in this module only.

State y = [p~ (3), quaternion h (4), n~ (3), m~ (3), (displacement actuation: tau~ (n_t),
tendon lengths l~ (n_t))]; algebraic z = [v (3), u~ (3)] or [u~ (3)] for Kirchhoff.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


def quat_to_rot(h):
    """Rotation matrix of a (not necessarily unit) quaternion h = (w, x, y, z): a proper rotation
    for any h != 0, so quaternion-norm drift in the discretisation does not distort the frame."""
    w, x, y, z = h[0], h[1], h[2], h[3]
    s = 2.0 / (w * w + x * x + y * y + z * z)
    return ca.vertcat(
        ca.horzcat(1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)),
        ca.horzcat(s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)),
        ca.horzcat(s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)),
    )


def quat_to_rot_np(h: np.ndarray) -> np.ndarray:
    """Vectorised numpy version of :func:`quat_to_rot` for (N, 4) -> (N, 3, 3)."""
    h = np.atleast_2d(h)
    w, x, y, z = h.T
    s = 2.0 / np.sum(h * h, axis=1)
    R = np.empty((h.shape[0], 3, 3))
    R[:, 0, 0] = 1 - s * (y * y + z * z)
    R[:, 0, 1] = s * (x * y - w * z)
    R[:, 0, 2] = s * (x * z + w * y)
    R[:, 1, 0] = s * (x * y + w * z)
    R[:, 1, 1] = 1 - s * (x * x + z * z)
    R[:, 1, 2] = s * (y * z - w * x)
    R[:, 2, 0] = s * (x * z - w * y)
    R[:, 2, 1] = s * (y * z + w * x)
    R[:, 2, 2] = 1 - s * (x * x + y * y)
    return R


def rot_to_quat_np(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (N, 4) unit quaternions (w >= 0 branch, Shepperd's method)."""
    R = np.atleast_3d(R) if R.ndim == 3 else R[None]
    out = np.empty((R.shape[0], 4))
    for k, M in enumerate(R):
        tr = np.trace(M)
        if tr > 0:
            S = np.sqrt(tr + 1.0) * 2
            q = [0.25 * S, (M[2, 1] - M[1, 2]) / S, (M[0, 2] - M[2, 0]) / S, (M[1, 0] - M[0, 1]) / S]
        elif M[0, 0] > M[1, 1] and M[0, 0] > M[2, 2]:
            S = np.sqrt(1.0 + M[0, 0] - M[1, 1] - M[2, 2]) * 2
            q = [(M[2, 1] - M[1, 2]) / S, 0.25 * S, (M[0, 1] + M[1, 0]) / S, (M[0, 2] + M[2, 0]) / S]
        elif M[1, 1] > M[2, 2]:
            S = np.sqrt(1.0 + M[1, 1] - M[0, 0] - M[2, 2]) * 2
            q = [(M[0, 2] - M[2, 0]) / S, (M[0, 1] + M[1, 0]) / S, 0.25 * S, (M[1, 2] + M[2, 1]) / S]
        else:
            S = np.sqrt(1.0 + M[2, 2] - M[0, 0] - M[1, 1]) * 2
            q = [(M[1, 0] - M[0, 1]) / S, (M[0, 2] + M[2, 0]) / S, (M[1, 2] + M[2, 1]) / S, 0.25 * S]
        q = np.array(q)
        out[k] = q if q[0] >= 0 else -q
    return out


@dataclass(frozen=True)
class Scales:
    length: float        # L0, m
    stiffness: float     # EI0, N m^2

    @property
    def force(self) -> float:
        return self.stiffness / self.length**2

    @property
    def moment(self) -> float:
        return self.stiffness / self.length


@dataclass(frozen=True)
class RodLayout:
    """Sizes of the state and algebraic vectors."""

    n_tendons: int
    kirchhoff: bool
    displacement: bool

    @property
    def ny(self) -> int:
        return 13 + (2 * self.n_tendons if self.displacement else 0)

    @property
    def nz(self) -> int:
        return 3 if self.kirchhoff else 6

    def tension_slice(self) -> slice:
        return slice(13, 13 + self.n_tendons)

    def length_slice(self) -> slice:
        return slice(13 + self.n_tendons, 13 + 2 * self.n_tendons)


class RodEquations:
    """f (ODE) and g (algebraic) of the rod on one interval, as functions of the interval
    parameter vector q = [tau~ * active (n_t), active (n_t), EIx, EIy, GJ (/EI0), EA, GAx, GAy (/F0),
    distributed force (/ (F0/L0)) (3), distributed moment (/ (M0/L0)) (3), r~ (n_t), theta (n_t),
    twist * L0 (n_t)]."""

    def __init__(self, layout: RodLayout):
        self.layout = layout
        n = layout.n_tendons
        self.q_size = 2 * n + 6 + 6 + 3 * n

    def unpack_q(self, q):
        n = self.layout.n_tendons
        k = 0

        def take(m):
            nonlocal k
            out = q[k:k + m]
            k += m
            return out

        return {"tau": take(n), "active": take(n), "bend": take(3), "axial": take(3), "fdist": take(3),
                "ldist": take(3), "r": take(n), "theta": take(n), "twist": take(n)}

    def tendon_geometry(self, s, Q, i):
        """Routing r_i(s~) and its derivative d r_i / d s~ in the body frame (dimensionless)."""
        phase = Q["theta"][i] + Q["twist"][i] * s
        r = Q["r"][i] * ca.vertcat(ca.cos(phase), ca.sin(phase), 0)
        dr = Q["r"][i] * Q["twist"][i] * ca.vertcat(-ca.sin(phase), ca.cos(phase), 0)
        return r, dr

    def strains(self, z):
        if self.layout.kirchhoff:
            return ca.DM([0, 0, 1]), z[0:3]
        return z[0:3], z[3:6]

    def tendon_tension(self, y, Q, i):
        """Dimensionless tension of tendon i on this interval (0 where it is not present)."""
        if self.layout.displacement:
            return y[self.layout.tension_slice()][i] * Q["active"][i]
        return Q["tau"][i]

    def f(self, y, z, s, q):
        Q = self.unpack_q(q)
        h, n = y[3:7], y[7:10]
        R = quat_to_rot(h)
        v, u = self.strains(z)
        dp = R @ v
        hv = h[1:4]
        dh = 0.5 * ca.vertcat(-ca.dot(hv, u), h[0] * u + ca.cross(hv, u))
        dn = -Q["fdist"]
        dm = -ca.cross(dp, n) - Q["ldist"]
        parts = [dp, dh, dn, dm]
        if self.layout.displacement:
            lengths = []
            for i in range(self.layout.n_tendons):
                r, dr = self.tendon_geometry(s, Q, i)
                lengths.append(Q["active"][i] * ca.norm_2(v + ca.cross(u, r) + dr))
            parts += [ca.DM.zeros(self.layout.n_tendons), ca.vertcat(*lengths)]
        return ca.vertcat(*parts)

    def g(self, y, z, s, q):
        """Constitutive relation in strain units: strain minus compliance times the backbone's
        share of the cross-section wrench (stiffnesses are diagonal, so this is a division, not an
        inverse). Residuals of order 1e-16 then mean what they say whatever the stiffness."""
        Q = self.unpack_q(q)
        R = quat_to_rot(y[3:7])
        nb = R.T @ y[7:10]
        mb = R.T @ y[10:13]
        v, u = self.strains(z)
        for i in range(self.layout.n_tendons):
            r, dr = self.tendon_geometry(s, Q, i)
            t_raw = v + ca.cross(u, r) + dr
            t = t_raw / ca.norm_2(t_raw)
            tau = self.tendon_tension(y, Q, i)
            nb = nb - tau * t
            mb = mb - tau * ca.cross(r, t)
        moment = u - ca.vertcat(mb[0] / Q["bend"][0], mb[1] / Q["bend"][1], mb[2] / Q["bend"][2])
        if self.layout.kirchhoff:
            return moment
        force = v - ca.vertcat(nb[0] / Q["axial"][1], nb[1] / Q["axial"][2], 1 + nb[2] / Q["axial"][0])
        return ca.vertcat(force, moment)
