"""``crp validate tdcr-modeling``: peer parity with the C++ models of Rao et al. 2021
(SvenLilge/tdcr-modeling), case by case, on the peer's own two-section six-tendon robot.

Independent reference: the peer's published outputs in ../shared/data/tdcr-modeling (its Cosserat
rod, shooting with GSL, and its extended PRB model, neither written by this product). The robot is
the built-in ``rao2021-tdcr`` (robots/descriptions/rao2021-tdcr.toml).

* product ``cosserat`` vs the peer's Cosserat rod: tip and the 21 disk frames (base + one per
  0.02 m), every case (q1, q1 at 4 N, q2, f1 tip force, l1 tip moment); target 0.1 % of length;
* product ``prbm`` (3R per subsegment, disk-guided tendons, 10 disks per section, as the peer) vs
  the peer's PRB; target 0.5 % of length;
* constant curvature: the peer has no CC output. CC is the exact model of this robot where the
  rod with fully constrained tendons bends with piecewise constant curvature: no external load
  (Rucker & Webster 2011; the through-running tendons add no moment jump inside a section). So the
  product's CC kinematics (``robots.models.constant_curvature.backbone_from_arcs``), fed with the
  bend of each section that moment balance gives (sum of tau_i r_i x e_z of the tendons in it,
  divided by EI, times the section length), is compared with the peer's *Cosserat* in the three
  unloaded cases (q1, q1 at 4 N, q2); target 0.1 % of length. The loaded cases (f1, l1) are not
  constant curvature and are not compared. What remains between the two is the axial compression
  and shear the peer's Cosserat includes (~0.005 % here).

Distances are Euclidean tip (or the largest over the disk frames) position differences in % of the
0.4 m length; orientation differences (deg) are reported beside them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from planner.progress import null_progress
from planner.validation import case, shared_path, skipped, suite_result
from robots.description import load_robot
from robots.models import get_model
from robots.models.constant_curvature import Arc, backbone_from_arcs
from robots.models.loads import Loads

SUITE = "tdcr-modeling"
SUMMARY = ("peer parity with Rao 2021's C++ models on its 6-tendon robot: Cosserat <= 0.1 %, PRB <= 0.5 %, "
           "CC <= 0.1 % of length (tip and backbone)")
ROBOT = "rao2021-tdcr"
TARGET = {"cosserat": 0.1, "prbm": 0.5, "cc": 0.1}

# case name -> (peer Cosserat file, peer PRB file)
CASES = {
    "q1": ("q1/cosseratrod.txt", "q1/PseudoRigidBody.txt"),
    "q1 (4 N)": ("q1/cosseratrod_problematic_on_linux.txt", "q1/PseudoRigidBody_.txt"),
    "q2": ("q2/cosseratrod.txt", "q2/PseudoRigidBody.txt"),
    "f1 (tip force)": ("f1/cosseratrod.txt", "f1/PseudoRigidBody.txt"),
    "l1 (tip moment)": ("l1/cosseratrod.txt", "l1/PseudoRigidBody.txt"),
}
DISK_PITCH = 0.02

# known misses: (model, case) -> why (the suite reports them as failing cases; the tests xfail them)
KNOWN_MISSES = {
    ("prbm", "l1 (tip moment)"): (
        "the peer's extended PRB (Rao 2021 eqs. 48, 52-54, 58) bends the three joints of a subsegment in one "
        "plane, set by the perpendicularity condition (52-53) at the subsegment's base, and balances only the "
        "moment about each joint's bending axis: at its l1 solution the moment about the joints' in-plane axis "
        "(no spring there; the 0.1 N m tip torsion turned into the bent links) is up to 0.024 N m, mean 0.006, "
        "beside bending moments of 0.17 N m. A re-derivation of the peer's equations reproduces its l1 tip to "
        "0.014 % of length; without its eq. 58 (disk-normal tendon force removed) it moves 1.1 %, so the plane "
        "restriction, not eq. 58, is the gap. The product's joints bend about two axes (every moment component "
        "balanced): its PRB is 0.7 % of length from the peer's Cosserat (0.17 % with continuous tendons), the "
        "peer's PRB 5.6 %; the peer's one-plane joints are no variant of the product's potential-based chain"),
}


def data_dir() -> Path:
    return shared_path("data", "tdcr-modeling")


def read_peer(path: Path) -> dict:
    """One peer output file: tensions (6,), tip force (3,), tip moment (3,), frames (k, 4, 4)."""
    lines = path.read_text().strip().splitlines()
    head = [np.array([float(v) for v in line.split(",")[1:]]) for line in lines[:3]]
    mat = np.array([[float(v) for v in line.split(",") if v.strip()] for line in lines[3:]])
    k = mat.shape[1] // 4
    frames = np.stack([mat[:, 4 * j:4 * j + 4] for j in range(k)])
    return {"tensions": head[0], "force": head[1], "moment": head[2], "frames": frames}


def _loads(ref: dict, length: float) -> Loads | None:
    if not (np.any(ref["force"]) or np.any(ref["moment"])):
        return None
    return Loads.tip(length, force=tuple(ref["force"]), moment=tuple(ref["moment"]))


def _at(shape, s: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(s, shape.s, shape.positions[:, i]) for i in range(3)], axis=1)


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def compare(shape, frames: np.ndarray, length: float) -> dict:
    """Tip and backbone differences between a product shape and peer frames."""
    tip = 100 * float(np.linalg.norm(shape.tip_position - frames[-1][:3, 3])) / length
    out = {"tip_pct": tip, "tip_angle_deg": _angle_deg(shape.tip_rotation, frames[-1][:3, :3])}
    if frames.shape[0] > 2:
        s = DISK_PITCH * np.arange(frames.shape[0])
        d = np.linalg.norm(_at(shape, s) - frames[:, :3, 3], axis=1)
        out["backbone_max_pct"] = 100 * float(d.max()) / length
        out["backbone_worst_disk"] = int(np.argmax(d))
    return out


def cc_shape(robot, tensions: np.ndarray):
    """Constant-curvature statics: each section's bend from the tendon moment it carries."""
    EI = robot.backbone.bending_stiffness
    arcs = []
    for a, b in robot.section_bounds():
        m = np.zeros(2)
        for t, tau in zip(robot.tendons, tensions):
            if t.end >= b - 1e-12:
                r = t.routing(0.5 * (a + b))
                m += tau * r            # r x (-tau e_z) = tau (r_y, -r_x): bend vector along r
        arcs.append(Arc(m[0] / EI * (b - a), m[1] / EI * (b - a), b - a))
    return backbone_from_arcs(arcs, 40)


