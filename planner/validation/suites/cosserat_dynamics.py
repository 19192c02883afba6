"""``crp validate cosserat-dynamics``: internal consistency of the Cosserat dynamics, each against
something the time stepping was not built from: the statics (a held equilibrium stays put, a
slow ramp ends on the static solution), energy conservation of the undamped rod to the order of
the scheme, the observed order of convergence in dt, and scipy single shooting of one time step.

Independent reference: solutions the time stepping did not produce (the product's statics, energy
conservation, convergence orders, scipy single shooting); the fidelity of the dynamics against
another engine is in ``sorosim-dynamics`` (SoRoSim) and ``seed001-paths`` (PyElastica).
"""

from __future__ import annotations

import math

import numpy as np

from planner.validation import case, suite_result
from robots.description import load_robot
from robots.models.cosserat_dynamics import CosseratDynamics
from robots.models.loads import DistributedLoad, Loads

SUITE = "cosserat-dynamics"
SUMMARY = "Cosserat dynamics: static limit (hold, slow ramp), energy to the scheme's order, dt convergence, shooting"


def hold_drift(name: str = "seed001-tdcr", steps: int = 20) -> float:
    """Largest tip motion / L of a rod held at a static equilibrium (tensions unchanged)."""
    robot = load_robot(name)
    dyn = CosseratDynamics(robot, dt=0.01)
    tau = np.array([0.2, 2.0, 1.0, 0.2])[: robot.n_tendons]
    state = dyn.rest_state(tau)
    tip0 = dyn.tip(state)
    p = dyn.params(tau)
    worst = 0.0
    for _ in range(steps):
        state, _ = dyn.step(state, tau, p=p)
        worst = max(worst, float(np.linalg.norm(dyn.tip(state) - tip0)))
    return worst / robot.length


def slow_ramp(name: str = "seed001-tdcr", ramp: float = 2.0, hold: float = 1.0, dt: float = 0.01) -> dict:
    """Tensions ramped from the preload (minimum-jerk over ``ramp`` s), then held: the largest
    distance / L between the moving tip and the static solution of the final tensions while held
    (undamped: what remains is the vibration the ramp left)."""
    robot = load_robot(name)
    dyn = CosseratDynamics(robot, dt=dt)
    lo, _ = robot.tension_bounds()
    goal = np.array([0.2, 2.0, 1.0, 0.2])[: robot.n_tendons]
    times = np.arange(0.0, ramp + hold + 1e-9, dt)
    x = np.clip(times / ramp, 0, 1)
    s = 10 * x**3 - 15 * x**4 + 6 * x**5
    sim = dyn.simulate(times, lo + s[:, None] * (goal - lo))
    static = dyn.statics.tip(goal)
    err = np.linalg.norm(sim.tips - static, axis=1) / robot.length
    return {"held_max_of_length": float(err[times >= ramp].max()), "final_of_length": float(err[-1]),
            "ramp_s": ramp, "hold_s": hold, "dt_s": dt}


def _release_run(scheme: str, alpha: float, dts, duration: float, what: str) -> list[float]:
    """Undamped passive steel rod without gravity released from a uniform lateral load; per dt
    the relative energy error at ``duration`` (what = 'energy') or the tip position (what = 'tip')."""
    robot = load_robot("sorosim-steel-rod")
    dyn = CosseratDynamics(robot, dt=dts[0], damping=0.0, scheme=scheme, alpha=alpha, gravity=False)
    load = Loads(distributed=(DistributedLoad(force=(0.1, 0.0, 0.0)),))
    start = dyn.rest_state([], loads=load)
    e0 = dyn.energy(start)["elastic"]
    out = []
    for dt in dts:
        dyn.set_dt(dt)
        state = dyn.released(start, [], Loads())
        p = dyn.params([], Loads())
        for _ in range(int(round(duration / dt))):
            state, _ = dyn.step(state, np.zeros(0), p=p, tol=1e-11)
        out.append(abs(dyn.energy(state)["total"] - e0) / e0 if what == "energy" else dyn.tip(state))
    return out


def energy_orders(dts=(0.004, 0.002, 0.001), duration: float = 0.4) -> dict:
    """Relative energy error of each scheme and the observed order log2(err(dt) / err(dt/2))."""
    out = {}
    for label, scheme, alpha in (("trapezoidal", "bdf-alpha", -0.5), ("bdf2", "bdf-alpha", 0.0),
                                 ("bdf-alpha -0.2", "bdf-alpha", -0.2), ("backward euler", "backward-euler", 0.0)):
        errs = _release_run(scheme, alpha, dts, duration, "energy")
        out[label] = {"errors": errs, "order": math.log2(errs[-2] / errs[-1])}
    return out


