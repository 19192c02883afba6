"""Pseudo-rigid-body model (PRBM) of tendon-driven rods: the n-link model of Rao et al. 2021
(sections 3.2.2 and 5.2.3), and the serial-chain statics engine the seed 002 and seed 004 models
share.

Each subsegment between two spacer disks is replaced by rigid links joined by spring joints. The
default ``3r`` pattern is Su's 3R model with the characteristic parameters of Rao's Table 1
(Chen et al. 2011): link lengths c = (0.125, 0.35, 0.388, 0.136) of the subsegment length l and
bending springs k_q = K_Theta,q EI / l with K_Theta = (3.25, 2.84, 2.95). ``1r`` is the per-disk
spring form: one joint at mid-subsegment with k = EI / l. Every joint turns about three axes
(bending x, bending y as the twist-free split Rx(a/2) Ry(b) Rx(a/2), then torsion z), so
transverse loads and twist need no bending-plane assumption; torsion is GJ / l shared by the
joints of a subsegment in series.

Tendons are *partially constrained* (Rao's PC): straight between the holes of consecutive disks,
frictionless, one tension per tendon. Statics is the stationarity of the potential
``1/2 sum k q^2 + sum_k tau_k L_k(q) - sum F . p(q)`` plus the virtual work of external moments,
solved by damped Newton on the exact Jacobian. The residual and Jacobian of a serial chain of
revolute coordinates are assembled with suffix sums over the bodies in vectorised numpy
(:class:`SerialChain`); a CasADi SX Hessian of the same potential has ~2.6 million instructions
for 20 subsegments, ten times slower than this assembly.

Unlike Rao's eq. (58) the tendon pull on a disk keeps its component normal to the disk (constant
tension through a frictionless point hole); Rao notes both forms give the same shape without tip
loads.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.linalg import lu_factor, lu_solve

from robots.errors import ModelInputError
from robots.models.base import Capabilities, InverseResult, Model, ParamSpec, Shape, TipTarget
from robots.models.loads import Loads
from robots.models.so3 import cross
from solvers.errors import SolverError
from solvers.small_qp import bounded_least_squares, equality_bounded_qp

# pattern name -> (link length factors c_0..c_q, joint stiffness factors K_Theta_1..K_Theta_q)
PATTERNS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "3r": ((0.125, 0.35, 0.388, 0.136), (3.25, 2.84, 2.95)),   # Rao et al. 2021, Table 1
    "1r": ((0.5, 0.5), (1.0,)),                                 # one spring per subsegment
}
# a spring joint: bending (a about x, b about y) as the symmetric split Rx(a/2) Ry(b) Rx(a/2), which
# has no second-order twist (a plain Rx(a) Ry(b) twists by ab/2 per joint, an O(1/n) error of the
# whole chain in out-of-plane bends), then torsion c about z
BENDING_JOINT = ((0, 0, 0.5), (1, 1, 1.0), (0, 0, 0.5), (2, 2, 1.0))
# tendon paths: straight between disks (partially constrained, Rao's PC) or along every rigid link
TENDON_PATHS = ("disks", "continuous")


# ---------------------------------------------------------------------------------------------
# serial-chain statics engine
# ---------------------------------------------------------------------------------------------

def _basis_rotation(axis: int, a):
    """Rotation about base axis ``axis`` (0, 1, 2) by ``a`` as a CasADi 3x3."""
    c, s = ca.cos(a), ca.sin(a)
    if axis == 0:
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if axis == 1:
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def _suffix_sum(x: np.ndarray) -> np.ndarray:
    """out[b] = sum of x[c] for c >= b (the loads distal to body b)."""
    return np.flip(np.cumsum(np.flip(x, 0), 0), 0)


@dataclass
class Kinematics:
    R: np.ndarray        # (B+1, 3, 3) body rotations, body 0 = base
    o: np.ndarray        # (B+1, 3) body origins (joint points)
    Z: np.ndarray        # (n, 3) world axis of each coordinate
    O: np.ndarray        # (n, 3) world point on each coordinate's axis
    P: np.ndarray        # (n_points, 3) world positions of the attached points


@dataclass
class ChainLoads:
    """Everything that acts on the chain for one evaluation.

    ``point_forces``: constant world forces on the attached points (gravity, external loads);
    ``body_moments``: constant world moments per body; ``elements``: (ia, ib) point pairs joined
    by a straight two-point element (a tendon segment or an axial spring) whose tension
    ``element_tension(lengths, directions, points, jacobian) -> (T, dT/dlength[, dT/ddirections])`` pulls b
    towards a; the optional (E, E, 3) array d T_e / d u_m (or ``(indices, block)`` for a subset of
    the elements) makes the Jacobian exact for tensions that depend on the element directions
    (capstan friction)."""

    point_forces: np.ndarray
    body_moments: np.ndarray
    elements: tuple[np.ndarray, np.ndarray] | None = None
    element_tension: Callable[..., tuple] | None = None
    generalized_forces: np.ndarray | None = None       # (n,) configuration-independent, added to Q


@dataclass
class ChainState:
    r: np.ndarray
    J: np.ndarray | None
    kin: Kinematics
    grad_length: np.ndarray | None   # (E, n): d(element length)/dq
    lengths: np.ndarray | None
    tension: np.ndarray | None


class SerialChain:
    """Statics of rigid bodies 0 (base, fixed) .. B in series, body b joined to body b-1 at the
    point ``offsets[b-1]`` (in body b-1's frame) by revolutes about base axes, applied in order.
    ``axes[b]`` lists them: an int is a revolute with its own new coordinate (a universal joint
    is (0, 1)); an ``(axis, coordinate, weight)`` triple turns by weight * q[first coordinate of
    the body + coordinate], so one coordinate may drive several revolutes (the twist-free split
    Rx(a/2) Ry(b) Rx(a/2) of a bending joint). Points are attached to bodies at local coordinates.

    :meth:`evaluate` returns the residual r(q) = K q - Q(q) (Q: generalised forces of the loads)
    and its exact Jacobian, using the serial-chain identities d p / d theta_k = z_k x (p - o_k) and,
    for constant forces, d^2 V / dtheta_i dtheta_k = tr(S_m) z_i.z_k - z_i.S_m z_k (m the distal of
    i, k; S_m = sum over the points distal to m of (p - o_m) F^T), plus the exact terms of the
    two-point elements, then maps revolute angles theta = C^T q to the coordinates."""

    def __init__(self, offsets: np.ndarray, axes: list[tuple], point_body: np.ndarray,
                 point_local: np.ndarray) -> None:
        self.offsets = np.asarray(offsets, dtype=float).reshape(-1, 3)
        self.B = self.offsets.shape[0]
        if len(axes) != self.B:
            raise ValueError("one axis tuple per body")
        rev_body, rev_axis, rev_coord, rev_weight, coord_body = [], [], [], [], []
        for b, spec in enumerate(axes):
            first = len(coord_body)
            entries = [(a, i, 1.0) if isinstance(a, (int, np.integer)) else tuple(a) for i, a in enumerate(spec)]
            n_local = 1 + max(e[1] for e in entries)
            coord_body += [b + 1] * n_local
            for axis, c, w in entries:
                rev_body.append(b + 1)
                rev_axis.append(int(axis))
                rev_coord.append(first + int(c))
                rev_weight.append(float(w))
        self.rev_body = np.array(rev_body, dtype=int)
        self.rev_axis = np.array(rev_axis, dtype=int)
        self.rev_coord = np.array(rev_coord, dtype=int)
        self.rev_weight = np.array(rev_weight)
        self.coord_body = np.array(coord_body, dtype=int)
        self.n = int(self.coord_body.size)
        self.n_rev = int(self.rev_body.size)
        self.C = np.zeros((self.n, self.n_rev))            # d theta_rev / d q, transposed
        self.C[self.rev_coord, np.arange(self.n_rev)] = self.rev_weight
        self._identity_map = self.n == self.n_rev and np.array_equal(self.C, np.eye(self.n))
        self._Cs = sp.csr_matrix(self.C)
        self._CsT = sp.csr_matrix(self.C.T)
        self.point_body = np.asarray(point_body, dtype=int)
        self.point_local = np.asarray(point_local, dtype=float).reshape(-1, 3)
        idx = np.arange(self.n_rev)
        self._max_index = np.maximum.outer(idx, idx)
        self._upper = np.triu(np.ones((self.n_rev, self.n_rev), dtype=bool))
        self._lower_strict = ~self._upper
        self._kin_fun = self._build_kinematics()

    def _build_kinematics(self) -> ca.Function:
        q = ca.SX.sym("q", self.n)
        R = ca.SX.eye(3)
        o = ca.SX.zeros(3)
        Rs, os_, Zs, Os = [R], [o], [], []
        j = 0
        for b in range(self.B):
            o = o + ca.mtimes(R, ca.DM(self.offsets[b]))
            while j < self.n_rev and self.rev_body[j] == b + 1:
                axis = int(self.rev_axis[j])
                Zs.append(R[:, axis])
                Os.append(o)
                R = ca.mtimes(R, _basis_rotation(axis, self.rev_weight[j] * q[int(self.rev_coord[j])]))
                j += 1
            Rs.append(R)
            os_.append(o)
        flatR = ca.vertcat(*[ca.reshape(Rk.T, 9, 1) for Rk in Rs])  # row-major entries
        out = ca.vertcat(flatR, *os_, *Zs, *Os)
        return ca.Function("chain_kinematics", [q], [out])

    def kinematics(self, q: np.ndarray) -> Kinematics:
        out = np.asarray(self._kin_fun(q)).reshape(-1)
        nb, nr = self.B + 1, self.n_rev
        i = 0
        R = out[i:i + 9 * nb].reshape(nb, 3, 3); i += 9 * nb
        o = out[i:i + 3 * nb].reshape(nb, 3); i += 3 * nb
        Z = out[i:i + 3 * nr].reshape(nr, 3); i += 3 * nr
        O = out[i:i + 3 * nr].reshape(nr, 3)
        P = o[self.point_body] + np.einsum("pij,pj->pi", R[self.point_body], self.point_local)
        return Kinematics(R, o, Z, O, P)

    def point_jacobian(self, kin: Kinematics, point: int) -> np.ndarray:
        """d p / d q (3, n) of attached point ``point``."""
        mask = self.rev_body <= self.point_body[point]
        return (cross(kin.Z, kin.P[point][None, :] - kin.O) * mask[:, None]).T @ self.C.T

    def _element_hessian(self, kin: Kinematics, elements, ell, u, T, dTdl) -> tuple[np.ndarray, np.ndarray]:
        """sum_e T_e d^2 l_e / dtheta^2 + dT_e/dl_e g_e g_e^T for elements from a (body A) to b
        (body B), without the (E, n, 3) array of every d(h_b - h_a)/dtheta: revolutes proximal to
        A rotate the element rigidly (d = z x (h_b - h_a), no length change), so their block is
        sum w (l^2 z_i.z_k - (z_i.d)(z_k.d)) with suffix sums over A; only the few revolutes
        between A and B ("local") need per-element terms, summed per group of elements."""
        ia, ib = elements
        key = (ia.tobytes(), ib.tobytes())
        cache = getattr(self, "_element_cache", None)
        if cache is None or cache[0] != key:
            self._element_cache = cache = (key, _element_structure(self, ia, ib))
        st = cache[1]
        P, Z, O = kin.P, kin.Z, kin.O
        d = P[ib] - P[ia]
        w = T / ell
        c = dTdl - w
        nb = self.B + 1
        c1 = np.zeros(nb)
        np.add.at(c1, st["A"], w * ell**2)
        Nb = np.zeros((nb, 3, 3))
        np.add.at(Nb, st["A"], w[:, None, None] * d[:, :, None] * d[:, None, :])
        cb = self.rev_body
        c1s, Ns = _suffix_sum(c1)[cb], _suffix_sum(Nb)[cb]
        Y = np.einsum("kab,kb->ka", Ns, Z) @ Z.T                 # Y[i, k] = (N_i z_i) . z_k
        H = c1s[self._max_index] * (Z @ Z.T) - np.where(self._upper, Y.T, Y)
        g = np.zeros((ell.size, self.n_rev))
        for f, l, els in st["groups"]:
            y = cross(Z[None, f:l], P[ib[els]][:, None, :] - O[None, f:l])   # (e, k, 3): d h_b / d theta_k
            gp = np.einsum("ekx,ex->ek", y, u[els])
            g[els, f:l] = gp
            H[f:l, f:l] += np.einsum("e,ekx,elx->kl", w[els], y, y) + np.einsum("e,ek,el->kl", c[els], gp, gp)
            if f > 0:                                           # proximal x local
                V = np.einsum("e,ekx->kx", w[els], cross(d[els][:, None, :], y))
                Bk = Z[:f] @ V.T
                H[:f, f:l] += Bk
                H[f:l, :f] += Bk.T
        return H, g

    def evaluate(self, q: np.ndarray, stiffness: np.ndarray, loads: ChainLoads, jacobian: bool = True,
                 kin: Kinematics | None = None) -> ChainState:
        kin = kin or self.kinematics(q)
        P, Z, O = kin.P, kin.Z, kin.O
        F = np.array(loads.point_forces, dtype=float, copy=True)
        g = ell = T = D = dTdl = None
        if loads.elements is not None and len(loads.elements[0]):
            ia, ib = loads.elements
            d = P[ib] - P[ia]
            ell = np.sqrt(np.einsum("ex,ex->e", d, d))
            u = d / ell[:, None]
            out = loads.element_tension(ell, u, P, jacobian)
            T, dTdl = out[0], out[1]
            dT_du = out[2] if len(out) > 2 else None      # (E, E, 3): d T_e / d u_m (e.g. friction)
            np.add.at(F, ib, -T[:, None] * u)
            np.add.at(F, ia, T[:, None] * u)
        nb = self.B + 1
        bodies = self.point_body
        Fb = np.zeros((nb, 3))
        np.add.at(Fb, bodies, F)
        Mb = np.array(loads.body_moments, dtype=float, copy=True)
        np.add.at(Mb, bodies, cross(P, F))
        Fd, Md = _suffix_sum(Fb), _suffix_sum(Mb)
        cb = self.rev_body
        Fi = Fd[cb]
        Q = np.einsum("ix,ix->i", Z, Md[cb] - cross(O, Fi))
        Q = Q if self._identity_map else self._Cs @ Q
        if loads.generalized_forces is not None:
            Q = Q + loads.generalized_forces
        r = stiffness * q - Q
        if not jacobian:
            return ChainState(r, None, kin, None, ell, T)
        if loads.elements is not None and ell is not None and dT_du is not None:
            ia, ib = loads.elements
            mb = cb[None, :] <= bodies[ib][:, None]
            ma = cb[None, :] <= bodies[ia][:, None]
            D = (cross(Z[None], P[ib][:, None, :] - O[None]) * mb[..., None]
                 - cross(Z[None], P[ia][:, None, :] - O[None]) * ma[..., None])
            g = np.einsum("enx,ex->en", D, u)        # d length / d theta_rev
        Ab = np.zeros((nb, 3, 3))
        np.add.at(Ab, bodies, P[:, :, None] * F[:, None, :])
        Ad = _suffix_sum(Ab)
        S = Ad[cb] - O[:, :, None] * Fi[:, None, :]          # sum over distal points of (p - o) F^T
        trS = np.einsum("iaa->i", S)
        V = np.einsum("kab,kb->ka", S, Z)
        U = Z @ V.T                                            # U[i, k] = z_i . S_k z_k
        G = Z @ Z.T
        H = trS[self._max_index] * G - np.where(self._upper, U, U.T)
        Me = _suffix_sum(np.asarray(loads.body_moments, dtype=float))[cb]
        if np.any(Me):
            C = cross(Me, Z) @ Z.T                            # C[i, k] = (M_i x z_i) . z_k
            H += np.where(self._lower_strict, C, 0.0)
        if ell is not None and D is None:
            H_el, g = self._element_hessian(kin, loads.elements, ell, u, T, dTdl)
            H += H_el
        if D is not None:
            w = T / ell
            D2 = D.transpose(1, 0, 2).reshape(self.n_rev, -1)
            H += (D2 * np.repeat(w, 3)[None, :]) @ D2.T
            H += (g.T * (dTdl - w)) @ g
            if dT_du is not None:       # tensions that depend on element directions: + g_e (dT_e/dq)^T
                sub, G = dT_du if isinstance(dT_du, tuple) else (np.arange(ell.size), dT_du)
                du_dq = (D[sub] - u[sub, None, :] * g[sub, :, None]) / ell[sub, None, None]
                H += g[sub].T @ np.einsum("emx,mnx->en", G, du_dq)
        if not self._identity_map:
            H = np.asarray((self._Cs @ (self._Cs @ H).T).T)
            g = None if g is None else np.asarray((self._Cs @ g.T).T)
        J = H
        J[np.diag_indices(self.n)] += stiffness
        return ChainState(r, J, kin, g, ell, T)


def _stable(out: NewtonOutcome, fun: Callable[[np.ndarray, bool], ChainState], check: bool) -> bool:
    """is_stable at a converged solution; with ``check`` the Jacobian is evaluated there if the
    last Newton steps were chord steps (so a cold solve is always checked)."""
    if check and out.state.J is None:
        out.state = fun(out.q, True)
    return is_stable(out.state)


def is_stable(state: ChainState) -> bool:
    """Whether an equilibrium is stable: the symmetric part of the Jacobian (the Hessian of the
    potential for conservative loads) is positive definite. Newton from a straight start can land
    on an unstable (folded, snapped) equilibrium of a strongly loaded chain; callers retry then.
    A state without its Jacobian (reached by chord steps from a nearby solution) counts as stable."""
    if state.J is None:
        return True
    try:
        np.linalg.cholesky(0.5 * (state.J + state.J.T))
        return True
    except np.linalg.LinAlgError:
        return False


def _element_structure(chain: "SerialChain", ia: np.ndarray, ib: np.ndarray) -> dict:
    """Index sets of the two-point elements, built once: each element's "local" revolutes (those
    between its two bodies, which move b but not a) form a contiguous range [f, l) of revolute
    indices; elements are grouped by range (all tendon segments of one subsegment share it)."""
    A, B = chain.point_body[ia], chain.point_body[ib]
    if np.any(A > B):
        raise ValueError("two-point elements must run from the proximal point (a) to the distal one (b)")
    first = np.searchsorted(chain.rev_body, A, side="right")      # revolutes with body <= A precede
    last = np.searchsorted(chain.rev_body, B, side="right")
    groups: dict[tuple[int, int], list[int]] = {}
    for e, (f, l) in enumerate(zip(first, last)):
        if l > f:
            groups.setdefault((int(f), int(l)), []).append(e)
    return {"A": A, "groups": [(f, l, np.array(els, dtype=int)) for (f, l), els in sorted(groups.items())]}


@dataclass
class NewtonOutcome:
    q: np.ndarray
    state: ChainState
    converged: bool
    iterations: int
    residual: float
    message: str = ""
    lu: Any = None


def damped_newton(fun: Callable[[np.ndarray, bool], ChainState], q0: np.ndarray, tol: float,
                  max_iter: int = 60, max_step: float = 0.5, lu=None) -> NewtonOutcome:
    """Newton on r(q) = 0 with the exact Jacobian, steps capped at ``max_step`` rad per coordinate,
    backtracking on the max-norm of r (trial points without the Jacobian). ``fun(q, jacobian)``
    evaluates the chain.

    A factorisation (``lu``, e.g. from the previous, nearby solve) is reused for chord steps,
    residual evaluations only, while they shrink the residual at least 4x per step; a fresh
    Jacobian is evaluated and factored otherwise. The outcome's ``lu`` is the last factorisation;
    its state carries the Jacobian only when the last step was a fresh one (``state.J`` None
    otherwise: callers needing sensitivities evaluate it at the solution)."""
    q = np.array(q0, dtype=float)
    st = fun(q, lu is None)
    norm = float(np.max(np.abs(st.r))) if st.r.size else 0.0
    fresh = False
    for it in range(max_iter + 1):
        if not np.isfinite(norm):
            return NewtonOutcome(q, st, False, it, norm, "residual is not finite", lu)
        if norm <= tol:
            return NewtonOutcome(q, st, True, it, norm, lu=lu)
        if it == max_iter:
            break
        if lu is None:
            if st.J is None:
                st = fun(q, True)
            try:
                lu = lu_factor(st.J, check_finite=False)
            except (ValueError, np.linalg.LinAlgError):
                return NewtonOutcome(q, st, False, it, norm, "singular Jacobian")
            fresh = True
        step = lu_solve(lu, -st.r, check_finite=False)
        big = float(np.max(np.abs(step)))
        if not np.isfinite(big):
            return NewtonOutcome(q, st, False, it, norm, "singular Jacobian")
        if big > max_step:
            step *= max_step / big
        if not fresh:                 # chord step with an older factorisation
            st_try = fun(q + step, False)
            norm_try = float(np.max(np.abs(st_try.r)))
            if np.isfinite(norm_try) and norm_try < 0.25 * norm:
                q, st, norm = q + step, st_try, norm_try
            else:
                lu = None
            continue
        alpha = 1.0
        while True:
            q_try = q + alpha * step
            st_try = fun(q_try, False)
            norm_try = float(np.max(np.abs(st_try.r)))
            if np.isfinite(norm_try) and (norm_try < (1.0 - 1e-4 * alpha) * norm or norm_try <= tol):
                break
            alpha *= 0.5
            if alpha < 1e-6:
                return NewtonOutcome(q, st, False, it, norm, "line search failed")
        q, st, norm = q_try, st_try, norm_try
        fresh = False                 # try the new point with this factorisation first
    return NewtonOutcome(q, st, False, max_iter, norm, f"no convergence in {max_iter} iterations", lu)


# ---------------------------------------------------------------------------------------------
# tension-space inverse shared by the PRB-type models
# ---------------------------------------------------------------------------------------------

def tension_inverse(model: Any, target: TipTarget, guess=None, tol: float = 1e-9, max_iter: int = 60,
                    effort_weight: float = 1e-6, **solve_options: Any) -> InverseResult:
    """Tip target -> tensions minimising sum(((u - u_min)/span)^2) within the tension bounds.

    Reduced-space SQP as in the Cosserat model: each step solves the forward statics (warm),
    takes d tip / d u from the implicit-function theorem and solves a small equality-and-bound
    QP; when no step meets the target within the bounds it moves to the closest reachable tip
    (status ``unreachable``). ``model`` provides ``_solve(u, **options) -> (state, tip, dtip_du)``."""
    lo, hi = model.actuator_bounds()
    if not np.all(np.isfinite(hi)):
        raise ModelInputError(f"{model.robot.name}: inverse statics needs finite tension maxima")
    u = np.clip(np.asarray(guess, dtype=float) if guess is not None else model.rest_actuation(), lo, hi)
    axes = target.constrained_axes
    w = np.ones(3) if target.weights is None else np.asarray(target.weights, dtype=float)
    span = np.maximum(hi - lo, 1e-12)
    L = model.reference_length
    t0 = time.perf_counter()
    last_err, stalled, it = np.inf, 0, 0
    for it in range(1, max_iter + 1):
        _, tip, dtip = model._solve(u, **solve_options)
        err_vec = (target.position - tip)[axes] * w[axes] / L
        err = float(np.linalg.norm(err_vec)) * L
        A = dtip[axes] * w[axes, None] / L
        trust = 0.25 * span
        step_lo, step_hi = np.maximum(lo - u, -trust), np.minimum(hi - u, trust)
        du, feasible = equality_bounded_qp(1.0 / span**2, lo - u, A, err_vec, step_lo, step_hi)
        if not feasible:
            mu = math.sqrt(effort_weight)
            du = bounded_least_squares(np.vstack([A, mu * np.diag(1.0 / span)]),
                                       np.concatenate([err_vec, -mu * (u - lo) / span]), step_lo, step_hi)
        du = np.clip(u + du, lo, hi) - u
        step = float(np.max(np.abs(du) / span)) if du.size else 0.0
        if err <= tol and step < 1e-3:
            break
        for _ in range(30):       # keep the next actuation where the statics solve
            try:
                model._solve(u + du, **solve_options)
                break
            except SolverError:
                du = 0.5 * du
        u = u + du
        if step < 1e-13:
            break
        stalled = stalled + 1 if err > 0.999 * last_err else 0
        last_err = min(last_err, err)
        if stalled > 8:
            break
    shape = model.forward(u, **solve_options)
    err = target.error(shape.tip_position)
    status = "ok" if err <= 10 * tol else "unreachable"
    msg = "" if status == "ok" else (
        f"closest reachable tip is {err * 1e3:.3g} mm from the target within tension limits "
        f"[{lo.min():.3g}, {hi.max():.3g}] N")
    return InverseResult(u, shape, status, err, it, msg,
                         {"seconds": time.perf_counter() - t0, "active_lower": (u <= lo + 1e-12).tolist()})


# ---------------------------------------------------------------------------------------------
# the n-link PRB model of a tendon-driven rod
# ---------------------------------------------------------------------------------------------

@dataclass
class _Layout:
    disks: np.ndarray               # arc lengths of the disks (subsegment ends)
    disk_mass: np.ndarray
    sub_len: np.ndarray             # subsegment lengths
    sub_section: np.ndarray         # section index of each subsegment
    station_s: np.ndarray           # arc length of every station (base, joints, disks)
    station_point: np.ndarray       # attached-point index of each station
    station_body: np.ndarray
    disk_station: np.ndarray        # station index of each disk
    link_stations: list = field(default_factory=list)   # (station a, station b, body) per rigid link


class WarmChainModel(Model):
    """A model whose statics is a damped Newton solve on a :class:`SerialChain`: it starts from
    the last equilibrium and its factorised Jacobian (a trajectory moves little between samples),
    unless a guess is given or ``warm`` is off."""

    _last_q: np.ndarray | None = None
    _last_lu = None

    @property
    def reference_length(self) -> float:
        return self.robot.length

    def _newton_start(self, guess, warm: bool, n: int) -> tuple[np.ndarray, Any]:
        """(q0, lu) for the next solve: the guess, else the last equilibrium, else the straight chain."""
        if guess is not None:
            return np.asarray(guess, dtype=float), None
        if warm and self._last_q is not None:
            return self._last_q, self._last_lu
        return np.zeros(n), None

    def forget_warm_start(self) -> None:
        self._last_q, self._last_lu = None, None

    def _remember(self, out: "NewtonOutcome") -> None:
        self._last_q, self._last_lu = out.q.copy(), out.lu


class PRBModel(WarmChainModel):
    """n-link pseudo-rigid-body model of a tendon-driven rod, tension actuation.

    ``disks_per_section`` places that many equally spaced disks in every section (the variable of
    Rao's Figs. 10-11); by default the robot's own disks (plus a disk where each tendon ends)
    are used. ``pattern`` is ``3r`` (Table 1 of Rao et al.) or ``1r``. ``tendons`` is ``disks``
    (straight from disk to disk, partially constrained) or ``continuous`` (parallel to every rigid
    link: the fully constrained tendons of the Cosserat model, as resolved by the links).
    ``gravity=False`` ignores the description's gravity."""

    name = "prbm"
    summary = "n-link pseudo-rigid-body TDCR (Rao et al. 2021, 3R PRB per subsegment)"
    actuation = "tension"
    unit = "N"
    kinds = ("tendon-rod",)
    capabilities = Capabilities(inverse=True, gravity=True, loads=True, tendon_displacements=True)
    stiffness_parameter = "bending_scale"

    def __init__(self, robot, disks_per_section: int | None = None, pattern: str = "3r",
                 gravity: bool = True, tendons: str = "disks") -> None:
        super().__init__(robot)
        if pattern not in PATTERNS:
            raise ModelInputError(f"PRB pattern '{pattern}' unknown; allowed: {', '.join(PATTERNS)}")
        if tendons not in TENDON_PATHS:
            raise ModelInputError(f"tendon path '{tendons}' unknown; allowed: {', '.join(TENDON_PATHS)}")
        self.tendon_path = tendons
        if disks_per_section is not None and (int(disks_per_section) != disks_per_section or disks_per_section < 1):
            raise ModelInputError(f"disks_per_section is {disks_per_section}, must be an integer >= 1")
        self.pattern = pattern
        self.use_gravity = gravity
        self.c, self.ktheta = (np.array(v) for v in PATTERNS[pattern])
        # Rao's Table 1 prints the link factors rounded (they sum to 0.999): normalise them so the
        # chain of a subsegment is as long as the subsegment (the peer code does the same; taken as
        # printed the whole robot is 0.1 % short, which is all of the gap to the peer's PRB unloaded)
        self.c = self.c / self.c.sum()
        self.layout = self._make_layout(disks_per_section)
        self._build_chain()

    # -- geometry ------------------------------------------------------------------------------
    def _make_layout(self, per_section: int | None) -> _Layout:
        robot = self.robot
        bounds = robot.section_bounds()
        if per_section is None and not robot.disks:
            per_section = 10
        if per_section is not None:
            disks = np.concatenate([np.linspace(a, b, per_section + 1)[1:] for a, b in bounds])
            total = sum(d.mass for d in robot.disks)
            mass = np.full(disks.size, total / disks.size)
        else:
            s = {round(d.s, 12): d.mass for d in robot.disks if d.s > 1e-12}
            for end in robot.section_ends:
                s.setdefault(round(end, 12), 0.0)
            disks = np.array(sorted(s))
            mass = np.array([s[k] for k in sorted(s)])
        edges = np.concatenate([[0.0], disks])
        sub_len = np.diff(edges)
        if np.any(sub_len <= 1e-9):
            raise ModelInputError(f"{robot.name}: two disks at the same arc length; disks must be distinct")
        sub_section = np.array([next(k for k, (a, b) in enumerate(bounds) if mid <= b + 1e-12)
                                for mid in edges[:-1] + 0.5 * sub_len])
        return _Layout(disks, mass, sub_len, sub_section, np.zeros(0), np.zeros(0, int), np.zeros(0, int),
                       np.zeros(0, int))

    def _build_chain(self) -> None:
        lay = self.layout
        c = self.c
        nj = self.ktheta.size
        offsets, axes = [], []
        point_body, point_local = [], []
        station_s, station_point, station_body = [], [], []

        def add_point(body: int, local) -> int:
            point_body.append(body)
            point_local.append(np.asarray(local, dtype=float))
            return len(point_body) - 1

        def add_station(s: float, body: int, local) -> int:
            station_s.append(s)
            station_point.append(add_point(body, local))
            station_body.append(body)
            return len(station_s) - 1

        add_station(0.0, 0, (0.0, 0.0, 0.0))
        body, tail = 0, 0.0          # current body and the arc length from its origin to the disk
        s0 = 0.0
        disk_station = []
        links = []
        for j, ell in enumerate(lay.sub_len):
            pos = c[0] * ell + tail   # from the current body's origin to the first joint
            s_joint = s0
            for q in range(nj):
                s_joint += c[q] * ell
                offsets.append((0.0, 0.0, pos))
                axes.append(BENDING_JOINT)
                body += 1
                links.append((len(station_s) - 1, len(station_s), body - 1))
                add_station(s_joint, body, (0.0, 0.0, 0.0))
                pos = c[q + 1] * ell
            links.append((len(station_s) - 1, len(station_s), body))
            disk_station.append(add_station(s0 + ell, body, (0.0, 0.0, c[-1] * ell)))
            tail = c[-1] * ell
            s0 += ell
        lay.station_s = np.array(station_s)
        lay.station_point = np.array(station_point)
        lay.station_body = np.array(station_body)
        lay.disk_station = np.array(disk_station)
        lay.link_stations = links
        robot = self.robot
        self.hole_points: list[list[int]] = []
        if self.tendon_path == "disks":
            # partially constrained: straight from hole to hole of consecutive disks
            for t in robot.tendons:
                pts = [add_point(0, (*t.routing(0.0), 0.0))]
                for d, st in enumerate(lay.disk_station):
                    if lay.disks[d] > t.end + 1e-9:
                        break
                    b = lay.station_body[st]
                    pts.append(add_point(b, (*t.routing(lay.disks[d]), c[-1] * lay.sub_len[d])))
                self.hole_points.append(pts)
        # fully constrained tendons (Rucker-Webster, as the Cosserat model): the tendon is part of
        # every cross-section, so each joint it crosses carries its moment tau (r x t), t ~ the
        # link tangent; as virtual work, Q = A tau with A = -(p x e_z) on the joint's bending coordinates
        # (p: routing position in the cross-section); the tendon shortening is A^T q.
        self._fc_lever = np.zeros((3 * nj * lay.sub_len.size, robot.n_tendons))
        if self.tendon_path == "continuous":
            disk_set = set(disk_station)
            joint_stations = [i for i in range(1, len(station_s)) if i not in disk_set]
            for k, t in enumerate(robot.tendons):
                for jj, st in enumerate(joint_stations):
                    if station_s[st] > t.end + 1e-12:
                        break
                    px, py = t.routing(station_s[st])
                    self._fc_lever[3 * jj, k] = -py      # -(p x e_z) = (-p_y, p_x, 0)
                    self._fc_lever[3 * jj + 1, k] = px
        ia = np.array([p for pts in self.hole_points for p in pts[:-1]], dtype=int)
        ib = np.array([p for pts in self.hole_points for p in pts[1:]], dtype=int)
        self.element_tendon = np.array([k for k, pts in enumerate(self.hole_points) for _ in pts[:-1]], dtype=int)
        self.elements = (ia, ib)
        self.chain = SerialChain(np.array(offsets), axes, np.array(point_body), np.array(point_local))
        # stiffness per coordinate before parameter scaling
        bb = robot.backbone
        sub_of_coord = np.repeat(np.arange(lay.sub_len.size), 3 * nj)
        kind = np.tile(np.array([0, 0, 1] * nj), lay.sub_len.size)
        kq = np.tile(np.repeat(self.ktheta, 3), lay.sub_len.size)
        ell = lay.sub_len[sub_of_coord]
        self._k_bend = np.where(kind == 0, kq * bb.bending_stiffness / ell, 0.0)
        self._k_twist = np.where(kind == 1, nj * bb.torsional_stiffness / ell, 0.0)
        self._coord_section = lay.sub_section[sub_of_coord]
        self._gain = np.zeros((ia.size, robot.n_tendons))
        self._gain[np.arange(ia.size), self.element_tendon] = 1.0
        q0 = np.zeros(self.chain.n)
        kin0 = self.chain.kinematics(q0)
        self._rest_lengths = self.tendon_lengths(kin0)

    # -- parameters ----------------------------------------------------------------------------
    def actuator_names(self) -> list[str]:
        return self.robot.tendon_names()

    def actuator_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.robot.tension_bounds()

    def rest_actuation(self) -> np.ndarray:
        return self.actuator_bounds()[0].copy()

    def parameters(self) -> dict[str, ParamSpec]:
        return {
            "bending_scale": ParamSpec(1.0, 0.05, 20.0, "", self.robot.n_sections, "multiplies EI and GJ of each section"),
            "gravity_scale": ParamSpec(1.0, 0.0, 5.0, "", 1, "scales rod and disk weight"),
        }

    def _param_values(self, params: dict | None) -> tuple[np.ndarray, float]:
        params = dict(params or {})
        unknown = set(params) - set(self.parameters())
        if unknown:
            raise ModelInputError(f"prbm: unknown parameter '{sorted(unknown)[0]}'; allowed: {', '.join(self.parameters())}")
        scale = np.broadcast_to(np.asarray(params.get("bending_scale", 1.0), dtype=float), (self.robot.n_sections,))
        if np.any(scale <= 0):
            raise ModelInputError(f"prbm: bending_scale must be > 0, got {scale.tolist()}")
        return scale, float(params.get("gravity_scale", 1.0))

    def stiffness(self, params: dict | None = None) -> np.ndarray:
        scale, _ = self._param_values(params)
        return (self._k_bend + self._k_twist) * scale[self._coord_section]

    # -- loads -----------------------------------------------------------------------------------
    def _chain_loads(self, u: np.ndarray, loads: Loads | None, gravity, gscale: float) -> ChainLoads:
        lay = self.layout
        chain = self.chain
        n_pts = chain.point_body.size
        F = np.zeros((n_pts, 3))
        M = np.zeros((chain.B + 1, 3))
        g = self._gravity(gravity) * gscale
        if np.any(g):
            mu = self.robot.backbone.mass_per_length
            for a, b, _ in lay.link_stations:
                w = 0.5 * mu * (lay.station_s[b] - lay.station_s[a]) * g
                F[lay.station_point[a]] += w
                F[lay.station_point[b]] += w
            F[lay.station_point[lay.disk_station]] += lay.disk_mass[:, None] * g[None, :]
        if loads is not None and not loads.empty:
            loads.check(self.robot.length, self.robot.name)
            for pl in loads.points:
                self._add_point_load(F, M, pl.s, np.asarray(pl.force, float), np.asarray(pl.moment, float))
            for dl in loads.distributed:
                s1 = self.robot.length if dl.s1 is None else dl.s1
                f, m = np.asarray(dl.force, float), np.asarray(dl.moment, float)
                for a, b, _ in lay.link_stations:
                    lo, hi = max(dl.s0, lay.station_s[a]), min(s1, lay.station_s[b])
                    if hi > lo:
                        self._add_point_load(F, M, 0.5 * (lo + hi), f * (hi - lo), m * (hi - lo))
        tension = np.asarray(u, dtype=float)

        def element_tension(ell, direction, P, jacobian=True):
            return tension[self.element_tendon], np.zeros_like(ell)

        return ChainLoads(F, M, self.elements, element_tension,
                          self._fc_lever @ tension if self.tendon_path == "continuous" else None)

    def _gravity(self, gravity) -> np.ndarray:
        if gravity is not None:
            return np.asarray(gravity, dtype=float).reshape(3)
        return np.asarray(self.robot.gravity, dtype=float) if self.use_gravity else np.zeros(3)

    def _add_point_load(self, F, M, s: float, force: np.ndarray, moment: np.ndarray) -> None:
        """A load at arc length s, split between the ends of the rigid link that holds s
        (exact for force and moment on a rigid link)."""
        lay = self.layout
        for a, b, body in lay.link_stations:
            sa, sb = lay.station_s[a], lay.station_s[b]
            if sa - 1e-12 <= s <= sb + 1e-12:
                lam = 0.0 if sb - sa <= 0 else (s - sa) / (sb - sa)
                F[lay.station_point[a]] += (1.0 - lam) * force
                F[lay.station_point[b]] += lam * force
                M[body] += moment
                return

    # -- solving ---------------------------------------------------------------------------------
    def _equilibrium(self, u, loads=None, gravity=None, params=None, guess=None, warm: bool = True):
        u = self.check_actuation(u, what="tension")
        scale, gscale = self._param_values(params)
        K = (self._k_bend + self._k_twist) * scale[self._coord_section]
        cl = self._chain_loads(u, loads, gravity, gscale)
        fun = lambda q, jac=True: self.chain.evaluate(q, K, cl, jac)  # noqa: E731
        tol = 1e-13 * float(np.max(K))
        t0 = time.perf_counter()
        q0, lu = self._newton_start(guess, warm, self.chain.n)
        out = damped_newton(fun, q0, tol, lu=lu)
        steps = 0
        if not (out.converged and _stable(out, fun, lu is None)) and np.any(q0):
            out = damped_newton(fun, np.zeros(self.chain.n), tol)
        if not (out.converged and _stable(out, fun, True)):
            # from the straight rod in load steps: follows the stable branch that loading reaches
            out, steps = self._continuation(u, loads, gravity, gscale, K, tol)
        if not out.converged:
            raise SolverError(f"{self.robot.name}: PRB statics did not converge ({out.message}, residual "
                              f"{out.residual:.3g} N m); try smaller tensions or loads")
        self._remember(out)
        out.state.info = {"seconds": time.perf_counter() - t0, "continuation_steps": steps,  # type: ignore[attr-defined]
                          "stable": is_stable(out.state)}
        return u, K, cl, out

    def _continuation(self, u, loads, gravity, gscale, K, tol):
        q = np.zeros(self.chain.n)
        out = None
        for steps, lam in enumerate(np.linspace(0.05, 1.0, 20), start=1):
            cl = self._chain_loads(u * lam, _scaled_loads(loads, lam), self._gravity(gravity) * lam, gscale)
            out = damped_newton(lambda x, jac=True: self.chain.evaluate(x, K, cl, jac), q, tol, max_step=0.1)
            if not out.converged:
                return out, steps
            q = out.q
        return out, 20

    def tendon_lengths(self, kin: Kinematics) -> np.ndarray:
        """Hole-to-hole tendon lengths (disk-guided tendons; zeros for continuous ones)."""
        P = kin.P
        return np.array([np.sum(np.linalg.norm(np.diff(P[pts], axis=0), axis=1)) for pts in self.hole_points]
                        if self.hole_points else np.zeros(self.robot.n_tendons))

    def _shortening(self, q: np.ndarray, kin: Kinematics) -> np.ndarray:
        if self.tendon_path == "continuous":
            return self._fc_lever.T @ q
        return self._rest_lengths - self.tendon_lengths(kin)

    def _solve(self, u, **options) -> tuple[NewtonOutcome, np.ndarray, np.ndarray]:
        """Equilibrium, tip position and d tip / d tension (implicit-function theorem)."""
        u, K, cl, out = self._equilibrium(u, **_solve_kwargs(options))
        st = out.state if out.state.J is not None else self.chain.evaluate(out.q, K, cl, True)
        tip_point = self.layout.station_point[-1]
        Jp = self.chain.point_jacobian(st.kin, tip_point)
        dr_du = st.grad_length.T @ self._gain if st.grad_length is not None else -self._fc_lever
        dq_du = -np.linalg.solve(st.J, dr_du)
        return out, st.kin.P[tip_point], Jp @ dq_du

    def forward(self, u, loads: Loads | None = None, gravity=None, params: dict | None = None,
                guess=None, warm: bool = True, **options) -> Shape:
        u, K, cl, out = self._equilibrium(u, loads, gravity, params, guess, warm)
        kin = out.state.kin
        lay = self.layout
        pos = kin.P[lay.station_point]
        rot = kin.R[lay.station_body]
        q = out.q.reshape(-1, 3)
        shape = Shape(lay.station_s.copy(), pos, rot)
        shape.info = {"iterations": out.iterations, "residual": out.residual,
                      "seconds": out.state.info["seconds"],  # type: ignore[attr-defined]
                      "continuation_steps": out.state.info["continuation_steps"],  # type: ignore[attr-defined]
                      "stable": out.state.info["stable"],  # type: ignore[attr-defined]
                      "tensions": u.tolist(),
                      "tendon_displacements": self._shortening(out.q, kin).tolist(),
                      "joint_angles": q.tolist(), "disk_s": lay.disks.tolist(),
                      "disk_positions": kin.P[lay.station_point[lay.disk_station]].tolist()}
        return shape

    def tip(self, u, **options) -> np.ndarray:
        return self._solve(u, **options)[1]

    def tendon_displacements(self, u, **options) -> np.ndarray:
        _, _, _, out = self._equilibrium(u, **_solve_kwargs(options))
        return self._shortening(out.q, out.state.kin)

    def tip_jacobian(self, u, step=None, **options) -> np.ndarray:
        return self._solve(u, **options)[2]

    def inverse(self, target: TipTarget, guess=None, tol: float = 1e-9, **options) -> InverseResult:
        return tension_inverse(self, target, guess, tol=tol, **_solve_kwargs(options))


def _solve_kwargs(options: dict) -> dict:
    return {k: v for k, v in options.items() if k in ("loads", "gravity", "params", "guess", "warm")}


def _scaled_loads(loads: Loads | None, lam: float) -> Loads | None:
    if loads is None or loads.empty:
        return loads
    from robots.models.loads import DistributedLoad, PointLoad
    return Loads(points=tuple(PointLoad(p.s, tuple(lam * np.asarray(p.force)), tuple(lam * np.asarray(p.moment)))
                              for p in loads.points),
                 distributed=tuple(DistributedLoad(tuple(lam * np.asarray(d.force)), tuple(lam * np.asarray(d.moment)),
                                                   d.s0, d.s1) for d in loads.distributed))
