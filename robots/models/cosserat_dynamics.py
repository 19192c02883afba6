"""Cosserat-rod dynamics of tendon-driven robots with an implicit time discretisation.

Till, Aloi & Rucker (2019), as used by seed 001 (sections 2-3): discretise the time derivatives
first, y_t(t_i) ~ c0 y(t_i) + h_i with a history term h_i known from earlier steps, so every time
step is a boundary-value problem in arc length alone. That BVP is the statics BVP of
:mod:`robots.models.cosserat_equations` plus

- body-frame linear and angular velocities q, w as extra states, with the compatibility
  equations  q' = v_t - u x q + w x v,  w' = u_t - u x w  (mixed partials of p and R);
- inertia as a distributed load:  n' += rho A R (q_t + w x q),  m' += R (rho J w_t + w x rho J w);
- Kelvin-Voigt damping in the constitutive relation:  R^T n = K_se (v - e3) + B_se v_t + tendons,
  R^T m = K_bt u + B_bt u_t + tendons, with Till's viscous form B_se = mu diag(A, A, 3A),
  B_bt = mu diag(I, I, J), mu = E * (the description's damping time constant);
- disks as point masses with rotational inertia (jumps of the total wrench), clamped base at rest.

The static terms are not rewritten: :class:`DynamicRodEquations` calls the statics equations and
adds the terms above, and :class:`DynamicRodProblem` extends :class:`RodProblem` through its hooks,
so forward statics, dynamics and both inverses transcribe the same rod. The history terms vary
from collocation point to collocation point: they enter through the ``node_params`` of
:func:`solvers.collocation.transcribe`. Each step is solved by the same condensed Newton with
chord reuse as the statics, warm-started from the previous steps.

Time is scaled by T0 = L^2 sqrt(rho A / EI) (the rod's own time scale), velocities by L / T0
and 1 / T0: the inertia coefficient of the first section is then exactly 1.

Schemes (y_t(i) = c0 y(i) + c1 y(i-1) + c2 y(i-2) + d1 y_t(i-1)):
``backward-euler`` (first order, strongly dissipative) and ``bdf-alpha`` (second order; alpha = 0
is BDF2, alpha = -0.5 the trapezoidal rule, Till's default -0.2 in between).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from robots.errors import ModelInputError
from robots.models.base import Shape
from robots.models.cosserat import CosseratModel, RodProblem
from robots.models.cosserat_equations import RodEquations, quat_to_rot, quat_to_rot_np
from robots.models.loads import Loads
from solvers.collocation import CollocationScheme, transcribe
from solvers.errors import SolverError
from solvers.small_qp import bounded_least_squares, warm_qp

SCHEMES = ("backward-euler", "bdf-alpha")


@dataclass(frozen=True)
class TimeScheme:
    """An implicit one- or two-step formula for first time derivatives (Till et al. 2019, eq. 5)."""

    name: str = "bdf-alpha"
    alpha: float = -0.2

    def __post_init__(self) -> None:
        if self.name not in SCHEMES:
            raise ModelInputError(f"time scheme '{self.name}' unknown; allowed: {', '.join(SCHEMES)}")
        if self.name == "bdf-alpha" and not -0.5 <= self.alpha <= 0.0:
            raise ModelInputError(f"bdf-alpha alpha is {self.alpha}, allowed range is [-0.5, 0] "
                                  f"(0 = BDF2, -0.5 = trapezoidal)")

    def coefficients(self, dt: float) -> tuple[float, float, float, float]:
        """(c0, c1, c2, d1) for a step dt (any consistent time unit)."""
        if self.name == "backward-euler":
            return 1.0 / dt, -1.0 / dt, 0.0, 0.0
        a = self.alpha
        return (1.5 + a) / (dt * (1 + a)), -2.0 / dt, (0.5 + a) / (dt * (1 + a)), a / (1 + a)

    @property
    def order(self) -> int:
        return 1 if self.name == "backward-euler" else 2


class DynamicRodEquations(RodEquations):
    """The statics equations plus velocities, inertia and damping.

    q = [statics q | rhoA~, rhoJ~ (3), Bse~ (3), Bbt~ (3), c0~ | history at this point:
    q_h (3), w_h (3), (v_h (3)), u_h (3)]; all dimensionless (see the module docstring)."""

    EXTRA = 11

    def __init__(self, layout):
        super().__init__(layout)
        self.ns = layout.ny                   # states of the statics
        self.static_q = self.q_size
        self.nx = 9 if layout.kirchhoff else 12
        self.q_size = self.static_q + self.EXTRA + self.nx

    def split(self, q):
        k = self.static_q
        extra = q[k:k + self.EXTRA]
        hist = q[k + self.EXTRA:k + self.EXTRA + self.nx]
        return (q[:k], extra[0], extra[1:4], extra[4:7], extra[7:10], extra[10], hist)

    def rates(self, y, z, q):
        """Velocities, strains and their time derivatives at one point."""
        qs, rhoA, rhoJ, Bse, Bbt, c0, hist = self.split(q)
        ns = self.ns
        qv, wv = y[ns:ns + 3], y[ns + 3:ns + 6]
        v, u = self.strains(z)
        qt = c0 * qv + hist[0:3]
        wt = c0 * wv + hist[3:6]
        if self.layout.kirchhoff:
            vt = ca.DM.zeros(3)
            ut = c0 * u + hist[6:9]
        else:
            vt = c0 * v + hist[6:9]
            ut = c0 * u + hist[9:12]
        return qs, rhoA, rhoJ, Bse, Bbt, qv, wv, v, u, qt, wt, vt, ut

    def f(self, y, z, s, q):
        qs, rhoA, rhoJ, Bse, Bbt, qv, wv, v, u, qt, wt, vt, ut = self.rates(y, z, q)
        ns = self.ns
        base = super().f(y[:ns], z, s, qs)
        R = quat_to_rot(y[3:7])
        inertia_f = rhoA * (R @ (qt + ca.cross(wv, qv)))
        Jw = rhoJ * wv
        inertia_m = R @ (rhoJ * wt + ca.cross(wv, Jw))
        dq = vt - ca.cross(u, qv) + ca.cross(wv, v)
        dw = ut - ca.cross(u, wv)
        out = ca.vertcat(base[0:7], base[7:10] + inertia_f, base[10:13] + inertia_m, base[13:ns], dq, dw)
        return out

    def g(self, y, z, s, q):
        """The statics constitutive relation with the viscous wrench removed from n and m:
        R^T (n - R B_se v_t) = K_se (v - e3) + tendons, likewise for m."""
        qs, rhoA, rhoJ, Bse, Bbt, qv, wv, v, u, qt, wt, vt, ut = self.rates(y, z, q)
        ns = self.ns
        R = quat_to_rot(y[3:7])
        ym = ca.vertcat(y[0:7], y[7:10] - R @ (Bse * vt), y[10:13] - R @ (Bbt * ut), y[13:ns])
        return super().g(ym, z, s, qs)


class DynamicRodProblem(RodProblem):
    """The rod of one robot transcribed for one time step: :class:`RodProblem` with the states,
    parameters, disk inertia and base conditions of the dynamics."""

    def __init__(self, robot, variant: str, scheme: CollocationScheme, max_step: float,
                 stations: tuple[float, ...], actuation: str, slack_smoothing: float):
        bb = robot.backbone
        self.rhoA0 = bb.mass_per_length
        self.T0 = robot.length**2 * math.sqrt(self.rhoA0 / bb.bending_stiffness)
        super().__init__(robot, variant, scheme, max_step, stations, actuation, slack_smoothing)

    # -- hooks ---------------------------------------------------------------------------------
    def _equations(self) -> RodEquations:
        return DynamicRodEquations(self.layout)

    @property
    def K(self) -> int:
        return len(self.mesh) - 1

    def _param_entries(self) -> list[tuple[str, int]]:
        d = self.scheme.degree
        return super()._param_entries() + [
            ("c0", 1), ("rhoJ", 3 * self.n_sec), ("Bse", 3 * self.n_sec), ("Bbt", 3 * self.n_sec),
            ("disk_J", 3 * len(self.disks)), ("hist", self.K * d * self.eq.nx),
            ("disk_hist", 6 * len(self.disks))]

    def _interval_params(self, p, k: int):
        P, L, T0 = self.P, self.L, self.T0
        EI0 = self.scales.stiffness
        sec = self.section_of(0.5 * (self.mesh[k] + self.mesh[k + 1]) * L)
        sl = slice(3 * sec, 3 * sec + 3)
        return ca.vertcat(super()._interval_params(p, k), p[P["rhoA"]][sec] / self.rhoA0,
                          p[P["rhoJ"]][sl] / (self.rhoA0 * L**2), p[P["Bse"]][sl] * L**2 / (EI0 * T0),
                          p[P["Bbt"]][sl] / (EI0 * T0), p[P["c0"]])

    def _node_params(self, p, k: int, j: int):
        nx = self.eq.nx
        start = (k * self.scheme.degree + j - 1) * nx
        return p[self.P["hist"]][start:start + nx]

    def _point_load(self, p, s_dimless: float, y):
        """Statics point loads minus the inertia of the disks there (d'Alembert)."""
        force, moment = super()._point_load(p, s_dimless, y)
        P, L, T0, ns = self.P, self.L, self.T0, self.eq.ns
        for j, d in enumerate(self.disks):
            if abs(d.s / L - s_dimless) < 1e-12:
                c0 = p[P["c0"]]
                hist = p[P["disk_hist"]][6 * j:6 * j + 6]
                qv, wv = y[ns:ns + 3], y[ns + 3:ns + 6]
                qt, wt = c0 * qv + hist[0:3], c0 * wv + hist[3:6]
                R = quat_to_rot(y[3:7])
                J = p[P["disk_J"]][3 * j:3 * j + 3]
                force = force - p[P["disk_mass"]][j] * (L / T0**2) * (R @ (qt + ca.cross(wv, qv)))
                moment = moment - (R @ (J * wt + ca.cross(wv, J * wv))) / T0**2
        return force, moment

    def _bc(self, p, y0, yL):
        ns = self.eq.ns
        return ca.vertcat(super()._bc(p, y0, yL), y0[ns:ns + 6])

    def _transcribe(self, p, scheme: CollocationScheme):
        ny = self.eq.ns + 6
        return transcribe(ny=ny, nz=self.layout.nz, p=p, mesh=self.mesh, f=self.eq.f, g=self.eq.g,
                          interval_params=lambda k: self._interval_params(p, k),
                          jump=lambda k, y: self._jump(p, k, y), bc=lambda y0, yL: self._bc(p, y0, yL),
                          scheme=scheme, name="rod_dyn", node_params=lambda k, j: self._node_params(p, k, j))

    def _build(self, scheme: CollocationScheme) -> None:
        super()._build(scheme)
        tr, ns, nx = self.tr, self.eq.ns, self.eq.nx
        # where the history variables of every collocation point sit in w: [q, w, (v), u]
        self.x_index = np.concatenate([tr.y_index[:, 1:, ns:ns + 6], tr.z_index], axis=2)   # (K, d, nx)
        # disks: the interval each one ends; their [q, w] is that interval's end state
        self.disk_interval = np.array([int(np.argmin(np.abs(self.mesh[1:] - d.s / self.L))) for d in self.disks],
                                      dtype=int)
        _, D = scheme.matrices()
        self.D = D
        assert nx == self.x_index.shape[2]

    # -- numeric helpers -----------------------------------------------------------------------
    def history_values(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x at collocation points (K*d*nx,), [q, w] at disks (6 n_d,)), dimensionless."""
        x = w[self.x_index].reshape(-1)
        ns = self.eq.ns
        if len(self.disks):
            ys = w[self.tr.y_index[self.disk_interval][:, :, ns:ns + 6]]     # (n_d, d+1, 6)
            xd = np.einsum("r,krn->kn", self.D, ys).reshape(-1)
        else:
            xd = np.zeros(0)
        return x, xd

    def dynamic_nominal(self, p: np.ndarray, damping: float) -> np.ndarray:
        """Fill the dynamics-only blocks that do not change over a simulation."""
        P, bb = self.P, self.robot.backbone
        mu = bb.youngs_modulus * damping
        A, Ib, J = bb.area, bb.second_moment, bb.polar_moment
        p[P["rhoJ"]] = np.tile([bb.density * Ib, bb.density * Ib, bb.density * J], self.n_sec)
        p[P["Bse"]] = np.tile([mu * A, mu * A, 3 * mu * A], self.n_sec)
        p[P["Bbt"]] = np.tile([mu * Ib, mu * Ib, mu * J], self.n_sec)
        dJ = []
        for d in self.disks:
            r = d.radius or 0.0
            dJ += [d.mass * r**2 / 4, d.mass * r**2 / 4, d.mass * r**2 / 2]   # thin disk
        p[P["disk_J"]] = dJ
        return p


@dataclass
class DynamicState:
    """Everything the next step needs: the solved unknowns of the last two steps (for warm
    starts), the history variables x (K*d*nx,) and xd (disks) of the last two steps and their
    time derivatives, all dimensionless, plus the time, the tensions and a factorisation for
    chord steps."""

    t: float
    w: np.ndarray
    tensions: np.ndarray
    x: np.ndarray
    xd: np.ndarray
    x_prev: np.ndarray
    xd_prev: np.ndarray
    xdot: np.ndarray
    xddot: np.ndarray
    w_prev: np.ndarray | None = None
    w_prev2: np.ndarray | None = None
    tensions_prev: np.ndarray | None = None
    lu: object = None
    S: np.ndarray | None = None      # dw/dtension with the factorisation ``lu`` (inverse steps)
    active: np.ndarray | None = None  # tensions at a bound in the last inverse step
    startup: bool = False            # next step is the first after a discontinuity: trapezoidal

    def copy(self) -> "DynamicState":
        arrays = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        return DynamicState(**arrays)


@dataclass
class StepInfo:
    iterations: int
    factorisations: int
    residual: float
    seconds: float
    status: str = "ok"
    tip_error: float = 0.0


@dataclass
class Trajectory:
    """A simulated or planned motion: per time sample the tensions, tip position, the positions
    at ``stations`` (arc lengths) and solver statistics."""

    times: np.ndarray
    tensions: np.ndarray
    tips: np.ndarray
    stations: np.ndarray
    station_positions: np.ndarray     # (N, n_stations, 3)
    stats: dict = field(default_factory=dict)
    statuses: list = field(default_factory=list)


class CosseratDynamics:
    """Forward and per-step inverse dynamics of a tendon-driven Cosserat rod (tension actuation).

    ``scheme``: ``bdf-alpha`` (default, ``alpha`` in [-0.5, 0]) or ``backward-euler``.
    ``damping``: Kelvin-Voigt time constant in s (default: the description's ``backbone.damping``).
    ``dt``: the time step (s). Discretisation in arc length as :class:`CosseratModel` (the
    statics model built alongside gives the initial equilibria). ``tol``: residual (scaled,
    max-norm) at which a step's Newton stops."""

    def __init__(self, robot, variant: str = "cosserat", scheme: str = "bdf-alpha", alpha: float = -0.2,
                 dt: float = 0.01, damping: float | None = None, max_step: float | None = None, degree: int = 3,
                 family: str = "legendre", load_stations=(), gravity: bool = True, tol: float = 1e-9):
        if not CosseratModel.applies_to(robot):
            raise ModelInputError(f"{robot.name}: Cosserat dynamics needs a tendon-rod robot, "
                                  f"this one is '{robot.kind}'")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ModelInputError(f"dynamics dt is {dt!r} s, must be a positive number")
        damping = robot.backbone.damping if damping is None else float(damping)
        if not (math.isfinite(damping) and damping >= 0):
            raise ModelInputError(f"damping is {damping!r} s, must be >= 0")
        self.robot = robot
        self.tol = float(tol)      # max-norm of the scaled residual that ends a step's Newton
        self.time_scheme = TimeScheme(scheme, alpha)
        self.damping = damping
        self.statics = CosseratModel(robot, variant=variant, actuation="tension", max_step=max_step, degree=degree,
                                     family=family, load_stations=load_stations, gravity=gravity)
        self.stations = tuple(sorted(set(round(s, 12) for s in load_stations)))
        sp = self.statics.problem(self.stations)
        self.problem = DynamicRodProblem(robot, variant, self.statics.scheme, self.statics.max_step, sp.stations,
                                         "tension", self.statics.slack_smoothing)
        self.static_problem = sp
        self.L = robot.length
        self.T0 = self.problem.T0
        self.n_t = robot.n_tendons
        self.set_dt(dt)
        self._map_static()
        self._qp_key, self._qp_cache = None, {}
        self._kappa, self._since_check = 1.0, 0    # chord contraction seen in inverse steps

    # -- set-up ------------------------------------------------------------------------------------
    def set_dt(self, dt: float) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ModelInputError(f"dynamics dt is {dt!r} s, must be a positive number")
        self.dt = float(dt)
        self.coef = self.time_scheme.coefficients(self.dt / self.T0)     # dimensionless

    def _map_static(self) -> None:
        """Index maps static unknowns -> dynamic unknowns (same mesh and scheme)."""
        st, dy = self.static_problem.tr, self.problem.tr
        ns = self.problem.eq.ns
        self._dst = np.concatenate([dy.y_index[:, :, :ns].reshape(-1), dy.z_index.reshape(-1)])
        self._src = np.concatenate([st.y_index.reshape(-1), st.z_index.reshape(-1)])

    def params(self, tensions, loads: Loads | None = None, gravity=None) -> np.ndarray:
        """Flat parameter vector of a step, without the history (filled per step)."""
        _, ps = self.statics.pack(tensions, loads, gravity, problem=self.static_problem)
        P = self.problem.P
        p = np.zeros(P.size)
        p[:ps.size] = ps
        self.problem.dynamic_nominal(p, self.damping)
        p[P["c0"]] = self.coef[0]
        return p

    def _coefficients(self, state: DynamicState) -> tuple[float, float, float, float]:
        """The scheme's coefficients, or the trapezoidal rule (one-step, second order) for the
        first step after a discontinuity: a two-step formula would need the solution before it."""
        if state.startup and self.time_scheme.order == 2:
            return TimeScheme("bdf-alpha", -0.5).coefficients(self.dt / self.T0)
        return self.coef

    def _fill_history(self, p: np.ndarray, state: DynamicState) -> None:
        c0, c1, c2, d1 = self._coefficients(state)
        P = self.problem.P
        p[P["c0"]] = c0
        p[P["hist"]] = c1 * state.x + c2 * state.x_prev + d1 * state.xdot
        p[P["disk_hist"]] = c1 * state.xd + c2 * state.xd_prev + d1 * state.xddot

    # -- states -----------------------------------------------------------------------------------
    def rest_state(self, tensions, loads: Loads | None = None, gravity=None, t: float = 0.0) -> DynamicState:
        """The robot at rest in static equilibrium under these tensions and loads."""
        tensions = self.statics.check_actuation(tensions)
        prob, sol = self.statics.solve(tensions, loads, gravity, warm=False)
        w = np.zeros(self.problem.tr.size)
        w[self._dst] = sol.w[self._src]
        x, xd = self.problem.history_values(w)
        return DynamicState(t, w, tensions.copy(), x, xd, x.copy(), xd.copy(), np.zeros_like(x), np.zeros_like(xd))

    def released(self, state: DynamicState, tensions, loads: Loads | None = None, gravity=None) -> DynamicState:
        """The state just after the tensions or loads jump at ``state.t`` (e.g. a tip release):
        same shape and velocities, but the accelerations of the new loading, taken from a
        backward-Euler micro-step, so the following steps keep second-order accuracy (from a
        rest history a two-step formula makes an O(dt) velocity error at a jump)."""
        tensions = self.statics.check_actuation(tensions)
        p = self.params(tensions, loads, gravity)
        # eps small against dt (accelerations to O(eps omega)), not so small that the inertia
        # terms ~ 1/eps^2 push the residual's rounding floor above the tolerance
        eps = 1e-2 * self.dt / self.T0
        c = TimeScheme("backward-euler").coefficients(eps)
        P = self.problem.P
        p[P["c0"]] = c[0]
        p[P["hist"]] = c[1] * state.x
        p[P["disk_hist"]] = c[1] * state.xd
        res = self.problem.newton.solve(state.w, p, tol=self.tol)
        if not res.converged and res.residual <= 1e3 * self.tol:
            res.converged = True      # at the rounding floor of the stiff micro-step
        if not res.converged:
            raise SolverError(f"{self.robot.name}: initial accelerations after the jump at t = {state.t:.4g} s did not "
                              f"converge (Newton: {res.message})")
        x, xd = self.problem.history_values(res.w)
        # q, w lead x at every point: their rate is the acceleration, which jumps with the loading;
        # the strain rates follow from the (continuous) velocities and keep their values
        nx = self.problem.eq.nx
        xdot = state.xdot.copy().reshape(-1, nx)
        xdot[:, :6] = ((x - state.x) / eps).reshape(-1, nx)[:, :6]
        new = state.copy()
        new.xdot = xdot.reshape(-1)
        new.xddot = (xd - state.xd) / eps
        new.startup = True
        new.lu = None
        return new

    def _advance(self, state: DynamicState, w: np.ndarray, tensions: np.ndarray, p: np.ndarray, lu) -> DynamicState:
        c0 = self._coefficients(state)[0]
        P = self.problem.P
        x, xd = self.problem.history_values(w)
        xdot = c0 * x + p[P["hist"]]
        xddot = c0 * xd + p[P["disk_hist"]]
        return DynamicState(state.t + self.dt, w, np.asarray(tensions, float).copy(), x, xd, state.x, state.xd,
                            xdot, xddot, state.w, state.w_prev, state.tensions, lu, state.S)

    def _predict(self, state: DynamicState) -> np.ndarray:
        """Quadratic extrapolation of the last three solutions (linear, or none, at the start)."""
        if state.w_prev is None:
            return state.w
        if state.w_prev2 is None:
            return 2.0 * state.w - state.w_prev
        return 3.0 * (state.w - state.w_prev) + state.w_prev2

    # -- forward ----------------------------------------------------------------------------------
    def step(self, state: DynamicState, tensions, loads: Loads | None = None, gravity=None,
             p: np.ndarray | None = None, tol: float | None = None) -> tuple[DynamicState, StepInfo]:
        """One implicit step to t + dt under these tensions (validated) and loads."""
        t0 = time.perf_counter()
        tol = self.tol if tol is None else tol
        if p is None:
            tensions = self.statics.check_actuation(tensions)
            p = self.params(tensions, loads, gravity)
        else:
            p = p.copy()
            p[self.problem.P["act"]] = tensions
        self._fill_history(p, state)
        newton = self.problem.newton
        res = newton.solve(self._predict(state), p, tol=tol, factor=state.lu)
        if not res.converged:
            res = newton.solve(state.w, p, tol=tol)
        if not res.converged:
            raise SolverError(f"{self.robot.name}: dynamics step to t = {state.t + self.dt:.4g} s did not converge "
                              f"(Newton: {res.message}, residual {res.residual:.3g}); try a smaller dt or more damping")
        new = self._advance(state, res.w, tensions, p, res.lu)
        return new, StepInfo(res.iterations, 0, res.residual, time.perf_counter() - t0)

    def simulate(self, times, tensions, dt: float | None = None, initial: DynamicState | None = None,
                 loads: Loads | None = None, gravity=None, initial_loads: Loads | None = None,
                 stations=None, progress=None) -> Trajectory:
        """Tensions given at ``times`` (N,) x (N, n) -> motion sampled at every simulation step.

        The simulation steps at ``dt`` (default: the spacing of ``times``, which must then be
        uniform), with tensions interpolated linearly between samples. It starts at rest in the
        static equilibrium of the first tensions under ``initial_loads`` (default ``loads``)
        unless ``initial`` is given. ``stations`` (m) are the arc lengths whose positions are
        recorded (default: the tip)."""
        times = np.asarray(times, dtype=float).reshape(-1)
        tensions = np.atleast_2d(np.asarray(tensions, dtype=float))
        if tensions.shape != (times.size, self.n_t):
            raise ModelInputError(f"tensions: expected shape ({times.size}, {self.n_t}) for {times.size} times and "
                                  f"{self.n_t} tendons, got {tensions.shape}")
        if times.size < 2 or np.any(np.diff(times) <= 0):
            raise ModelInputError("times: need at least two strictly increasing samples")
        if dt is None:
            steps = np.diff(times)
            if np.max(np.abs(steps - steps[0])) > 1e-9 * max(1.0, times[-1]):
                raise ModelInputError("times are not uniformly spaced; give the simulation step dt")
            dt = float(steps[0])
        for k in range(times.size):
            self.statics.check_actuation(tensions[k])
        self.set_dt(dt)
        n_steps = int(round((times[-1] - times[0]) / dt))
        grid = times[0] + dt * np.arange(n_steps + 1)
        tens = np.column_stack([np.interp(grid, times, tensions[:, i]) for i in range(self.n_t)]) if self.n_t \
            else np.zeros((grid.size, 0))
        state = initial or self.rest_state(tens[0], initial_loads if initial_loads is not None else loads, gravity,
                                           t=float(times[0]))
        if initial_loads is not None or initial is not None:
            # the loading may jump at the start (a release): start from consistent accelerations
            state = self.released(state, tens[0], loads, gravity)
        s_rec = np.array([self.L]) if stations is None else np.asarray(stations, dtype=float)
        rec = [self.positions(state, s_rec)]
        p = self.params(tens[0], loads, gravity)
        t_start = time.perf_counter()
        iters = 0
        step_seconds = np.zeros(n_steps)
        for k in range(1, n_steps + 1):
            state, info = self.step(state, tens[k], p=p)
            step_seconds[k - 1] = info.seconds
            iters += info.iterations
            rec.append(self.positions(state, s_rec))
            if progress is not None:
                progress.update(1)
        wall = time.perf_counter() - t_start
        pos = np.array(rec)
        return Trajectory(grid, tens, pos[:, -1] if stations is None else pos[:, np.argmax(s_rec)], s_rec, pos,
                          {"steps": n_steps, "dt": dt, "seconds": wall, "ms_per_step": 1e3 * wall / max(n_steps, 1),
                           "newton_iterations": iters, "step_seconds": step_seconds, "scheme": self.time_scheme.name,
                           "alpha": self.time_scheme.alpha, "final_state": state})

    # -- read-outs --------------------------------------------------------------------------------
    def tip(self, state: DynamicState) -> np.ndarray:
        return self.problem.E @ state.w * self.L

    def positions(self, state: DynamicState, s: np.ndarray) -> np.ndarray:
        if s.size == 1 and abs(s[0] - self.L) < 1e-12:
            return self.tip(state)[None, :]
        return self.problem.tr.interpolate(state.w, s / self.L)[:, :3] * self.L

    def shape(self, state: DynamicState) -> Shape:
        s, y = self.problem.tr.states(state.w)
        sc = self.problem.scales
        return Shape(s * self.L, y[:, 0:3] * self.L, quat_to_rot_np(y[:, 3:7]), y[:, 7:10] * sc.force,
                     y[:, 10:13] * sc.moment, info={"t": state.t, "tensions": state.tensions.tolist()})

    def energy(self, state: DynamicState, gravity=None) -> dict:
        """Kinetic, elastic, gravitational and tendon (constant-tension) energy in J, by the
        collocation quadrature; their sum is conserved by the undamped continuous system when
        the tensions and loads are constant."""
        prob, L, T0 = self.problem, self.L, self.T0
        bb = self.robot.backbone
        tr = prob.tr
        ns = prob.eq.ns
        h = np.diff(prob.mesh)
        wq = (h[:, None] * prob.quad[None, :]).reshape(-1) * L          # m
        y = state.w[tr.y_index[:, 1:, :]].reshape(-1, tr.ny)
        z = state.w[tr.z_index].reshape(-1, tr.nz)
        qv, wv = y[:, ns:ns + 3] * L / T0, y[:, ns + 3:ns + 6] / T0
        if prob.layout.kirchhoff:
            v, u = np.tile([0.0, 0.0, 1.0], (z.shape[0], 1)), z / L
        else:
            v, u = z[:, :3], z[:, 3:] / L
        rhoA = bb.mass_per_length
        rhoJ = bb.density * np.array([bb.second_moment, bb.second_moment, bb.polar_moment])
        kin = 0.5 * np.sum(wq * (rhoA * np.sum(qv**2, 1) + np.sum(rhoJ * wv**2, 1)))
        Kbt = np.array([bb.bending_stiffness, bb.bending_stiffness, bb.torsional_stiffness])
        Kse = np.array([bb.shear_stiffness, bb.shear_stiffness, bb.axial_stiffness])
        ela = 0.5 * np.sum(wq * (np.sum(Kbt * u**2, 1) + np.sum(Kse * (v - [0, 0, 1]) ** 2, 1)))
        g = np.asarray(self.robot.gravity if gravity is None else gravity, dtype=float)
        if not self.statics.use_gravity and gravity is None:
            g = np.zeros(3)
        pos = y[:, 0:3] * L
        grav = -np.sum(wq * rhoA * (pos @ g))
        # disks: point masses at their interval ends
        if prob.disks:
            ys = state.w[tr.y_index[prob.disk_interval]]                           # (n_d, d+1, ny)
            ends = np.einsum("r,krn->kn", prob.D, ys)
            for j, d in enumerate(prob.disks):
                qd, wd = ends[j, ns:ns + 3] * L / T0, ends[j, ns + 3:ns + 6] / T0
                r = d.radius or 0.0
                Jd = d.mass * r**2 * np.array([0.25, 0.25, 0.5])
                kin += 0.5 * (d.mass * qd @ qd + Jd @ wd**2)
                grav -= d.mass * (ends[j, 0:3] * L) @ g
        # constant tensions: potential tau * (deformed tendon length) = -tau * shortening + const
        p = self.params(state.tensions)
        short = prob.tendon_shortening(state.w, p[:self.static_problem.P.size]) if self.n_t else np.zeros(0)
        tendon = -float(np.sum(state.tensions * short))
        return {"kinetic": float(kin), "elastic": float(ela), "gravity": float(grav), "tendon": tendon,
                "total": float(kin + ela + grav + tendon)}

    # -- inverse (per step) -----------------------------------------------------------------------
    def inverse_step(self, state: DynamicState, target: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     p: np.ndarray, guess: np.ndarray | None = None, tol: float = 1e-9, max_iter: int = 30,
                     effort_lo: np.ndarray | None = None, span: np.ndarray | None = None
                     ) -> tuple[DynamicState, StepInfo]:
        """One step of inverse dynamics (seed 001, section 4): the tensions within [lo, hi] that put
        the tip at ``target`` (NaN = free axis) at t + dt, with the least effort
        sum(((tension - effort_lo) / span)^2) when there are more tendons than constrained axes.

        Full-space SQP on (unknowns, tensions): the residual and the tip are linearised with the
        factorisation carried from earlier steps (chord steps: residual evaluations and
        back-substitutions only), the tension step comes from a small exact QP, and the
        factorisation and dw/dtension are refreshed only when the iteration stops contracting."""
        t0 = time.perf_counter()
        prob = self.problem
        newton = prob.newton
        P = prob.P
        act = P["act"]
        L = self.L
        axes = np.flatnonzero(np.isfinite(target))
        effort_lo = lo if effort_lo is None else effort_lo
        span = np.maximum(hi - lo, 1e-9) if span is None else span
        p = p.copy()
        self._fill_history(p, state)
        if guess is None:
            guess = state.tensions if state.tensions_prev is None else 2.0 * state.tensions - state.tensions_prev
        u = np.clip(guess, lo, hi)
        p[act] = u
        w = self._predict(state)
        lu, S = state.lu, state.S
        E = prob.E[axes] * L
        tgt = target[axes]
        factorisations = 0
        fixed = state.active
        last = np.inf
        it = 0
        feasible, du_size = True, np.inf
        chord_from = None               # residual before the last chord step (for the contraction)
        unverified = False
        for it in range(1, max_iter + 1):
            G = newton.residual(w, p)
            gnorm = float(np.max(np.abs(G)))
            if chord_from is not None and chord_from > 0:
                self._kappa = gnorm / chord_from
            tip_err = float(np.max(np.abs(E @ w - tgt))) if axes.size else 0.0
            # converged: equilibrium holds and the tip is on target, or, where the target is out of
            # reach within the bounds, the closest reachable tensions have stopped moving
            if gnorm <= self.tol and (tip_err <= tol or (not feasible and du_size <= 1e-10)):
                break
            err = max(gnorm, tip_err / L) if feasible else max(gnorm, du_size)
            fresh = lu is None or S is None or (err > 0.25 * last and factorisations < 3)
            if fresh:
                lu = newton.factor_at(newton.evaluate(w, p)[1])
                if lu is None:
                    raise SolverError(f"{self.robot.name}: inverse dynamics hit a singular Jacobian at t = "
                                      f"{state.t + self.dt:.4g} s")
                S = lu.solve(-prob.dG_dact(w, p)[0].reshape(self.n_t, -1).T.copy())
                factorisations += 1
            last = err
            a = lu.solve(-G)
            if axes.size:
                A = E @ S / L
                b = (tgt - E @ (w + a)) / L
                if self._qp_key != (id(S), axes.tobytes(), span.tobytes()):
                    self._qp_key, self._qp_cache = (id(S), axes.tobytes(), span.tobytes()), {}
                du, feasible, fixed = warm_qp(1.0 / span**2, effort_lo - u, A, b, lo - u, hi - u, fixed,
                                              self._qp_cache)
                if not feasible:
                    fixed = None
                    du = bounded_least_squares(np.vstack([A, 1e-4 * np.diag(1.0 / span)]),
                                               np.concatenate([b, -1e-4 * (u - effort_lo) / span]), lo - u, hi - u)
            else:
                du = np.zeros(self.n_t)
            du = np.clip(u + du, lo, hi) - u
            du_size = float(np.max(np.abs(du) / span))
            w = w + a + S @ du
            u = u + du
            p[act] = u
            # the tip is linear in w, so the step meets it exactly; the residual after a chord step
            # is ~ kappa times the one before, kappa measured on a recent step. Skip the confirming
            # evaluation when that is far below the tolerance (confirmed on every 4th step)
            chord_from = None if fresh else gnorm
            if (feasible and not fresh and self._since_check < 3 and self._kappa < 0.05
                    and self._kappa * gnorm < 0.1 * self.tol):
                self._since_check += 1
                gnorm = self._kappa * gnorm
                unverified = True
                break
        else:
            G = newton.residual(w, p)
            gnorm = float(np.max(np.abs(G)))
            if gnorm > 1e-7:
                raise SolverError(f"{self.robot.name}: inverse dynamics step to t = {state.t + self.dt:.4g} s did not "
                                  f"converge in {max_iter} iterations (residual {gnorm:.3g})")
        if not unverified:
            self._since_check = 0
        status = "ok" if feasible else "unreachable"
        tip_err = float(np.linalg.norm(E @ w - tgt)) if axes.size else 0.0
        if tip_err > max(10 * tol, 1e-8):
            status = "unreachable"
        new = self._advance(state, w, u, p, lu)
        new.S = S
        new.active = fixed
        return new, StepInfo(it, factorisations, gnorm, time.perf_counter() - t0, status, tip_err)

    # -- baseline ---------------------------------------------------------------------------------
    def shooting_step(self, state: DynamicState, tensions, loads: Loads | None = None, gravity=None,
                      rtol: float = 1e-10):
        """The same time step solved by scipy single shooting (independent path; benchmark baseline):
        the history is interpolated along each interval by the collocation polynomial through the
        collocation points. Returns (tip position (m), ShootingResult)."""
        from solvers.shooting import ShootingProblem, shoot

        prob = self.problem
        tensions = self.statics.check_actuation(tensions)
        p = self.params(tensions, loads, gravity)
        self._fill_history(p, state)
        eq, ny, nz, nx = prob.eq, prob.tr.ny, prob.layout.nz, prob.eq.nx
        d = prob.scheme.degree
        y, z, s = ca.SX.sym("y", ny), ca.SX.sym("z", nz), ca.SX.sym("s")
        qfun = ca.Function("q", [prob.p_sym], [prob._interval_params(prob.p_sym, k) for k in range(prob.K)])
        qs = [np.array(v).reshape(-1) for v in qfun(p)]
        qsym = ca.SX.sym("q", eq.q_size)
        f = ca.Function("f", [y, z, s, qsym], [eq.f(y, z, s, qsym)])
        gexpr = eq.g(y, z, s, qsym)
        gfun = ca.Function("g", [y, z, s, qsym], [gexpr, ca.jacobian(gexpr, z)])
        jumps = [None] + [ca.Function("jump", [y, prob.p_sym], [prob._jump(prob.p_sym, k, y)])
                          for k in range(1, prob.K)]
        y0s, yLs = ca.SX.sym("y0", ny), ca.SX.sym("yL", ny)
        bcfun = ca.Function("bc", [y0s, yLs, prob.p_sym], [prob._bc(prob.p_sym, y0s, yLs)])
        hist = p[prob.P["hist"]].reshape(prob.K, d, nx)
        tau_c = prob.scheme.points()[1:]

        def hist_at(ss, k):
            t = (ss - prob.mesh[k]) / (prob.mesh[k + 1] - prob.mesh[k])
            basis = np.ones(d)
            for r in range(d):
                for m in range(d):
                    if m != r:
                        basis[r] *= (t - tau_c[m]) / (tau_c[r] - tau_c[m])
            return basis @ hist[k]

        def qq(ss, k):
            return np.concatenate([qs[k], hist_at(ss, k)])

        y0 = np.zeros(ny)
        y0[3] = 1.0
        w0 = state.w
        start = w0[prob.tr.y_index[0, 0]]
        free = np.arange(7, 13)
        rows = np.arange(7, 13)
        z0 = w0[prob.tr.z_index[0, 0]]
        sp = ShootingProblem(
            mesh=prob.mesh,
            f=lambda yy, zz, ss, k: np.array(f(yy, zz, ss, qq(ss, k))).reshape(-1),
            g=lambda yy, zz, ss, k: (lambda r, J: (np.array(r).reshape(-1), np.array(J.full())))(
                *gfun(yy, zz, ss, qq(ss, k))),
            jump=lambda k, yy: np.array(jumps[k](yy, p)).reshape(-1),
            bc=lambda a, b: np.array(bcfun(a, b, p)).reshape(-1),
            y0=y0, free=free, rows=rows, z0=z0)
        res = shoot(sp, start[free], rtol=rtol, dense=np.array([1.0]))
        return res.y[-1, :3] * self.L, res
