"""``crp validate cosserat-statics``: internal consistency of the Cosserat statics, each against an
independent solution: the exact constant-curvature solution (Kirchhoff rod, no gravity or external
load, parallel routing), scipy single shooting of the same equations, a much finer discretisation,
and the inverse checked by the forward model.

Independent reference: the exact constant-curvature solution and scipy shooting; the fidelity
against other codes is in ``sorosim-statics`` (SoRoSim) and ``tdcr-modeling`` (the peer's C++).
"""

from __future__ import annotations

import math

import numpy as np

from planner.validation import case, suite_result
from robots.description import load_robot
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.constant_curvature import Arc, backbone_from_arcs

SUITE = "cosserat-statics"
SUMMARY = "Cosserat statics: = CC when it must be, = shooting, discretisation convergence, inverse round trip"


def cc_solution(robot, tensions: np.ndarray):
    """Exact shape of a Kirchhoff rod with parallel tendons and no other load: each section bends
    at the constant curvature of the tendon moments crossing it, u = -sum tau r x e3 / EI."""
    EI = robot.backbone.bending_stiffness
    arcs = []
    for k, (a, b) in enumerate(robot.section_bounds()):
        ux = uy = 0.0
        for i, t in enumerate(robot.tendons):
            if t.end >= b - 1e-12:
                ux -= tensions[i] * t.offset * math.sin(t.angle) / EI
                uy += tensions[i] * t.offset * math.cos(t.angle) / EI
        kappa = math.hypot(ux, uy)
        arcs.append(Arc.from_angles(kappa * (b - a), math.atan2(-ux, uy), b - a))
    return backbone_from_arcs(arcs, 10)


def cc_agreement(names=("seed001-tdcr", "opencr-ftdcr-v4"), sets: int = 20, seed: int = 0) -> float:
    """Largest tip distance / length between the Kirchhoff rod and the exact CC solution."""
    rng = np.random.default_rng(seed)
    worst = 0.0
    for name in names:
        robot = load_robot(name)
        model = get_model("cosserat", robot, variant="kirchhoff", actuation="tension", gravity=False)
        lo, hi = robot.tension_bounds()
        for _ in range(sets):
            tau = rng.uniform(lo, lo + 0.3 * (hi - lo))
            tip = model.tip(tau)
            worst = max(worst, float(np.linalg.norm(tip - cc_solution(robot, tau).tip_position)) / robot.length)
    return worst


def shooting_agreement(sets: int = 50, seed: int = 1, name: str = "seed001-tdcr") -> float:
    """Largest tip distance / length between collocation and scipy shooting, random tensions, gravity on."""
    robot = load_robot(name)
    model = get_model("cosserat", robot)
    lo, hi = robot.tension_bounds()
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(sets):
        tau = rng.uniform(lo, lo + 0.4 * (hi - lo))
        tip = model.tip(tau, )
        prob, res = model.shooting_solve(tau, dense=np.array([robot.length]))
        worst = max(worst, float(np.linalg.norm(res.y[-1, :3] * robot.length - tip)) / robot.length)
    return worst


def convergence_table(name: str = "seed001-tdcr", degrees=(1, 2, 3, 4)) -> list[dict]:
    """Tip error vs discretisation against a fine reference (degree 6, L/60 intervals)."""
    robot = load_robot(name)
    tau = np.array([0.2, 3.0, 2.0, 0.2])[: robot.n_tendons]
    ref = get_model("cosserat", robot, max_step=robot.length / 60, degree=6).tip(tau)
    rows = []
    for degree in degrees:
        for parts in (1, 2, 4):
            model = get_model("cosserat", robot, max_step=robot.length / (12 * parts), degree=degree)
            err = float(np.linalg.norm(model.tip(tau) - ref))
            rows.append({"degree": degree, "intervals": model.problem().tr.intervals,
                         "unknowns": model.problem().tr.size, "tip_error_mm": err * 1e3})
    return rows


def default_error(name: str = "seed001-tdcr") -> float:
    robot = load_robot(name)
    tau = np.array([0.2, 3.0, 2.0, 0.2])[: robot.n_tendons]
    ref = get_model("cosserat", robot, max_step=robot.length / 60, degree=6).tip(tau)
    return float(np.linalg.norm(get_model("cosserat", robot).tip(tau) - ref))


def inverse_roundtrip(targets: int = 20, seed: int = 2, name: str = "seed001-tdcr") -> dict:
    """Reachable targets (tips of random tension sets): inverse, then forward; worst tip error and
    the tension range actually used."""
    robot = load_robot(name)
    model = get_model("cosserat", robot)
    check = get_model("cosserat", robot)  # an independent instance: no shared warm start
    lo, hi = robot.tension_bounds()
    rng = np.random.default_rng(seed)
    worst, t_min, t_max, statuses = 0.0, np.inf, -np.inf, []
    for _ in range(targets):
        tau = rng.uniform(lo, lo + 0.5 * (hi - lo))
        tip = check.tip(tau)
        res = model.inverse(TipTarget(tip, free_axes=(2,)))
        statuses.append(res.status)
        again = check.tip(res.actuation, )
        worst = max(worst, float(np.linalg.norm(again[:2] - tip[:2])))
        t_min, t_max = min(t_min, float(res.actuation.min())), max(t_max, float(res.actuation.max()))
    return {"worst_m": worst, "min_tension": t_min, "max_tension": t_max, "preload": float(lo.min()),
            "limit": float(hi.max()), "ok": statuses.count("ok"), "targets": targets}


def run(progress_factory=None, quick: bool = False) -> dict:
    n = 5 if quick else 50
    cases = [case("Kirchhoff, no gravity, parallel routing vs exact CC: max tip error",
                  cc_agreement(sets=4 if quick else 20), "of length", 1e-6, "lower"),
             case(f"collocation vs scipy shooting, {n} random tension sets: max tip error", shooting_agreement(n),
                  "of length", 1e-6, "lower"),
             case("default discretisation vs fine reference: tip error", default_error() * 1e3, "mm", 1e-3, "lower")]
    inv = inverse_roundtrip(5 if quick else 20)
    cases.append(case("inverse then forward: max tip error (reachable targets)", inv["worst_m"], "m", 1e-6, "lower"))
    cases.append(case("inverse: smallest tension minus preload", inv["min_tension"] - inv["preload"], "N", 0.0,
                      "higher"))
    cases.append(case("inverse: max tension minus limit", inv["max_tension"] - inv["limit"], "N", 0.0, "lower"))
    # the convergence table (12 discretisations against a degree-6 reference) is a report, not a
    # case: full runs only
    return suite_result(SUITE, cases, convergence=None if quick else convergence_table(), inverse=inv)