FULL_DTS = (0.004, 0.002, 0.001, 0.0005, 0.00025, 0.000125)
QUICK_DTS = (0.004, 0.002, 0.001, 0.0005)


def convergence_orders(dts=FULL_DTS, duration: float = 0.1) -> dict:
    """Observed order of the tip position in dt for the release, from the successive differences
    (dt halving): ``order``, the least-squares slope of log2(difference) over all of them, and the
    three-point orders log2(d_k / d_k+1). The released rod's tip at one instant sums the errors of
    many modes, which cancel at some dt pairs: for every second-order scheme (the trapezoidal rule
    too) the three-point orders scatter between 1.0 and 2.9 over 4 to 0.125 ms, the slope is 1.7-1.8
    (bdf-alpha -0.2: 1.73 over 4-0.5 ms, 1.79 over 4-0.125 ms). Backward Euler's error shrinks
    monotonically; its check reads the finest three-point order."""
    out = {}
    for label, scheme, alpha in (("bdf-alpha -0.2", "bdf-alpha", -0.2), ("backward euler", "backward-euler", 0.0)):
        tips = np.array(_release_run(scheme, alpha, dts, duration, "tip"))
        diffs = np.linalg.norm(np.diff(tips, axis=0), axis=1)
        three = [math.log2(a / b) for a, b in zip(diffs[:-1], diffs[1:])]
        slope = -float(np.polyfit(np.arange(diffs.size), np.log2(diffs), 1)[0])
        out[label] = {"dts_s": list(dts), "differences_m": diffs.tolist(), "order": slope,
                      "three_point_orders": three, "finest_three_point_order": three[-1]}
    return out


def shooting_step_agreement(name: str = "seed001-tdcr") -> dict:
    """One time step after a tension change, collocation vs scipy shooting: tip distance / L."""
    robot = load_robot(name)
    dyn = CosseratDynamics(robot, dt=0.01)
    state = dyn.rest_state([0.2, 1.0, 0.5, 0.2])
    p = dyn.params(np.array([0.2, 1.0, 0.5, 0.2]))
    for k in range(3):
        state, _ = dyn.step(state, np.array([0.2, 1.2 + 0.1 * k, 0.6, 0.2]), p=p)
    u = np.array([0.2, 1.6, 0.6, 0.2])
    tip_shoot, res = dyn.shooting_step(state, u)
    new, _ = dyn.step(state, u, tol=1e-12)
    return {"tip_of_length": float(np.linalg.norm(tip_shoot - dyn.tip(new))) / robot.length,
            "shooting_residual": res.residual}


def run(progress_factory=None, quick: bool = False) -> dict:
    ramp = slow_ramp()
    energy = energy_orders((0.004, 0.002) if quick else (0.004, 0.002, 0.001))
    conv = convergence_orders(QUICK_DTS if quick else FULL_DTS)
    shoot = shooting_step_agreement()
    cases = [
        case("held static equilibrium: largest tip drift over 20 steps", hold_drift(), "of length", 1e-9, "lower"),
        case("slow ramp (2 s), then held: largest distance to the statics", ramp["held_max_of_length"], "of length",
             1e-4, "lower"),
        case("undamped release, trapezoidal (alpha -0.5): relative energy error at the finest dt",
             energy["trapezoidal"]["errors"][-1], "", 1e-5, "lower"),
        case("undamped release, trapezoidal: observed order of the energy error", energy["trapezoidal"]["order"], "",
             1.8, "higher"),
        case("undamped release, BDF2: observed order of the energy loss", energy["bdf2"]["order"], "", 1.5, "higher"),
        case("undamped release, backward Euler: observed order of the energy loss",
             energy["backward euler"]["order"], "", 0.7, "higher"),
        case("release, BDF-alpha -0.2: observed order of the tip position in dt (slope over all dt halvings)",
             conv["bdf-alpha -0.2"]["order"], "", 1.5, "higher", dts_s=conv["bdf-alpha -0.2"]["dts_s"]),
        # backward Euler reaches order 1 only once omega dt << 1 for the modes the release excites
        # (0.72 observed over dt = 4..0.5 ms); the check is that it is first-order, not second
        case("release, backward Euler: observed order of the tip position in dt (finest three dts)",
             conv["backward euler"]["finest_three_point_order"], "", 0.6, "higher"),
        case("one time step, collocation vs scipy shooting: tip distance", shoot["tip_of_length"], "of length", 1e-8,
             "lower"),
    ]
    return suite_result(SUITE, cases, slow_ramp=ramp, energy=energy, convergence=conv, shooting=shoot)
