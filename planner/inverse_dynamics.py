"""Inverse dynamics of tip trajectories: a demanded tip path over time -> tendon tensions.

Two modes, both on the Cosserat dynamics of :mod:`robots.models.cosserat_dynamics`:

- ``per-step`` (seed 001, section 4): at every time step the tip constraint joins the step's
  boundary-value problem and the tensions are solved for together with the rod (a full-space SQP
  whose tension step is a small exact QP: least effort when tendons are redundant). Tension
  bounds always hold; a rate limit narrows each step's bounds to |tension - previous| <= rate dt.
  Fast (chord steps reuse one factorisation over many time steps), but greedy: a rate limit can
  only be met after the fact.
- ``horizon``: one optimisation over the whole horizon in the tensions of every step,
  min  rho * sum |tip error|^2 + smoothness * sum |second difference of tension|^2 + effort,
  s.t. bounds and |d tension / dt| <= rate at every step, solved by Gauss-Newton on the simulated
  tracking error: each iteration simulates the current tensions with the forward dynamics,
  linearises every step's tip in its own tensions (the instantaneous sensitivity, history held),
  and solves the resulting sparse QP over the horizon with IPOPT (CasADi). It starts from the
  per-step solution, so it only has to trade where limits or smoothness ask for it.

``inverse_dynamics(model_or_robot, times, tip_targets, limits, mode)`` is the entry point; the
planning pipeline calls it as an optional refinement. Targets are (N, 3) in the base frame with
NaN on free axes (seed 001 leaves the axis along the backbone free). :func:`verify` replays a plan
with the forward model at a finer time step: the independent check of every plan.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.errors import PlanningError, RequestError
from robots.models.base import TipTarget
from robots.models.cosserat_dynamics import CosseratDynamics, DynamicState

MODES = ("per-step", "horizon")
_CACHE: dict[tuple, CosseratDynamics] = {}


@dataclass
class TensionLimits:
    """Per-tendon tension range (N) and optional rate limit (N/s; None = unlimited)."""

    min_tension: np.ndarray
    max_tension: np.ndarray
    max_rate: np.ndarray | None = None

    @classmethod
    def of(cls, robot, min_tension=None, max_tension=None, max_rate="description") -> "TensionLimits":
        """The description's limits, each optionally overridden (scalar or per tendon)."""
        lo, hi = robot.tension_bounds()
        n = robot.n_tendons
        lo = np.broadcast_to(np.asarray(lo if min_tension is None else min_tension, float), (n,)).copy()
        hi = np.broadcast_to(np.asarray(hi if max_tension is None else max_tension, float), (n,)).copy()
        if isinstance(max_rate, str) and max_rate == "description":
            rates = [t.max_tension_rate for t in robot.tendons]
            rate = None if any(r is None for r in rates) else np.array(rates, float)
        elif max_rate is None:
            rate = None
        else:
            rate = np.broadcast_to(np.asarray(max_rate, float), (n,)).copy()
        out = cls(lo, hi, rate)
        out.check(robot)
        return out

    def check(self, robot) -> None:
        names = robot.tendon_names()
        r_lo, r_hi = robot.tension_bounds()
        for i, name in enumerate(names):
            lo, hi = float(self.min_tension[i]), float(self.max_tension[i])
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo < r_lo[i] - 1e-12 or hi > r_hi[i] + 1e-12 or lo > hi:
                raise RequestError(f"limits for {name}: [{lo:g}, {hi:g}] N must lie within the description's "
                                   f"[{r_lo[i]:g}, {r_hi[i]:g}] N with min <= max")
            if self.max_rate is not None and not (math.isfinite(self.max_rate[i]) and self.max_rate[i] > 0):
                raise RequestError(f"limits for {name}: max_rate is {self.max_rate[i]!r} N/s, "
                                   "must be a positive number")