def evaluate(names=None) -> dict:
    """Per case and model, the comparison with the peer (see :func:`compare`)."""
    robot = load_robot(ROBOT)
    L = robot.length
    cos = get_model("cosserat", robot, actuation="tension", gravity=False)
    prb = get_model("prbm", robot, disks_per_section=10, gravity=False)
    out = {}
    for name in names or CASES:
        fc, fp = CASES[name]
        ref_c, ref_p = read_peer(data_dir() / fc), read_peer(data_dir() / fp)
        assert np.allclose(ref_c["tensions"], ref_p["tensions"])
        loads = _loads(ref_c, L)
        row = {"cosserat": compare(cos.forward(ref_c["tensions"], loads=loads, warm=False), ref_c["frames"], L),
               "prbm": compare(prb.forward(ref_p["tensions"], loads=loads, warm=False), ref_p["frames"], L)}
        if loads is None:
            row["cc"] = compare(cc_shape(robot, ref_c["tensions"]), ref_c["frames"], L)
        row["peer_prb_vs_peer_cosserat_tip_pct"] = 100 * float(
            np.linalg.norm(ref_p["frames"][-1][:3, 3] - ref_c["frames"][-1][:3, 3])) / L
        out[name] = row
    return out


LABEL = {"cosserat": "Cosserat vs peer Cosserat", "prbm": "PRB vs peer PRB",
         "cc": "CC statics vs peer Cosserat (unloaded: exact CC)"}


def run(progress_factory=None, quick: bool = False) -> dict:
    if not data_dir().is_dir():
        return skipped(SUITE, f"reference data not found at {data_dir()}")
    # the whole set is five peer cases and takes seconds: --quick runs all of it
    factory = progress_factory or (lambda total, label: null_progress(total, label))
    results = {}
    with factory(len(CASES), "tdcr-modeling") as progress:
        for name in CASES:
            results.update(evaluate([name]))
            progress.update(1, name)
    cases = []
    for name, row in results.items():
        for model in ("cosserat", "prbm", "cc"):
            if model not in row:
                continue
            r = row[model]
            extra = {"model": model, "peer_case": name, "tip_angle_deg": r["tip_angle_deg"]}
            if (model, name) in KNOWN_MISSES:
                extra["known_miss"] = KNOWN_MISSES[(model, name)]
            if model == "prbm":
                extra["peer_prb_vs_peer_cosserat_tip_pct"] = row["peer_prb_vs_peer_cosserat_tip_pct"]
            cases.append(case(f"{name}: {LABEL[model]}, tip", r["tip_pct"], "% of length", TARGET[model], "lower",
                              **extra))
            if "backbone_max_pct" in r:
                cases.append(case(f"{name}: {LABEL[model]}, backbone (21 disk frames), max", r["backbone_max_pct"],
                                  "% of length", TARGET[model], "lower", model=model, peer_case=name,
                                  worst_disk=r["backbone_worst_disk"], **({"known_miss": extra["known_miss"]}
                                                                          if "known_miss" in extra else {})))
    return suite_result(SUITE, cases, robot=ROBOT,
                        reference="SvenLilge/tdcr-modeling C++ Cosserat and PRB outputs (../shared/data/tdcr-modeling)")
