"""Serial-chain statics: the engine the pseudo-rigid-body models (:mod:`robots.models.prbm`,
:mod:`robots.models.sshape_prbm`, :mod:`robots.models.subsegment`) share.

Rigid bodies in series joined by spring revolutes, loaded by point forces, body moments and
straight two-point elements (tendon segments, axial springs). :class:`SerialChain` assembles the
residual and its exact Jacobian with suffix sums over the bodies in vectorised numpy (a CasADi SX
Hessian of the same potential is ten times slower for 20 subsegments); :func:`damped_newton`
solves it, reusing a nearby factorisation for chord steps; :func:`is_stable` /
:func:`stable_outcome` reject folded equilibria; :func:`tension_inverse` is the tension-space
inverse of every chain model; :class:`WarmChainModel` keeps the last equilibrium to start from.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.linalg import lu_factor, lu_solve

from robots.errors import ModelInputError
from robots.models.base import InverseResult, Model, TipTarget
from robots.models.so3 import cross
from solvers.errors import SolverError
from solvers.small_qp import bounded_least_squares, equality_bounded_qp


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
    Zo: np.ndarray       # (n, 3) world point on each coordinate's axis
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
        self._element_cache: tuple | None = None    # (key of the element pairs, their index sets)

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
        R = out[i:i + 9 * nb].reshape(nb, 3, 3)
        i += 9 * nb
        o = out[i:i + 3 * nb].reshape(nb, 3)
        i += 3 * nb
        Z = out[i:i + 3 * nr].reshape(nr, 3)
        i += 3 * nr
        Zo = out[i:i + 3 * nr].reshape(nr, 3)
        P = o[self.point_body] + np.einsum("pij,pj->pi", R[self.point_body], self.point_local)
        return Kinematics(R, o, Z, Zo, P)

    def point_jacobian(self, kin: Kinematics, point: int) -> np.ndarray:
        """d p / d q (3, n) of attached point ``point``."""
        mask = self.rev_body <= self.point_body[point]
        return (cross(kin.Z, kin.P[point][None, :] - kin.Zo) * mask[:, None]).T @ self.C.T

    def _element_hessian(self, kin: Kinematics, elements, ell, u, T, dTdl) -> tuple[np.ndarray, np.ndarray]:
        """sum_e T_e d^2 l_e / dtheta^2 + dT_e/dl_e g_e g_e^T for elements from a (body A) to b
        (body B), without the (E, n, 3) array of every d(h_b - h_a)/dtheta: revolutes proximal to
        A rotate the element rigidly (d = z x (h_b - h_a), no length change), so their block is
        sum w (l^2 z_i.z_k - (z_i.d)(z_k.d)) with suffix sums over A; only the few revolutes
        between A and B ("local") need per-element terms, summed per group of elements."""
        ia, ib = elements
        key = (ia.tobytes(), ib.tobytes())
        cache = self._element_cache
        if cache is None or cache[0] != key:
            self._element_cache = cache = (key, _element_structure(self, ia, ib))
        st = cache[1]
        P, Z, Zo = kin.P, kin.Z, kin.Zo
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
        for lo, hi, els in st["groups"]:
            y = cross(Z[None, lo:hi], P[ib[els]][:, None, :] - Zo[None, lo:hi])  # (e, k, 3): d h_b / d theta_k
            gp = np.einsum("ekx,ex->ek", y, u[els])
            g[els, lo:hi] = gp
            H[lo:hi, lo:hi] += np.einsum("e,ekx,elx->kl", w[els], y, y) + np.einsum("e,ek,el->kl", c[els], gp, gp)
            if lo > 0:                                          # proximal x local
                V = np.einsum("e,ekx->kx", w[els], cross(d[els][:, None, :], y))
                Bk = Z[:lo] @ V.T
                H[:lo, lo:hi] += Bk
                H[lo:hi, :lo] += Bk.T
        return H, g

    def evaluate(self, q: np.ndarray, stiffness: np.ndarray, loads: ChainLoads, jacobian: bool = True,
                 kin: Kinematics | None = None) -> ChainState:
        kin = kin or self.kinematics(q)
        P, Z, Zo = kin.P, kin.Z, kin.Zo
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
        Q = np.einsum("ix,ix->i", Z, Md[cb] - cross(Zo, Fi))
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
            D = (cross(Z[None], P[ib][:, None, :] - Zo[None]) * mb[..., None]
                 - cross(Z[None], P[ia][:, None, :] - Zo[None]) * ma[..., None])
            g = np.einsum("enx,ex->en", D, u)        # d length / d theta_rev
        Ab = np.zeros((nb, 3, 3))
        np.add.at(Ab, bodies, P[:, :, None] * F[:, None, :])
        Ad = _suffix_sum(Ab)
        S = Ad[cb] - Zo[:, :, None] * Fi[:, None, :]         # sum over distal points of (p - o) F^T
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


def stable_outcome(out: NewtonOutcome, fun: Callable[[np.ndarray, bool], ChainState], check: bool) -> bool:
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
    between its two bodies, which move b but not a) form a contiguous range [lo, hi) of revolute
    indices; elements are grouped by range (all tendon segments of one subsegment share it)."""
    A, B = chain.point_body[ia], chain.point_body[ib]
    if np.any(A > B):
        raise ValueError("two-point elements must run from the proximal point (a) to the distal one (b)")
    first = np.searchsorted(chain.rev_body, A, side="right")      # revolutes with body <= A precede
    last = np.searchsorted(chain.rev_body, B, side="right")
    groups: dict[tuple[int, int], list[int]] = {}
    for e, (lo, hi) in enumerate(zip(first, last)):
        if hi > lo:
            groups.setdefault((int(lo), int(hi)), []).append(e)
    return {"A": A, "groups": [(lo, hi, np.array(els, dtype=int)) for (lo, hi), els in sorted(groups.items())]}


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
# what the chain models share: the tension-space inverse and the warm start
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
