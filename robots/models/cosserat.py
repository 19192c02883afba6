"""Cosserat-rod statics of tendon-driven robots: forward (Newton on a collocation transcription)
and inverse (a reduced-space SQP on the tendon tensions).

The rod equations live in :mod:`robots.models.cosserat_equations`; the transcription is the
generic :mod:`solvers.collocation`; the square forward system is solved by
:mod:`solvers.newton`. Everything symbolic is built once per robot, discretisation and set of
load stations, then reused for every solve (warm-started from the previous solution).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import casadi as ca
import numpy as np

from robots.errors import ModelInputError
from robots.models.base import Capabilities, InverseResult, Model, ParamSpec, Shape, TipTarget
from robots.models.cosserat_equations import RodEquations, RodLayout, Scales, quat_to_rot_np, rot_to_quat_np
from robots.models.loads import Loads
from robots.models.so3 import rotvec_to_matrix_batch
from solvers import codegen, compiled_newton
from solvers.collocation import CollocationScheme, CondensedSolver, build_mesh, transcribe
from solvers.compiled_newton import CompiledNewton, load_compiled
from solvers.compiled_sqp import CompiledSQP, SQPProblem, load_compiled_sqp
from solvers.errors import SolverError
from solvers.newton import BufferedFunction, NewtonSolver, SparsePattern
from solvers.small_qp import closest_step, warm_qp

VARIANTS = ("cosserat", "kirchhoff")
COMPILED_MODES = ("off", "auto", "on")


class ParamLayout:
    """Named slices of the flat SI parameter vector p."""

    def __init__(self, entries: list[tuple[str, int]]):
        self.slices: dict[str, slice] = {}
        k = 0
        for name, size in entries:
            self.slices[name] = slice(k, k + size)
            k += size
        self.size = k

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]


@dataclass
class Solution:
    """A converged forward solve: unknowns, parameters and what Newton did. ``lu`` is the last
    factorisation Newton used (a nearby Jacobian, good for chord steps of the next solve);
    ``jac_nonzeros`` is the Jacobian at the solution, factored on demand for sensitivities.
    ``compiled_factor``: the compiled path's condensed factor (its chord steps' warm start);
    ``path``: which solver converged, ``compiled`` or ``fallback`` (Python Newton)."""

    w: np.ndarray
    p: np.ndarray
    iterations: int
    residual: float
    lu: Any
    seconds: float
    continuation: int = 0
    jac_nonzeros: np.ndarray | None = None
    exact_lu: Any = None
    info: dict = field(default_factory=dict)
    compiled_factor: np.ndarray | None = None
    path: str = "fallback"


class RodProblem:
    """The transcribed rod of one robot for one choice of variant, discretisation, actuation and
    load stations (arc lengths where point loads may act)."""

    def __init__(self, robot, variant: str, scheme: CollocationScheme, max_step: float,
                 stations: tuple[float, ...], actuation: str, slack_smoothing: float):
        self.robot = robot
        bb = robot.backbone
        self.L = robot.length
        self.scales = Scales(self.L, bb.bending_stiffness)
        self.n_t = robot.n_tendons
        self.sections = robot.section_bounds()
        self.n_sec = len(self.sections)
        self.stations = tuple(sorted(set(stations)))
        self.disks = [d for d in robot.disks if d.s > 1e-12]
        self.layout = RodLayout(self.n_t, variant == "kirchhoff", actuation == "displacement")
        self.slack_smoothing = slack_smoothing
        events = [b for _, b in self.sections] + list(self.stations) + [d.s for d in self.disks]
        self.mesh = build_mesh(self.L, events, max_step) / self.L   # dimensionless
        self.twist = np.array([t.twist for t in robot.tendons])
        self.ends = np.array([t.end for t in robot.tendons])
        self.scheme = scheme
        self.eq = self._equations()
        self.P = ParamLayout(self._param_entries())
        self._build(scheme)
        self.compiled: CompiledNewton | None = None   # set by CosseratModel per its option
        self.compiled_sqp: CompiledSQP | None = None  # likewise, for the inverse statics

    def code_key(self) -> str:
        """Cache key of this problem's compiled solver: everything the generated code bakes in
        (the description and what is derived from it, the discretisation, the class)."""
        return codegen.cache_key(type(self).__module__, type(self).__qualname__, self.robot.to_dict(),
                                 self.layout, self.scheme, self.slack_smoothing, self.stations,
                                 self.mesh.tolist(), self.twist.tolist(), self.ends.tolist(),
                                 [d.s for d in self.disks], self.sections, self.scales)

    def load_compiled_sqp(self, required: bool) -> CompiledSQP | None:
        """The compiled SQP iterations of this problem (:mod:`solvers.compiled_sqp`), its
        factorisations on the compiled Jacobian when the forward library is loaded, else the VM's."""
        jacobian = (self.compiled.jacobian if self.compiled is not None
                    else compiled_newton.build_functions(self.tr, self.P.size, "rod")[1])
        return load_compiled_sqp(self.tr, self.dG_dact.fun, jacobian, self.P.size, self.code_key(), self.E,
                                 self.P["act"], self.L, required, stderr_note)

    # -- symbolic construction -------------------------------------------------------------------
    def section_of(self, s_si: float) -> int:
        for k, (a, b) in enumerate(self.sections):
            if s_si <= b + 1e-12:
                return k
        return self.n_sec - 1

    def active(self, k: int) -> np.ndarray:
        mid = 0.5 * (self.mesh[k] + self.mesh[k + 1]) * self.L
        return (mid < self.ends).astype(float)

    def _equations(self) -> RodEquations:
        return RodEquations(self.layout)

    def _param_entries(self) -> list[tuple[str, int]]:
        """Named blocks of the flat parameter vector (subclasses append theirs)."""
        n_st, n_d = len(self.stations), len(self.disks)
        return [
            ("act", self.n_t), ("gravity", 3), ("station_force", 3 * n_st), ("station_moment", 3 * n_st),
            ("EIx", self.n_sec), ("EIy", self.n_sec), ("GJ", self.n_sec), ("EA", self.n_sec),
            ("GAx", self.n_sec), ("GAy", self.n_sec), ("rhoA", self.n_sec),
            ("dist_force", 3 * self.n_sec), ("dist_moment", 3 * self.n_sec),
            ("r", self.n_t), ("theta", self.n_t), ("disk_mass", n_d),
            ("k", self.n_t), ("pre", self.n_t), ("zero", self.n_t)]

    def _interval_params(self, p, k: int):
        """q_k of :class:`RodEquations` on interval k, as an expression of p."""
        P, sc, L = self.P, self.scales, self.L
        F0, M0, EI0 = sc.force, sc.moment, sc.stiffness
        g = p[P["gravity"]]
        sec = self.section_of(0.5 * (self.mesh[k] + self.mesh[k + 1]) * L)
        act = self.active(k)
        tau = p[P["act"]] / F0 * act if not self.layout.displacement else ca.DM.zeros(self.n_t)
        bend = ca.vertcat(p[P["EIx"]][sec], p[P["EIy"]][sec], p[P["GJ"]][sec]) / EI0
        axial = ca.vertcat(p[P["EA"]][sec], p[P["GAx"]][sec], p[P["GAy"]][sec]) / F0
        fdist = (p[P["rhoA"]][sec] * g + p[P["dist_force"]][3 * sec:3 * sec + 3]) * L / F0
        ldist = p[P["dist_moment"]][3 * sec:3 * sec + 3] * L / M0
        return ca.vertcat(tau, ca.DM(act), bend, axial, fdist, ldist, p[P["r"]] / L, p[P["theta"]],
                          ca.DM(self.twist * L))

    def _point_load(self, p, s_dimless: float, y):
        """Force and moment (SI, base frame) applied at this arc length (stations and disk weights);
        ``y`` is the state there (unused in statics; the dynamics adds the disks' inertia)."""
        P, L = self.P, self.L
        g = p[P["gravity"]]
        force = ca.DM.zeros(3)
        moment = ca.DM.zeros(3)
        for j, s in enumerate(self.stations):
            if abs(s / L - s_dimless) < 1e-12:
                force = force + p[P["station_force"]][3 * j:3 * j + 3]
                moment = moment + p[P["station_moment"]][3 * j:3 * j + 3]
        for j, d in enumerate(self.disks):
            if abs(d.s / L - s_dimless) < 1e-12:
                force = force + p[P["disk_mass"]][j] * g
        return force, moment

    def _jump(self, p, k: int, y_end):
        """Total wrench across a mesh boundary: drops by the point load applied there."""
        F0, M0 = self.scales.force, self.scales.moment
        force, moment = self._point_load(p, self.mesh[k], y_end)
        out = ca.SX(y_end)
        out[7:10] = y_end[7:10] - force / F0
        out[10:13] = y_end[10:13] - moment / M0
        return out

    def _bc(self, p, y0, yL):
        """Clamped base; the tip wrench equals the point load there (and the tension law)."""
        F0, M0 = self.scales.force, self.scales.moment
        base = [y0[0:3], y0[3:7] - ca.DM([1, 0, 0, 0])]
        if self.layout.displacement:
            base.append(y0[self.layout.length_slice()])
        force, moment = self._point_load(p, 1.0, yL)
        tip = [yL[7:10] - force / F0, yL[10:13] - moment / M0]
        if self.layout.displacement:
            tip.append(yL[self.layout.tension_slice()] - self.tension_law(yL, p) / F0)
        return ca.vertcat(*base, *tip)

    def _transcribe(self, p, scheme: CollocationScheme):
        return transcribe(ny=self.layout.ny, nz=self.layout.nz, p=p, mesh=self.mesh, f=self.eq.f,
                          g=self.eq.g, interval_params=lambda k: self._interval_params(p, k),
                          jump=lambda k, y: self._jump(p, k, y), bc=lambda y0, yL: self._bc(p, y0, yL),
                          scheme=scheme, name="rod")

    def _build(self, scheme: CollocationScheme) -> None:
        P = self.P
        p = ca.SX.sym("p", P.size)
        self.p_sym = p
        self.tr = self._transcribe(p, scheme)
        w = ca.SX.sym("w", self.tr.size)
        G = self.tr.residual(w, p)
        act = p[P["act"]]
        self.newton = NewtonSolver(self.tr.jacobian, tol=1e-10, max_iter=60,
                                   linear_solver=CondensedSolver(self.tr, self.tr.jacobian.sparsity_out(1)),
                                   residual=self.tr.residual)
        # sensitivities of the residual to every parameter (for inverse statics and calibration)
        self.dG_dp = BufferedFunction(ca.Function("rod_dGdp", [w, p], [ca.jacobian(G, p)]))
        self.dG_dp_pattern = SparsePattern(self.dG_dp.fun.sparsity_out(0))
        # the actuation block alone is what inverse statics needs at every iteration
        self.dG_dact = BufferedFunction(ca.Function("rod_dGdact", [w, p], [ca.densify(ca.jacobian(G, act))]))
        # the tip position is linear in w: tip~ = E w
        self.tip_rows = ca.Function("tip", [w], [self.tr.end_state(w)[0:3]])
        E = ca.jacobian(self.tr.end_state(w)[0:3], w)
        self.E = np.array(ca.DM(ca.Function("E", [w], [E])(np.zeros(self.tr.size))).full())
        self.scheme = scheme
        self.quad = scheme.quadrature_weights()
        self._shooting_parts = (lambda k: self._interval_params(p, k), lambda k, y: self._jump(p, k, y),
                                lambda y0, yL: self._bc(p, y0, yL))
        # the tip tangent R(h_tip) e3 and its derivative, for direction targets
        from robots.models.cosserat_equations import quat_to_rot
        tangent = quat_to_rot(self.tr.end_state(w)[3:7])[:, 2]
        self.tip_tangent = BufferedFunction(ca.Function("tip_tangent", [w],
                                                        [tangent, ca.densify(ca.jacobian(tangent, w))]))
        # shape() once per inverse solve: node arc lengths and the end state without per-call rebuilding
        self._node_s = np.append(self.tr.node_s().reshape(-1), self.mesh[-1])
        self._end_state = BufferedFunction(self.tr.end_state)
        self._nominal: np.ndarray | None = None

    def shooting_problem(self, p: np.ndarray, tensions: np.ndarray):
        """The same equations as a :class:`solvers.shooting.ShootingProblem` (numeric), for the
        independent cross-check and the benchmark baseline. Unknowns: base force and moment
        (and the tensions under displacement actuation)."""
        from solvers.shooting import ShootingProblem

        interval_params, jump, bc = self._shooting_parts
        ny, nz = self.layout.ny, self.layout.nz
        y, z, s = ca.SX.sym("y", ny), ca.SX.sym("z", nz), ca.SX.sym("s")
        q_syms = [interval_params(k) for k in range(len(self.mesh) - 1)]
        qfun = ca.Function("q", [self.p_sym], q_syms)
        qs = [np.array(v).reshape(-1) for v in qfun(p)]
        qsym = ca.SX.sym("q", self.eq.q_size)
        f = ca.Function("f", [y, z, s, qsym], [self.eq.f(y, z, s, qsym)])
        gexpr = self.eq.g(y, z, s, qsym)
        gfun = ca.Function("g", [y, z, s, qsym], [gexpr, ca.jacobian(gexpr, z)])
        jumps = [None] + [ca.Function("jump", [y, self.p_sym], [jump(k, y)]) for k in range(1, len(self.mesh) - 1)]
        y0s, yLs = ca.SX.sym("y0", ny), ca.SX.sym("yL", ny)
        bcfun = ca.Function("bc", [y0s, yLs, self.p_sym], [bc(y0s, yLs)])
        y0 = np.zeros(ny)
        y0[3] = 1.0
        free = list(range(7, 13))
        if self.layout.displacement:
            y0[self.layout.tension_slice()] = tensions / self.scales.force
            free += list(range(13, 13 + self.n_t))
        rows = np.arange(7 + (self.n_t if self.layout.displacement else 0), ny)
        z0 = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]) if nz == 6 else np.zeros(3)
        return ShootingProblem(
            mesh=self.mesh,
            f=lambda yy, zz, ss, k: np.array(f(yy, zz, ss, qs[k])).reshape(-1),
            g=lambda yy, zz, ss, k: (lambda r, J: (np.array(r).reshape(-1), np.array(J.full())))(
                *gfun(yy, zz, ss, qs[k])),
            jump=lambda k, yy: np.array(jumps[k](yy, p)).reshape(-1),
            bc=lambda a, b: np.array(bcfun(a, b, p)).reshape(-1),
            y0=y0, free=np.array(free), rows=rows, z0=z0)

    def tension_law(self, yL, p):
        """Displacement actuation: tau = k * smax(delta + pre/k + zero - (l_rest - l)) with a smooth
        max (softplus of width ``slack_smoothing`` N: error <= smoothing * ln 2 at the kink)."""
        P, L = self.P, self.L
        k = p[P["k"]]
        r = p[P["r"]]
        rest = ca.DM(self.ends) * ca.sqrt(1 + (r * ca.DM(self.twist)) ** 2)
        lengths = yL[self.layout.length_slice()] * L
        e = p[P["act"]] + p[P["pre"]] / k + p[P["zero"]] - (rest - lengths)
        x = k * e / self.slack_smoothing
        return self.slack_smoothing * (ca.fmax(x, 0) + ca.log1p(ca.exp(-ca.fabs(x))))

    # -- numeric helpers -----------------------------------------------------------------------
    def nominal_params(self) -> np.ndarray:
        """The description's parameter vector (a copy: callers edit it)."""
        if self._nominal is None:
            self._nominal = self._nominal_params()
        return self._nominal.copy()

    def _nominal_params(self) -> np.ndarray:
        P, robot, bb = self.P, self.robot, self.robot.backbone
        p = np.zeros(P.size)
        p[P["gravity"]] = robot.gravity
        for name, value in (("EIx", bb.bending_stiffness), ("EIy", bb.bending_stiffness),
                            ("GJ", bb.torsional_stiffness), ("EA", bb.axial_stiffness),
                            ("GAx", bb.shear_stiffness), ("GAy", bb.shear_stiffness), ("rhoA", bb.mass_per_length)):
            p[P[name]] = value
        p[P["r"]] = [t.offset for t in robot.tendons]
        p[P["theta"]] = [t.angle for t in robot.tendons]
        p[P["disk_mass"]] = [d.mass for d in self.disks]
        stiff = robot.effects.get("tendon_stiffness", 1e5)
        p[P["k"]] = [t.stiffness if t.stiffness is not None else stiff for t in robot.tendons]
        p[P["pre"]] = robot.effects.get("pretension", 0.0)
        return p

    def guess(self, p: np.ndarray, tensions: np.ndarray) -> np.ndarray:
        """Initial unknowns: the constant-curvature shape of the tendon moments, corrected by two
        Picard passes of linear beam theory for gravity and point loads (a straight rod is a poor
        start: Newton was seen to fail from it)."""
        P, L, sc = self.P, self.L, self.scales
        grid = np.unique(np.concatenate([np.linspace(0, L, 49), self.mesh * L]))
        sec = np.array([self.section_of(min(s + 1e-9, L)) for s in grid])
        EI = p[P["EIx"]][sec]
        r, th = p[P["r"]], p[P["theta"]]
        # tendon moment in the body frame: sum tau r x e3 = (tau r_y, -tau r_x, 0)
        active = grid[:, None] < self.ends[None, :] - 1e-12
        phase = th[None, :] + self.twist[None, :] * grid[:, None]
        rx, ry = r * np.cos(phase), r * np.sin(phase)
        m_tendon = np.stack([np.sum(active * tensions * ry, axis=1), -np.sum(active * tensions * rx, axis=1),
                             np.zeros(grid.size)], axis=1)
        u = -m_tendon / EI[:, None]
        g = p[P["gravity"]]
        loaded = np.any(g != 0) or np.any(p[P["station_force"]] != 0) or np.any(p[P["station_moment"]] != 0) \
            or np.any(p[P["dist_force"]] != 0) or np.any(p[P["dist_moment"]] != 0)
        for _ in range(2 if loaded else 0):
            pos, rot = _integrate_frames(grid, u)
            n_glob, m_glob = self._static_wrench(grid, pos, p, g, sec)
            u_new = (np.einsum("nji,nj->ni", rot, m_glob) - m_tendon) / EI[:, None]
            u_new[:, 2] = 0.0
            u = u_new
        pos, rot = _integrate_frames(grid, u)
        n_glob, m_glob = self._static_wrench(grid, pos, p, g, sec)
        quat = rot_to_quat_np(rot)
        yz = {"p": pos / L, "h": quat, "n": n_glob / sc.force, "m": m_glob / sc.moment, "u": u * L}

        def interp(key, s):
            return np.column_stack([np.interp(s, grid, yz[key][:, c]) for c in range(yz[key].shape[1])])

        def y_of_s(s_dimless):
            s = s_dimless * L
            out = np.hstack([interp(key, s) for key in ("p", "h", "n", "m")])
            if self.layout.displacement:
                out = np.hstack([out, np.tile(tensions / sc.force, (s.size, 1)),
                                 np.minimum(s[:, None], self.ends[None, :]) / L])
            return out

        def z_of_s(s_dimless):
            uu = interp("u", s_dimless * L)
            if self.layout.kirchhoff:
                return uu
            return np.hstack([np.tile([0.0, 0.0, 1.0], (uu.shape[0], 1)), uu])

        return self.tr.guess(y_of_s, z_of_s)

    def _static_wrench(self, grid, pos, p, g, sec):
        """Internal force and moment (base frame) in equilibrium with the external loads on a given
        shape: n(s) = sum of loads beyond s, m(s) = their moments about p(s)."""
        P = self.P
        dist = p[P["dist_force"]].reshape(-1, 3)[sec]
        f = p[P["rhoA"]][sec][:, None] * g[None, :] + dist
        seg = np.diff(grid)[:, None]
        fm = 0.5 * (f[:-1] + f[1:]) * seg                            # force on each segment
        mid = 0.5 * (pos[:-1] + pos[1:])
        forces = [(fm, mid)]
        for j, s in enumerate(self.stations):
            forces.append((p[P["station_force"]][3 * j:3 * j + 3][None, :], None, s,
                           p[P["station_moment"]][3 * j:3 * j + 3]))
        for j, d in enumerate(self.disks):
            forces.append((p[P["disk_mass"]][j] * g[None, :], None, d.s, np.zeros(3)))
        # distributed part: cumulative sums from the tip
        n = np.zeros((grid.size, 3))
        n[:-1] = np.cumsum(fm[::-1], axis=0)[::-1]
        first = np.cumsum(np.cross(mid, fm)[::-1], axis=0)[::-1]    # sum of mid x f beyond s
        m = np.zeros((grid.size, 3))
        m[:-1] = first - np.cross(pos[:-1], n[:-1])
        for entry in forces[1:]:
            force, _, s, moment = entry
            force = force[0]
            pj = np.array([np.interp(s, grid, pos[:, c]) for c in range(3)])
            mask = grid < s - 1e-12
            n[mask] += force
            m[mask] += moment + np.cross(pj[None, :] - pos[mask], force[None, :])
        return n, m

    def shape(self, sol: Solution) -> Shape:
        s = self._node_s   # what tr.states(w) returns, from buffers
        y = np.vstack([sol.w[self.tr.y_index].reshape(-1, self.tr.ny), self._end_state(sol.w)[0]])
        sc = self.scales
        shape = Shape(s * self.L, y[:, 0:3] * self.L, quat_to_rot_np(y[:, 3:7]), y[:, 7:10] * sc.force,
                      y[:, 10:13] * sc.moment)
        return shape

    def tendon_shortening(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Tendon displacements (m, + = shortened) implied by the solved shape: rest path length
        minus deformed path length, by the collocation quadrature."""
        P, L = self.P, self.L
        s_c, z = self.tr.algebraic(w)
        if self.layout.kirchhoff:
            v = np.tile([0.0, 0.0, 1.0], (z.shape[0], 1))
            u = z
        else:
            v, u = z[:, :3], z[:, 3:]
        h = np.diff(self.mesh)
        weights = (h[:, None] * self.quad[None, :]).reshape(-1)
        r = p[P["r"]] / L
        # all tendons at once (tendon, node, component): the same operations as one by one
        phase = p[P["theta"]][:, None] + (self.twist * L)[:, None] * s_c[None, :]
        cos, sin, zero = np.cos(phase), np.sin(phase), np.zeros_like(phase)
        ri = r[:, None, None] * np.stack([cos, sin, zero], axis=-1)
        dri = (r * self.twist * L)[:, None, None] * np.stack([-sin, cos, zero], axis=-1)
        rate = np.linalg.norm(v[None] + np.cross(u[None], ri) + dri, axis=-1)
        active = (s_c[None, :] * L < self.ends[:, None]).astype(float)
        lengths = np.sum(weights[None, :] * rate * active, axis=1) * L
        rest = self.ends * np.sqrt(1 + (p[P["r"]] * self.twist) ** 2)
        return rest - lengths

    def tensions(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        if not self.layout.displacement:
            return p[self.P["act"]].copy()
        return w[self.tr.y_index[-1, -1, self.layout.tension_slice()]] * self.scales.force


def stderr_note(message: str) -> None:
    """What the compiled paths announce (a build, a fallback), on stderr where progress goes."""
    print(f"crp: {message}", file=sys.stderr, flush=True)


def _integrate_frames(grid: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and frames along ``grid`` for body curvatures ``u`` (midpoint exponential map)."""
    ds = np.diff(grid)
    w = 0.5 * (u[:-1] + u[1:]) * ds[:, None]
    steps = rotvec_to_matrix_batch(w)
    halves = rotvec_to_matrix_batch(0.5 * w)
    pos = np.zeros((grid.size, 3))
    rot = np.zeros((grid.size, 3, 3))
    rot[0] = np.eye(3)
    for i in range(grid.size - 1):
        pos[i + 1] = pos[i] + rot[i] @ (halves[i][:, 2] * ds[i])
        rot[i + 1] = rot[i] @ steps[i]
    return pos, rot


class CosseratModel(Model):
    """Tendon-driven Cosserat rod.

    ``variant``: ``cosserat`` (shear and extension, so axial compression appears) or
    ``kirchhoff`` (inextensible, unshearable). ``actuation``: ``tension`` (N) or ``displacement``
    (m, + = shortened; tension from tendon stiffness, pretension and a smooth slack law).
    ``max_step`` (m) bounds the collocation interval length; ``degree`` and ``family`` pick the
    Legendre or Radau scheme. Defaults keep the tip error below 1e-3 mm on seed001-tdcr.

    ``compiled`` picks the forward solver of the problem with the model's own ``load_stations``:
    ``off`` (default) the Python Newton; ``auto`` chord-Newton in C (:mod:`solvers.compiled_newton`)
    from the on-disk cache, compiling it first (about a minute, announced on stderr) when a C
    compiler exists, else the Python Newton; ``on`` the same but an error without a compiler. A
    compiled solve that does not converge falls back to the Python Newton for that call. The
    option also compiles the inverse statics' SQP iterations (:mod:`solvers.compiled_sqp`: a small
    library, seconds to build). Planning keeps ``off`` unless the request's ``model_options`` ask:
    its trajectory checksums were recorded on the Python path."""

    name = "cosserat"
    summary = "Cosserat rod with Rucker-Webster tendon coupling (collocation + Newton)"
    unit = "N"
    kinds = ("tendon-rod",)
    capabilities = Capabilities(inverse=True, gravity=True, loads=True, tendon_displacements=True,
                                marker_frames=True)
    stiffness_parameter = "bending_scale"
    #: what ``crp calibrate`` fits by default (pcc-statics' set; an instance under displacement
    #: actuation adds the tendon stiffness and zero offsets, see ``__init__``)
    calibration_defaults = ("bending_scale", "tendon_angle_offset", "gravity")
    plan_options = MappingProxyType({"actuation": "tension"})   # plan in tensions; displacements follow

    def __init__(self, robot, variant: str = "cosserat", actuation: str | None = None, max_step: float | None = None,
                 degree: int = 3, family: str = "legendre", load_stations=(), slack_smoothing: float = 0.01,
                 gravity: bool = True, compiled: str = "off") -> None:
        super().__init__(robot)
        if compiled not in COMPILED_MODES:
            raise ModelInputError(f"cosserat compiled '{compiled}' unknown; allowed: {', '.join(COMPILED_MODES)}")
        self.compiled_mode = compiled
        if variant not in VARIANTS:
            raise ModelInputError(f"cosserat variant '{variant}' unknown; allowed: {', '.join(VARIANTS)}")
        actuation = actuation or ("tension" if robot.actuation == "tension" else "displacement")
        if actuation not in ("tension", "displacement"):
            raise ModelInputError(f"cosserat actuation '{actuation}' unknown; allowed: tension, displacement")
        if family not in ("legendre", "radau"):
            raise ModelInputError(f"collocation family '{family}' unknown; allowed: legendre, radau")
        self.variant = variant
        self.actuation = actuation
        self.unit = "N" if actuation == "tension" else "m"
        if actuation == "displacement":
            self.calibration_defaults = type(self).calibration_defaults + ("tendon_stiffness", "tendon_zero")
        self.scheme = CollocationScheme(degree, family)
        self.max_step = max_step or robot.length / 8.0
        self.slack_smoothing = slack_smoothing
        self.use_gravity = gravity
        self._problems: dict[tuple, RodProblem] = {}
        self._last: dict[tuple, Solution] = {}
        self._active: np.ndarray | None = None  # QP active set of the last inverse step
        self._sqp_lu: dict[tuple, Any] = {}      # last factorisation the inverse used, per problem
        self._batch: dict[tuple, Any] = {}       # batched shooting functions per set of stations (marker_frames)
        prob = self.problem(tuple(load_stations))
        if compiled != "off":
            prob.compiled = load_compiled(prob.tr, prob.P.size, prob.code_key(), compiled == "on", stderr_note)
            prob.compiled_sqp = prob.load_compiled_sqp(compiled == "on")

    @classmethod
    def actuation_modes(cls) -> tuple[str, ...]:
        return ("tension", "displacement")

    def forget_warm_start(self) -> None:
        self._last.clear()
        self._sqp_lu.clear()
        self._active = None
        for prob in self._problems.values():
            if prob.compiled_sqp is not None:
                prob.compiled_sqp.forget()

    # -- problems ------------------------------------------------------------------------------
    def problem(self, stations: tuple[float, ...] = ()) -> RodProblem:
        key = tuple(sorted(set(round(s, 12) for s in stations)))
        if key not in self._problems:
            self._problems[key] = RodProblem(self.robot, self.variant, self.scheme, self.max_step, key,
                                             self.actuation, self.slack_smoothing)
        return self._problems[key]

    def actuator_names(self) -> list[str]:
        return self.robot.tendon_names()

    def actuator_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        if self.actuation == "tension":
            return self.robot.tension_bounds()
        return self.robot.displacement_bounds()

    def rest_actuation(self) -> np.ndarray:
        return self.actuator_bounds()[0].copy() if self.actuation == "tension" else np.zeros(self.n_actuators)

    def parameters(self) -> dict[str, ParamSpec]:
        n_sec, n_t = self.robot.n_sections, self.robot.n_tendons
        specs = {
            "bending_scale": ParamSpec(1.0, 0.05, 20.0, "", n_sec, "multiplies EI and GJ of each section"),
            "axial_scale": ParamSpec(1.0, 1e-3, 1e3, "", n_sec, "multiplies EA and GA of each section"),
            "tendon_angle_offset": ParamSpec(0.0, -0.5, 0.5, "rad", n_t, "routing angle error per tendon"),
            "tendon_offset_scale": ParamSpec(1.0, 0.5, 1.5, "", n_t, "routing radius error per tendon"),
            "gravity_scale": ParamSpec(1.0, 0.0, 5.0, "", 1, "scales rod and disk weight"),
            "gravity": ParamSpec(tuple(float(g) for g in (self.robot.gravity if self.use_gravity else (0, 0, 0))),
                                 -20.0, 20.0, "m/s^2", 3, "gravity in the base frame (fitted when the mount is "
                                 "unknown; its norm absorbs a wrong mass); gravity_scale multiplies it"),
        }
        if self.actuation == "displacement":
            k0 = self.problem().nominal_params()[self.problem().P["k"]]
            specs.update({
                "tendon_stiffness": ParamSpec(tuple(k0), 10.0, 1e7, "N/m", n_t, "tendon + drive stiffness"),
                "pretension": ParamSpec(0.0, 0.0, 50.0, "N", n_t, "tension at zero displacement, straight"),
                "tendon_zero": ParamSpec(0.0, -0.01, 0.01, "m", n_t, "encoder zero offset per tendon"),
            })
        return specs

    def pack(self, u, loads: Loads | None = None, gravity=None, params: dict | None = None,
             problem: RodProblem | None = None) -> tuple[RodProblem, np.ndarray]:
        """The flat SI parameter vector for one solve (validates the loads)."""
        loads = (loads or Loads()).check(self.robot.length, self.robot.name)
        stations = [pl.s for pl in loads.points]
        prob = problem or self.problem(tuple(stations))
        P = prob.P
        p = prob.nominal_params()
        p[P["act"]] = u
        if gravity is not None:
            p[P["gravity"]] = np.asarray(gravity, dtype=float)
        elif not self.use_gravity:
            p[P["gravity"]] = 0.0
        for pl in loads.points:
            j = prob.stations.index(round(pl.s, 12)) if round(pl.s, 12) in prob.stations else prob.stations.index(pl.s)
            p[P["station_force"]][3 * j:3 * j + 3] += pl.force
            p[P["station_moment"]][3 * j:3 * j + 3] += pl.moment
        for dl in loads.distributed:
            for k, (a, b) in enumerate(prob.sections):
                s1 = self.robot.length if dl.s1 is None else dl.s1
                if dl.s0 <= a + 1e-12 and s1 >= b - 1e-12:
                    p[P["dist_force"]][3 * k:3 * k + 3] += dl.force
                    p[P["dist_moment"]][3 * k:3 * k + 3] += dl.moment
                elif s1 > a and dl.s0 < b:
                    raise ModelInputError(f"distributed load on [{dl.s0}, {s1}] m must cover whole sections "
                                          f"(section bounds: {prob.sections})")
        if params:
            p = self.apply_params(prob, p, params)
        return prob, p

    def apply_params(self, prob: RodProblem, p: np.ndarray, params: dict) -> np.ndarray:
        P = prob.P
        p = p.copy()
        known = set(self.parameters())
        if "gravity" in params:   # before gravity_scale, which multiplies it
            p[P["gravity"]] = np.asarray(params["gravity"], dtype=float)
        for name, value in params.items():
            if name not in known:
                raise ModelInputError(f"cosserat parameter '{name}' unknown; known: {', '.join(sorted(known))}")
            v = np.asarray(value, dtype=float)
            if name == "bending_scale":
                for key in ("EIx", "EIy", "GJ"):
                    p[P[key]] = p[P[key]] * v
            elif name == "axial_scale":
                for key in ("EA", "GAx", "GAy"):
                    p[P[key]] = p[P[key]] * v
            elif name == "tendon_angle_offset":
                p[P["theta"]] = p[P["theta"]] + v
            elif name == "tendon_offset_scale":
                p[P["r"]] = p[P["r"]] * v
            elif name == "gravity_scale":
                p[P["gravity"]] = p[P["gravity"]] * float(v)
            elif name == "tendon_stiffness":
                p[P["k"]] = v
            elif name == "pretension":
                p[P["pre"]] = v
            elif name == "tendon_zero":
                p[P["zero"]] = v
        return p

    # -- forward -------------------------------------------------------------------------------
    def solve(self, u, loads: Loads | None = None, gravity=None, params: dict | None = None,
              guess: Solution | np.ndarray | None = None, warm: bool = True,
              tol: float = 1e-10) -> tuple[RodProblem, Solution]:
        """Solve the forward statics; raises SolverError with Newton's status when it fails."""
        u = self.check_actuation(u)
        prob, p = self.pack(u, loads, gravity, params)
        key = prob.stations
        t0 = time.perf_counter()
        w0 = None
        if isinstance(guess, Solution):
            w0 = guess.w
        elif guess is not None:
            w0 = np.asarray(guess, dtype=float)
        elif warm and key in self._last:
            w0 = self._last[key].w
        tension_guess = u if self.actuation == "tension" else self._tension_guess(prob, u, p)
        tried_cold = w0 is None
        factor = compiled_factor = None
        if w0 is None:
            w0 = prob.guess(p, tension_guess)
        elif warm and key in self._last and guess is None:
            factor, compiled_factor = self._last[key].lu, self._last[key].compiled_factor
        if prob.compiled is not None:
            fast = prob.compiled.solve(w0, p, tol, compiled_factor)
            if fast.converged:
                sol = Solution(fast.w, p, fast.iterations, fast.residual, None, time.perf_counter() - t0,
                               compiled_factor=fast.factor, path="compiled")
                self._last[key] = sol
                return prob, sol
        res = prob.newton.solve(w0, p, tol=tol, factor=factor)
        if not res.converged and not tried_cold:
            res = prob.newton.solve(prob.guess(p, tension_guess), p, tol=tol)
        steps = 0
        if not res.converged:
            res, steps = self._continuation(prob, p, tension_guess, tol)
        if not res.converged:
            raise SolverError(
                f"{self.robot.name}: forward statics did not converge (Newton: {res.message}, residual "
                f"{res.residual:.3g} after load continuation); try smaller loads/tensions, a finer "
                f"discretisation (max_step) or the kirchhoff variant")
        sol = Solution(res.w, p, res.iterations, res.residual, res.lu, time.perf_counter() - t0, steps,
                       res.jac_nonzeros)
        self._last[key] = sol
        return prob, sol

    def _tension_guess(self, prob: RodProblem, u, p) -> np.ndarray:
        """Displacement actuation: tensions of the CC shape the displacements describe."""
        from robots.models.constant_curvature import ConstantCurvatureModel
        cc = ConstantCurvatureModel(self.robot)
        P = prob.P
        _, _, _ = cc.geometry.solve(np.asarray(u, dtype=float))
        k = p[P["k"]]
        return np.maximum(0.0, p[P["pre"]] + k * (np.asarray(u) + p[P["zero"]]) * 0.1)

    def _continuation(self, prob: RodProblem, p: np.ndarray, tensions: np.ndarray, tol: float):
        """Load stepping from the unloaded rod when Newton fails from the guess."""
        P = prob.P
        scaled = ["act", "gravity", "station_force", "station_moment", "dist_force", "dist_moment"]
        w = None
        res = None
        for steps, lam in enumerate(np.linspace(0.1, 1.0, 10), start=1):
            q = p.copy()
            for key in scaled:
                if key == "act" and self.actuation == "displacement":
                    continue
                q[P[key]] = p[P[key]] * lam
            start = w if w is not None else prob.guess(q, tensions * lam)
            res = prob.newton.solve(start, q, tol=tol)
            if not res.converged:
                return res, steps
            w = res.w
        return res, steps

    def forward(self, u, *, params: dict | None = None, loads: Loads | None = None, gravity=None,
                warm: bool = True, guess=None) -> Shape:
        prob, sol = self.solve(u, loads, gravity, params, guess, warm)
        shape = prob.shape(sol)
        shape.info = {"iterations": sol.iterations, "residual": sol.residual, "seconds": sol.seconds,
                      "tensions": prob.tensions(sol.w, sol.p).tolist(),
                      "tendon_displacements": prob.tendon_shortening(sol.w, sol.p).tolist(),
                      "continuation_steps": sol.continuation}
        return shape

    def marker_frames(self, U, stations, params: dict | None = None, warm=None, jacobian: bool = False):
        """All rows of U at once by shooting on the same rod equations
        (:mod:`robots.models.cosserat_batch`, compiled once per robot and set of stations): positions
        (N, S, 3) and frames (N, S, 3, 3) at arc lengths ``stations``; with ``jacobian`` their exact
        derivatives with respect to the packed parameters (order of :meth:`parameters`) followed by
        one column per actuator; the state returned warm-starts the next call. No external loads;
        gravity is the ``gravity`` parameter."""
        rod = self.batch(stations)
        return rod.frames(U, rod.pack(params), warm, jacobian)

    def batch(self, stations):
        """The :class:`robots.models.cosserat_batch.BatchRod` of these stations (built once per model)."""
        from robots.models.cosserat_batch import BatchRod

        key = tuple(float(s) for s in stations)
        if key not in self._batch:
            self._batch[key] = BatchRod(self, key)
        return self._batch[key]

    def tip(self, u, **options) -> np.ndarray:
        prob, sol = self.solve(u, **{k: v for k, v in options.items() if k in ("loads", "gravity", "params")})
        return prob.E @ sol.w * prob.L

    def shooting_solve(self, u, loads: Loads | None = None, gravity=None, params: dict | None = None,
                       x0: np.ndarray | None = None, rtol: float = 1e-11, dense=None):
        """Forward statics by scipy single shooting (the independent cross-check): returns the
        :class:`solvers.shooting.ShootingResult` with states in the model's scaled units."""
        from solvers.shooting import shoot

        u = self.check_actuation(u)
        prob, p = self.pack(u, loads, gravity, params)
        tension_guess = u if self.actuation == "tension" else self._tension_guess(prob, u, p)
        sp = prob.shooting_problem(p, tension_guess)
        if x0 is None:
            w0 = prob.guess(p, tension_guess)
            y_start = w0[prob.tr.y_index[0, 0]]
            x0 = y_start[sp.free]
        return prob, shoot(sp, x0, rtol=rtol, dense=None if dense is None else np.asarray(dense) / prob.L)

    def tendon_displacements(self, u, **options) -> np.ndarray:
        prob, sol = self.solve(u, **options)
        return prob.tendon_shortening(sol.w, sol.p)

    # -- sensitivities ---------------------------------------------------------------------------
    def sensitivity(self, prob: RodProblem, sol: Solution, names=("act",), exact: bool = True) -> np.ndarray:
        """dw/dp for the listed parameter blocks: -J^-1 dG/dp. ``exact`` factors the Jacobian at
        the solution; otherwise the nearby factorisation Newton last used serves (good enough for
        the steps of an SQP, which converges on the tip error, not on the sensitivity)."""
        if tuple(names) == ("act",):
            rhs = prob.dG_dact(sol.w, sol.p)[0].reshape(prob.n_t, -1).T.copy()
        else:
            dGdp = prob.dG_dp_pattern.matrix(prob.dG_dp(sol.w, sol.p)[0].copy())
            cols = np.concatenate([np.arange(prob.P.size)[prob.P[n]] for n in names])
            rhs = dGdp[:, cols].toarray()
        if exact and sol.exact_lu is None:
            sol.exact_lu = prob.newton.factor_at(prob.newton.evaluate(sol.w, sol.p)[1])
            sol.lu = sol.exact_lu
        lu = sol.exact_lu if exact else (sol.lu or sol.exact_lu)
        if lu is None:
            sol.exact_lu = lu = prob.newton.factor_at(prob.newton.evaluate(sol.w, sol.p)[1])
        return -lu.solve(rhs)

    def _ipopt_solver(self, prob: RodProblem, axes: tuple[int, ...]):
        """The inverse-statics NLP of one problem and set of constrained axes, built once."""
        cache = prob.__dict__.setdefault("_ipopt", {})
        if axes in cache:
            return cache[axes]
        P, L, n_t = prob.P, prob.L, prob.n_t
        w = ca.SX.sym("w", prob.tr.size)
        tau = ca.SX.sym("tau", n_t)
        pfix = ca.SX.sym("pfix", P.size)
        target = ca.SX.sym("target", 3)
        lo = ca.SX.sym("lo", n_t)
        span = ca.SX.sym("span", n_t)
        a0, a1 = P["act"].start, P["act"].stop
        p_expr = ca.vertcat(pfix[:a0], tau, pfix[a1:])
        G = prob.tr.residual(w, p_expr)
        tip = L * prob.tr.end_state(w)[0:3]
        g = ca.vertcat(G, (tip[list(axes)] - target[list(axes)]) / L)
        f = ca.sumsqr((tau - lo) / span)
        nlp = {"x": ca.vertcat(w, tau), "p": ca.vertcat(pfix, target, lo, span), "f": f, "g": g}
        opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-12,
                "ipopt.max_iter": 200,
                "ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-9,
                "ipopt.warm_start_mult_bound_push": 1e-9, "ipopt.mu_init": 1e-6}
        cache[axes] = {"solver": ca.nlpsol("inverse_statics", "ipopt", nlp, opts), "lam_g": None, "lam_x": None}
        return cache[axes]

    def _inverse_ipopt(self, target, guess, loads, gravity, params, lo, hi, tol) -> InverseResult:
        if target.direction is not None:
            raise ModelInputError("tip-direction targets are supported by the sqp method only")
        t0 = time.perf_counter()
        u = np.clip(np.asarray(guess, dtype=float) if guess is not None else self.rest_actuation(), lo, hi)
        prob, sol = self.solve(u, loads, gravity, params)
        axes = tuple(target.constrained_axes)
        entry = self._ipopt_solver(prob, axes)
        span = np.maximum(hi - lo, 1e-9 * np.maximum(np.abs(hi), 1.0))
        n = prob.tr.size
        args = {"x0": np.concatenate([sol.w, u]), "p": np.concatenate([sol.p, target.position, lo, span]),
                "lbx": np.concatenate([np.full(n, -np.inf), lo]), "ubx": np.concatenate([np.full(n, np.inf), hi]),
                "lbg": 0.0, "ubg": 0.0}
        if entry["lam_g"] is not None:
            args.update(lam_g0=entry["lam_g"], lam_x0=entry["lam_x"])
        res = entry["solver"](**args)
        stats = entry["solver"].stats()
        entry["lam_g"], entry["lam_x"] = res["lam_g"], res["lam_x"]
        x = np.array(res["x"]).reshape(-1)
        u = np.clip(x[n:], lo, hi)
        prob, sol = self.solve(u, loads, gravity, params, guess=x[:n])
        shape = prob.shape(sol)
        err = target.error(shape.tip_position)
        ok = stats["success"] and err <= max(10 * tol, 1e-8)
        status = "ok" if ok else ("unreachable" if "Infeasible" in stats["return_status"] else "failed")
        msg = "" if ok else (f"IPOPT: {stats['return_status']} after {stats['iter_count']} iterations, tip "
                             f"{err * 1e3:.3g} mm from the target; try method='sqp', which returns the closest "
                             "reachable solution")
        shape.info = {"tensions": u.tolist()}
        return InverseResult(u, shape, status, err, int(stats["iter_count"]), msg,
                             {"seconds": time.perf_counter() - t0, "ipopt_status": stats["return_status"]})

    @staticmethod
    def _with_direction_rows(prob, w, w_newton, S, target: TipTarget, A, b):
        """Append the linearised tip-direction constraint: the tangent's components along two axes
        orthogonal to the demanded direction must vanish (two equations, dimensionless)."""
        t, dt_dw = prob.tip_tangent(w)
        t, dt_dw = t.copy(), dt_dw.reshape(w.size, 3).T.copy()
        d = target.direction
        e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        P = np.vstack([e1, e2])
        t_lin = t + dt_dw @ w_newton
        return np.vstack([A, P @ dt_dw @ S]), np.concatenate([b, -P @ t_lin])

    def tip_jacobian(self, u, **options) -> np.ndarray:
        prob, sol = self.solve(u, **{k: v for k, v in options.items() if k in ("loads", "gravity", "params")})
        return prob.L * prob.E @ self.sensitivity(prob, sol)

    # -- inverse ---------------------------------------------------------------------------------
    def inverse(self, target: TipTarget, guess=None, loads: Loads | None = None, gravity=None,
                params: dict | None = None, tol: float = 1e-9, max_iter: int = 50,
                effort_weight: float = 1e-6, bounds=None, method: str = "sqp", **options) -> InverseResult:
        """Tip target -> actuation minimising effort sum((u - u_min)^2) within the actuator bounds.

        Reduced-space SQP: each iteration solves the forward statics for the current actuation
        (warm), gets d tip / d u from the factored Jacobian, and takes the step of a small bounded
        least-squares problem: the tip error on the constrained axes (weighted heavily) plus the
        effort (weighted by ``effort_weight`` relative to one length-squared). When the target is
        outside the reachable set the same problem returns the closest reachable actuation, with
        status ``unreachable`` and the remaining distance. ``bounds`` narrows the description's
        actuator range for this solve (a plan's own limits).

        ``method="ipopt"`` solves the same problem as one NLP over all collocation unknowns and the
        tensions with IPOPT (warm-started from the last solution): the independent reference the
        SQP is checked against, several times slower.

        With the model's ``compiled`` option on (or auto, with a compiler or a cached library) the
        SQP iterations run in C (:mod:`solvers.compiled_sqp`; not for direction targets), the same
        algorithm and tests; ``stats["path"]`` says which ran, ``compiled`` or ``fallback``."""
        lo, hi = (self.actuator_bounds() if bounds is None
                  else (np.asarray(bounds[0], float), np.asarray(bounds[1], float)))
        if not np.all(np.isfinite(hi)):
            raise ModelInputError(f"{self.robot.name}: inverse statics needs finite actuator maxima")
        if method == "ipopt":
            return self._inverse_ipopt(target, guess, loads, gravity, params, lo, hi, tol)
        if method != "sqp":
            raise ModelInputError(f"inverse method '{method}' unknown; allowed: sqp, ipopt")
        u = np.clip(np.asarray(guess, dtype=float) if guess is not None else self.rest_actuation(), lo, hi)
        axes = target.constrained_axes
        weights = np.ones(3) if target.weights is None else np.asarray(target.weights, dtype=float)
        span = np.maximum(hi - lo, 1e-9 * np.maximum(np.abs(hi), 1.0))  # fixed tendons: lo == hi
        L = self.robot.length
        t0 = time.perf_counter()
        # full-space SQP: no need to start on the equilibrium manifold, the first step's Newton
        # correction gets there; a previous solution of the same problem is a good enough start,
        # otherwise solve the forward statics at the initial actuation (cold: CC guess)
        prob, p = self.pack(u, loads, gravity, params)
        last = self._last.get(prob.stations)
        if last is not None and np.array_equal(np.delete(last.p, prob.P["act"]), np.delete(p, prob.P["act"])):
            w = last.w.copy()
        else:
            prob, sol = self.solve(u, loads, gravity, params)
            w, p = sol.w.copy(), sol.p.copy()
        problem = SQPProblem(np.asarray(target.position, dtype=float), weights, tuple(axes), lo, hi, span,
                             effort_weight, tol, max_iter)

        def project(u_now: np.ndarray, w_now: np.ndarray) -> np.ndarray:
            return self.solve(u_now, loads, gravity, params, guess=w_now)[1].w.copy()

        if prob.compiled_sqp is not None and target.direction is None:
            sol, path = self._sqp_compiled(prob, w, p, problem, project), "compiled"
        else:
            sol, path = self._sqp_python(prob, w, p, u, problem, target, project), "fallback"
        u, iters = sol.p[prob.P["act"]].copy(), sol.iterations
        if sol.residual > 1e-9:  # stopped off the manifold (stalled): land on it at the final actuation
            prob, sol = self.solve(u, loads, gravity, params, guess=sol.w)
        self._last[prob.stations] = sol
        shape = prob.shape(sol)
        tip = shape.tip_position
        err = target.error(tip) + L * target.direction_error(shape.tip_tangent)
        status = "ok" if err <= max(tol, 10 * tol) else "unreachable"
        msg = "" if status == "ok" else (
            f"closest reachable tip is {err * 1e3:.3g} mm from the target within "
            f"{self.actuation} limits [{lo.min():.3g}, {hi.max():.3g}] {self.unit}")
        shape.info = {"tensions": prob.tensions(sol.w, sol.p).tolist()}
        return InverseResult(u, shape, status, err, iters, msg,
                             {"seconds": time.perf_counter() - t0, "active_lower": (u <= lo + 1e-12).tolist(),
                              "path": path})

    def _sqp_python(self, prob: RodProblem, w: np.ndarray, p: np.ndarray, u: np.ndarray, problem: SQPProblem,
                    target: TipTarget, project) -> Solution:
        """The SQP iterations of :meth:`inverse` in Python (the fallback; direction targets)."""
        act = prob.P["act"]
        target_position, weights, axes = problem.target, problem.weights, list(problem.axes)
        lo, hi, span, L = problem.lo, problem.hi, problem.span, prob.L
        w, p = w.copy(), p.copy()
        newton = prob.newton
        iters = 0
        last_err = np.inf
        stalled = 0
        # a factorisation from a nearby point (the previous step or call) serves as long as the
        # iteration contracts fast (chord SQP); otherwise refactor at the current point
        lu = self._sqp_lu.get(prob.stations) if self._sqp_lu.get(prob.stations) is not None else None
        progress_measure = np.inf
        for iters in range(1, problem.max_iter + 1):
            # one full-space SQP step: linearise equilibrium and tip together, eliminate dw
            if lu is None:
                G, Jnz = newton.evaluate(w, p)
                lu = newton.factor_at(Jnz)
                if lu is None:
                    raise SolverError(f"{self.robot.name}: inverse statics hit a singular Jacobian at {u}")
                fresh = True
            else:
                G = newton.residual(w, p)
                fresh = False
            rhs = np.column_stack([-G, -prob.dG_dact(w, p)[0].reshape(prob.n_t, -1).T])
            sol_cols = lu.solve(rhs)
            w_newton, S = sol_cols[:, 0], sol_cols[:, 1:]
            tip_lin = L * prob.E @ (w + w_newton)
            A_full = L * prob.E @ S
            err_vec = (target_position - tip_lin)[axes] * weights[axes]
            A = A_full[axes] * weights[axes, None] / L
            b = err_vec / L
            if target.direction is not None:
                A, b = self._with_direction_rows(prob, w, w_newton, S, target, A, b)
            trust = 0.25 * span
            step_lo, step_hi = np.maximum(lo - u, -trust), np.minimum(hi - u, trust)
            # the active set of the last step (or the last call) is usually still optimal
            du, feasible, self._active = warm_qp(1.0 / span**2, lo - u, A, b, step_lo, step_hi,
                                                 self._active if self._active is not None
                                                 and self._active.size == u.size else None)
            if not feasible:  # not reachable within this step: move to the closest tip instead
                du = closest_step(A, b, problem.effort_weight, span, u - lo, step_lo, step_hi)
            du = np.clip(u + du, lo, hi) - u
            w = w + w_newton + S @ du
            u = u + du
            p[act] = u
            G_new = newton.residual(w, p)
            if float(np.max(np.abs(G_new))) > 1e-3:
                # the linearisation was poor (large step): project back onto equilibrium
                w = project(u, w)
                G_new = newton.residual(w, p)
            tip = L * prob.E @ w
            err = float(np.linalg.norm((target_position - tip)[axes] * weights[axes]))
            if target.direction is not None:
                err += L * target.direction_error(prob.tip_tangent(w)[0])
            step = float(np.max(np.abs(du) / span))
            measure = err / L + float(np.max(np.abs(G_new))) + step
            if not fresh and measure > 0.25 * progress_measure:
                lu = None  # the old factorisation contracts too slowly: refactor next iteration
            progress_measure = measure
            # a fresh (Newton) step is quadratically accurate: once the tip is met and the step was
            # small, another would change the effort by O(step^2) only; chord steps converge
            # linearly, so they must have stopped moving
            if err <= problem.tol and step < (1e-3 if fresh else 1e-7) and float(np.max(np.abs(G_new))) <= 1e-9:
                break
            if step < 1e-12 and float(np.max(np.abs(G_new))) <= 1e-9:
                break
            stalled = stalled + 1 if err > 0.999 * last_err else 0
            last_err = min(last_err, err)
            if stalled > 8:
                break
        self._sqp_lu[prob.stations] = lu
        return Solution(w, p, iters, float(np.max(np.abs(G_new))), lu, 0.0)

    def _sqp_compiled(self, prob: RodProblem, w: np.ndarray, p: np.ndarray, problem: SQPProblem,
                      project) -> Solution:
        """The same iterations in C (:mod:`solvers.compiled_sqp`); its factor warm-starts the
        compiled forward solve too (same condensed layout)."""
        sqp = prob.compiled_sqp
        sqp.active = self._active if self._active is not None and self._active.size == self.n_actuators else None
        try:
            res = sqp.solve(w, p, problem, project)
        except SolverError as exc:
            raise SolverError(f"{self.robot.name}: {exc}") from None
        self._active = sqp.active
        p = p.copy()
        p[prob.P["act"]] = res.u
        return Solution(res.w, p, res.iterations, res.residual, None, 0.0, compiled_factor=sqp.factor,
                        path="compiled")
