"""Direct collocation of boundary-value problems in a scalar independent variable.

The problem (it does not know what it describes):

    y'(s) = f(y, z, s, q_k)        states y (ny), on interval k of a mesh
    0     = g(y, z, s, q_k)        algebraic variables z (nz): implicit relations, no inverses
    y(s_k+) = jump_k(y(s_k-), p)   at interior mesh boundaries (point loads, section ends)
    0     = bc(y(s_0), y(s_K), p)  ny boundary conditions split between the two ends

``q_k`` is a per-interval parameter vector (a CasADi expression of the global parameters ``p``;
e.g. which tendons are active on that interval). Each interval carries Lagrange polynomials
through ``degree`` Legendre or Radau collocation points plus its start point; the unknown vector
stacks, interval by interval, the states at the start and at the collocation points and the
algebraic variables at the collocation points. The residual G(w, p) is square, and its Jacobian
is sparse and nearly block-banded: Newton's method solves it (see :mod:`solvers.newton`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import casadi as ca
import numpy as np
import scipy.linalg as sl
from scipy.linalg.lapack import dgetrf, dgetri, dgetrs


@dataclass(frozen=True)
class CollocationScheme:
    degree: int = 4
    family: str = "legendre"  # or "radau"

    def points(self) -> np.ndarray:
        return np.array([0.0] + list(ca.collocation_points(self.degree, self.family)))

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """C[j, r] = l_r'(tau_j) for collocation points j = 1..d; D[r] = l_r(1)."""
        tau = self.points()
        d = self.degree
        C = np.zeros((d + 1, d + 1))
        D = np.zeros(d + 1)
        for r in range(d + 1):
            coeff = np.array([1.0])
            for k in range(d + 1):
                if k != r:
                    coeff = np.convolve(coeff, [1.0, -tau[k]]) / (tau[r] - tau[k])
            poly = np.poly1d(coeff)
            D[r] = poly(1.0)
            dpoly = np.polyder(poly)
            for j in range(d + 1):
                C[j, r] = dpoly(tau[j])
        return C, D

    def quadrature_weights(self) -> np.ndarray:
        """Weights of the collocation points (excluding the start point) for integrating over an
        interval of unit length: exact for polynomials of degree 2d-1 (Legendre) / 2d-2 (Radau)."""
        tau = self.points()[1:]
        w = np.zeros(tau.size)
        for r in range(tau.size):
            coeff = np.array([1.0])
            for k in range(tau.size):
                if k != r:
                    coeff = np.convolve(coeff, [1.0, -tau[k]]) / (tau[r] - tau[k])
            integral = np.polyint(np.poly1d(coeff))
            w[r] = integral(1.0) - integral(0.0)
        return w

    def basis(self, t: np.ndarray) -> np.ndarray:
        """Lagrange basis values l_r(t) (len(t), d+1) for interpolating inside an interval."""
        tau = self.points()
        t = np.atleast_1d(t)
        out = np.ones((t.size, tau.size))
        for r in range(tau.size):
            for k in range(tau.size):
                if k != r:
                    out[:, r] *= (t - tau[k]) / (tau[r] - tau[k])
        return out


def build_mesh(length: float, events: Sequence[float], max_step: float) -> np.ndarray:
    """Mesh boundaries on [0, length] that include every event and have no interval longer than
    ``max_step`` (each span between events is split evenly)."""
    pts = sorted({0.0, float(length)} | {float(e) for e in events if 0.0 < e < length})
    merged = [pts[0]]
    for p in pts[1:]:
        if p - merged[-1] > 1e-12 * max(1.0, length):
            merged.append(p)
    merged[-1] = float(length)
    mesh = [merged[0]]
    for a, b in zip(merged[:-1], merged[1:]):
        n = max(1, int(np.ceil((b - a) / max_step - 1e-9)))
        mesh.extend(np.linspace(a, b, n + 1)[1:])
    return np.array(mesh)