@dataclass
class InverseDynamicsResult:
    """A tension plan and what the model predicts for it (all arrays per time sample)."""

    mode: str
    times: np.ndarray          # (N,) s
    targets: np.ndarray        # (N, 3) m, NaN on free axes
    tensions: np.ndarray       # (N, n) N
    tips: np.ndarray           # (N, 3) m, predicted by the model the plan was made with
    status: str                # ok | limited (a limit prevented exact tracking somewhere) | failed
    tracking_error: np.ndarray  # (N,) m on the constrained axes
    statuses: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    message: str = ""

    @property
    def max_tracking_error(self) -> float:
        return float(np.max(self.tracking_error)) if self.tracking_error.size else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "status": self.status, "message": self.message,
                "times": self.times.tolist(), "tensions": self.tensions.tolist(),
                "targets": [[None if not math.isfinite(v) else v for v in row] for row in self.targets.tolist()],
                "tips": self.tips.tolist(), "max_tracking_error_m": self.max_tracking_error,
                "min_tension_N": float(self.tensions.min()), "max_tension_N": float(self.tensions.max()),
                "stats": {k: v for k, v in self.stats.items() if not isinstance(v, (np.ndarray, DynamicState))}}


def dynamics_model(robot, dt: float, **options) -> CosseratDynamics:
    """A cached :class:`CosseratDynamics` (building one costs seconds: CasADi functions); the
    cache key is the robot's content, not the object, so reloading a description reuses it."""
    key = (robot.name, repr(robot.backbone), repr(robot.tendons), repr(robot.disks), repr(robot.gravity),
           tuple(sorted(options.items())))
    model = _CACHE.get(key)
    if model is None:
        model = CosseratDynamics(robot, dt=dt, **options)
        _CACHE[key] = model
    model.set_dt(dt)
    return model


def _as_model(model_or_robot, dt: float, options: dict) -> CosseratDynamics:
    from robots.description import load_robot
    from robots.models.cosserat import CosseratModel

    if isinstance(model_or_robot, CosseratDynamics):
        model_or_robot.set_dt(dt)
        return model_or_robot
    if isinstance(model_or_robot, CosseratModel):
        m = model_or_robot
        opts = {"variant": m.variant, "max_step": m.max_step, "degree": m.scheme.degree, "family": m.scheme.family,
                "gravity": m.use_gravity, **options}
        return dynamics_model(m.robot, dt, **opts)
    robot = load_robot(model_or_robot) if isinstance(model_or_robot, str) else model_or_robot
    return dynamics_model(robot, dt, **options)


def _uniform(times: np.ndarray, targets: np.ndarray, dt: float | None) -> tuple[np.ndarray, np.ndarray, float]:
    """A uniform time grid (the implicit scheme's step) with targets interpolated onto it; for
    non-uniform samples (e.g. a TOPPRA time law) the step is the median spacing, at most 10 ms."""
    steps = np.diff(times)
    uniform = np.max(np.abs(steps - steps[0])) <= 1e-9 * max(1.0, abs(times[-1]))
    if dt is None:
        if uniform:
            return times, targets, float(steps[0])
        dt = min(float(np.median(steps)), 0.01)
    elif uniform and abs(dt - steps[0]) <= 1e-12 * max(1.0, dt):
        return times, targets, float(steps[0])
    n = max(1, int(round((times[-1] - times[0]) / dt)))
    grid = times[0] + (times[-1] - times[0]) * np.arange(n + 1) / n
    out = np.column_stack([np.interp(grid, times, targets[:, k]) if np.all(np.isfinite(targets[:, k]))
                           else np.full(grid.size, np.nan) for k in range(3)])
    return grid, out, float(grid[1] - grid[0])


def _check_inputs(times, tip_targets) -> tuple[np.ndarray, np.ndarray]:
    times = np.asarray(times, dtype=float).reshape(-1)
    targets = np.asarray(tip_targets, dtype=float)
    if targets.ndim != 2 or targets.shape[1] != 3 or targets.shape[0] != times.size:
        raise RequestError(f"tip_targets: expected shape ({times.size}, 3) (NaN on free axes), got {targets.shape}")
    if times.size < 2 or not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise RequestError("times: need at least two finite, strictly increasing samples (s)")
    finite = np.isfinite(targets)
    if not np.all(finite == finite[0]):
        raise RequestError("tip_targets: the free axes (NaN) must be the same at every sample")
    if not finite[0].any():
        raise RequestError("tip_targets: every axis is free (NaN); constrain at least one")
    return times, targets


