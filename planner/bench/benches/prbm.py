"""``crp bench prbm``: forward statics time of the pseudo-rigid-body and subsegment models beside
the Cosserat statics on the same robot, measured in the same run.

Pairs (Cosserat with tension actuation, no gravity, like the PRB solves):

* seed001-tdcr: ``prbm`` (3R, its 12 disks, disk-guided tendons) and ``prbm`` with fully
  constrained tendons, vs ``cosserat``;
* opencr-ftdcr-v4 (3 sections, 30 disks): ``prbm`` vs ``cosserat``;
* seed004-tdqcr: ``subsegment`` (mu = 0.2, gravity) and at mu = 0 without gravity, vs
  ``cosserat`` on the equivalent rod (same length, disks, tendons, EI = k_joint l; all-high springs);
* seed002-sshape-ii: ``sshape-prbm`` alone (a planar printed backbone has no rod equivalent).

"warm": a 20-step tension ramp, each solve starting from the previous solution (a planner's
use); "cold": from the straight rod every time. Ratios are Cosserat time / model time (above 1:
the model is faster).
"""

from __future__ import annotations

import copy

import numpy as np

from planner.bench import bench_result, figure, ratio, time_calls
from robots.description import load_dict, load_robot
from robots.models import get_model
from robots.models.subsegment import equivalent_rod_description

BENCH = "prbm"
SUMMARY = "PRB, subsegment and S-shape forward statics beside the Cosserat rod on the same robot"


def _ramp(lo: np.ndarray, peak: np.ndarray, n: int) -> list[np.ndarray]:
    return [lo + (peak - lo) * (0.5 + 0.5 * k / (n - 1)) for k in range(n)]


def _time_model(model, peak: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    lo = model.rest_actuation()
    ramp = _ramp(lo, peak, n)
    model.forward(ramp[0])
    it = iter(ramp * 2)
    warm = time_calls(lambda: model.forward(next(it)), n, warmup=0)
    cold = time_calls(lambda: model.forward(peak, warm=False), max(3, n // 4))
    return warm, cold


def run(repeats: int | None = None, progress_factory=None) -> dict:
    from planner.progress import null_progress

    n = repeats or 20
    progress = progress_factory(4, "prbm bench") if progress_factory else null_progress()
    figures, ratios, extra = [], [], {}

    def pair(label: str, model, cosserat, peak: np.ndarray, cos_name: str) -> None:
        w, c = _time_model(model, peak, n)
        figures.extend([figure(f"{label}: forward, warm", w), figure(f"{label}: forward, cold", c)])
        key = cos_name
        if key not in extra:
            cw, cc = _time_model(cosserat, peak, n)
            extra[key] = (cw, cc)
            figures.extend([figure(f"{cos_name}: forward, warm", cw), figure(f"{cos_name}: forward, cold", cc)])
        cw, cc = extra[key]
        ratios.append(ratio(f"{cos_name} / {label}, warm (median)", float(np.median(cw) / np.median(w))))
        ratios.append(ratio(f"{cos_name} / {label}, cold (median)", float(np.median(cc) / np.median(c))))

    robot = load_robot("seed001-tdcr")
    cos = get_model("cosserat", robot, actuation="tension", gravity=False)
    peak = np.array([5.0, 2.0, 0.2, 0.2])
    pair("seed001-tdcr prbm 3R, 12 disks", get_model("prbm", robot, gravity=False), cos, peak, "seed001-tdcr cosserat")
    pair("seed001-tdcr prbm 3R, fully constrained tendons",
         get_model("prbm", robot, gravity=False, tendons="continuous"), cos, peak, "seed001-tdcr cosserat")
    progress.update(1, "seed001")

    robot = load_robot("opencr-ftdcr-v4")
    cos = get_model("cosserat", robot, actuation="tension", gravity=False)
    peak = robot.tension_bounds()[0].copy()
    peak[[0, 4, 7]] = [3.0, 2.0, 1.5]
    pair("opencr-ftdcr-v4 prbm 3R, 30 disks", get_model("prbm", robot, gravity=False), cos, peak,
         "opencr-ftdcr-v4 cosserat")
    progress.update(1, "opencr")

    tdqcr = load_robot("seed004-tdqcr")
    raw = copy.deepcopy(tdqcr.raw)
    for sec in raw["sections"]:
        d = [s["wire_diameter"] for s in sec["springs"]]
        sec["springs"] = [dict(sec["springs"][d.index(max(d))])]
    uniform = load_dict(raw)
    rod = load_dict(equivalent_rod_description(uniform))
    cos = get_model("cosserat", rod, actuation="tension", gravity=False)
    sub = get_model("subsegment", uniform)
    peak = sub.rest_actuation()
    names = sub.actuator_names()
    peak[names.index("t12")], peak[names.index("t22")] = 6.0, 4.0
    pair("seed004-tdqcr subsegment, mu 0.2, gravity", sub, cos, peak, "seed004 equivalent rod cosserat")
    pair("seed004-tdqcr subsegment, mu 0, no gravity", get_model("subsegment", uniform, mu=0.0, gravity=False),
         cos, peak, "seed004 equivalent rod cosserat")
    progress.update(1, "seed004")

    sshape = get_model("sshape-prbm", load_robot("seed002-sshape-ii"))
    w, c = _time_model(sshape, np.array([2.0, 0.0]), n)
    figures.extend([figure("seed002-sshape-ii sshape-prbm: forward, warm", w),
                    figure("seed002-sshape-ii sshape-prbm: forward, cold", c)])
    progress.update(1, "seed002")
    return bench_result(BENCH, figures, ratios, repeats=n,
                        note="Cosserat: collocation + condensed Newton (robots.models.cosserat); "
                             "PRB/subsegment/S-shape: serial-chain Newton with exact Jacobian (robots.models.prbm)")
