"""The discrete variable-curvature backbone of seed 003 (eqs. 14-19, Appendix 2), written once
as a CasADi expression graph and evaluated by CasADi (compiled to C when a compiler is present).

Discretisation: ``n`` sections of reference length xi0 = L/n between nodes 0 (base) .. n (tip).
External loads are lumped onto nodes: a point load between two nodes is split linearly (hat
functions), which keeps every moment about the nodes outside its section exact and makes the
shape continuous in the load position; a distributed load is integrated against the hats.
The recursion runs from the tip to the base, as in the paper, carrying the resultant wrench of
everything distal (force F, moment M about the node, both in the node's frame):

1. the axial force N = F_z sets each chamber's wall stress, eq. (2): sigma_j = k_j p_j + N / A;
   the chamber law gives lambda_j; the section's length is ds = xi0 * mean_j lambda_j (eq. 14);
2. the moment at the section midpoint, M + (ds/2) e_z x F (eq. 15), plus the actuation moment
   sum_j d_j x (A_j p_j e_z), gives the bend kappa_xy = (E I)^-1 M_xy (Appendix 2, with the full
   second-moment tensor of the solid) and the twist alpha = M_z xi0 / (G I_p) (eq. 21);
3. the shear offset e = beta xi0 F_xy / (A G), beta = 10/9 (eq. 22);
4. the section transform T = T_b T_sh T_tor (eq. 24): a constant-curvature arc of length ds and
   bend angle |kappa| ds, then the shear offset, then the twist;
5. the wrench moves to the proximal node (F <- R F, M <- R M + r x F) and the node's loads are
   added.

Loads given in node frames ("local", e.g. a contact force parametrised in the body frame) need
nothing more. Loads given in the base frame (weight, a force from a fixed indenter) need the node
orientations, which a tip-to-base recursion only knows relative to the tip; the tip orientation is
then an unknown rotation vector ``omega``: every base-frame load is expressed through
``R(omega)`` and the recursion returns ``g(omega)`` (the rotation vector of the mismatch), which
vanishes when the chained section rotations bring the base back to the identity. :class:`Kernel` solves
g = 0 by Newton's method with the exact 3x3 Jacobian (CasADi AD); the chain from the base then gives the shape.

The paper writes beta in the denominator of eq. (22); the form factor multiplies the shear
compliance (shear strain = beta F / (A G)), which is what is implemented.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from robots.errors import ModelInputError
from robots.models.pneumatic.laws import ChamberLaw
from robots.models.pneumatic.section import SectionConstants
from robots.models.so3 import cross_sx, matrix_to_rotvec

NEWTON_STEPS = 4       # per section and chamber, from the pressure-only stretch (Hooke needs none)
OMEGA_TOL = 1e-12      # |g| (rad) at which the tip orientation counts as solved
OMEGA_MAX_ITER = 30


def _arc_coefficients(t2):
    """sin(t)/t and (1 - cos t)/t^2 of t = sqrt(t2), exact and smooth down to t = 0."""
    small = t2 < 1e-20
    t2s = ca.if_else(small, 1.0, t2)
    t = ca.sqrt(t2s)
    A = ca.if_else(small, 1.0 - t2 / 6.0, ca.sin(t) / t)
    B = ca.if_else(small, 0.5 - t2 / 24.0, 2.0 * ca.sin(t / 2.0) ** 2 / t2s)
    return A, B


def rotation_log_sx(A):
    """Rotation vector of a rotation matrix (CasADi), smooth near the identity and well behaved
    up to 180 deg; the residual of the tip-orientation equation (vee(skew(A)) would flatten out
    at 90 deg and stall Newton on large bends)."""
    v = 0.5 * ca.vertcat(A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1])
    c = 0.5 * (A[0, 0] + A[1, 1] + A[2, 2] - 1.0)
    s2 = ca.dot(v, v)
    small = ca.logic_and(s2 < 1e-16, c > 0)
    s = ca.sqrt(ca.if_else(small, 1.0, s2))
    return ca.if_else(small, v * (1.0 + s2 / 6.0), ca.atan2(s, c) / s * v)


def rodrigues(w):
    """Rotation matrix of a rotation vector (SX), smooth at w = 0."""
    A, B = _arc_coefficients(ca.dot(w, w))
    K = ca.skew(w)
    return ca.SX.eye(3) + A * K + B * ca.mtimes(K, K)


@dataclass(frozen=True)
class Layout:
    """Where each quantity sits in the packed input vector ``z`` and the packed outputs."""

    m: int          # chambers
    n: int          # sections
    kb: int         # base-frame point-load slots  (s, fx, fy, fz, mx, my, mz)
    kl: int         # node-frame point-load slots  (s, fx, fy, fz, mx, my, mz)
    kd: int         # base-frame distributed slots (s0, s1, qx, qy, qz, mx, my, mz) per metre

    def input_slices(self) -> dict[str, slice]:
        sizes = [("p", self.m), ("lam0", self.m), ("par", 2), ("PB", 7 * self.kb), ("PL", 7 * self.kl),
                 ("DB", 8 * self.kd), ("om", 3)]
        return _slices(sizes)

    def output_slices(self) -> dict[str, slice]:
        n, m = self.n, self.m
        sizes = [("g", 3), ("Q0", 9), ("pos", 3 * (n + 1)), ("rot", 9 * (n + 1)), ("force", 3 * (n + 1)),
                 ("moment", 3 * (n + 1)), ("kappa", 3 * n), ("ds", n), ("lam", m * n), ("res", 1)]
        return _slices(sizes)

    @property
    def nz(self) -> int:
        return list(self.input_slices().values())[-1].stop

    @property
    def ny(self) -> int:
        return list(self.output_slices().values())[-1].stop


def _slices(sizes) -> dict[str, slice]:
    out, k = {}, 0
    for name, size in sizes:
        out[name] = slice(k, k + size)
        k += size
    return out


def build_functions(sc: SectionConstants, law: ChamberLaw, layout: Layout) -> tuple[ca.Function, ...]:
    """(full, gj, g): ``full(z) -> y`` (every output, packed as :meth:`Layout.output_slices`),
    ``gj(z) -> [g; vec(dg/domega); vec(Q0)]`` and ``g(z) -> [g; vec(Q0)]`` (only the tip-to-base
    pass, for the Newton iteration on the tip orientation)."""
    m, n, kb, kl, kd = layout.m, layout.n, layout.kb, layout.kl, layout.kd
    xi0 = sc.length / n
    sl = layout.input_slices()

    # ---- one section, tip to base (SX) ------------------------------------------------------
    z = ca.SX.sym("z", layout.nz)
    p, lam0, par = z[sl["p"]], z[sl["lam0"]], z[sl["par"]]
    PB = ca.reshape(z[sl["PB"]], 7, kb)
    PL = ca.reshape(z[sl["PL"]], 7, kl)
    DB = ca.reshape(z[sl["DB"]], 8, kd)
    E, nu = par[0], par[1]
    G = E / (2.0 * (1.0 + nu))
    si = ca.SX.sym("si")          # arc length of the proximal node of this section
    X = ca.SX.sym("X", 15)        # F (3), M (3), vec(Q) (9), Q = R_tip^T R_node
    Rt = ca.SX.sym("Rt", 9)       # vec(R_tip)

    def hat(s):
        return ca.fmax(0.0, 1.0 - ca.fabs(s - si) / xi0)

    def hat_integral(s):
        u = ca.fmin(ca.fmax((s - si) / xi0, -1.0), 1.0)
        return xi0 * ca.if_else(u < 0, 0.5 * (u + 1.0) ** 2, 1.0 - 0.5 * (1.0 - u) ** 2)

    def node_loads():
        base = ca.SX.zeros(6)
        local = ca.SX.zeros(6)
        for k in range(kb):
            base += hat(PB[0, k]) * PB[1:7, k]
        for k in range(kd):
            base += (hat_integral(DB[1, k]) - hat_integral(DB[0, k])) * DB[2:8, k]
        for k in range(kl):
            local += hat(PL[0, k]) * PL[1:7, k]
        return base, local

    base_i, local_i = node_loads()
    node_f = ca.Function("node", [z, si], [base_i, local_i])

    x = ca.SX.sym("x")
    phi = law.phi(x, ca)
    phi_f = ca.Function("phi", [x], [phi, ca.jacobian(phi, x)])
    mod = law.modulus(E)
    m_act = ca.vertcat(ca.dot(ca.DM(sc.lumen_area * sc.radii * np.sin(sc.angles)), p),
                       -ca.dot(ca.DM(sc.lumen_area * sc.radii * np.cos(sc.angles)), p), 0.0)
    kb_inv = np.linalg.inv(sc.bending)
    shear = sc.shear_form_factor * xi0 / (sc.area * G)
    twist = xi0 / (G * sc.polar)

    F, M, Q = X[0:3], X[3:6], ca.reshape(X[6:15], 3, 3)
    sig = ca.DM(sc.stress_factor) * p + F[2] / sc.area
    if law.name == "hooke":
        lam = 1.0 + sig / E
        res = ca.SX(0.0)
    else:
        lam = lam0
        target = sig / mod
        for _ in range(NEWTON_STEPS):
            val, der = phi_f(lam)
            lam = lam - (val - target) / der
        res = ca.mmax(ca.fabs(phi_f(lam)[0] - target))
    ds = xi0 * ca.dot(ca.DM(sc.weights), lam)
    Mt = M + ca.vertcat(-0.5 * ds * F[1], 0.5 * ds * F[0], 0.0) + m_act
    kxy = ca.mtimes(ca.DM(kb_inv), Mt[0:2]) / E
    wx, wy = kxy[0] * ds, kxy[1] * ds
    A, B = _arc_coefficients(wx * wx + wy * wy)
    Rb = ca.vertcat(ca.horzcat(1.0 - B * wy * wy, B * wx * wy, A * wy),
                    ca.horzcat(B * wx * wy, 1.0 - B * wx * wx, -A * wx),
                    ca.horzcat(-A * wy, A * wx, 1.0 - B * (wx * wx + wy * wy)))
    alpha = Mt[2] * twist
    ca_, sa = ca.cos(alpha), ca.sin(alpha)
    R = ca.horzcat(Rb[:, 0] * ca_ + Rb[:, 1] * sa, -Rb[:, 0] * sa + Rb[:, 1] * ca_, Rb[:, 2])  # Rb Rz(alpha)
    r = ds * ca.vertcat(B * wy, -B * wx, A) + shear * (Rb[:, 0] * F[0] + Rb[:, 1] * F[1])
    F2 = ca.mtimes(R, F)
    M2 = ca.mtimes(R, M) + cross_sx(r, F2)
    Q2 = ca.mtimes(Q, R.T)
    fb, fl = node_f(z, si)
    RQt = ca.mtimes(ca.reshape(Rt, 3, 3), Q2).T      # base -> node frame
    F2 = F2 + fl[0:3] + ca.mtimes(RQt, fb[0:3])
    M2 = M2 + fl[3:6] + ca.mtimes(RQt, fb[3:6])
    Y = ca.vertcat(ca.vec(R), r, kxy, alpha / xi0, ds, lam, res, F2, M2)
    step = ca.Function("step", [X, si, z, Rt], [ca.vertcat(F2, M2, ca.vec(Q2)), Y])
    ny_step = Y.numel()

    # ---- one section, base to tip (the chain, eq. 19/25) -----------------------------------
    S = ca.SX.sym("S", 12)        # vec(R_k), p_k
    Yi = ca.SX.sym("Y", ny_step)
    FMd = ca.SX.sym("FMd", 6)     # wrench at the distal node, node frame
    Rk = ca.reshape(S[0:9], 3, 3)
    Rn = ca.mtimes(Rk, ca.reshape(Yi[0:9], 3, 3))
    pn = S[9:12] + ca.mtimes(Rk, Yi[9:12])
    chain = ca.Function("chain", [S, Yi, FMd, z],
                        [ca.vertcat(ca.vec(Rn), pn), ca.vertcat(pn, ca.vec(Rn), ca.mtimes(Rn, FMd[0:3]),
                                                              ca.mtimes(Rn, FMd[3:6] + m_act))])

    # ---- assembly (MX) -----------------------------------------------------------------------
    zM = ca.MX.sym("z", layout.nz)
    omM = ca.MX.sym("om", 3)
    ws = ca.SX.sym("w", 3)
    rod = ca.Function("rod", [ws], [ca.vec(rodrigues(ws))])
    s_prox = ca.DM(np.arange(n - 1, -1, -1, dtype=float) * xi0).T     # proximal node of sections n-1..0
    acc = step.mapaccum("tip_to_base", n)

    def tip_to_base(zz, om):
        RtM = rod(om)
        fbn, fln = node_f(zz, sc.length)
        RtT = ca.reshape(RtM, 3, 3).T
        X0 = ca.vertcat(fln[0:3] + ca.mtimes(RtT, fbn[0:3]), fln[3:6] + ca.mtimes(RtT, fbn[3:6]),
                        ca.DM(np.eye(3).reshape(9, 1)))
        Xs, Ys = acc(X0, s_prox, ca.repmat(zz, 1, n), ca.repmat(RtM, 1, n))
        Q0 = Xs[6:15, n - 1]
        g = rotation_log_sx(ca.mtimes(ca.reshape(RtM, 3, 3), ca.reshape(Q0, 3, 3)))
        return g, Q0, X0, Ys

    g_, Q0_, _, _ = tip_to_base(zM, omM)
    inner = ca.Function("inner", [zM, omM], [g_, ca.jacobian(g_, omM), Q0_])
    gk, Jk, Qk = inner(zM, zM[sl["om"]])
    gj = ca.Function("pneumatic_gj", [zM], [ca.densify(ca.vertcat(gk, ca.vec(Jk), Qk))])
    g_only = ca.Function("pneumatic_g", [zM], [ca.densify(ca.vertcat(*tip_to_base(zM, zM[sl["om"]])[:2]))])
    g, Q0, X0, Ys = tip_to_base(zM, zM[sl["om"]])

    rev = list(range(n - 1, -1, -1))
    Yf = Ys[:, rev]                                   # sections 0..n-1
    FMnodes = ca.horzcat(Ys[ny_step - 6:, rev][:, 1:], X0[0:6])   # wrench at nodes 1..n
    ch = chain.mapaccum("base_to_tip", n)
    S0 = ca.vertcat(ca.DM(np.eye(3).reshape(9, 1)), ca.DM.zeros(3))
    _, Z = ch(S0, Yf, FMnodes, ca.repmat(zM, 1, n))
    FM0 = Ys[ny_step - 6:, n - 1]
    m_act_M = ca.Function("mact", [z], [m_act])(zM)
    pos = ca.horzcat(ca.DM.zeros(3), Z[0:3, :])
    rot = ca.horzcat(ca.DM(np.eye(3).reshape(9, 1)), Z[3:12, :])
    force = ca.horzcat(FM0[0:3], Z[12:15, :])
    moment = ca.horzcat(FM0[3:6] + m_act_M, Z[15:18, :])
    kap = Yf[12:15, :]
    dss = Yf[15, :]
    lams = Yf[16:16 + m, :]
    res = ca.mmax(Yf[16 + m, :])
    y = ca.vertcat(g, Q0, ca.vec(pos), ca.vec(rot), ca.vec(force), ca.vec(moment), ca.vec(kap),
                   ca.vec(dss), ca.vec(lams), res)
    full = ca.Function("pneumatic_full", [zM], [ca.densify(y)])
    return full, gj, g_only


# ---- compilation ------------------------------------------------------------------------------

def cache_dir() -> Path:
    """Where compiled kernels are kept: $CRP_CACHE_DIR, else $XDG_CACHE_HOME/crp, else ~/.cache/crp."""
    env = os.environ.get("CRP_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "crp"


def _compile(functions: list[ca.Function]) -> list[ca.Function] | None:
    """C code for ``functions``, compiled once into a shared library cached by the hash of its
    source; None when no C compiler is available or compiling fails (CasADi's VM is used then)."""
    if os.environ.get("CRP_NO_COMPILE") or shutil.which("gcc") is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("pneumatic_kernel.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            cg.generate()
        finally:
            os.chdir(cwd)
        src = Path(tmp) / "pneumatic_kernel.c"
        digest = hashlib.sha1(src.read_bytes()).hexdigest()[:16]
        target_dir = cache_dir()
        target = target_dir / f"pneumatic-{digest}.so"
        if not target.exists():
            try:
                target_dir.mkdir(parents=True, exist_ok=True)
                out = Path(tmp) / "k.so"
                subprocess.run(["gcc", "-O2", "-shared", "-fPIC", str(src), "-o", str(out), "-lm"], check=True,
                               capture_output=True, timeout=600)
                part = target_dir / f".{target.name}.{os.getpid()}.tmp"
                shutil.copyfile(out, part)
                os.replace(part, target)
            except (OSError, subprocess.SubprocessError):
                return None
    try:
        return [ca.external(f.name(), str(target)) for f in functions]
    except RuntimeError:
        return None


class Kernel:
    """The model of one robot, law and section count, bound to numpy buffers for fast calls.

    ``compiled`` is True when the C kernel is in use (else CasADi's virtual machine). The buffers
    are shared state: hold ``lock`` from :meth:`set_inputs` until the outputs are copied."""

    def __init__(self, sc: SectionConstants, law: ChamberLaw, n: int, kb: int = 2, kl: int = 2, kd: int = 2,
                 compile: bool = True) -> None:
        self.sc, self.law = sc, law
        self.layout = Layout(sc.n_chambers, n, kb, kl, kd)
        functions = build_functions(sc, law, self.layout)
        compiled = _compile(list(functions)) if compile else None
        self.compiled = compiled is not None
        self.full, self.gj, self.g = compiled if compiled else functions
        self.z = np.zeros(self.layout.nz)
        self.y = np.zeros(self.layout.ny)
        self.gjy = np.zeros(21)
        self.gy = np.zeros(12)
        self._bufs = []
        self._eval_full = self._bind(self.full, self.z, self.y)
        self._eval_gj = self._bind(self.gj, self.z, self.gjy)
        self._eval_g = self._bind(self.g, self.z, self.gy)
        self.isl = self.layout.input_slices()
        self.osl = self.layout.output_slices()
        self.omega_last: np.ndarray | None = None
        self.jacobian_last: np.ndarray | None = None
        self.stats = {"newton_iterations": 0, "jacobians": 0}
        self.has_base_loads = False
        self.lock = threading.Lock()

    def _bind(self, f: ca.Function, arg: np.ndarray, res: np.ndarray):
        buf, ev = f.buffer()
        buf.set_arg(0, memoryview(arg))
        buf.set_res(0, memoryview(res))
        self._bufs.append(buf)  # keep alive
        return ev

    @property
    def n(self) -> int:
        return self.layout.n

    def set_inputs(self, p, lam0, par, PB=None, PL=None, DB=None) -> None:
        """Write one evaluation's inputs into the bound buffer (load arrays are (k, 7) / (k, 8)
        row-per-load; missing rows are zero loads)."""
        z, sl, lay = self.z, self.isl, self.layout
        z[sl["p"]] = p
        z[sl["lam0"]] = lam0
        z[sl["par"]] = par
        base = False
        for key, arr, k, width in (("PB", PB, lay.kb, 7), ("PL", PL, lay.kl, 7), ("DB", DB, lay.kd, 8)):
            block = z[sl[key]].reshape(k, width)   # column-major (width, k) == row-major (k, width)
            block[:] = 0.0
            if arr is not None and len(arr):
                arr = np.asarray(arr, dtype=float).reshape(-1, width)
                if arr.shape[0] > k:
                    raise ModelInputError(f"at most {k} loads of this kind per call, got {arr.shape[0]}")
                block[: arr.shape[0]] = arr
                if key != "PL":
                    base = base or bool(np.any(arr[:, width - 6:]))
        self.has_base_loads = base

    def solve(self, warm_start: bool = True) -> np.ndarray:
        """Evaluate at the current inputs: solve g(omega) = 0 when base-frame loads are present,
        then the full pass. Returns the packed output (a view: copy what you keep).

        Newton's method on the tip orientation, from the last solution (``warm_start``) or from a
        fixed-point guess; if both fail, the base-frame loads are applied in increasing fractions
        (continuation), each solve starting from the previous one."""
        z, om = self.z, self.isl["om"]
        if not self.has_base_loads:
            z[om] = 0.0
            self._eval_full()
            return self.y
        self.stats = {"newton_iterations": 0, "jacobians": 0, "continuation": 0}
        ok = False
        if warm_start and self.omega_last is not None:
            ok = self._newton(self.omega_last, self.jacobian_last, max_iter=8)
        if not ok:
            ok = self._newton(self._fixed_point_guess(), None)
        if not ok:
            ok = self._continuation()
        if not ok:
            self.omega_last = self.jacobian_last = None
            gn = float(np.linalg.norm(self.gy[0:3]))
            raise ModelInputError(
                f"the loads could not be brought into equilibrium (tip-orientation residual {gn:.3g}); "
                "reduce the loads or move them")
        self._eval_full()
        return self.y

    def _fixed_point_guess(self) -> np.ndarray:
        """The tip orientation the chain reports when the loads are oriented as if the tip were
        not rotated: a cheap first guess."""
        z, om = self.z, self.isl["om"]
        z[om] = 0.0
        self._eval_g()
        return matrix_to_rotvec(self.gy[3:12].reshape(3, 3, order="F").T)

    def _continuation(self, steps: int = 8) -> bool:
        z, sl = self.z, self.isl
        PB, DB = z[sl["PB"]].copy(), z[sl["DB"]].copy()
        mask_b = np.tile(np.r_[0.0, np.ones(6)], self.layout.kb)
        mask_d = np.tile(np.r_[0.0, 0.0, np.ones(6)], self.layout.kd)
        omega, J = np.zeros(3), None
        ok = False
        for k in range(1, steps + 1):
            t = k / steps
            z[sl["PB"]] = PB * (1 - mask_b + t * mask_b)
            z[sl["DB"]] = DB * (1 - mask_d + t * mask_d)
            ok = self._newton(omega, J)
            if not ok:
                break
            omega, J = self.omega_last, self.jacobian_last
        z[sl["PB"]], z[sl["DB"]] = PB, DB
        self.stats["continuation"] = steps
        return ok and k == steps

    def _fd_jacobian(self, g: np.ndarray) -> np.ndarray:
        """dg/domega by forward differences at the current omega: three tip-to-base passes, about
        three times cheaper than CasADi's forward derivatives through the section map."""
        z, om = self.z, self.isl["om"]
        base = z[om].copy()
        J = np.empty((3, 3))
        h = 1e-7
        for k in range(3):
            z[om] = base
            z[om.start + k] += h
            self._eval_g()
            J[:, k] = (self.gy[0:3] - g) / h
        z[om] = base
        self.stats["jacobians"] += 1
        return J

    def _newton(self, omega0: np.ndarray, J0: np.ndarray | None, max_iter: int = OMEGA_MAX_ITER) -> bool:
        """Broyden's method on g(omega) = 0 from a finite-difference Jacobian (or ``J0``): one
        tip-to-base pass per iteration; the Jacobian is rebuilt when a step fails to reduce the
        residual, then the step is backtracked. True on success; the solution stays in the input
        buffer and in ``omega_last``."""
        z, om = self.z, self.isl["om"]
        z[om] = omega0
        self._eval_g()
        g = self.gy[0:3].copy()
        J, fresh = (self._fd_jacobian(g), True) if J0 is None else (J0.copy(), False)
        gn = float(np.linalg.norm(g))
        it = 0
        while gn > OMEGA_TOL and it < max_iter and np.isfinite(gn):
            it += 1
            try:
                step = np.linalg.solve(J, g)
            except np.linalg.LinAlgError:
                step = np.linalg.lstsq(J, g, rcond=None)[0]
            base = z[om].copy()
            t = 1.0
            while True:
                z[om] = base - t * step
                self._eval_g()
                g_new = self.gy[0:3].copy()
                new = float(np.linalg.norm(g_new))
                if new < gn or t < 1e-4:
                    break
                if not fresh:        # a stale Jacobian: rebuild it here before shortening the step
                    z[om] = base
                    J, fresh = self._fd_jacobian(g), True
                    try:
                        step = np.linalg.solve(J, g)
                    except np.linalg.LinAlgError:
                        step = np.linalg.lstsq(J, g, rcond=None)[0]
                    continue
                t *= 0.5
            if not new < gn:
                z[om] = base
                break
            d = z[om] - base
            J = J + np.outer(g_new - g - J @ d, d) / float(d @ d)   # Broyden's good update
            g, gn, fresh = g_new, new, False
        self.stats["newton_iterations"] += it
        if not gn <= 1e-10:
            return False
        self.omega_last, self.jacobian_last = z[om].copy(), J
        return True

    def unpack(self, y: np.ndarray) -> dict[str, np.ndarray]:
        """Packed output -> named arrays (copies)."""
        n, m, o = self.layout.n, self.layout.m, self.osl
        return {
            "g": y[o["g"]].copy(),
            "positions": y[o["pos"]].reshape(n + 1, 3).copy(),
            "rotations": y[o["rot"]].reshape(n + 1, 3, 3).transpose(0, 2, 1).copy(),
            "forces": y[o["force"]].reshape(n + 1, 3).copy(),
            "moments": y[o["moment"]].reshape(n + 1, 3).copy(),
            "curvature": y[o["kappa"]].reshape(n, 3).copy(),
            "ds": y[o["ds"]].copy(),
            "stretch": y[o["lam"]].reshape(n, m).copy(),
            "law_residual": float(y[o["res"]][0]),
        }