def inverse_dynamics(model_or_robot, times, tip_targets, limits: TensionLimits | None = None,
                     mode: str = "per-step", dt: float | None = None, smoothness: float = 1e-2,
                     max_iterations: int = 4, progress=None, **model_options) -> InverseDynamicsResult:
    """Tensions that make the tip follow ``tip_targets`` (N, 3; NaN = free axis) at ``times`` (s).

    ``model_or_robot``: a :class:`CosseratDynamics`, a statics :class:`CosseratModel` (its
    discretisation is reused), a robot description or a built-in robot name. ``limits``: default
    the description's (preload, maximum, rate). ``dt``: the step of the implicit scheme (default
    the spacing of ``times``, which must then be uniform; otherwise targets are interpolated onto
    a uniform grid). The robot starts at rest in the static equilibrium that puts the tip on the
    first target. Horizon mode: ``smoothness`` weights the reference's acceleration against its
    distance from the demand; ``max_iterations`` bounds the outer iterations.
    Raises :class:`PlanningError` when even the start is unreachable within the limits."""
    if mode not in MODES:
        raise RequestError(f"inverse dynamics mode '{mode}' unknown; allowed: {', '.join(MODES)}")
    times_in, targets_in = _check_inputs(times, tip_targets)
    times, targets, dt = _uniform(times_in, targets_in, dt)
    dyn = _as_model(model_or_robot, dt, model_options)
    robot = dyn.robot
    limits = limits or TensionLimits.of(robot)
    limits.check(robot)
    exact = _exact(dyn, times, targets, limits, progress)
    result = _rate_limited(dyn, exact, limits)
    if mode == "horizon":
        result = _horizon(dyn, exact, result, limits, smoothness, max_iterations, progress)
    if times.size != times_in.size or not np.allclose(times, times_in, rtol=0, atol=1e-12):
        result = _resampled(result, times_in, targets_in)
    return result


def _resampled(result: InverseDynamicsResult, times: np.ndarray, targets: np.ndarray) -> InverseDynamicsResult:
    """A plan made on the uniform grid of the scheme, given back at the caller's times (linear
    interpolation: bounds and rate limits still hold between the grid samples)."""
    def at(values: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(times, result.times, values[:, i]) for i in range(values.shape[1])])

    tips = at(result.tips)
    stats = dict(result.stats, grid_times=result.times, grid_tensions=result.tensions)
    status_at = np.interp(times, result.times, np.array([s == "ok" for s in result.statuses], float))
    return InverseDynamicsResult(result.mode, times, targets, at(result.tensions), tips, result.status,
                                 tracking_error(tips, targets), ["ok" if s > 0.999 else "limited" for s in status_at],
                                 stats, result.message)


def _initial_state(dyn: CosseratDynamics, target: np.ndarray, limits: TensionLimits) -> DynamicState:
    axes = tuple(k for k in range(3) if not np.isfinite(target[k]))
    res = dyn.statics.inverse(TipTarget(np.nan_to_num(target), free_axes=axes),
                              bounds=(limits.min_tension, limits.max_tension))
    if res.status != "ok":
        raise PlanningError(f"inverse dynamics: the first target {np.round(target * 1e3, 3).tolist()} mm is not "
                            f"reachable in statics within the tension limits ({res.message})")
    return dyn.rest_state(res.actuation)


