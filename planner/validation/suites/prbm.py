"""``crp validate prbm``: the n-link PRB model (Rao et al. 2021) against the product's Cosserat
statics on the same robots.

* Rao's case study (Table 3: two 50 mm segments, antagonistic tendon pairs at 8 mm, the 16
  tension sets {0, T_M}^4 with T_M from eq. 55 for a 90 deg tip angle): mean tip error e_P
  (eq. 57, % of the robot length) at 10 disks per segment, and the trends of Fig. 10 (error and
  compute time against the number of disks n = 1..13) and Fig. 11 (error against backbone stiffness
  0.1-10 EI under a planar and a transverse 0.5 N tip force, n = 10);
* the built-in robots with 10 disks per section (seed001-tdcr, opencr-ftdcr-v4), no external load;
* the passive SoRoSim rods under gravity and mid/tip wrenches against SoRoSim's own reference
  shapes (../shared/data/sorosim-reference), when present.

The Cosserat model has fully constrained tendons (Rucker-Webster). Like for like (Rao compares
his PRB with a reference of the same tendon assumption), the PRB model with ``tendons =
"continuous"`` carries the same tendon moments and the error is the pseudo-rigid backbone's. With
its default disk-guided tendons (straight between disks, partially constrained) the comparison
also contains the difference Rao plots as VC vs VCref, which vanishes as n grows: that is the
Fig. 10 trend. The suite also checks the Cosserat reference
against the exact solution (piecewise constant curvature sum(tau r)/EI) for the 16 tension sets.

Independent references: SoRoSim's reference statics (all 500 shapes per rod in the full run, 20
drawn across them with ``--quick``), the exact constant-curvature solution, and Rao's published
numbers (rao_* fields). The product's Cosserat rod stands in for Rao's VCref; it is itself held to
the peer's Cosserat and to SoRoSim by ``tdcr-modeling`` and ``sorosim-statics``. The disk-guided
PRB (``tendons = "disks"``) is held to the peer's PRB, which makes the same tendon assumption, in
``tdcr-modeling``; here it is compared with the fully constrained Cosserat only where Rao does
(the Fig. 10 trend), and reported beside the robot cases.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

from planner.validation import case, suite_result
from robots.description import load_dict, load_robot
from robots.models import get_model
from robots.models.constant_curvature import Arc, backbone_from_arcs
from robots.models.loads import Loads

SUITE = "prbm"
SUMMARY = "n-link PRB (Rao 2021) vs Cosserat: tip error <= 0.5 % at 10 disks/section, Figs. 10-11 trends"

TARGET_PCT = 0.5


def rao_robot_description(ei_scale: float = 1.0) -> dict:
    """Rao et al. 2021, Table 3: 2 x 50 mm, 0.8 mm backbone, E = 2.11e11 Pa (EI = 4.2e-3 N m^2),
    tendons at 8 mm, tendons 1-2 end at the first segment, 3-4 at the tip."""
    L = 0.05
    tendons = [{"name": f"t{k + 1}", "offset": 0.008, "angle": a, "end": e, "max_tension": 500.0}
               for k, (a, e) in enumerate([(0.0, L), (math.pi, L), (0.0, 2 * L), (math.pi, 2 * L)])]
    return {"name": "rao2021-tdcr", "kind": "tendon-rod", "gravity": [0.0, 0.0, 0.0],
            "description": "TDCR of the Rao et al. 2021 case study (Table 3)",
            "backbone": {"length": 2 * L, "outer_radius": 0.0004, "youngs_modulus": 2.11e11 * ei_scale,
                         "density": 7800.0},
            "tendons": tendons}


def rao_tension_sets(robot) -> list[np.ndarray]:
    """{0, T_M}^4 with T_M = theta_M EI / (3 r_d L), theta_M = 90 deg (Rao eq. 55)."""
    TM = (math.pi / 2) * robot.backbone.bending_stiffness / (3 * 0.008 * 0.05)
    return [np.array(c, dtype=float) * TM for c in itertools.product([0.0, 1.0], repeat=4)]


def fully_constrained_tip(robot, u) -> np.ndarray:
    """Exact Kirchhoff tip for parallel, fully constrained tendons and no external load."""
    EI = robot.backbone.bending_stiffness
    arcs = []
    for a, b in robot.section_bounds():
        v = sum(u[i] * t.offset * np.array([math.cos(t.angle), math.sin(t.angle)])
                for i, t in enumerate(robot.tendons) if t.end >= b - 1e-12) / EI
        arcs.append(Arc(v[0] * (b - a), v[1] * (b - a), b - a))
    return backbone_from_arcs(arcs, 1).tip_position


def _errors(model, reference: list[tuple[np.ndarray, np.ndarray]], sets,
            loads=None) -> tuple[np.ndarray, np.ndarray, float]:
    """Tip position errors (% of length), orientation errors (deg) and mean cold solve time (s)."""
    L = model.robot.length
    ep, er, t = [], [], 0.0
    for u, (p_ref, R_ref) in zip(sets, reference):
        t0 = time.perf_counter()
        shape = model.forward(u, loads=loads, warm=False)
        t += time.perf_counter() - t0
        ep.append(100 * np.linalg.norm(shape.tip_position - p_ref) / L)
        c = (np.trace(shape.tip_rotation.T @ R_ref) - 1) / 2
        er.append(math.degrees(math.acos(max(-1.0, min(1.0, c)))))
    return np.array(ep), np.array(er), t / len(sets)


def _cosserat_reference(robot, sets, loads=None):
    cos = get_model("cosserat", robot, actuation="tension", gravity=False)
    out, t = [], 0.0
    for u in sets:
        t0 = time.perf_counter()
        s = cos.forward(u, loads=loads)
        t += time.perf_counter() - t0
        out.append((s.tip_position, s.tip_rotation))
    return out, t / len(sets)


def _rao_cases(quick: bool, progress) -> list[dict]:
    robot = load_dict(rao_robot_description())
    sets = rao_tension_sets(robot)
    ref, t_cos = _cosserat_reference(robot, sets)
    exact = max(np.linalg.norm(p - fully_constrained_tip(robot, u))
                for u, (p, _) in zip(sets, ref)) / robot.length * 100
    cases = [case("reference check: Cosserat vs exact constant-curvature solution, 16 Rao tension sets, max", exact,
                  "% of length", 0.05, "lower")]
    ns = [1, 2, 4, 6, 10, 13] if quick else list(range(1, 14))
    ep_n, er_n, t_n = [], [], []
    for n in ns:
        ep, er, t = _errors(get_model("prbm", robot, disks_per_section=n), ref, sets)
        ep_n.append(float(ep.mean()))
        er_n.append(float(er.mean()))
        t_n.append(t)
        progress.update(1, f"n = {n}")
    i10 = ns.index(10)
    fc = _errors(get_model("prbm", robot, disks_per_section=10, tendons="continuous"), ref, sets)
    table = [{"disks": n, "e_P_pct": e, "e_R_deg": r, "prb_ms": 1e3 * t} for n, e, r, t in zip(ns, ep_n, er_n, t_n)]
    steps = np.array(ep_n[2:]) / np.array(ep_n[1:-1]) if len(ns) > 2 else np.array([0.0])
    cases += [
        case("Rao case study, 10 disks per segment, tendons fully constrained as in the Cosserat model: mean e_P",
             float(fc[0].mean()), "% of length", TARGET_PCT, "lower", e_P_max_pct=float(fc[0].max()),
             e_R_deg=float(fc[1].mean()), rao_prb_pct=0.47),
        case("Rao case study, 10 disks per segment, disk-guided tendons (Rao's PC) vs Cosserat: mean e_P", ep_n[i10],
             "% of length", TARGET_PCT, "lower", e_R_deg=er_n[i10], rao_vc_vs_vcref_pct=0.16),
        case("Fig. 10a: e_P falls as disks are added (largest ratio e_P(n_k+1)/e_P(n_k), n >= 2)", float(np.max(steps)),
             "", 1.0, "lower", table=table, cosserat_ms=1e3 * t_cos),
        case("Fig. 10a: e_P(1 disk) / e_P(10 disks)", ep_n[0] / ep_n[i10], "", 10.0, "higher",
             rao_vc_vs_vcref=9.12 / 0.16),
        case("Fig. 10c: PRB compute time grows with the disks (t(13) / t(2))", t_n[-1] / t_n[ns.index(2)], "", 1.5,
             "higher", note="wall-clock ratio in this run; Rao: the PRB becomes slower than the VC model for n > 4"),
    ]
    return cases


def _stiffness_cases(quick: bool, progress) -> list[dict]:
    scales = [0.1, 1.0, 10.0] if quick else list(np.logspace(-1, 1, 5))
    rows = {"planar": [], "transverse": []}
    for sc in scales:
        robot = load_dict(rao_robot_description(sc))
        sets = rao_tension_sets(robot)
        prb = get_model("prbm", robot, disks_per_section=10)
        for name, force in (("planar", (0.5, 0.0, 0.0)), ("transverse", (0.0, 0.5, 0.0))):
            loads = Loads.tip(robot.length, force=force)
            ref, t_cos = _cosserat_reference(robot, sets, loads)
            ep, er, t = _errors(prb, ref, sets, loads)
            rows[name].append({"EI_scale": float(sc), "e_P_pct": float(ep.mean()), "e_P_max_pct": float(ep.max()),
                               "e_R_deg": float(er.mean()), "prb_ms": 1e3 * t, "cosserat_ms": 1e3 * t_cos})
        progress.update(1, f"EI x {sc:.2g}")
    out = []
    for name, label in (("planar", "planar (x, in the bending plane)"), ("transverse", "transverse (y)")):
        worst = max(r["e_P_pct"] for r in rows[name])
        out.append(case(f"Fig. 11: 0.5 N {label} tip force, 10 disks, EI x 0.1-10: worst mean e_P", worst,
                        "% of length", TARGET_PCT, "lower", table=rows[name],
                        note="Rao's errors fall with stiffness against VCref; against fully constrained tendons the "
                             "tendon-path gap dominates and stays ~flat"))
    return out


def _robot_cases(progress) -> list[dict]:
    out = []
    for name in ("seed001-tdcr", "opencr-ftdcr-v4"):
        robot = load_robot(name)
        EI = robot.backbone.bending_stiffness
        L = robot.length
        r = max(t.offset for t in robot.tendons)
        T90 = (math.pi / 2) * EI / (r * L)       # one distal tendon alone: ~90 deg at the tip
        lo, hi = robot.tension_bounds()
        rng = np.random.default_rng(5)
        sets = [np.clip(lo + rng.uniform(0, 1, lo.size) ** 2 * T90, lo, hi) for _ in range(12)]
        for k in range(robot.n_tendons):
            if robot.tendon_section(k) == robot.n_sections - 1:
                u = lo.copy()
                u[k] = min(hi[k], T90)
                sets.append(u)
        ref, t_cos = _cosserat_reference(robot, sets)
        prb = get_model("prbm", robot, gravity=False, disks_per_section=10, tendons="continuous")
        ep, er, t = _errors(prb, ref, sets)
        pc, _, _ = _errors(get_model("prbm", robot, gravity=False, disks_per_section=10), ref, sets)
        out.append(case(f"{name}, 10 disks per section, fully constrained tendons, no external load: max tip error "
                        f"over {len(sets)} tension sets", float(ep.max()), "% of length", TARGET_PCT, "lower",
                        mean_pct=float(ep.mean()), e_R_deg_max=float(er.max()), prb_ms=1e3 * t, cosserat_ms=1e3 * t_cos,
                        disk_guided_max_pct=float(pc.max()), disk_guided_mean_pct=float(pc.mean()),
                        note="disk_guided_*: the same robot with tendons straight between its 10 disks per section "
                             "(partially constrained), a different physical model from the Cosserat rod's; the gap "
                             "grows with bend and disk spacing (Fig. 10)"))
        progress.update(1, name)
    return out


def _sorosim_cases(quick: bool, progress) -> list[dict]:
    """Passive rods against SoRoSim's reference statics (gravity plus mid and tip wrenches): the
    3R PRB backbone alone, against a solver it was not built from."""
    from planner.validation import shared_path, spread
    from planner.validation.sorosim import ROD_FILES, read_statics
    from robots.models.loads import PointLoad

    base = shared_path("data", "sorosim-reference", "sorosim_statics")
    if not base.is_dir():
        return []
    out = []
    for key, (stem, robot_name) in ROD_FILES.items():
        robot = load_robot(robot_name)
        _, shapes = read_statics(base / f"{stem}_dataStatics.csv")
        shapes = spread(shapes, 20) if quick else shapes     # full: all 500; quick: 20 across the set
        model = get_model("prbm", robot, disks_per_section=10)
        errors = []
        for c in shapes:
            loads = Loads(points=(PointLoad(robot.length / 2, tuple(c.mid_force), tuple(c.mid_moment)),
                                  PointLoad(robot.length, tuple(c.tip_force), tuple(c.tip_moment))))
            tip = model.forward([], loads=loads, gravity=c.gravity).tip_position
            errors.append(100 * np.linalg.norm(tip - c.positions[-1]) / robot.length)
        out.append(case(f"SoRoSim {key} rod, gravity + mid/tip wrenches, 3R PRB with 10 subsegments: max tip error "
                        f"over {len(shapes)} reference shapes", float(np.max(errors)), "% of length", TARGET_PCT,
                        "lower", mean_pct=float(np.mean(errors))))
        progress.update(1, f"sorosim {key}")
    return out


def run(progress_factory=None, quick: bool = False) -> dict:
    from planner.progress import null_progress

    total = (6 if quick else 13) + (3 if quick else 5) + 4
    progress = progress_factory(total, "prbm") if progress_factory else null_progress()
    cases = (_rao_cases(quick, progress) + _stiffness_cases(quick, progress) + _robot_cases(progress)
             + _sorosim_cases(quick, progress))
    return suite_result(SUITE, cases)
