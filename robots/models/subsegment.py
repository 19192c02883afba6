"""Static model of the tendon-driven quasi-continuum robot with nonconstant subsegment stiffness
(seed 004), and its static-to-kinematic map.

Each subsegment is a rigid body hinged to the previous one by a universal joint at
``joint_position`` of the subsegment length, with two bending coordinates (about x and y of the
lower disk frame) composed twist-free as seed 004's (phi, theta) screw kinematics assume.
Backbone coil springs join the two disks on the spring circle: each is an axial spring
k = G d^4 / (8 D^3 n) between its attachment points (so stretching on the convex side and
compression on the concave side make the bending moment, seed 004 eqs. 18-21) plus its lateral
bending moment M = E d^4 theta / (32 D n (2 + nu)) (eq. 22) on the joint. Gravity acts on every
disk, joint and spring (half of a spring's weight at each end) in the base frame, so any base
mounting is a gravity vector. Tendons run straight between the holes of consecutive disks; at
every disk they pass, the tension drops by the capstan factor exp(-mu w) (w = the tendon's wrap,
the angle between its incoming and outgoing directions, eqs. 14-17) when the tendon slides
towards the actuator (``sliding="pull"``, the tendon being wound in) and rises by exp(+mu w)
when it is paid out (``"release"``); ``"none"`` drops friction. The equilibrium of every body
(eqs. 24-25) is solved by damped Newton on the serial-chain engine of :mod:`robots.models.chain`
(the Jacobian includes the dependence of the capstan factors on the tendon directions).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from robots.description.subsegment import spring_axial_stiffness, spring_bending_stiffness
from robots.errors import ModelInputError
from robots.models.base import Capabilities, InverseResult, ParamSpec, Shape, TipTarget
from robots.models.chain import ChainLoads, SerialChain, WarmChainModel, damped_newton, stable_outcome, tension_inverse
from robots.models.loads import Loads
from solvers.errors import SolverError

SLIDING = ("pull", "release", "none")


def _angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) between unit vectors row by row, accurate near 0."""
    c = np.einsum("ex,ex->e", a, b)
    x = np.cross(a, b)
    return np.arctan2(np.sqrt(np.einsum("ex,ex->e", x, x)), c)


# a subsegment's joint: bending a about x and b about y as the symmetric split Rx(a/2) Ry(b) Rx(a/2),
# the twist-free (phi, theta) bend of seed 004's screw-theory kinematics (R = exp(theta [w]), w in the
# disk plane) to third order; a plain Cardan product Rx(a) Ry(b) would twist each disk by ~ab/2
JOINT = ((0, 0, 0.5), (1, 1, 1.0), (0, 0, 0.5))


def _joint_normal(a: float, b: float) -> np.ndarray:
    ca_, sa_ = math.cos(0.5 * a), math.sin(0.5 * a)
    return np.array([ca_ * math.sin(b), -sa_ * ca_ * (1 + math.cos(b)), ca_ * ca_ * math.cos(b) - sa_ * sa_])


def universal_joint_angles(theta: float, phi: float) -> tuple[float, float]:
    """Joint coordinates (a, b) that tilt the distal disk normal by theta in the bending plane
    phi, z = (cos phi sin theta, sin phi sin theta, cos theta) (Newton on the two in-plane
    components from the small-angle guess a = -theta sin phi, b = theta cos phi)."""
    target = np.array([math.cos(phi) * math.sin(theta), math.sin(phi) * math.sin(theta)])
    x = np.array([-theta * math.sin(phi), theta * math.cos(phi)])
    for _ in range(30):
        f = _joint_normal(*x)[:2] - target
        if np.max(np.abs(f)) < 1e-14:
            break
        h = 1e-7
        J = np.column_stack([(_joint_normal(*(x + h * e))[:2] - _joint_normal(*(x - h * e))[:2]) / (2 * h)
                             for e in np.eye(2)])
        x = x - np.linalg.solve(J, f)
    return float(x[0]), float(x[1])


