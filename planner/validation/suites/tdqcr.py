"""``crp validate tdqcr``: the subsegment statics of seed 004 on ``seed004-tdqcr``.

Independent reference: the 1R PRB and Cosserat models of the same rod (other formulations) and
seed 004's figures and capstan law.

* mu = 0, no gravity, all springs alike: against the 1R PRB model (``prbm``, one spring joint per
  subsegment, EI = k_joint l) and the Cosserat rod of the same bending stiffness. The PRB model
  shares the tendon path (straight between disks) and must agree closely; the Cosserat rod has
  fully constrained tendons, so with 5 disks per section it differs by the partial-constraint
  effect of Rao et al.'s Fig. 10, and the PRB model shows the same difference;
* friction: with mu = 0.2 each subsegment's bend drops by the capstan factor exp(-mu W) of the
  wrap W the tendon has accumulated before it (seed 004 eqs. 14-17), rises by exp(+mu W) when the
  tendon is paid out, and the reduction grows distally;
* Fig. 13: tip height under a growing t22 tension orders medium < NSS < high stiffness, and so
  do the tensions at which the tip drops below the base;
* Figs. 15-16 and the static-to-kinematic map: the NSS jump in subsegment angle sits at the first
  soft subsegment, subsegment angles are near-proportional to the section angle, and the map
  reproduces statics it was not tabulated at.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from planner.validation import case, suite_result
from robots.description import load_dict, load_robot
from robots.models import get_model
from robots.models.subsegment import StaticToKinematicMap, equivalent_rod_description

SUITE = "tdqcr"
SUMMARY = ("seed 004 subsegment statics: PRB/Cosserat agreement at mu = 0, capstan friction, Fig. 13 NSS ordering, "
           "S2K map")

ROBOT = "seed004-tdqcr"
PAPER_CROSSING_G = {"medium": 670, "NSS": 1390, "high": 1600}   # seed 004, Fig. 13


def _variant(robot, which: str):
    """All-medium or all-high spring variant of an NSS robot (seed 004, Fig. 13)."""
    if which == "NSS":
        return robot
    raw = copy.deepcopy(robot.raw)
    for sec in raw["sections"]:
        d = [s["wire_diameter"] for s in sec["springs"]]
        pick = max(d) if which == "high" else min(d)
        sec["springs"] = [dict(sec["springs"][d.index(pick)])]
    raw["name"] = f"{robot.name}-{which}"
    return load_dict(raw, source=f"{robot.name} ({which} variant)")


def _u(model, tensions: dict) -> np.ndarray:
    names = model.actuator_names()
    u = model.rest_actuation()
    for k, v in tensions.items():
        u[names.index(k)] = v
    return u


def _agreement_cases(robot) -> list[dict]:
    uniform = _variant(robot, "high")
    rod = load_dict(equivalent_rod_description(uniform))
    sub = get_model("subsegment", uniform, mu=0.0, gravity=False)
    prb = get_model("prbm", rod, pattern="1r", gravity=False)
    cos = get_model("cosserat", rod, actuation="tension", gravity=False)
    L = robot.length
    sets = [{"t12": 10.0}, {"t22": 10.0}, {"t12": 10.0, "t24": 10.0}, {"t11": 7.5, "t22": 7.5},
            {"t13": 5.0, "t23": 10.0}]
    e_prb, e_cos, e_prb_cos, rows = [], [], [], []
    for scale in (1.0, 2.0):
        for t in sets:
            u = _u(sub, {k: v * scale for k, v in t.items()})
            a, b, c = sub.forward(u).tip_position, prb.forward(u).tip_position, cos.forward(u).tip_position
            rows.append({"tensions": {k: v * scale for k, v in t.items()},
                         "vs_prb_pct": 100 * np.linalg.norm(a - b) / L,
                         "vs_cosserat_pct": 100 * np.linalg.norm(a - c) / L,
                         "prb_vs_cosserat_pct": 100 * np.linalg.norm(b - c) / L})
            if scale == 1.0:
                e_cos.append(rows[-1]["vs_cosserat_pct"])
            e_prb.append(rows[-1]["vs_prb_pct"])
            e_prb_cos.append(abs(rows[-1]["vs_cosserat_pct"] / rows[-1]["prb_vs_cosserat_pct"] - 1.0) * 100)
    return [
        case("mu = 0, no gravity: tip vs 1R PRB of the same stiffness, max over 10 loadings (<= 20 N)", max(e_prb),
             "% of length", 0.5, "lower", rows=rows),
        case("mu = 0, no gravity: tip vs Cosserat rod of the same stiffness, max over 5 loadings "
             "(<= 10 N, 5 disks/section)",
             max(e_cos), "% of length", 2.0, "lower",
             note="Cosserat tendons are fully constrained; 5 disks per section leave the partial-constraint gap "
                  "of Rao's Fig. 10"),
        case("mu = 0: the Cosserat gap is the tendon path (|gap(subsegment) / gap(PRB) - 1|, max over 10 loadings)",
             max(e_prb_cos), "%", 5.0, "lower"),
    ]


def _friction_cases(robot) -> list[dict]:
    cases = []
    names = {"t12": "section 1 tendon t12", "t22": "section 2 tendon t22 (crosses both sections)"}
    for tendon, T in (("t12", 8.0), ("t22", 6.0)):
        m0 = get_model("subsegment", robot, mu=0.0, gravity=False)
        mu = robot.friction_coefficient
        mf = get_model("subsegment", robot, mu=mu, gravity=False)
        u = _u(m0, {tendon: T})
        k = m0.actuator_names().index(tendon)
        theta0 = np.array(m0.forward(u).info["subsegment_angles"])
        n = len(mf.tendon_holes[k]) - 1            # subsegments the tendon spans
        worst, ratios = {}, {}
        for sliding, sign in (("pull", -1.0), ("release", 1.0)):
            shape = mf.forward(u, sliding=sliding)
            theta = np.array(shape.info["subsegment_angles"])[:n]
            W = np.cumsum(shape.info["wraps"][k])          # wrap accumulated before the chord of each subsegment
            ratio = theta / theta0[:n]
            predicted = np.exp(sign * mu * W)
            worst[sliding] = float(np.max(np.abs(ratio / predicted - 1.0)) * 100)
            ratios[sliding] = ratio
        cases.append(case(f"friction, {names[tendon]} at {T:g} N: bend ratio theta(mu)/theta(0) vs exp(-mu W), "
                          "max deviation",
                          worst["pull"], "%", 1.0, "lower", ratios=ratios["pull"].tolist()))
        cases.append(case(f"friction, {names[tendon]}: paid out, bend ratio vs exp(+mu W), max deviation",
                          worst["release"], "%", 1.0, "lower", ratios=ratios["release"].tolist()))
        cases.append(case(f"friction, {names[tendon]}: distal bend reduced most "
                          "(largest step of the pull ratio, base to tip)",
                          float(np.max(np.diff(ratios["pull"]))), "", 0.0, "lower",
                          distal_ratio=float(ratios["pull"][-1])))
    return cases


def _fig13_cases(robot, quick: bool) -> list[dict]:
    step = 1.0 if quick else 0.5
    tensions = np.arange(step, 30.0 + 1e-9, step)
    heights, crossing = {}, {}
    for which in ("medium", "NSS", "high"):
        m = get_model("subsegment", _variant(robot, which))
        z_prev, T_prev = m.forward(m.rest_actuation()).tip_position[2], 0.0
        zs, cross = [], None
        for T in tensions:                      # quasi-static: each solve starts from the last
            z = m.forward(_u(m, {"t22": T})).tip_position[2]
            zs.append(z)
            if cross is None and z < 0 <= z_prev:
                cross = T_prev + (T - T_prev) * z_prev / (z_prev - z)
            z_prev, T_prev = z, T
        heights[which], crossing[which] = np.array(zs), cross
    margin = float(min(np.min(heights["NSS"] - heights["medium"]), np.min(heights["high"] - heights["NSS"])))
    order = [crossing[w] if crossing[w] is not None else math.inf for w in ("medium", "NSS", "high")]
    violations = int(sum(1 for a, b in zip(order[:-1], order[1:]) if not a < b or a == math.inf))
    grams = {w: (None if c is None else c / 9.81e-3) for w, c in crossing.items()}
    return [
        case("Fig. 13: tip height medium < NSS < high at every t22 tension (0.5-30 N), smallest margin", margin, "m",
             1e-6, "higher", tensions_N=tensions.tolist(), tip_height_m={w: h.tolist() for w, h in heights.items()}),
        case("Fig. 13: order of the tensions where the tip drops below the base (violations)", violations, "", 0,
             "lower", crossing_g=grams, paper_crossing_g=PAPER_CROSSING_G,
             note="within the 30 N range a variant that never drops ranks last"),
    ]


def _map_cases(robot) -> list[dict]:
    model = get_model("subsegment", robot)
    smap = StaticToKinematicMap.build(model, tensions=np.linspace(0.49, 19.6, 40))
    cases = []
    for j, (tendon, soft_from) in enumerate((("t12", 3), ("t22", 4))):
        k0 = sum(s["subsegments"] for s in robot.sections[:j])
        theta = np.array(model.forward(_u(model, {tendon: 10.0})).info["subsegment_angles"])[k0:k0 + 5]
        jump = int(np.argmax(np.diff(theta))) + 2       # 1-based index of the subsegment after the largest rise
        cases.append(case(f"Fig. 15{'ab'[j]}: largest rise of the subsegment angle at subsegment {soft_from} "
                          f"(first soft one) under {tendon} = 10 N (|index - {soft_from}|)", abs(jump - soft_from),
                          "", 0, "lower", angles_deg=np.degrees(theta).tolist()))
    r2 = min(float(np.min(x)) for x in smap.linearity())
    cases.append(case("Fig. 16: subsegment angles proportional to the section angle "
                      "(worst R^2 of theta_ij = c_ij Theta_j)",
                      r2, "", 0.99, "higher"))
    # statics the map was not tabulated at: t12 = 12.3 N (between table nodes) and a C-shape
    worst_angle, worst_dl = 0.0, 0.0
    for tensions, planes in (({"t12": 12.3}, (0.0, 0.0)), ({"t22": 7.7}, (math.pi / 4, math.pi / 4))):
        shape = model.forward(_u(model, tensions))
        Theta = shape.info["section_angles"]
        q = smap.joint_coordinates(Theta, planes)
        th_map, _ = model.subsegment_angles_of(q)
        if "t12" in tensions:
            th_map, th_stat = th_map[:5], np.array(shape.info["subsegment_angles"])[:5]
            worst_angle = max(worst_angle, float(np.max(np.abs(th_map - th_stat))))
        dl_map = model.tendon_displacements_of(q)
        dl_stat = np.array(shape.info["tendon_displacements"])
        k = model.actuator_names().index(next(iter(tensions)))
        worst_dl = max(worst_dl, abs(dl_map[k] - dl_stat[k]) / abs(dl_stat[k]))
    cases.append(case("static-to-kinematic map: subsegment angles at t12 = 12.3 N (not a table node) vs statics, max",
                      math.degrees(worst_angle), "deg", 0.1, "lower"))
    cases.append(case("static-to-kinematic map: pulled tendon's displacement from (Theta_j, phi_j) vs statics, max",
                      worst_dl * 100, "%", 1.0, "lower"))
    return cases


def run(progress_factory=None, quick: bool = False) -> dict:
    from planner.progress import null_progress

    progress = progress_factory(4, "tdqcr") if progress_factory else null_progress()
    robot = load_robot(ROBOT)
    cases = _agreement_cases(robot)
    progress.update(1, "agreement")
    cases += _friction_cases(robot)
    progress.update(1, "friction")
    cases += _fig13_cases(robot, quick)
    progress.update(1, "Fig. 13")
    cases += _map_cases(robot)
    progress.update(1, "map")
    return suite_result(SUITE, cases, robot=ROBOT)