@dataclass
class Transcription:
    """The transcribed problem: residual and Jacobian functions plus the bookkeeping to move
    between the unknown vector and states along s."""

    scheme: CollocationScheme
    mesh: np.ndarray
    ny: int
    nz: int
    np_: int
    residual: ca.Function       # (w, p) -> G
    jacobian: ca.Function       # (w, p) -> (G, dG/dw)
    y_index: np.ndarray         # (K, d+1, ny) positions of states in w
    z_index: np.ndarray         # (K, d, nz) positions of algebraic variables in w
    end_state: ca.Function      # (w) -> y(s_K-)
    size: int
    rows_interval: np.ndarray = None   # (K, m_I) rows of the collocation + algebraic equations
    rows_continuity: np.ndarray = None  # (K-1, ny) rows of the continuity equations into k = 1..K-1
    rows_bc: np.ndarray = None          # (ny,) rows of the boundary conditions

    @property
    def intervals(self) -> int:
        return len(self.mesh) - 1

    def node_s(self) -> np.ndarray:
        """Arc length of every state node (K, d+1)."""
        tau = self.scheme.points()
        h = np.diff(self.mesh)
        return self.mesh[:-1, None] + h[:, None] * tau[None, :]

    def guess(self, y_of_s: Callable[[np.ndarray], np.ndarray],
              z_of_s: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """Initial unknown vector from functions of s returning (N, ny) and (N, nz)."""
        w = np.zeros(self.size)
        s_nodes = self.node_s()
        ys = y_of_s(s_nodes.reshape(-1)).reshape(self.intervals, -1, self.ny)
        w[self.y_index.reshape(-1)] = ys.reshape(-1)
        zs = z_of_s(s_nodes[:, 1:].reshape(-1)).reshape(self.intervals, -1, self.nz)
        w[self.z_index.reshape(-1)] = zs.reshape(-1)
        return w

    def states(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, y) at every node including the end of the last interval, sorted by s."""
        s_nodes = self.node_s()
        ys = w[self.y_index]
        s_all = s_nodes.reshape(-1)
        y_all = ys.reshape(-1, self.ny)
        y_end = np.asarray(self.end_state(w)).reshape(-1)
        return np.append(s_all, self.mesh[-1]), np.vstack([y_all, y_end])

    def algebraic(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s_nodes = self.node_s()[:, 1:]
        return s_nodes.reshape(-1), w[self.z_index].reshape(-1, self.nz)

    def interpolate(self, w: np.ndarray, s: np.ndarray) -> np.ndarray:
        """States at arbitrary s from the collocation polynomials (exact representation)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        ys = w[self.y_index]  # (K, d+1, ny)
        k = np.clip(np.searchsorted(self.mesh, s, side="right") - 1, 0, self.intervals - 1)
        h = np.diff(self.mesh)
        t = (s - self.mesh[k]) / h[k]
        out = np.empty((s.size, self.ny))
        basis = self.scheme.basis(t)
        for i in range(s.size):
            out[i] = basis[i] @ ys[k[i]]
        return out


def transcribe(*, ny: int, nz: int, p: ca.SX, mesh: np.ndarray,
               f: Callable, g: Callable, interval_params: Callable[[int], ca.SX],
               jump: Callable[[int, ca.SX], ca.SX], bc: Callable[[ca.SX, ca.SX], ca.SX],
               scheme: CollocationScheme = CollocationScheme(), name: str = "bvp",
               node_params: Callable[[int, int], ca.SX] | None = None) -> Transcription:
    """Build G(w, p) for the BVP described in the module docstring.

    ``f(y, z, s, q)`` and ``g(y, z, s, q)`` return SX expressions; ``interval_params(k)`` gives
    q_k as an SX expression of ``p``; ``jump(k, y_end)`` maps the state at the end of interval k-1
    to the start of interval k (k = 1..K-1); ``bc(y0, yK)`` returns ny residuals.

    ``node_params(k, j)`` (optional) gives extra parameters for collocation point j = 1..d of
    interval k, appended to q_k where f and g are evaluated there: quantities that vary from
    point to point rather than per interval, such as the history terms of an implicit time
    discretisation, which are known at every collocation point from the previous steps."""
    C, D = scheme.matrices()
    tau = scheme.points()
    d = scheme.degree
    K = len(mesh) - 1
    per = ny * (d + 1) + nz * d
    n = K * per
    w = ca.SX.sym("w", n)
    y_index = np.zeros((K, d + 1, ny), dtype=int)
    z_index = np.zeros((K, d, nz), dtype=int)
    for k in range(K):
        base = k * per
        for r in range(d + 1):
            y_index[k, r] = base + r * ny + np.arange(ny)
        for j in range(d):
            z_index[k, j] = base + ny * (d + 1) + j * nz + np.arange(nz)

    # one compiled function per interval type would be faster to build; SX expansion keeps the
    # evaluation fast, which matters more (built once per robot and discretisation)
    ys_sym = ca.SX.sym("y", ny)
    zs_sym = ca.SX.sym("z", nz)
    s_sym = ca.SX.sym("s")
    res = []
    row = 0
    rows_interval = np.zeros((K, (ny + nz) * d), dtype=int)
    rows_continuity = np.zeros((max(K - 1, 0), ny), dtype=int)
    y0 = w[y_index[0, 0].tolist()]
    y_end = None
    for k in range(K):
        h = mesh[k + 1] - mesh[k]
        q = interval_params(k)
        extra = node_params(k, 1).shape[0] if node_params is not None else 0
        q_sym = ca.SX.sym("q", q.shape[0] + extra)
        fk = ca.Function("f", [ys_sym, zs_sym, s_sym, q_sym], [f(ys_sym, zs_sym, s_sym, q_sym)])
        gk = ca.Function("g", [ys_sym, zs_sym, s_sym, q_sym], [g(ys_sym, zs_sym, s_sym, q_sym)])
        Y = [w[y_index[k, r].tolist()] for r in range(d + 1)]
        Z = [w[z_index[k, j].tolist()] for j in range(d)]
        if k > 0:
            res.append(Y[0] - jump(k, y_end))
            rows_continuity[k - 1] = row + np.arange(ny)
            row += ny
        start = row
        for j in range(1, d + 1):
            sj = mesh[k] + h * tau[j]
            deriv = sum(C[j, r] * Y[r] for r in range(d + 1))
            qj = q if node_params is None else ca.vertcat(q, node_params(k, j))
            res.append(deriv - h * fk(Y[j], Z[j - 1], sj, qj))
            res.append(gk(Y[j], Z[j - 1], sj, qj))
            row += ny + nz
        rows_interval[k] = np.arange(start, row)
        y_end = sum(D[r] * Y[r] for r in range(d + 1))
    res.append(bc(y0, y_end))
    rows_bc = row + np.arange(ny)
    G = ca.vertcat(*res)
    assert G.shape[0] == n, (G.shape, n)
    residual = ca.Function(f"{name}_G", [w, p], [G])
    jac = ca.Function(f"{name}_J", [w, p], [G, ca.jacobian(G, w)])
    end_state = ca.Function(f"{name}_end", [w], [y_end])
    return Transcription(scheme, np.asarray(mesh, dtype=float), ny, nz, p.shape[0], residual, jac,
                         y_index, z_index, end_state, n, rows_interval, rows_continuity, rows_bc)


class CondensedSolver:
    """Solves linear systems with the Jacobian of a :class:`Transcription` by condensing: each
    interval's internal unknowns are eliminated with a (batched) dense LU, continuity turns the
    interval start states into a forward recursion from the base, and the boundary conditions
    close a system of size ny. Much cheaper than a general sparse LU on this structure (fill-in
    along the band), and exact up to rounding.

    Usage: ``solver = CondensedSolver(tr, jacobian_sparsity)``; ``lu = solver.factor(nonzeros)``;
    ``x = lu.solve(rhs)`` for one or several right-hand sides."""

    def __init__(self, tr: Transcription, sparsity: ca.Sparsity):
        self.tr = tr
        K, ny = tr.intervals, tr.ny
        cols_X = tr.y_index[:, 0, :]                       # (K, ny)
        internal = [np.concatenate([tr.y_index[k, 1:, :].reshape(-1), tr.z_index[k].reshape(-1)]) for k in range(K)]
        cols_I = np.array(internal)                        # (K, m_I)
        self.cols_X, self.cols_I = cols_X, cols_I
        self.mI = cols_I.shape[1]
        n = tr.size
        # where each row / column sits in the block structure
        col_kind = np.full(n, -1)
        col_block = np.zeros(n, dtype=int)
        col_pos = np.zeros(n, dtype=int)
        for k in range(K):
            col_kind[cols_X[k]] = 0
            col_block[cols_X[k]] = k
            col_pos[cols_X[k]] = np.arange(ny)
            col_kind[cols_I[k]] = 1
            col_block[cols_I[k]] = k
            col_pos[cols_I[k]] = np.arange(self.mI)
        row_kind = np.full(n, -1)
        row_block = np.zeros(n, dtype=int)
        row_pos = np.zeros(n, dtype=int)
        for k in range(K):
            row_kind[tr.rows_interval[k]] = 0
            row_block[tr.rows_interval[k]] = k
            row_pos[tr.rows_interval[k]] = np.arange(self.mI)
        for k in range(K - 1):
            row_kind[tr.rows_continuity[k]] = 1
            row_block[tr.rows_continuity[k]] = k + 1
            row_pos[tr.rows_continuity[k]] = np.arange(ny)
        row_kind[tr.rows_bc] = 2
        row_pos[tr.rows_bc] = np.arange(ny)
        self.row_order = (tr.rows_interval, tr.rows_continuity, tr.rows_bc)
        colind = np.array(sparsity.colind())
        rows = np.array(sparsity.row())
        cols = np.repeat(np.arange(n), np.diff(colind))
        # flat destinations of every nonzero in the block arrays
        self.shapes = {"A": (K, self.mI, ny), "B": (K, self.mI, self.mI), "CX": (max(K - 1, 1), ny, ny),
                       "CI": (max(K - 1, 1), ny, self.mI), "B0": (ny, ny), "BX": (ny, ny), "BI": (ny, self.mI)}
        dest = {key: [] for key in self.shapes}
        src = {key: [] for key in self.shapes}
        for idx, (r, c) in enumerate(zip(rows, cols)):
            rk, ck = row_kind[r], col_kind[c]
            rb, cb = row_block[r], col_block[c]
            rp, cp = row_pos[r], col_pos[c]
            if rk == 0:
                if cb != rb:
                    raise ValueError("interval equations must only involve their own interval")
                key = "A" if ck == 0 else "B"
                shape = self.shapes[key]
                dest[key].append(np.ravel_multi_index((rb, rp, cp), shape))
            elif rk == 1:
                if ck == 0 and cb == rb:
                    continue  # the identity on the next interval's start state
                if cb != rb - 1:
                    raise ValueError("continuity equations must link consecutive intervals")
                key = "CX" if ck == 0 else "CI"
                dest[key].append(np.ravel_multi_index((rb - 1, rp, cp), self.shapes[key]))
            else:
                if ck == 0 and cb == 0:
                    key = "B0"  # with one interval this is the total derivative w.r.t. its start
                    dest[key].append(np.ravel_multi_index((rp, cp), self.shapes[key]))
                elif cb == K - 1:
                    key = "BX" if ck == 0 else "BI"
                    dest[key].append(np.ravel_multi_index((rp, cp), self.shapes[key]))
                else:
                    raise ValueError("boundary conditions must involve only the first and last intervals")
            src[key].append(idx)
        self.dest = {k: np.array(v, dtype=int) for k, v in dest.items()}
        self.src = {k: np.array(v, dtype=int) for k, v in src.items()}
        self.K, self.ny = K, ny

    def factor(self, nonzeros: np.ndarray) -> "CondensedFactor":
        blocks = {}
        for key, shape in self.shapes.items():
            arr = np.zeros(int(np.prod(shape)))
            arr[self.dest[key]] = nonzeros[self.src[key]]
            blocks[key] = arr.reshape(shape)
        return CondensedFactor(self, blocks)


class CondensedFactor:
    def __init__(self, solver: CondensedSolver, blocks: dict):
        self.s = solver
        self.b = blocks
        K, ny = solver.K, solver.ny
        # LAPACK LU of every interval block (a loop of getrf beats numpy's batched inverse here)
        self.B_lu = [dgetrf(Bk) for Bk in blocks["B"]]
        if any(info != 0 for _, _, info in self.B_lu):
            raise np.linalg.LinAlgError("singular interval block in the collocation Jacobian")
        self.B_inv = None
        self.solves = 0
        self.M = -self._interval_solve(blocks["A"])                   # (K, mI, ny)
        # Phi_k = -(CX + CI M_{k-1}) for k = 1..K-1
        if K > 1:
            self.Phi = -(blocks["CX"] + blocks["CI"] @ self.M[:-1])  # (K-1, ny, ny)
        else:
            self.Phi = np.zeros((0, ny, ny))
        T = np.eye(ny)
        Ts = [T]
        for k in range(K - 1):
            T = self.Phi[k] @ T
            Ts.append(T)
        self.T_arr = np.array(Ts)                                     # (K, ny, ny)
        self.BXI = blocks["BX"] + blocks["BI"] @ self.M[-1]
        self.S_lu = sl.lu_factor(blocks["B0"] + self.BXI @ self.T_arr[-1])

    # a factorisation reused for several solves (chord steps, time stepping) pays once for
    # explicit block inverses: one batched product per solve instead of K LAPACK calls
    FAST_AFTER = 2

    def _interval_solve(self, rhs: np.ndarray) -> np.ndarray:
        """B_k^-1 rhs_k for every interval k; rhs (K, mI, m)."""
        if self.B_inv is not None:
            return self.B_inv @ rhs
        return np.array([dgetrs(lu, piv, r)[0] for (lu, piv, _), r in zip(self.B_lu, rhs)])

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        s = self.s
        tr = s.tr
        one = rhs.ndim == 1
        R = rhs[:, None] if one else rhs
        m = R.shape[1]
        K, ny = s.K, s.ny
        self.solves += 1
        if self.B_inv is None and self.solves >= self.FAST_AFTER:
            self.B_inv = np.array([dgetri(lu, piv)[0] for lu, piv, _ in self.B_lu])
        rE = R[tr.rows_interval]                                  # (K, mI, m)
        a = self._interval_solve(rE)                              # (K, mI, m)
        t = np.zeros((K, ny, m))
        if K > 1:
            rC = R[tr.rows_continuity]                            # (K-1, ny, m)
            c = rC - self.b["CI"] @ a[:-1]
            for k in range(1, K):
                t[k] = self.Phi[k - 1] @ t[k - 1] + c[k - 1]
        x0 = sl.lu_solve(self.S_lu, R[tr.rows_bc] - self.BXI @ t[-1] - self.b["BI"] @ a[-1], check_finite=False)
        X = self.T_arr @ x0 + t                                   # (K, ny, m)
        XI = self.M @ X + a                                       # (K, mI, m)
        out = np.empty((tr.size, m))
        out[s.cols_X.reshape(-1)] = X.reshape(-1, m)
        out[s.cols_I.reshape(-1)] = XI.reshape(-1, m)
        return out[:, 0] if one else out
