"""Pseudo-rigid-body model of the FDM-printed S-shaped backbone (seed 002, section 3.1).

N + 1 rigid links (link 0 fixed) joined by N pseudo pivots at the middle of the semicircular
arcs, each with a torsional spring T_i = K theta_i (eq. 1). A tendon runs through one threading
hole per link and is fixed to the hole of link N. With the geometry of :mod:`robots.description.
sshape` the hole-to-hole distances are exactly eq. (16),

    s_i = 2R cos(theta_i / 2) + 2b sin(theta_i / 2)  (odd i),   2R cos(theta_i / 2) - 2a sin(theta_i / 2)  (even i),

i.e. 2R sqrt(1 +- sin theta_i) +- 2(b - R or a - R) sin(theta_i / 2), and the chord P_{i-1} P_i
points along alpha_i - theta_i / 2 (the tendon direction psi of eq. 9). The net tendon pull on
link i is F_b = 2 F_t cos(phi_i) with phi_i of eq. (4). The force and moment balances (2), (8),
(10) with the bearing forces eliminated are the stationarity of 1/2 K sum theta^2 + F_t sum s_i,
which this module solves on the serial-chain engine of :mod:`robots.models.chain` (one revolute
coordinate per pivot about the out-of-plane axis; external loads act through the same virtual
work). Without external load the pivots decouple: K theta_i = -F_t d s_i / d theta_i, solved by
:func:`bending_angles` as eq. (14), Theta = f(R, a, b, F_t, K).

Frames: the paper's bending plane (x, y) is this base frame's (x, z); z along the backbone at
rest, the origin on the centre line of link 0. Tendon ``tendon_a`` (hole at x = +d/2) bends the
backbone towards +x, ``tendon_b`` (hole at -d/2) towards -x.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.optimize import brentq

from robots.errors import ModelInputError
from robots.models.base import Capabilities, InverseResult, ParamSpec, Shape, TipTarget
from robots.models.chain import ChainLoads, SerialChain, WarmChainModel, damped_newton, tension_inverse
from robots.models.loads import Loads
from solvers.errors import SolverError
from solvers.identification import FitResult, Parameter, fit

TENDONS = ("tendon_a", "tendon_b")


def _levers(pivots: int, a: float, b: float, side: int) -> np.ndarray:
    """Signed hole-to-pivot lever of each pivot: s_i = 2R cos(theta/2) + 2 lever_i sin(theta/2).
    Tendon a: +b at odd pivots, -a at even ones (eq. 16); tendon b: +a and -b."""
    odd = (np.arange(pivots) % 2) == 0          # pivot 1 is odd
    return np.where(odd, b, -a) if side > 0 else np.where(odd, a, -b)


def chord_lengths(theta: np.ndarray, R: float, a: float, b: float, side: int = 1) -> np.ndarray:
    """Eq. (16): hole-to-hole distances s_i for pivot angles theta_1..theta_N (rad) of tendon a
    (``side`` = +1: 2R sqrt(1 + sin theta) + 2(b - R) sin(theta/2) at odd pivots,
    2R sqrt(1 - sin theta) - 2(a - R) sin(theta/2) at even ones); ``side`` = -1 for the opposite
    tendon b, whose hole is a from the odd pivots and b from the even ones."""
    theta = np.asarray(theta, dtype=float)
    return 2 * R * np.cos(0.5 * theta) + 2 * _levers(theta.size, a, b, side) * np.sin(0.5 * theta)


def bending_angles(R: float, a: float, b: float, pivots: int, force: float, K: float, side: int = 1) -> np.ndarray:
    """Eq. (14), Theta = f(R, a, b, F_t, K) without external load: each pivot balances its
    spring against the tendon segment crossing it, K theta = -F_t ds_i/dtheta_i (the moment of
    the chord about the pivot), solved per pivot by Newton on the scalar equation."""
    if force < 0 or K <= 0:
        raise ModelInputError(f"bending_angles: need force >= 0 and K > 0, got F_t = {force}, K = {K}")
    lever = _levers(pivots, a, b, side)        # ds/dtheta = -R sin(theta/2) + lever cos(theta/2)
    theta = -force * lever / K
    for _ in range(50):
        f = K * theta + force * (-R * np.sin(0.5 * theta) + lever * np.cos(0.5 * theta))
        df = K + force * (-0.5 * R * np.cos(0.5 * theta) - 0.5 * lever * np.sin(0.5 * theta))
        step = f / df
        theta = theta - step
        if np.max(np.abs(step)) < 1e-15:
            break
    return theta


class SShapePRBModel(WarmChainModel):
    """PRB model of seed 002: N pivots with torsional springs K, two opposite tendons, planar.

    ``K`` overrides the description's spring constant (N m / rad); ``params={"spring_constant":
    K}`` evaluates with a fitted value without rebuilding (Algorithm 1 relies on this)."""

    name = "sshape-prbm"
    summary = "S-shaped printed backbone PRB model with identified pivot stiffness (seed 002)"
    actuation = "tension"
    unit = "N"
    kinds = ("sshape-prbm",)
    capabilities = Capabilities(inverse=True, loads=True)

    def __init__(self, robot, K: float | None = None) -> None:
        super().__init__(robot)
        bb = robot.backbone
        if K is not None and not K > 0:
            raise ModelInputError(f"sshape-prbm: K is {K}, must be > 0 N m/rad")
        self.K = float(K) if K is not None else robot.spring_constant
        self.R, self.a, self.b, self.N = bb["R"], bb["a"], bb["b"], bb["pivots"]
        self._build_chain()

    def _build_chain(self) -> None:
        R, a, b, N = self.R, self.a, self.b, self.N
        d = a - b
        xp = np.array([(a + b) / 2 if i % 2 == 1 else -(a + b) / 2 for i in range(1, N + 1)])  # pivot x
        offsets = [(xp[0], 0.0, R)] + [(xp[i] - xp[i - 1], 0.0, 2 * R) for i in range(1, N)]
        body, local = [0], [(0.0, 0.0, 0.0)]                 # link centre points (stations)
        for i in range(1, N + 1):
            body.append(i)
            local.append((-xp[i - 1], 0.0, R))
        self.station_point = np.arange(N + 1)
        self.hole_points = []
        for x in (0.5 * d, -0.5 * d):
            pts = [len(body)]
            body.append(0)
            local.append((x, 0.0, 0.0))
            for i in range(1, N + 1):
                pts.append(len(body))
                body.append(i)
                local.append((x - xp[i - 1], 0.0, R))
            self.hole_points.append(pts)
        ia = np.array([p for pts in self.hole_points for p in pts[:-1]])
        ib = np.array([p for pts in self.hole_points for p in pts[1:]])
        self.element_tendon = np.repeat([0, 1], N)
        self.elements = (ia, ib)
        self.pivot_x = xp
        self.chain = SerialChain(np.array(offsets), [(1,)] * N, np.array(body), np.array(local))
        self._gain = np.zeros((ia.size, 2))
        self._gain[np.arange(ia.size), self.element_tendon] = 1.0

    # -- interface -----------------------------------------------------------------------------
    def actuator_names(self) -> list[str]:
        return list(TENDONS)

    def actuator_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        t = self.robot.tendon
        return np.full(2, t["min_tension"]), np.full(2, t["max_tension"])

    def rest_actuation(self) -> np.ndarray:
        return self.actuator_bounds()[0].copy()

    def parameters(self) -> dict[str, ParamSpec]:
        return {"spring_constant": ParamSpec(self.K, 1e-3 * self.K, 1e3 * self.K, "N*m/rad", 1,
                                             "torsional stiffness of every pseudo pivot")}

    def _K(self, params: dict | None) -> float:
        params = params or {}
        unknown = set(params) - {"spring_constant"}
        if unknown:
            raise ModelInputError(f"sshape-prbm: unknown parameter '{sorted(unknown)[0]}'; allowed: spring_constant")
        K = float(params.get("spring_constant", self.K))
        if not K > 0:
            raise ModelInputError(f"sshape-prbm: spring_constant is {K}, must be > 0 N m/rad")
        return K

    def _loads(self, u: np.ndarray, loads: Loads | None) -> ChainLoads:
        F = np.zeros((self.chain.point_body.size, 3))
        M = np.zeros((self.N + 1, 3))
        g = np.asarray(self.robot.gravity, dtype=float)
        if np.any(g):
            raise ModelInputError(f"{self.robot.name}: sshape-prbm has no link masses; set gravity = [0, 0, 0] "
                                  "(seed 002 bends in the horizontal test-board plane)")
        if loads is not None and not loads.empty:
            loads.check(self.robot.length, self.robot.name)
            pitch = 2 * self.R
            for pl in loads.points:   # on the centre line of the link at that height
                i = int(min(self.N, round(pl.s / pitch)))
                F[self.station_point[i]] += pl.force
                M[i] += pl.moment
            for dl in loads.distributed:
                s1 = self.robot.length if dl.s1 is None else dl.s1
                for i in range(self.N + 1):
                    lo, hi = max(dl.s0, (i - 0.5) * pitch), min(s1, (i + 0.5) * pitch)
                    if hi > lo:
                        F[self.station_point[i]] += np.asarray(dl.force) * (hi - lo)
                        M[i] += np.asarray(dl.moment) * (hi - lo)
        tension = np.asarray(u, dtype=float)
        return ChainLoads(F, M, self.elements,
                          lambda ell, d, P, jac=True: (tension[self.element_tendon], np.zeros_like(ell)))

    def _equilibrium(self, u, loads=None, params=None, guess=None, warm: bool = True):
        u = self.check_actuation(u, what="tension")
        K = np.full(self.N, self._K(params))
        cl = self._loads(u, loads)
        fun = lambda q, jac=True: self.chain.evaluate(q, K, cl, jac)  # noqa: E731
        q0, lu = self._newton_start(guess, warm, self.N)
        out = damped_newton(fun, q0, 1e-12 * K[0], lu=lu)
        if not out.converged:
            out = damped_newton(fun, np.zeros(self.N), 1e-12 * K[0], max_iter=200, max_step=0.05)
        if not out.converged:
            raise SolverError(f"{self.robot.name}: S-shape PRB statics has no equilibrium at tensions {u.tolist()} N "
                              f"({out.message}): a hole-to-hole chord collapses, far beyond self-contact "
                              "(contact_force() gives the limit)")
        self._remember(out)
        return u, K, out

    def _solve(self, u, **options):
        u, K, out = self._equilibrium(u, **_kw(options))
        st = (out.state if out.state.J is not None
              else self.chain.evaluate(out.q, K, self._loads(u, options.get("loads")), True))
        tip = self.station_point[-1]
        dq = -np.linalg.solve(st.J, st.grad_length.T @ self._gain)
        return out, st.kin.P[tip], self.chain.point_jacobian(st.kin, tip) @ dq

    def forward(self, u, *, params: dict | None = None, loads: Loads | None = None, gravity=None,
                warm: bool = True, guess=None) -> Shape:
        self.refuse_unsupported(gravity=gravity)
        t0 = time.perf_counter()
        u, K, out = self._equilibrium(u, loads, params, guess, warm)
        kin = out.state.kin
        P = kin.P
        theta = out.q
        shape = Shape(2 * self.R * np.arange(self.N + 1), P[self.station_point].copy(), kin.R.copy())
        shape.info = {"bending_angles": theta.tolist(), "tip_angle": float(np.sum(theta)),
                      "holes_a": P[self.hole_points[0]].tolist(), "holes_b": P[self.hole_points[1]].tolist(),
                      "tensions": u.tolist(), "iterations": out.iterations, "seconds": time.perf_counter() - t0,
                      "min_line_gap": float(np.min(self.line_gaps(theta)))}
        return shape

    def tip_jacobian(self, u, step=None, **options) -> np.ndarray:
        return self._solve(u, **options)[2]

    # -- seed 002 quantities -------------------------------------------------------------------
    def angles(self, force: float, side: int = 1, params: dict | None = None) -> np.ndarray:
        """Theta for tendon force ``force`` on tendon a (side +1) or b (side -1)."""
        u = np.zeros(2)
        u[0 if side > 0 else 1] = force
        u = np.maximum(u, self.actuator_bounds()[0])
        return self._equilibrium(u, params=params)[2].q.copy()

    def line_gaps(self, theta: np.ndarray) -> np.ndarray:
        """Clear gap (m) between neighbouring straight lines (line width t subtracted) for pivot
        angles theta; <= 0 means self-contact, which the model (like seed 002's) ignores."""
        t = self.robot.backbone["line_width"] or 0.0
        half = 0.5 * self.robot.line_length
        gaps = np.empty(self.N)
        for i in range(1, self.N + 1):
            # line i-1 in link i-1's frame is the segment x in [-half, half] at z = -R below pivot i;
            # line i is that segment rotated by theta_i about the pivot, at z = +R
            xp = self.pivot_x[i - 1]
            c, s = math.cos(theta[i - 1]), math.sin(theta[i - 1])
            ends = []
            for x in (-half - xp, half - xp):
                ends.append(np.array([c * x + s * self.R, -s * x + c * self.R]))
            lower = (np.array([-half - xp, -self.R]), np.array([half - xp, -self.R]))
            gaps[i - 1] = _segment_distance(lower[0], lower[1], ends[0], ends[1]) - t
        return gaps

    def contact_force(self, side: int = 1, params: dict | None = None) -> float:
        """The tendon force at which neighbouring lines first touch (the end of the model's
        validity), by bisection; the maximum tension if they never touch within it."""
        hi = float(self.actuator_bounds()[1][0])

        def gap(f: float) -> float:
            try:
                return float(np.min(self.line_gaps(self.angles(f, side, params))))
            except SolverError:       # beyond a chord collapsing to zero: certainly in contact
                return -1.0

        if gap(hi) > 0:
            return hi
        return brentq(gap, 0.0, hi, xtol=1e-9 * hi)

    def inverse(self, target: TipTarget, guess=None, tol: float = 1e-9, **options) -> InverseResult:
        """Tip point -> tendon forces >= min_tension (minimum effort; one tendon pulls)."""
        return tension_inverse(self, target, guess, tol=tol, **_kw(options))

    def inverse_tip_angle(self, angle: float, params: dict | None = None, tol: float = 1e-10) -> InverseResult:
        """Desired tip angle alpha_N (rad, + towards +x) -> tendon forces: the tendon on the side
        of the bend pulls, the other stays at min_tension; tip angle grows monotonically with force."""
        lo, hi = self.actuator_bounds()
        side = 1 if angle >= 0 else -1
        k = 0 if side > 0 else 1

        def tip_angle(f: float) -> float:
            u = lo.copy()
            u[k] = f
            return float(np.sum(self._equilibrium(u, params=params)[2].q))

        f_max = self.contact_force(side, params)       # the model is valid up to self-contact
        base, top = tip_angle(lo[k]), tip_angle(f_max)
        u = lo.copy()
        if side * angle <= side * base:
            u[k] = lo[k]
        elif side * angle >= side * top:
            u[k] = f_max
        else:
            u[k] = brentq(lambda f: tip_angle(f) - angle, lo[k], f_max, xtol=1e-12 * f_max)
        shape = self.forward(u, params=params)
        err = abs(shape.info["tip_angle"] - angle)
        status = "ok" if err <= max(tol, 1e-9) else "unreachable"
        limit = "lines touch (self-contact)" if f_max < hi[k] else f"max_tension {hi[k]:.3g} N"
        msg = "" if status == "ok" else (
            f"tip angle {angle:.4g} rad is beyond {top:.4g} rad, reached at {f_max:.4g} N where {limit}")
        return InverseResult(u, shape, status, err, message=msg)


def _kw(options: dict) -> dict:
    return {k: v for k, v in options.items() if k in ("loads", "params", "guess", "warm")}


def _segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Smallest distance between two 2-D segments (zero when they cross)."""
    def cross(u, v):
        return u[0] * v[1] - u[1] * v[0]

    d1, d2, r = p1 - p0, q1 - q0, q0 - p0
    den = cross(d1, d2)
    if abs(den) > 1e-15:
        t, s = cross(r, d2) / den, cross(r, d1) / den
        if 0 <= t <= 1 and 0 <= s <= 1:
            return 0.0

    def point_seg(p, a, b):
        ab = b - a
        lam = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
        return float(np.linalg.norm(p - (a + lam * ab)))

    return min(point_seg(p0, q0, q1), point_seg(p1, q0, q1), point_seg(q0, p0, p1), point_seg(q1, p0, p1))


def identify_spring_constant(model: SShapePRBModel, forces, measured_angles, side: int = 1, K0: float | None = None,
                             bounds: tuple[float, float] | None = None) -> FitResult:
    """Algorithm 1 of seed 002: the K (N m / rad) that minimises the mean squared error between
    predicted and measured pivot angles, subject to K > 0, as bounded least squares via
    :func:`solvers.identification.fit`. ``forces``: tendon forces (N) of the measured shapes;
    ``measured_angles``: one row of N angles (rad) per force."""
    forces = np.atleast_1d(np.asarray(forces, dtype=float))
    meas = np.atleast_2d(np.asarray(measured_angles, dtype=float))
    if meas.shape != (forces.size, model.N):
        raise ModelInputError(f"identify_spring_constant: measured angles have shape {meas.shape}, "
                              f"expected ({forces.size}, {model.N}) (one row of N pivot angles per force)")
    if K0 is None:   # small-angle start: K theta_i ~ -F lever_i, least squares over all angles
        lever = _levers(model.N, model.a, model.b, side)
        x = -np.outer(forces, lever).reshape(-1)
        K0 = float(x @ x / max(float(x @ meas.reshape(-1)), 1e-300))
        if not K0 > 0:
            raise ModelInputError("identify_spring_constant: the measured angles bend against the tendon; "
                                  "check the side (+1 tendon a, -1 tendon b) and the angle signs")
    lo, hi = bounds if bounds is not None else (1e-3 * K0, 1e3 * K0)
    lo_u = model.actuator_bounds()[0]

    def angles(K: float) -> np.ndarray:
        rows = []
        for f in forces:
            u = lo_u.copy()
            u[0 if side > 0 else 1] = f
            rows.append(model._equilibrium(u, params={"spring_constant": K}, warm=False)[2].q)
        return np.array(rows)

    def residual(p: dict) -> np.ndarray:
        try:
            pred = angles(p["spring_constant"])
        except SolverError:     # so soft that a chord collapses: a large, finite misfit
            pred = meas + math.pi
        return (pred - meas).reshape(-1) / math.sqrt(meas.size)

    return fit(residual, [Parameter("spring_constant", K0, lo, hi, unit="N*m/rad")], starts=1)