def _exact(dyn: CosseratDynamics, times: np.ndarray, targets: np.ndarray, limits: TensionLimits,
           progress=None) -> InverseDynamicsResult:
    """Seed 001's per-step inverse within the tension range (no rate limit): the tip constraint
    joins every step's BVP. Where a target is out of reach the closest reachable tip is taken."""
    n, N = dyn.n_t, times.size
    lo, hi = limits.min_tension, limits.max_tension
    span = np.maximum(hi - lo, 1e-9)
    state = _initial_state(dyn, targets[0], limits)
    p = dyn.params(state.tensions)
    tensions = np.zeros((N, n))
    tips = np.zeros((N, 3))
    tensions[0], tips[0] = state.tensions, dyn.tip(state)
    statuses = ["ok"]
    iters = factorisations = 0
    step_seconds = np.zeros(N - 1)
    wall = time.perf_counter()
    for k in range(1, N):
        state, info = dyn.inverse_step(state, targets[k], lo, hi, p, effort_lo=lo, span=span)
        step_seconds[k - 1] = info.seconds
        tensions[k], tips[k] = state.tensions, dyn.tip(state)
        statuses.append(info.status)
        iters += info.iterations
        factorisations += info.factorisations
        if progress is not None:
            progress.update(1)
    wall = time.perf_counter() - wall
    err = tracking_error(tips, targets)
    unreachable = sum(s != "ok" for s in statuses)
    msg = "" if not unreachable else (
        f"{unreachable} of {N - 1} steps could not meet the target within the tension range (largest tracking "
        f"error {err.max() * 1e3:.3g} mm at t = {times[int(np.argmax(err))]:.3g} s)")
    steps = max(N - 1, 1)
    return InverseDynamicsResult(
        "per-step", times, targets, tensions, tips, "ok" if not unreachable else "limited", err, statuses,
        {"dt": dyn.dt, "steps": N - 1, "seconds": wall, "ms_per_step": 1e3 * wall / steps,
         "real_time_factor": (times[-1] - times[0]) / wall if wall > 0 else float("inf"),
         "iterations_per_step": iters / steps, "factorisations": factorisations, "unreachable_steps": unreachable,
         "step_seconds": step_seconds,
         "rate_limited_steps": 0, "scheme": dyn.time_scheme.name, "alpha": dyn.time_scheme.alpha}, msg)


def _rate_limited(dyn: CosseratDynamics, exact: InverseDynamicsResult, limits: TensionLimits) -> InverseDynamicsResult:
    """The per-step plan under a rate limit: the exact plan's tensions through a rate limiter,
    replayed for the tips where it binds. (Limiting inside each step instead makes a greedy
    controller: at dt ~ 1/omega a step's reachable tips are set by inertia, and chasing the
    target within them chatters.)"""
    if limits.max_rate is None:
        return exact
    N = exact.times.size
    limited = exact.tensions.copy()
    step = limits.max_rate * dyn.dt
    for k in range(1, N):
        limited[k] = np.clip(exact.tensions[k], limited[k - 1] - step, limited[k - 1] + step)
    hit = np.any(np.abs(limited - exact.tensions) > 1e-12, axis=1)
    if not hit.any():
        return exact
    tips = dyn.simulate(exact.times, limited).tips
    err = tracking_error(tips, exact.targets)
    statuses = ["rate-limited" if h else s for h, s in zip(hit, exact.statuses)]
    msg = (exact.message + "; " if exact.message else "") + (
        f"the tension rate limit binds at {int(hit.sum())} of {N - 1} steps (largest tracking error "
        f"{err.max() * 1e3:.3g} mm at t = {exact.times[int(np.argmax(err))]:.3g} s; the horizon mode anticipates)")
    stats = dict(exact.stats, rate_limited_steps=int(hit.sum()))
    return InverseDynamicsResult("per-step", exact.times, exact.targets, limited, tips, "limited", err, statuses,
                                 stats, msg)


