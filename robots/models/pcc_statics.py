"""``pcc-statics``: piecewise-constant-curvature statics of multi-section tendon robots under
displacement actuation, with tendon compliance, slack and (optionally) gravity.

A fast mechanics model for calibration and planning on position-controlled robots. Each section k
(between consecutive tendon terminations) is a circular arc with *bend vector*
``b_k = theta_k (cos phi_k, sin phi_k)`` (the convention of :mod:`robots.models.constant_curvature`).
The shape minimises the potential energy over such shapes (a Ritz solution of the rod statics):

    E(b, c) = 1/2 sum_k [(EI_k / L_k) |b_k|^2 + EA_k L_k c_k^2]  +  sum_i k_i Phi(x_i)  -  sum_j m_j g . p_j(b, c)

* backbone bending: EI_k = s_k E I (``bending_stiffness_scale`` s_k per section); axial compression
  (``axial=True``, the default): section k shortens by the strain c_k to L_k (1 - c_k) with
  EA_k = a_k E_a A (``axial_stiffness_scale``); a stiff metal rod barely compresses, a soft backbone
  turns the common-mode pull of its tendons into shortening;
* tendon i (routing radius r_i, angle alpha_i + delta_i, ending in section e_i) is stretched by
  ``x_i = q_i + z_i + P_k / k_i - sum_{k <= e_i} [rho_k r_i (cos a_i, sin a_i) . b_k + L_k c_k]`` where q_i
  is the commanded displacement (positive = shortened), z_i a zero offset, P the section's
  pretension and the sum the geometric shortening of the tendon path through every section it
  crosses (exact for circular arcs with parallel routing; rho_k = ``routing_radius_scale``). Its
  tension is ``T_i = k_i sigma(x_i) (1 + h_k sigma(x_i))`` (h_k = ``tendon_hardening``, 0 = linear) with
  the smooth slack ``sigma(x) = (x + sqrt(x^2 + eps^2)) / 2`` (>= 0: a slack tendon carries nothing)
  and ``Phi`` its integral. The smoothing error is bounded: ``0 < sigma(x) - max(x, 0) <= eps / 2``
  (so |T - T_exact| <= k eps / 2 for h = 0: 0.08 N for k = 8000 N/m and the default eps = 0.02 mm),
  decaying as eps^2 / (4 |x|) away from the kink;
* gravity acts on the disks of the description and on the backbone's own mass (lumped at four
  points per section); ``gravity`` (m/s^2, base frame) is a parameter so calibration can fit its
  direction and magnitude when the mounting is unknown.

Without gravity E is strictly convex (quadratic plus convex functions of linear maps): the
equilibrium is unique and Newton's method with an energy line search finds it from any start. With
gravity a Levenberg shift keeps every step a descent direction. E, its gradient and Hessian are
written once as CasADi expressions; a batch of samples is solved with vectorised Newton steps, and
the sensitivity of the shape to the parameters comes from the implicit function theorem
(``dB/dtheta = -H^-1 dF/dtheta``), which calibration uses as an exact Jacobian.

With no load (gravity off) the tendon moment is constant along each section, so circular arcs are
the exact rod solution (Rucker-Webster with an inextensible, unshearable backbone); gravity bends
real sections non-uniformly and the PCC shape is then the best arc-wise approximation.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from robots.errors import ModelInputError
from robots.models.base import Capabilities, Model, ParameterLayout, ParamSpec, Shape
from robots.models.constant_curvature import Arc, backbone_from_arcs

#: N/m: a tendon the description gives no stiffness is inextensible (the usual Rucker-Webster
#: assumption), represented by a stiffness about a thousand times the bending stiffness a tendon
#: of a millimetre-scale rod feels (it stretches 10 um at 10 N); the tendon_elasticity effect of the
#: diagnosis (absolute compliance) finds a real tendon and drive
RIGID_TENDON_STIFFNESS = 1e6
#: N: the slack smoothing width is at most this force over the stiffest tendon's stiffness, so a
#: rigid tendon's smoothing stays a micrometre (stiffnesses up to 5e4 N/m keep ``slack_width``)
SLACK_FORCE = 1.0


def description_assumptions(robot) -> list[dict[str, str]]:
    """What pcc-statics assumes where the description of ``robot`` is silent: what, why, and what it
    would change if it were wrong (diagnosis reports list them)."""
    raw = robot.to_dict()
    out = []
    missing = [t["name"] or f"tendon_{i + 1}" for i, t in enumerate(raw["tendons"]) if t.get("stiffness") is None]
    if missing and not (raw.get("effects") or {}).get("tendon_stiffness"):
        out.append({"what": f"inextensible tendons ({RIGID_TENDON_STIFFNESS:.0e} N/m) for "
                            f"{', '.join(missing)}",
                    "why": "the description gives no tendon stiffness (Rucker-Webster's usual assumption)",
                    "changes": "a compliant tendon or drive turns part of each commanded displacement into "
                               "stretch: the tendon_elasticity effect finds that compliance"})
    if not (raw.get("effects") or {}).get("pretension"):
        out.append({"what": "no pretension: every tendon just taut at zero command",
                    "why": "the description gives no pretension",
                    "changes": "slack or preloaded tendons at zero command shift the bend of small "
                               "commands: the calibration_offset effect finds them"})
    if raw["backbone"].get("axial_modulus") is None:
        out.append({"what": "axial modulus = Young's modulus of the backbone",
                    "why": "the description gives no axial_modulus",
                    "changes": "a softer axial backbone shortens under the tendons' common pull: the "
                               "axial_compression effect finds it"})
    return out


def _jit_dir() -> Path:
    env = os.environ.get("CRP_CACHE_DIR")
    return (Path(env) if env else Path(__file__).resolve().parents[2] / "cache") / "jit"


def compile_functions(functions: list[ca.Function], tag: str) -> dict[str, ca.Function] | None:
    """C code generation + gcc for CasADi functions, cached by the hash of the generated code
    (``cache/jit`` next to the package, or ``$CRP_CACHE_DIR/jit``). None when no compiler works;
    callers then keep the (about ten times slower) CasADi virtual machine."""
    compiler = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if compiler is None or os.environ.get("CRP_NO_JIT"):
        return None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            cg = ca.CodeGenerator(f"{tag}.c")
            for f in functions:
                cg.add(f)
            src = Path(cg.generate(tmp + "/"))
            digest = hashlib.sha1(src.read_bytes()).hexdigest()[:16]
            target = _jit_dir() / f"{tag}_{digest}.so"
            if not target.is_file():
                target.parent.mkdir(parents=True, exist_ok=True)
                built = Path(tmp) / "lib.so"
                subprocess.run([compiler, "-O1", "-fPIC", "-shared", str(src), "-o", str(built), "-lm"],
                               check=True, capture_output=True, timeout=600)
                partial = target.with_suffix(f".{os.getpid()}.tmp")
                shutil.copyfile(built, partial)
                os.replace(partial, target)
        return {f.name(): ca.external(f.name(), str(target)) for f in functions}
    except (OSError, subprocess.SubprocessError, RuntimeError):
        return None


def _sinc_terms(t2):
    """(sin t / t, (1 - cos t) / t^2) as smooth functions of t^2 (series near 0), CasADi or float."""
    small = 1e-4
    t = ca.sqrt(ca.fmax(t2, small))
    f1_exact = ca.sin(t) / t
    f2_exact = (1 - ca.cos(t)) / (t * t)
    f1_series = 1 - t2 / 6 + t2 * t2 / 120 - t2 ** 3 / 5040
    f2_series = 0.5 - t2 / 24 + t2 * t2 / 720 - t2 ** 3 / 40320
    return ca.if_else(t2 < small, f1_series, f1_exact), ca.if_else(t2 < small, f2_series, f2_exact)


def _arc_local(bx, by, length, frac):
    """Position and rotation at fraction ``frac`` of an arc with bend vector (bx, by), arc frame."""
    ax, ay = bx * frac, by * frac
    f1, f2 = _sinc_terms(ax * ax + ay * ay)
    ell = length * frac
    p = ca.vertcat(ell * ax * f2, ell * ay * f2, ell * f1)
    # rotation about the axis (-by, bx, 0) by |b| (Rodrigues with K = skew(-ay, ax, 0))
    K = ca.vertcat(ca.horzcat(0, 0, ax), ca.horzcat(0, 0, ay), ca.horzcat(-ax, -ay, 0))
    R = ca.DM.eye(3) + f1 * K + f2 * (K @ K)
    return p, R


@dataclass
class BatchResult:
    """Solution of many samples at once: bend vectors, tensions, convergence, and (when asked)
    positions/rotations at requested arc lengths with their parameter sensitivities."""

    bend: np.ndarray                 # (N, 2m)
    tension: np.ndarray              # (N, n)
    iterations: int
    converged: np.ndarray            # (N,) bool
    positions: np.ndarray | None = None   # (N, S, 3)
    rotations: np.ndarray | None = None   # (N, S, 3, 3)
    d_positions: np.ndarray | None = None  # (N, S, 3, P)
    d_rotations: np.ndarray | None = None  # (N, S, 3, 3, P)


class PccStaticsModel(Model):
    """Piecewise-constant-curvature statics with displacement actuation (see the module doc)."""

    name = "pcc-statics"
    summary = "piecewise-constant-curvature statics, displacement actuation with tendon compliance, slack and gravity"
    actuation = "displacement"
    unit = "m"
    kinds = ("tendon-rod",)
    capabilities = Capabilities(marker_frames=True)
    stiffness_parameter = "bending_stiffness_scale"
    #: parameters a calibration fits by default (``pretension`` duplicates the zero offsets in this
    #: inextensible model and ``routing_radius_scale`` is usually known from the drawings)
    calibration_defaults = ("bending_stiffness_scale", "tendon_stiffness", "tendon_angle_offset", "zero_offset",
                            "gravity")

    def __init__(self, robot, slack_width: float = 2e-5, points_per_section: int = 20, max_iterations: int = 60,
                 tol: float = 1e-12, jit: bool = True, axial: bool = True, subdivisions: int = 1) -> None:
        super().__init__(robot)
        if robot.n_tendons == 0:
            raise ModelInputError(f"model 'pcc-statics' needs tendons; robot '{robot.name}' has none")
        if slack_width <= 0:
            raise ModelInputError(f"slack_width must be > 0 m, got {slack_width}")
        self.points_per_section = points_per_section
        self.max_iterations = max_iterations
        self.tol = tol
        self.jit = jit
        self.axial = bool(axial)
        self.dof = 3 if self.axial else 2      # per section: bend vector (2) [+ axial compression strain]
        self.bounds = robot.section_bounds()
        self.lengths = np.array([b - a for a, b in self.bounds])
        self.m = len(self.bounds)
        if int(subdivisions) < 1:
            raise ModelInputError(f"subdivisions must be >= 1, got {subdivisions}")
        self.subdivisions = int(subdivisions)
        # elements: each section split into `subdivisions` arcs of its own curvature (the tendon
        # moment is constant along a section, so they differ only under gravity)
        self.el_bounds, self.el_section = [], []
        for k, (a, b) in enumerate(self.bounds):
            for j in range(self.subdivisions):
                self.el_bounds.append((a + (b - a) * j / self.subdivisions, a + (b - a) * (j + 1) / self.subdivisions))
                self.el_section.append(k)
        self.el_lengths = np.array([b - a for a, b in self.el_bounds])
        self.ne = len(self.el_bounds)
        self.n = robot.n_tendons
        self.section_of = np.array([robot.tendon_section(i) for i in range(self.n)], dtype=int)
        self.eps = min(float(slack_width), SLACK_FORCE / float(self.tendon_stiffness_nominal().max()))
        self._specs = self._make_specs()
        self._layout = ParameterLayout("pcc-statics", self._specs)
        self._slices = self._layout.slices
        self.n_params = self._layout.size
        self._build()
        self._maps: dict[tuple[str, int], ca.Function] = {}
        self._kin_cache: dict[tuple, ca.Function] = {}

    # -- parameters -------------------------------------------------------------------------
    def tendon_stiffness_nominal(self) -> np.ndarray:
        """Nominal tendon stiffness (N/m) per section: the mean of its tendons' (the description's
        default where a tendon gives none, inextensible where neither does); the diagnosis kernel
        adds a compliance to it."""
        default = self.robot.effects.get("tendon_stiffness") or RIGID_TENDON_STIFFNESS
        per = np.array([t.stiffness if t.stiffness is not None else default for t in self.robot.tendons])
        return np.array([per[self.section_of == k].mean() if np.any(self.section_of == k) else default
                         for k in range(self.m)])

    def _make_specs(self) -> dict[str, ParamSpec]:
        m, n = self.m, self.n
        k0 = self.tendon_stiffness_nominal()
        lo_d, hi_d = self.robot.displacement_bounds()
        span = np.concatenate([np.abs(lo_d[np.isfinite(lo_d)]), np.abs(hi_d[np.isfinite(hi_d)])])
        zmax = max(0.01, 0.5 * float(span.max())) if span.size else 0.01
        pre0 = float(self.robot.effects.get("pretension", 0.0))
        return {
            "bending_stiffness_scale": ParamSpec(tuple([1.0] * m), 0.05, 20.0, "1", m,
                                                 "EI of each section relative to the description's E I"),
            "tendon_stiffness": ParamSpec(tuple(k0.tolist()), min(float(k0.min()) / 100.0, 100.0),
                                          float(k0.max()) * 100.0, "N/m", m,
                                          "axial stiffness of the tendons ending in each section (tendon + drive)"),
            "tendon_angle_offset": ParamSpec(tuple([0.0] * n), -0.6, 0.6, "rad", n,
                                             "correction to each tendon's angular position"),
            "zero_offset": ParamSpec(tuple([0.0] * n), -zmax, zmax, "m", n,
                                     "tendon stretch at zero command (> 0 taut, < 0 slack)"),
            "pretension": ParamSpec(tuple([pre0] * m), 0.0, 50.0, "N", m,
                                    "tension of a section's tendons at zero stretch (same effect as a common "
                                    "zero offset k * z in this inextensible model)"),
            "routing_radius_scale": ParamSpec(tuple([1.0] * m), 0.5, 2.0, "1", m,
                                              "effective routing radius of the tendons crossing each section"),
            "tendon_hardening": ParamSpec(tuple([0.0] * m), 0.0, 2000.0, "1/m", m,
                                          "tension-stiffening of the tendons ending in each section: "
                                          "T = k s (1 + c s) for stretch s (toe region of cables and drives)"),
            "axial_stiffness_scale": ParamSpec(tuple([1.0] * m), 1e-4, 10.0, "1", m,
                                               "axial stiffness EA of each section relative to the description's "
                                               "(compression under the tendon pull; only with axial=True)"),
            "gravity": ParamSpec(tuple(float(g) for g in self.robot.gravity), -20.0, 20.0, "m/s^2", 3,
                                 "gravity in the base frame (its norm absorbs a wrong mass)"),
        }

    def parameters(self) -> dict[str, ParamSpec]:
        return dict(self._specs)

    def assumptions(self) -> list[dict[str, str]]:
        """What this model assumes where the description is silent (:func:`description_assumptions`)."""
        return description_assumptions(self.robot)

    def nominal_vector(self) -> np.ndarray:
        return self._layout.nominal.copy()

    def pack(self, params: dict | None) -> np.ndarray:
        """{name: value} (missing names at nominal) -> the packed parameter vector."""
        return self._layout.pack(params)

    def param_slices(self) -> dict[str, slice]:
        return dict(self._slices)

    # -- symbolic model ---------------------------------------------------------------------
    def _mass_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Gravity quadrature: each section's mass (its disks plus the backbone) at three
        Gauss-Legendre points of the section (exact for a uniform mass distribution and shapes up to
        fifth order in s; the disks of the built-in robots are evenly spaced)."""
        nodes = np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
        weights = np.array([5.0, 8.0, 5.0]) / 18.0
        s_pts, m_pts = [], []
        mpl = self.robot.backbone.mass_per_length
        for k, (a, b) in enumerate(self.el_bounds):
            disks = sum(d.mass for d in self.robot.disks if (a < d.s <= b) or (k == 0 and d.s == a))
            total = disks + mpl * (b - a)
            if total <= 0:
                continue
            for x, w in zip(nodes, weights):
                s_pts.append(a + (b - a) * (x + 1) / 2)
                m_pts.append(total * w)
        return np.array(s_pts), np.array(m_pts)

    def _section_frac(self, s: float) -> tuple[int, float]:
        """(element index, fraction along it) of material arc length s."""
        s = float(np.clip(s, 0.0, self.robot.length))
        for k, (a, b) in enumerate(self.el_bounds):
            if s <= b + 1e-12:
                return k, (s - a) / (b - a)
        return self.ne - 1, 1.0

    def _kinematics(self, B, stations: list[float]):
        """Symbolic positions and rotations at arc lengths ``stations`` from bend vectors B (2m)."""
        order = sorted(range(len(stations)), key=lambda i: stations[i])
        out_p, out_R = [None] * len(stations), [None] * len(stations)
        p0, R0 = ca.DM.zeros(3), ca.DM.eye(3)
        frames = []
        for k in range(self.ne):
            frames.append((p0, R0))
            p, R = _arc_local(*self._section_vars(B, k), 1.0)
            p0, R0 = p0 + R0 @ p, R0 @ R
        for i in order:
            k, frac = self._section_frac(stations[i])
            pk, Rk = frames[k]
            p, R = _arc_local(*self._section_vars(B, k), frac)
            out_p[i], out_R[i] = pk + Rk @ p, Rk @ R
        return out_p, out_R

    def _section_vars(self, B, k: int):
        """(bx, by, current length) of element k from the state vector."""
        bx, by = B[self.dof * k], B[self.dof * k + 1]
        length = self.el_lengths[k] * (1 - B[self.dof * k + 2]) if self.axial else self.el_lengths[k]
        return bx, by, length

    def arcs(self, state) -> list[Arc]:
        """Circular arcs of a solved state (bend vector and compressed length per element)."""
        b = np.asarray(state, dtype=float)
        d = self.dof
        return [Arc(b[d * k], b[d * k + 1],
                    self.el_lengths[k] * (1 - b[d * k + 2]) if self.axial else self.el_lengths[k])
                for k in range(self.ne)]

    def _build(self) -> None:
        n = self.n
        B = ca.SX.sym("b", self.dof * self.ne)
        q = ca.SX.sym("q", n)
        th = ca.SX.sym("theta", self.n_params)
        sl = self._slices
        scale = th[sl["bending_stiffness_scale"]]
        kt = th[sl["tendon_stiffness"]]
        dang = th[sl["tendon_angle_offset"]]
        z = th[sl["zero_offset"]]
        pre = th[sl["pretension"]]
        rho = th[sl["routing_radius_scale"]]
        hard = th[sl["tendon_hardening"]]
        axial = th[sl["axial_stiffness_scale"]]
        EA = self.robot.backbone.axial_stiffness
        g = th[sl["gravity"]]
        EI = self.robot.backbone.bending_stiffness
        energy = 0
        for k in range(self.ne):
            sec = self.el_section[k]
            bx, by = B[self.dof * k], B[self.dof * k + 1]
            energy += 0.5 * EI * scale[sec] / self.el_lengths[k] * (bx ** 2 + by ** 2)
            if self.axial:
                energy += 0.5 * EA * axial[sec] * self.el_lengths[k] * B[self.dof * k + 2] ** 2
        eps = self.eps
        tensions = []
        for i, t in enumerate(self.robot.tendons):
            e = int(self.section_of[i])
            k_i = kt[e]
            short = 0
            for k in range(self.ne):
                sec = self.el_section[k]
                if sec > e:
                    continue
                s0, s1 = self.el_bounds[k]
                a0 = t.angle + dang[i] + t.twist * s0
                if abs(t.twist) < 1e-12:
                    c, s = ca.cos(a0), ca.sin(a0)
                else:
                    span = t.twist * (s1 - s0)
                    c, s = (ca.sin(a0 + span) - ca.sin(a0)) / span, (ca.cos(a0) - ca.cos(a0 + span)) / span
                short += rho[sec] * t.offset * (c * B[self.dof * k] + s * B[self.dof * k + 1])
                if self.axial:
                    short += self.el_lengths[k] * B[self.dof * k + 2]
            x = q[i] + z[i] + pre[e] / k_i - short
            root = ca.sqrt(x * x + eps * eps)
            c_i = hard[e]
            # Phi(x) = int sigma + c int sigma^2, sigma = (x + root) / 2
            energy += k_i * (0.25 * (x * x + x * root + eps * eps * ca.asinh(x / eps))
                             + c_i * 0.25 * (2 * x ** 3 / 3 + eps * eps * x + 2 * root ** 3 / 3))
            sig = 0.5 * (x + root)
            tensions.append(k_i * sig * (1 + c_i * sig))
        s_mass, m_mass = self._mass_points()
        if s_mass.size:
            pts, _ = self._kinematics(B, list(s_mass))
            for pj, mj in zip(pts, m_mass):
                energy -= mj * ca.dot(g, pj)
        F = ca.gradient(energy, B)
        H = ca.jacobian(F, B)
        dF = ca.jacobian(F, th)
        T = ca.vertcat(*tensions)
        self._sym = (B, q, th)
        funs = [ca.Function("pcc_efh", [B, q, th], [energy, F, H]), ca.Function("pcc_e", [B, q, th], [energy]),
                ca.Function("pcc_sens", [B, q, th], [H, dF, T]), ca.Function("pcc_t", [B, q, th], [T])]
        self._symbolic = {f.name(): f for f in funs}
        compiled = compile_functions(funs, "pcc_statics") if self.jit else None
        self.compiled = compiled is not None
        use = compiled or self._symbolic
        self._fun_efh, self._fun_e, self._fun_sens, self._fun_t = (use[f.name()] for f in funs)

    def _mapped(self, which: str, N: int) -> ca.Function:
        key = (which, N)
        if key not in self._maps:
            base = {"efh": self._fun_efh, "e": self._fun_e, "sens": self._fun_sens, "t": self._fun_t}[which]
            if len(self._maps) > 64:
                self._maps.clear()
            self._maps[key] = base.map(N, "serial")
        return self._maps[key]

    def _kin_function(self, stations: tuple[float, ...]) -> ca.Function:
        if stations not in self._kin_cache:
            B = ca.SX.sym("b", self.dof * self.ne)
            ps, Rs = self._kinematics(B, list(stations))
            P = ca.horzcat(*ps)                     # 3 x S
            Rm = ca.horzcat(*[ca.reshape(R, 9, 1) for R in Rs])   # 9 x S (column-major)
            dP = ca.jacobian(ca.reshape(P, -1, 1), B)
            dR = ca.jacobian(ca.reshape(Rm, -1, 1), B)
            self._kin_cache[stations] = ca.Function("pcc_kin", [B], [P, Rm, dP, dR])
        return self._kin_cache[stations]

    # -- solving ----------------------------------------------------------------------------
    def actuator_names(self) -> list[str]:
        return self.robot.tendon_names()

    def actuator_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.robot.displacement_bounds()

    def solve_batch(self, U, params: dict | None = None, theta: np.ndarray | None = None,
                    warm: np.ndarray | None = None, stations: tuple[float, ...] | None = None,
                    sensitivities: bool = False) -> BatchResult:
        """Equilibria of many samples (rows of U, displacements in m) at once.

        ``warm``: bend vectors to start from (e.g. the previous solution). ``stations``: arc lengths
        at which to return positions and rotations; with ``sensitivities`` also their derivatives
        with respect to the packed parameter vector (order of :meth:`parameters`)."""
        U = np.atleast_2d(np.asarray(U, dtype=float))
        if U.shape[1] != self.n:
            raise ModelInputError(f"{self.robot.name}: expected {self.n} displacements per sample, got {U.shape[1]}")
        if not np.all(np.isfinite(U)):
            raise ModelInputError(f"{self.robot.name}: displacements must be finite")
        theta = self.pack(params) if theta is None else np.asarray(theta, dtype=float)
        N, M2 = U.shape[0], self.dof * self.ne
        Bm = np.zeros((N, M2)) if warm is None else np.array(warm, dtype=float).reshape(N, M2)
        converged = np.zeros(N, dtype=bool)
        active = np.arange(N)
        it = 0
        eye = np.eye(M2)
        for it in range(1, self.max_iterations + 1):
            if active.size == 0:
                break
            Ua, Ba = U[active], Bm[active]
            E, F, H = self._mapped("efh", active.size)(Ba.T, Ua.T, theta)
            E = np.asarray(E).reshape(-1)
            F = np.asarray(F).T                                       # (Na, M2)
            H = np.asarray(H).reshape(M2, active.size, M2).transpose(1, 0, 2)
            H = 0.5 * (H + H.transpose(0, 2, 1))
            lam = np.linalg.eigvalsh(H)[:, 0]
            hscale = np.abs(np.einsum("nii->n", H)) / M2 + 1e-300
            shift = np.where(lam < 1e-8 * hscale, 1e-8 * hscale - lam, 0.0)
            step = -np.linalg.solve(H + shift[:, None, None] * eye, F[..., None])[..., 0]
            # backtracking line search on the energy (Armijo), vectorised
            t = np.ones(active.size)
            slope = np.einsum("ni,ni->n", F, step)
            accepted = np.zeros(active.size, dtype=bool)
            for _ in range(30):
                trial = Ba + t[:, None] * step
                Et = np.asarray(self._mapped("e", active.size)(trial.T, Ua.T, theta)).reshape(-1)
                ok = (Et <= E + 1e-4 * t * slope + 1e-15 * np.abs(E)) | ~np.isfinite(slope)
                accepted |= ok
                if np.all(accepted):
                    break
                t = np.where(accepted, t, 0.5 * t)
            Bm[active] = Ba + t[:, None] * step
            done = np.max(np.abs(t[:, None] * step), axis=1) < self.tol
            converged[active[done]] = True
            active = active[~done]
        T = np.asarray(self._mapped("t", N)(Bm.T, U.T, theta)).T
        result = BatchResult(Bm, T, it, converged)
        if stations is not None:
            kin = self._kin_function(tuple(float(s) for s in stations))
            S = len(stations)
            P, Rm, dP, dR = kin.map(N, "serial")(Bm.T)
            result.positions = np.asarray(P).reshape(3, N, S).transpose(1, 2, 0)
            result.rotations = (np.asarray(Rm).reshape(9, N, S).transpose(1, 2, 0)
                                .reshape(N, S, 3, 3).transpose(0, 1, 3, 2))
            if sensitivities:
                Hs, dF, _ = self._mapped("sens", N)(Bm.T, U.T, theta)
                Hs = np.asarray(Hs).reshape(M2, N, M2).transpose(1, 0, 2)
                dF = np.asarray(dF).reshape(M2, N, self.n_params).transpose(1, 0, 2)
                dB = -np.linalg.solve(Hs, dF)                                   # (N, M2, P)
                dP = np.asarray(dP).reshape(3 * S, N, M2).transpose(1, 0, 2)    # (N, 3S, M2)
                dR = np.asarray(dR).reshape(9 * S, N, M2).transpose(1, 0, 2)
                dPth = np.einsum("nab,nbp->nap", dP, dB)                        # (N, 3S, P)
                dRth = np.einsum("nab,nbp->nap", dR, dB)
                # rows of dP are column-major (x, y, z per station): index = 3 * station + axis
                result.d_positions = dPth.reshape(N, S, 3, self.n_params)
                # rows of dR: station-major blocks of 9, each column-major (R[r, c] at 3 c + r)
                result.d_rotations = dRth.reshape(N, S, 3, 3, self.n_params).transpose(0, 1, 3, 2, 4)
        return result

    # -- Model interface --------------------------------------------------------------------
    def forward(self, u, *, params: dict | None = None, loads=None, gravity=None, warm: bool = True,
                points_per_section: int | None = None) -> Shape:
        """Each solve starts from the straight rod (``warm`` has no effect); gravity is the fitted
        parameter ``gravity`` (``params=``), not a forward input."""
        self.refuse_unsupported(loads, gravity)
        u = self.check_actuation(u, what="displacement")
        res = self.solve_batch(u[None, :], params)
        b = res.bend[0]
        arcs = self.arcs(b)
        pps = self.points_per_section if points_per_section is None else points_per_section
        shape = backbone_from_arcs(arcs, pps)
        # material arc length (of the undeformed backbone), so markers at s stay attached when the
        # sections compress
        shape.s = np.concatenate([[0.0]] + [a + (b_ - a) * np.arange(1, pps + 1) / pps for a, b_ in self.el_bounds])
        shape.info = {"state": b.tolist(), "arcs": [(a.theta, a.phi, a.length) for a in arcs],
                      "tensions": res.tension[0].tolist(), "converged": bool(res.converged[0]),
                      "iterations": res.iterations}
        if not res.converged[0]:
            shape.info["message"] = f"Newton did not converge in {self.max_iterations} iterations"
        return shape

    def marker_frames(self, U, stations, params: dict | None = None, warm=None, jacobian: bool = False):
        """Calibration fast path: positions (N, S, 3) and frames (N, S, 3, 3) at arc lengths
        ``stations`` for all rows of U, with derivatives with respect to the packed parameters
        (order of :meth:`parameters`) when ``jacobian``; ``warm`` / the returned state are bend
        vectors to start the next solve from."""
        U = np.atleast_2d(np.asarray(U, dtype=float))
        if warm is not None and np.shape(warm) != (U.shape[0], self.dof * self.ne):
            warm = None
        res = self.solve_batch(U, params, warm=warm, stations=tuple(stations), sensitivities=jacobian)
        return res.positions, res.rotations, res.d_positions, res.d_rotations, res.bend

    def tensions(self, u, params: dict | None = None) -> np.ndarray:
        """Tendon tensions (N) at equilibrium."""
        return self.solve_batch(np.atleast_2d(u), params).tension[0]

    # -- calibration hook -------------------------------------------------------------------
    def calibrated_description(self, params: dict[str, Any]) -> tuple[dict, dict]:
        """Fold fitted parameters into a robot description table where the tendon-rod schema has a
        place for them (tendon angles, per-tendon stiffness, E, gravity); return the table and the
        parameters that remain (to pass as ``params=`` with the new description)."""
        import copy

        theta = self.pack(params)
        get = lambda name: theta[self._slices[name]]  # noqa: E731
        raw = copy.deepcopy(self.robot.to_dict())
        scale = get("bending_stiffness_scale")
        mean_scale = float(np.exp(np.sum(self.lengths * np.log(scale)) / self.lengths.sum()))
        raw["backbone"]["youngs_modulus"] = float(raw["backbone"]["youngs_modulus"] * mean_scale)
        for i, t in enumerate(raw["tendons"]):
            t["angle"] = float(t["angle"] + get("tendon_angle_offset")[i])
            t["stiffness"] = float(get("tendon_stiffness")[self.section_of[i]])
        raw["gravity"] = [float(v) for v in get("gravity")]
        axial = get("axial_stiffness_scale")
        mean_axial = float(np.exp(np.sum(self.lengths * np.log(axial)) / self.lengths.sum()))
        raw["backbone"]["axial_modulus"] = float(self.robot.backbone.axial_modulus * mean_axial)
        rest = {
            "bending_stiffness_scale": (scale / mean_scale).tolist(),
            "axial_stiffness_scale": (axial / mean_axial).tolist(),
            "zero_offset": get("zero_offset").tolist(),
            "pretension": get("pretension").tolist(),
            "routing_radius_scale": get("routing_radius_scale").tolist(),
            "tendon_hardening": get("tendon_hardening").tolist(),
        }
        return raw, rest
