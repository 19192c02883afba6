"""Pseudo-rigid-body model (PRBM) of tendon-driven rods: the n-link model of Rao et al. 2021
(sections 3.2.2 and 5.2.3), on the serial-chain statics engine of :mod:`robots.models.chain`.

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

import time
from dataclasses import dataclass, field

import numpy as np

from robots.errors import ModelInputError
from robots.models.base import Capabilities, InverseResult, ParamSpec, Shape, TipTarget
from robots.models.chain import (
    ChainLoads,
    Kinematics,
    NewtonOutcome,
    SerialChain,
    WarmChainModel,
    damped_newton,
    is_stable,
    stable_outcome,
    tension_inverse,
)
from robots.models.loads import Loads
from solvers.errors import SolverError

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
            "bending_scale": ParamSpec(1.0, 0.05, 20.0, "", self.robot.n_sections,
                                       "multiplies EI and GJ of each section"),
            "gravity_scale": ParamSpec(1.0, 0.0, 5.0, "", 1, "scales rod and disk weight"),
        }

    def _param_values(self, params: dict | None) -> tuple[np.ndarray, float]:
        params = dict(params or {})
        unknown = set(params) - set(self.parameters())
        if unknown:
            raise ModelInputError(f"prbm: unknown parameter '{sorted(unknown)[0]}'; "
                                  f"allowed: {', '.join(self.parameters())}")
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
        if not (out.converged and stable_outcome(out, fun, lu is None)) and np.any(q0):
            out = damped_newton(fun, np.zeros(self.chain.n), tol)
        if not (out.converged and stable_outcome(out, fun, True)):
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

    def forward(self, u, *, params: dict | None = None, loads: Loads | None = None, gravity=None,
                warm: bool = True, guess=None) -> Shape:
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