class SubsegmentModel(WarmChainModel):
    """Forward statics of a seed-004 robot: tendon tensions -> universal-joint angles and disk poses.

    ``mu`` overrides the description's friction coefficient, ``sliding`` the default friction
    direction (``pull``), ``gravity=False`` drops gravity. ``springs`` replaces every subsegment's
    spring (a dict with wire_diameter, coil_diameter, active_coils) to build the uniform-stiffness
    variants of seed 004's Fig. 13."""

    name = "subsegment"
    summary = "TDQCR subsegment statics: universal joints, coil springs, gravity, capstan friction (seed 004)"
    actuation = "tension"
    unit = "N"
    kinds = ("subsegment",)
    capabilities = Capabilities(inverse=True, gravity=True, loads=True)

    def __init__(self, robot, mu: float | None = None, sliding: str = "pull", gravity: bool = True,
                 springs: dict | None = None) -> None:
        super().__init__(robot)
        if sliding not in SLIDING:
            raise ModelInputError(f"sliding '{sliding}' unknown; allowed: {', '.join(SLIDING)}")
        mu = robot.friction_coefficient if mu is None else float(mu)
        if not mu >= 0:
            raise ModelInputError(f"mu is {mu}, must be >= 0")
        self.mu, self.sliding, self.use_gravity = mu, sliding, gravity
        self._springs_override = springs
        self._build()

    # -- structure -----------------------------------------------------------------------------
    def _build(self) -> None:
        robot = self.robot
        E, nu = robot.spring_material["youngs_modulus"], robot.spring_material["poisson_ratio"]
        body_of, local = [0], [np.zeros(3)]
        offsets, axes = [], []
        self.sub_section, self.sub_index, self.sub_length = [], [], []
        lateral, k_axial = [], []
        station_s, station_point, station_body = [0.0], [0], [0]
        disk_point, joint_point = [0], []
        prev_disk_z = 0.0
        s = 0.0
        springs_at: list[tuple[np.ndarray, float]] = []   # (spring angles, offset) per subsegment
        for j, sec in enumerate(robot.sections):
            springs = robot.section_springs(j)
            n_s = sec["springs_per_subsegment"]
            psi = sec["spring_angle"] + 2 * math.pi * np.arange(n_s) / n_s
            for i in range(sec["subsegments"]):
                spring = self._springs_override or springs[i]
                ell, f = sec["subsegment_length"], sec["joint_position"]
                offsets.append((0.0, 0.0, prev_disk_z + f * ell))
                axes.append(JOINT)
                b = len(offsets)
                joint_point.append(len(body_of))
                body_of.append(b)
                local.append(np.zeros(3))
                disk_point.append(len(body_of))
                body_of.append(b)
                local.append(np.array([0.0, 0.0, (1 - f) * ell]))
                station_s += [s + f * ell, s + ell]
                station_point += [joint_point[-1], disk_point[-1]]
                station_body += [b, b]
                prev_disk_z = (1 - f) * ell
                s += ell
                self.sub_section.append(j)
                self.sub_index.append(i)
                self.sub_length.append(ell)
                lateral.append(n_s * spring_bending_stiffness(spring, E, nu))
                k_axial.append(spring_axial_stiffness(spring, E, nu))
                springs_at.append((psi, sec["spring_offset"]))
        n_sub = len(offsets)
        self.n_sub = n_sub
        self.sub_section = np.array(self.sub_section)
        self.disk_point = np.array(disk_point)
        self.station_s = np.array(station_s)
        self.station_point = np.array(station_point)
        self.station_body = np.array(station_body)
        self._k_lateral = np.repeat(lateral, 2)
        # springs between consecutive disks
        sa, sb, sk, sl, spring_sub = [], [], [], [], []
        spring_points = []
        for i in range(n_sub):
            psi, r = springs_at[i]
            for ang in psi:
                ring = np.array([r * math.cos(ang), r * math.sin(ang), 0.0])
                sa.append(len(body_of))
                body_of.append(body_of[disk_point[i]])
                local.append(local[disk_point[i]] + ring)
                sb.append(len(body_of))
                body_of.append(body_of[disk_point[i + 1]])
                local.append(local[disk_point[i + 1]] + ring)
                sk.append(k_axial[i])
                sl.append(self.sub_length[i])
                spring_sub.append(i)
                spring_points.append((sa[-1], sb[-1]))
        self._spring_points = spring_points
        self._spring_section = self.sub_section[np.array(spring_sub, dtype=int)]
        # tendons: holes at the base disk and every disk up to the end of their section
        self.tendon_section, self.tendon_holes = [], []
        self.tendon_bounds = ([], [])
        last_disk = np.cumsum([sec["subsegments"] for sec in robot.sections])
        for j, sec in enumerate(robot.sections):
            for ang in sec["tendon_angles"]:
                hole = np.array([sec["tendon_offset"] * math.cos(ang), sec["tendon_offset"] * math.sin(ang), 0.0])
                pts = []
                for d in range(last_disk[j] + 1):
                    pts.append(len(body_of))
                    body_of.append(body_of[disk_point[d]])
                    local.append(local[disk_point[d]] + hole)
                self.tendon_holes.append(pts)
                self.tendon_section.append(j)
                self.tendon_bounds[0].append(sec["min_tension"])
                self.tendon_bounds[1].append(sec["max_tension"])
        ta = np.array([p for pts in self.tendon_holes for p in pts[:-1]], dtype=int)
        tb = np.array([p for pts in self.tendon_holes for p in pts[1:]], dtype=int)
        self.elem_tendon = np.array([k for k, pts in enumerate(self.tendon_holes) for _ in pts[:-1]], dtype=int)
        first = np.r_[True, self.elem_tendon[1:] != self.elem_tendon[:-1]]
        self._elem_first = first
        self._n_spring = len(sa)
        self._tendon_elements = len(sa) + np.arange(ta.size)
        self.elements = (np.r_[np.array(sa, dtype=int), ta], np.r_[np.array(sb, dtype=int), tb])
        self._spring_k = np.array(sk)
        self._spring_l0 = np.array(sl)
        self.chain = SerialChain(np.array(offsets), axes, np.array(body_of), np.array(local))
        self.n_tendons = len(self.tendon_holes)
        kin0 = self.chain.kinematics(np.zeros(self.chain.n))
        self._rest_tendon_lengths = self._tendon_lengths(kin0.P)
        # lumped masses
        m = robot.masses
        w = np.zeros(len(body_of))
        w[self.disk_point[1:]] += m["disk"]
        w[joint_point] += m["joint"]
        for a, b in spring_points:
            w[a] += 0.5 * m["spring"]
            w[b] += 0.5 * m["spring"]
        self._mass = w
        self.joint_point = np.array(joint_point)

    def _tendon_lengths(self, P: np.ndarray) -> np.ndarray:
        return np.array([np.sum(np.linalg.norm(np.diff(P[pts], axis=0), axis=1)) for pts in self.tendon_holes])

    # -- interface -----------------------------------------------------------------------------
    def actuator_names(self) -> list[str]:
        return self.robot.tendon_names()

    def actuator_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.tendon_bounds[0], float), np.array(self.tendon_bounds[1], float)

    def rest_actuation(self) -> np.ndarray:
        return self.actuator_bounds()[0].copy()

    def parameters(self) -> dict[str, ParamSpec]:
        return {
            "friction_coefficient": ParamSpec(self.mu, 0.0, 1.0, "", 1, "capstan mu of the routing channels"),
            "spring_scale": ParamSpec(1.0, 0.1, 10.0, "", len(self.robot.sections),
                                      "multiplies spring stiffness per section"),
            "gravity_scale": ParamSpec(1.0, 0.0, 5.0, "", 1, "scales every weight"),
        }

    def _params(self, params: dict | None) -> tuple[float, np.ndarray, float]:
        params = dict(params or {})
        unknown = set(params) - set(self.parameters())
        if unknown:
            raise ModelInputError(f"subsegment: unknown parameter '{sorted(unknown)[0]}'; "
                                  f"allowed: {', '.join(self.parameters())}")
        mu = float(params.get("friction_coefficient", self.mu))
        scale = np.broadcast_to(np.asarray(params.get("spring_scale", 1.0), float), (len(self.robot.sections),))
        if mu < 0 or np.any(scale <= 0):
            raise ModelInputError("subsegment: friction_coefficient must be >= 0 and spring_scale > 0, "
                                  f"got {mu}, {scale.tolist()}")
        return mu, scale, float(params.get("gravity_scale", 1.0))

    def _gravity(self, gravity) -> np.ndarray:
        if gravity is not None:
            return np.asarray(gravity, dtype=float).reshape(3)
        return np.asarray(self.robot.gravity, float) if self.use_gravity else np.zeros(3)

    # -- loads and friction -----------------------------------------------------------------------
    def _attenuation(self, u_dirs: np.ndarray, mu: float, sliding: str, derivative: bool = False):
        """Capstan factor of every tendon segment, the wrap at the hole where it starts and (with
        ``derivative``) d factor_e / d u_m (E_t, E_t, 3)."""
        E = u_dirs.shape[0]
        prev = np.vstack([u_dirs, [[0.0, 0.0, 1.0]]])     # the tendon enters the base from below
        idx = np.arange(E) - 1
        idx[self._elem_first] = E
        a = prev[idx]
        wrap = _angle_between(a, u_dirs)
        group_start = np.maximum.accumulate(np.where(self._elem_first, np.arange(E), 0))
        csum = np.cumsum(wrap)
        accumulated = csum - (csum[group_start] - wrap[group_start])
        if sliding == "none" or mu == 0.0:
            return np.ones(E), wrap, None
        sign = -1.0 if sliding == "pull" else 1.0
        factor = np.exp(sign * mu * accumulated)
        if not derivative:
            return factor, wrap, None
        # dw = (n x b) . db - (n x a) . da, n the unit normal of the wrap plane (zero when straight)
        nrm = np.cross(a, u_dirs)
        size = np.linalg.norm(nrm, axis=1)
        n = np.where(size[:, None] > 1e-12, nrm / np.maximum(size, 1e-300)[:, None], 0.0)
        dw_db = np.cross(n, u_dirs)
        dw_da = -np.cross(n, a)
        dW = np.zeros((E, E, 3))                           # d W_e / d u_m
        same = self.elem_tendon[:, None] == self.elem_tendon[None, :]
        later = np.arange(E)[:, None] >= np.arange(E)[None, :]
        mask = same & later                                # hole m (start of element m) lies before e
        dW += mask[:, :, None] * dw_db[None, :, :]
        hp = np.flatnonzero(~self._elem_first)              # holes with an incoming segment m - 1
        dW[:, hp - 1, :] += mask[:, hp, None] * dw_da[hp][None, :, :]
        return factor, wrap, sign * mu * factor[:, None, None] * dW

    def _chain_loads(self, u: np.ndarray, loads: Loads | None, gravity, params, sliding: str) -> ChainLoads:
        mu, scale, gscale = self._params(params)
        n_pts = self.chain.point_body.size
        F = self._mass[:, None] * (self._gravity(gravity) * gscale)[None, :]
        M = np.zeros((self.chain.B + 1, 3))
        if loads is not None and not loads.empty:
            loads.check(self.robot.length, self.robot.name)
            for pl in loads.points:
                self._add_load(F, M, pl.s, np.asarray(pl.force, float), np.asarray(pl.moment, float))
            for dl in loads.distributed:
                s1 = self.robot.length if dl.s1 is None else dl.s1
                grid = np.linspace(dl.s0, s1, 41)
                ds = np.diff(grid)
                for s_mid, w in zip(0.5 * (grid[1:] + grid[:-1]), ds):
                    self._add_load(F, M, s_mid, np.asarray(dl.force, float) * w, np.asarray(dl.moment, float) * w)
        assert F.shape[0] == n_pts
        k = self._spring_k * scale[self._spring_section]
        l0 = self._spring_l0
        ns = self._n_spring
        tension = np.asarray(u, dtype=float)

        def element_tension(ell, direction, P, jacobian=True):
            T = np.empty_like(ell)
            dT = np.zeros_like(ell)
            T[:ns] = k * (ell[:ns] - l0)
            dT[:ns] = k
            factor, _, dfactor = self._attenuation(direction[ns:], mu, sliding, derivative=jacobian)
            T[ns:] = tension[self.elem_tendon] * factor
            if dfactor is None:
                return T, dT
            return T, dT, (self._tendon_elements, tension[self.elem_tendon][:, None, None] * dfactor)

        return ChainLoads(F, M, self.elements, element_tension)

    def _add_load(self, F, M, s: float, force: np.ndarray, moment: np.ndarray) -> None:
        """A load at arc length s on the rigid link between two stations, split between them."""
        st = self.station_s
        k = int(np.clip(np.searchsorted(st, s, side="right") - 1, 0, st.size - 2))
        lam = (s - st[k]) / (st[k + 1] - st[k])
        F[self.station_point[k]] += (1 - lam) * force
        F[self.station_point[k + 1]] += lam * force
        M[self.station_body[k + 1] if lam > 0 else self.station_body[k]] += moment

    # -- solving --------------------------------------------------------------------------------
    def _equilibrium(self, u, loads=None, gravity=None, params=None, guess=None, warm: bool = True,
                     sliding: str | None = None):
        u = self.check_actuation(u, what="tension")
        sliding = sliding or self.sliding
        if sliding not in SLIDING:
            raise ModelInputError(f"sliding '{sliding}' unknown; allowed: {', '.join(SLIDING)}")
        cl = self._chain_loads(u, loads, gravity, params, sliding)
        K = self._k_lateral * self._params(params)[1][np.repeat(self.sub_section, 2)]
        fun = lambda q, jac=True: self.chain.evaluate(q, K, cl, jac)  # noqa: E731
        tol = 1e-12 * max(1.0, float(np.max(u)) * 0.05)
        t0 = time.perf_counter()
        q0, lu = self._newton_start(guess, warm, self.chain.n)
        out = damped_newton(fun, q0, tol, max_iter=100, max_step=0.2, lu=lu)
        steps = 0
        if not (out.converged and stable_outcome(out, fun, lu is None)):
            q = np.zeros(self.chain.n)
            for steps, lam in enumerate(np.linspace(0.1, 1.0, 10), start=1):
                cl_l = self._chain_loads(u * lam, loads, self._gravity(gravity) * lam, params, sliding)
                out = damped_newton(lambda x, jac=True: self.chain.evaluate(x, K, cl_l, jac), q, tol, 100, 0.2)
                if not out.converged:
                    break
                q = out.q
        if not out.converged:
            raise SolverError(f"{self.robot.name}: subsegment statics did not converge ({out.message}, residual "
                              f"{out.residual:.3g} N m); try smaller tensions")
        self._remember(out)
        out.seconds = time.perf_counter() - t0  # type: ignore[attr-defined]
        out.continuation = steps  # type: ignore[attr-defined]
        out.loads = cl  # type: ignore[attr-defined]
        return u, out

    def _solve(self, u, **options):
        u, out = self._equilibrium(u, **_kw(options))
        st = out.state if out.state.J is not None else self.chain.evaluate(
            out.q, self._k_lateral * self._params(options.get("params"))[1][np.repeat(self.sub_section, 2)],
            out.loads, True)  # type: ignore[attr-defined]
        ns = self._n_spring
        sliding = options.get("sliding") or self.sliding
        mu = self._params(options.get("params"))[0]
        P = st.kin.P
        ia, ib = self.elements
        d = P[ib[ns:]] - P[ia[ns:]]
        factor, _, _ = self._attenuation(d / np.linalg.norm(d, axis=1)[:, None], mu, sliding)
        gain = np.zeros((self.elem_tendon.size, self.n_tendons))
        gain[np.arange(self.elem_tendon.size), self.elem_tendon] = factor
        dr_du = st.grad_length[ns:].T @ gain
        dq = -np.linalg.solve(st.J, dr_du)
        tip = self.disk_point[-1]
        return out, P[tip], self.chain.point_jacobian(st.kin, tip) @ dq

    def forward(self, u, *, params: dict | None = None, loads: Loads | None = None, gravity=None,
                warm: bool = True, guess=None, sliding: str | None = None) -> Shape:
        u, out = self._equilibrium(u, loads, gravity, params, guess, warm, sliding)
        kin = out.state.kin
        R = kin.R
        theta, phi = self.subsegment_angles_of(out.q)
        P = kin.P
        ns = self._n_spring
        ia, ib = self.elements
        d = P[ib[ns:]] - P[ia[ns:]]
        mu = self._params(params)[0]
        factor, wrap, _ = self._attenuation(d / np.linalg.norm(d, axis=1)[:, None], mu, sliding or self.sliding)
        shape = Shape(self.station_s.copy(), P[self.station_point].copy(), R[self.station_body].copy())
        shape.info = {
            "iterations": out.iterations, "residual": out.residual, "seconds": out.seconds,  # type: ignore[attr-defined]
            "tensions": u.tolist(), "joint_angles": out.q.reshape(-1, 2).tolist(),
            "subsegment_angles": theta.tolist(), "bending_planes": phi.tolist(),
            "section_angles": self.section_angles_of(out.q).tolist(),
            "disk_positions": P[self.disk_point].tolist(),
            "tendon_displacements": (self._rest_tendon_lengths - self._tendon_lengths(P)).tolist(),
            "segment_tensions": [(u[k] * factor[self.elem_tendon == k]).tolist() for k in range(self.n_tendons)],
            "wraps": [wrap[self.elem_tendon == k].tolist() for k in range(self.n_tendons)],
        }
        return shape

    def tip_jacobian(self, u, step=None, **options) -> np.ndarray:
        return self._solve(u, **options)[2]

    def inverse(self, target: TipTarget, guess=None, tol: float = 1e-9, **options) -> InverseResult:
        return tension_inverse(self, target, guess, tol=tol, **_kw(options))

    # -- configuration quantities ------------------------------------------------------------------
    def rotations_of(self, q: np.ndarray) -> np.ndarray:
        """Disk rotations (base, disk 1 .. n) for universal-joint coordinates q."""
        return self.chain.kinematics(np.asarray(q, float)).R

    def subsegment_angles_of(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(theta_ij, phi_ij): each subsegment's bending angle (between its disk normals) and
        bending plane (direction of the upper normal in the lower disk frame), base to tip."""
        R = self.rotations_of(q)
        rel = np.einsum("bji,bjk->bik", R[:-1], R[1:])         # R_{i-1}^T R_i
        z = rel[:, :, 2]
        return np.arccos(np.clip(z[:, 2], -1.0, 1.0)), np.arctan2(z[:, 1], z[:, 0])

    def section_angles_of(self, q: np.ndarray) -> np.ndarray:
        """Theta_j: angle between the disk normals at the base and the tip of each section."""
        R = self.rotations_of(q)
        ends = np.cumsum([0] + [sec["subsegments"] for sec in self.robot.sections])
        return np.array([math.acos(float(np.clip(R[a][:, 2] @ R[b][:, 2], -1, 1)))
                         for a, b in zip(ends[:-1], ends[1:])])

    def tendon_displacements_of(self, q: np.ndarray) -> np.ndarray:
        """Tendon shortening (m, + = pulled in) of a configuration: rest length minus the length
        of the straight hole-to-hole path (the kinematic half of the static-to-kinematic map)."""
        return self._rest_tendon_lengths - self._tendon_lengths(self.chain.kinematics(np.asarray(q, float)).P)

    def configuration(self, subsegment_angles, bending_planes) -> np.ndarray:
        """Universal-joint coordinates that give each subsegment the bending angle theta_ij in
        plane phi_ij (both per subsegment, base to tip, planes in the lower disk frame)."""
        theta = np.broadcast_to(np.asarray(subsegment_angles, float), (self.n_sub,))
        phi = np.broadcast_to(np.asarray(bending_planes, float), (self.n_sub,))
        return np.array([universal_joint_angles(t, p) for t, p in zip(theta, phi)]).reshape(-1)


def _kw(options: dict) -> dict:
    return {k: v for k, v in options.items() if k in ("loads", "gravity", "params", "guess", "warm", "sliding")}


@dataclass
class StaticToKinematicMap:
    """Seed 004's static-to-kinematic map (section 4.4, Figs. 15-16): a static sweep of one tendon
    per section tabulates each subsegment angle theta_ij against the section angle Theta_j; a
    desired section configuration (Theta_j, phi_j) then gives the subsegment angles by
    interpolation, the universal-joint coordinates, and the tendon displacements that realise it."""

    model: SubsegmentModel
    section_angle: list          # per section: (n_samples,) Theta_j, increasing
    subsegment_angles: list      # per section: (n_samples, s_j) theta_ij

    @classmethod
    def build(cls, model: SubsegmentModel, tendons: list[str] | None = None, tensions=None,
              **options) -> "StaticToKinematicMap":
        """Sweep ``tendons`` (one name per section; default the second tendon of each, seed 004's
        t12 and t22) over ``tensions`` (N; default 0.5-19.6 N, seed 004's 50-2000 g)."""
        names = model.actuator_names()
        sections = model.robot.sections
        tendons = tendons or [f"t{j + 1}{min(2, len(s['tendon_angles']))}" for j, s in enumerate(sections)]
        tensions = np.linspace(0.49, 19.6, 40) if tensions is None else np.asarray(tensions, float)
        ends = np.cumsum([0] + [s["subsegments"] for s in sections])
        big_theta, small = [], []
        for j, name in enumerate(tendons):
            if name not in names:
                raise ModelInputError(f"static-to-kinematic map: tendon '{name}' unknown; tendons: {', '.join(names)}")
            k = names.index(name)
            rows_T, rows_t = [0.0], [np.zeros(ends[j + 1] - ends[j])]
            for f in tensions:
                u = model.rest_actuation()
                u[k] = f
                shape = model.forward(u, **options)
                rows_T.append(shape.info["section_angles"][j])
                rows_t.append(np.array(shape.info["subsegment_angles"][ends[j]:ends[j + 1]]))
            order = np.argsort(rows_T)
            big_theta.append(np.array(rows_T)[order])
            small.append(np.array(rows_t)[order])
        return cls(model, big_theta, small)

    def subsegment_angles_for(self, section: int, Theta: float) -> np.ndarray:
        T = self.section_angle[section]
        if not T[0] - 1e-12 <= Theta <= T[-1] + 1e-12:
            raise ModelInputError(f"section {section + 1} angle {Theta:.4g} rad is outside the mapped range "
                                  f"[{T[0]:.4g}, {T[-1]:.4g}] rad; rebuild the map with larger tensions")
        tab = self.subsegment_angles[section]
        return np.array([np.interp(Theta, T, tab[:, i]) for i in range(tab.shape[1])])

    def joint_coordinates(self, section_angles, section_planes) -> np.ndarray:
        """Universal-joint coordinates for section angles Theta_j and bending planes phi_j (rad)."""
        theta = np.concatenate([self.subsegment_angles_for(j, T) for j, T in enumerate(section_angles)])
        counts = [s["subsegments"] for s in self.model.robot.sections]
        phi = np.repeat(np.asarray(section_planes, float), counts)
        return self.model.configuration(theta, phi)

    def tendon_displacements(self, section_angles, section_planes) -> np.ndarray:
        return self.model.tendon_displacements_of(self.joint_coordinates(section_angles, section_planes))

    def linearity(self) -> list[np.ndarray]:
        """R^2 of a straight line through the origin, theta_ij = c_ij Theta_j, per subsegment
        (seed 004, Fig. 16: the proportions are approximately linear)."""
        out = []
        for T, tab in zip(self.section_angle, self.subsegment_angles):
            c = tab.T @ T / (T @ T)
            res = tab - np.outer(T, c)
            tot = np.sum((tab - tab.mean(axis=0))**2, axis=0)
            out.append(1.0 - np.sum(res**2, axis=0) / tot)
        return out


def equivalent_rod_description(robot, name: str | None = None) -> dict:
    """A ``tendon-rod`` description with the same length, disks, tendons and small-angle bending
    stiffness (EI = k_joint * l) as a seed-004 robot whose subsegments are all alike: the PRB and
    Cosserat models of 'the same stiffness' for validation. Raises when the stiffness varies."""
    ks = [robot.joint_bending_stiffness(j, i)
          for j, sec in enumerate(robot.sections) for i in range(sec["subsegments"])]
    ls = [sec["subsegment_length"] for sec in robot.sections for _ in range(sec["subsegments"])]
    EI = np.array(ks) * np.array(ls)
    if np.ptp(EI) > 1e-9 * EI.max():
        raise ModelInputError(f"{robot.name}: subsegment stiffness varies (NSS); the equivalent rod needs all alike")
    r0 = 0.001
    E = float(EI[0] / (math.pi * r0**4 / 4))
    tendons, disks = [], []
    s = 0.0
    ends = []
    for sec in robot.sections:
        for _ in range(sec["subsegments"]):
            s += sec["subsegment_length"]
            disks.append({"s": s, "mass": 0.0})
        ends.append(s)
    names = robot.tendon_names()
    k = 0
    for j, sec in enumerate(robot.sections):
        for ang in sec["tendon_angles"]:
            tendons.append({"name": names[k], "offset": sec["tendon_offset"], "angle": ang, "end": ends[j],
                            "min_tension": sec["min_tension"], "max_tension": sec["max_tension"]})
            k += 1
    return {"name": name or f"{robot.name}-equivalent-rod", "kind": "tendon-rod", "gravity": [0.0, 0.0, 0.0],
            "description": f"tendon rod with the bending stiffness of {robot.name}",
            "backbone": {"length": robot.length, "outer_radius": r0, "youngs_modulus": E, "poisson_ratio": 0.3,
                         "density": 1000.0},
            "tendons": tendons, "disks": disks}