def tracking_error(tips: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Distance (m) between tips and targets over the constrained (finite) axes."""
    axes = np.isfinite(targets[0])
    return np.linalg.norm(tips[:, axes] - targets[:, axes], axis=1)


# -- horizon ------------------------------------------------------------------------------------
def _reference_gain(dyn: CosseratDynamics, tensions: np.ndarray, lo: np.ndarray, axes: np.ndarray,
                    every: int = 10) -> np.ndarray:
    """d tension / d reference (N, n, n_axes) of the least-effort inverse with the plan's active
    set (tendons at their minimum stay there), from the static tip compliance every ``every``
    samples, interpolated: how a slow change of the reference moves the tensions. (A step's own
    sensitivity is not it: at dt ~ 1/omega inertia dominates a single step.)"""
    N, n = tensions.shape
    picks = np.unique(np.append(np.arange(0, N, every), N - 1))
    gains = []
    for k in picks:
        C = dyn.statics.tip_jacobian(tensions[k])[axes]                     # (na, n)
        free = tensions[k] > lo + 1e-9
        T = np.zeros((n, axes.size))
        if free.any():
            T[free] = np.linalg.pinv(C[:, free])
        gains.append(T)
    gains = np.array(gains)
    out = np.empty((N, n, axes.size))
    for i in range(n):
        for a in range(axes.size):
            out[:, i, a] = np.interp(np.arange(N), picks, gains[:, i, a])
    return out


def _horizon(dyn: CosseratDynamics, exact: InverseDynamicsResult, per: InverseDynamicsResult, limits: TensionLimits,
             smoothness: float, max_iterations: int, progress=None) -> InverseDynamicsResult:
    """One optimisation over the horizon, in the tip *reference* fed to the exact per-step
    inverse (which meets any reachable reference exactly, dynamics included), so the tracking
    error is linear in the unknowns:

        min  sum |r_k - target_k|^2 / L^2 + smoothness sum |r_k''|^2 t_ref^4 / L^2   (mean over k)
        s.t. min <= tension_k(r) <= max,  |tension_k(r) - tension_{k-1}(r)| <= rate dt,

    with tension(r) linearised about the current plan through the quasi-static gain
    d tension / d r; IPOPT solves each sparse QP, the exact inverse re-solves the dynamics, and
    the loop repeats until the limits hold. A final rate limiter removes what the linearisation
    left (replayed when it acts)."""
    import scipy.sparse as sp

    t_wall = time.perf_counter()
    times, targets = exact.times, exact.targets
    N, n = exact.tensions.shape
    axes = np.flatnonzero(np.isfinite(targets[0]))
    na = axes.size
    lo, hi = limits.min_tension, limits.max_tension
    L, dt = dyn.L, dyn.dt
    rate = limits.max_rate
    stats = dict(exact.stats)
    if per.status == "ok":          # no limit binds: the per-step plan is already the optimum
        stats.update({"horizon_iterations": 0, "horizon_seconds": time.perf_counter() - t_wall})
        return InverseDynamicsResult("horizon", times, targets, per.tensions, per.tips, "ok", per.tracking_error,
                                     per.statuses, stats, "")
    m = N - 1
    t_ref = 1.0
    D2 = sp.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(max(N - 2, 0), N)).tocsr()
    D1 = sp.diags([-1.0, 1.0], [0, 1], shape=(N - 1, N)).tocsr()
    I_a = sp.identity(na, format="csr")
    S2 = sp.kron(D2[:, 1:], I_a).tocsr() * (t_ref / dt) ** 2 / L        # delta r -> r'' t_ref^2 / L
    ref = targets[:, axes].copy()                                       # r_0 stays the first target
    plan = exact
    history = [per.max_tracking_error]
    qp_stats = []
    best, best_err = per, per.tracking_error
    margin = 0.98                        # the linearised rate constraint, a little inside the limit
    for it in range(max_iterations):
        tau = plan.tensions
        T = _reference_gain(dyn, tau, lo, axes)[1:]                     # (m, n, na)
        G = sp.block_diag([sp.csr_matrix(T[k]) for k in range(m)], format="csr")   # delta r -> delta tension
        e = (ref[1:] - targets[1:, axes]).reshape(-1) / L
        c2 = (sp.kron(D2, I_a) @ ref.reshape(-1)) * (t_ref / dt) ** 2 / L
        H = 2.0 * (sp.identity(m * na) / L**2 + smoothness * (S2.T @ S2)) / m
        g = 2.0 * (e / L + smoothness * (S2.T @ c2)) / m
        rows, lbg, ubg = [G], [lo[None, :] - tau[1:]], [hi[None, :] - tau[1:]]
        if rate is not None:
            R = (sp.kron(D1[:, 1:], sp.identity(n)) @ G).tocsr()
            base = np.diff(tau, axis=0).reshape(-1)
            lim = np.tile(margin * rate * dt, N - 1)
            rows.append(R)
            lbg.append(-lim - base)
            ubg.append(lim - base)
        trust = 0.05 * L
        v, st = _solve_qp(H, g, np.full(m * na, -trust), np.full(m * na, trust), sp.vstack(rows, format="csr"),
                          np.concatenate([x.reshape(-1) for x in lbg]), np.concatenate([x.reshape(-1) for x in ubg]))
        qp_stats.append(st)
        ref = ref.copy()
        ref[1:] += v.reshape(m, na)
        ref_targets = targets.copy()
        ref_targets[:, axes] = ref
        plan = _exact(dyn, times, ref_targets, limits)
        if progress is not None:
            progress.update(1)
        # what the linearisation left of a rate violation goes through the rate limiter
        cand = _rate_limited(dyn, InverseDynamicsResult("per-step", times, targets, plan.tensions, plan.tips,
                                                        plan.status, tracking_error(plan.tips, targets),
                                                        plan.statuses, plan.stats, ""), limits)
        cand_err = tracking_error(cand.tips, targets)
        history.append(float(np.max(cand_err)))
        improved = history[-1] < float(np.max(best_err)) * (1 - 1e-3)
        if improved:
            best, best_err = cand, cand_err
        if cand.stats.get("rate_limited_steps", 0) == 0 or not improved:
            break
    final, err = best, best_err
    wall = time.perf_counter() - t_wall
    status = "ok" if float(np.max(err)) <= 1e-6 else "limited"
    msg = "" if status == "ok" else (
        f"largest tracking error {np.max(err) * 1e3:.3g} mm at t = {times[int(np.argmax(err))]:.3g} s "
        f"(per-step: {per.max_tracking_error * 1e3:.3g} mm): the limits do not allow exact tracking")
    stats.update({"horizon_seconds": wall, "horizon_iterations": len(qp_stats), "max_error_history_m": history,
                  "qp": qp_stats, "smoothness": smoothness, "per_step_max_error_m": per.max_tracking_error,
                  "rate_limited_steps": final.stats.get("rate_limited_steps", 0)})
    return InverseDynamicsResult("horizon", times, targets, final.tensions, final.tips, status, err,
                                 ["ok" if x <= 1e-6 else "limited" for x in err], stats, msg)


def _solve_qp(H, g, lbx, ubx, A, lba, uba) -> tuple[np.ndarray, dict]:
    """min 1/2 x^T H x + g^T x  s.t. lbx <= x <= ubx, lba <= A x <= uba, with IPOPT through
    CasADi (sparse matrices, constant exact Hessian and Jacobian)."""
    import casadi as ca
    import scipy.sparse as sp

    def dm(M):
        M = sp.csc_matrix(M)
        M.sort_indices()
        return ca.DM(ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist()), M.data)

    n = H.shape[0]
    x = ca.MX.sym("x", n)
    f = 0.5 * ca.dot(x, ca.mtimes(dm(H), x)) + ca.dot(ca.DM(g), x)
    solver = ca.nlpsol("horizon_qp", "ipopt", {"x": x, "f": f, "g": ca.densify(ca.mtimes(dm(A), x))}, {
        "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12,
        "ipopt.hessian_constant": "yes", "ipopt.jac_c_constant": "yes", "ipopt.jac_d_constant": "yes",
        "ipopt.max_iter": 300})
    t0 = time.perf_counter()
    sol = solver(x0=np.zeros(n), lbx=lbx, ubx=ubx, lbg=lba, ubg=uba)
    st = solver.stats()
    return np.array(sol["x"]).reshape(-1), {"status": st.get("return_status"), "iterations": st.get("iter_count"),
                                            "seconds": time.perf_counter() - t0}


# -- verification -------------------------------------------------------------------------------
def verify(plan: InverseDynamicsResult, model_or_robot, refine: int = 4, **model_options) -> dict:
    """Replay a plan with the forward dynamics at dt / ``refine`` (tensions interpolated linearly
    between plan samples), from rest at the plan's first tensions; report the tip tracking error
    against the targets at the plan's samples, over the constrained axes."""
    if not (isinstance(refine, int) and refine >= 1):
        raise RequestError(f"refine is {refine!r}, must be an integer >= 1")
    dt = float(plan.times[1] - plan.times[0]) / refine
    dyn = _as_model(model_or_robot, dt, model_options)
    t0 = time.perf_counter()
    sim = dyn.simulate(plan.times, plan.tensions, dt=dt)
    wall = time.perf_counter() - t0
    idx = np.rint((plan.times - plan.times[0]) / dt).astype(int)
    tips = sim.tips[idx]
    err = tracking_error(tips, plan.targets)
    return {"dt": dt, "refine": refine, "tips": tips, "error_m": err, "max_error_m": float(err.max()),
            "rms_error_m": float(np.sqrt(np.mean(err**2))), "seconds": wall,
            "ms_per_step": sim.stats["ms_per_step"], "plan_vs_replay_max_m": float(np.max(np.linalg.norm(
                tips - plan.tips, axis=1)))}


# -- timed paths --------------------------------------------------------------------------------
def _corners(points: np.ndarray, tol: float = 1e-6) -> list[int]:
    """Indices of the dense points where a polygonal path turns (plus both ends)."""
    d = np.diff(points, axis=0)
    lens = np.linalg.norm(d, axis=1)
    keep = lens > 1e-15
    idx = [0]
    prev = None
    for i in np.flatnonzero(keep):
        u = d[i] / lens[i]
        if prev is not None and np.linalg.norm(u - prev) > tol:
            idx.append(int(i))
        prev = u
    idx.append(len(points) - 1)
    return sorted(set(idx))


def timed_targets(path, duration: float, dt: float, time_law: str = "min-jerk") -> tuple[np.ndarray, np.ndarray]:
    """Sample a :class:`planner.paths.Path` over ``duration`` s at step ``dt``: (times, targets
    (N, 3) with NaN on free axes). ``min-jerk`` moves rest-to-rest along each straight piece
    (stopping at corners; one piece for curves) with the quintic 10s^3 - 15s^4 + 6s^5, so velocity
    and acceleration are continuous and start and end at zero; ``constant`` moves at constant
    speed (the demand as the paper states it, with jumps in velocity at the start and corners)."""
    if time_law not in ("min-jerk", "constant"):
        raise RequestError(f"time law '{time_law}' unknown; allowed: min-jerk, constant")
    if not (math.isfinite(duration) and duration > 0 and math.isfinite(dt) and 0 < dt <= duration):
        raise RequestError(f"duration {duration!r} s and dt {dt!r} s must be positive with dt <= duration")
    n = int(round(duration / dt))
    times = np.arange(n + 1) * (duration / n)
    tau = times / duration
    if time_law == "constant":
        return times, path.at(tau)
    if path.kind in ("circle", "spline"):
        breaks = np.array([0.0, 1.0])
    else:
        pts = path.points
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)]) / max(np.sum(seg), 1e-300)
        breaks = cum[_corners(pts)]
    # time of each piece proportional to its length; quintic inside each piece
    u = np.empty_like(tau)
    for a, b in zip(breaks[:-1], breaks[1:]):
        inside = (tau >= a) & (tau <= b)
        s = (tau[inside] - a) / max(b - a, 1e-300)
        u[inside] = a + (b - a) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    return times, path.at(u)
