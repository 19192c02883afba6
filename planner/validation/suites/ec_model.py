"""``crp validate ec-model``: the EC model's defining properties (seed 000, eqs. 12-23) and the CC
round trip, checked numerically over the whole envelope rather than at a few points.

Independent reference: seed 000's equations and stated properties of the EC map (a property
check of the EC model; its comparison with the paper's measurements is in ``ec-comparison``).
"""

from __future__ import annotations

import math

import numpy as np

from planner.validation import case, suite_result
from robots.description import load_robot
from robots.models import get_model
from robots.models.constant_curvature import Arc
from robots.models.ec import ec_retractions

SUITE = "ec-model"
SUMMARY = "EC model of seed 000: midplane/straight retractions, no pay-out at alpha = 1, alpha = 0 is CC"

ANGLES3 = [0.0, 2 * math.pi / 3, 4 * math.pi / 3]


def run(progress_factory=None, quick: bool = False) -> dict:
    cases = []
    mid = ec_retractions(math.radians(60), 1.0, 1.0, 1.0, ANGLES3)
    cases.append(case("phi = 60 deg, [1;0;2]: |dl1 - dl2|", abs(mid[0] - mid[1]), "dl_meas", 1e-12, "lower"))
    cases.append(case("phi = 60 deg, [1;0;2]: |dl3|", abs(mid[2]), "dl_meas", 1e-12, "lower"))
    straight = ec_retractions(0.3, 0.0, 1.0, 1.0, ANGLES3)
    cases.append(case("straight: max |dl_j - 2/3|", float(np.max(np.abs(straight - 2 / 3))), "dl_meas", 1e-12, "lower"))
    worst = np.inf
    for n in (3, 4, 5, 6):
        angles = [2 * math.pi * j / n for j in range(n)]
        for mode in ("constant-compression", "max-workspace"):
            for phi in np.linspace(0, 2 * math.pi, 361):
                for frac in np.linspace(0, 1, 21):
                    worst = min(worst, float(np.min(ec_retractions(phi, frac, 1.0, 1.0, angles, mode))))
    cases.append(case("alpha = 1: smallest retraction over phi, pitch, n = 3..6, both modes", worst,
                      "dl_meas", -1e-12, "higher"))
    robot = load_robot("seed000-hose")
    ec0 = get_model("ec", robot, alpha=0.0, theta_max=math.pi / 2)
    cc = get_model("cc", robot)
    rng = np.random.default_rng(0)
    dev = 0.0
    for _ in range(200):
        arcs = [Arc.from_angles(rng.uniform(0, math.pi / 2), rng.uniform(-math.pi, math.pi), ell)
                for ell in cc.geometry.lengths]
        dev = max(dev, float(np.max(np.abs(ec0.retractions(arcs) - cc.displacements_from_arcs(arcs)))))
    cases.append(case("alpha = 0 vs CC inverse kinematics, max |difference|", dev, "m", 1e-10, "lower"))
    rt = 0.0
    for name in ("seed001-tdcr", "seed000-hose", "opencr-ftdcr-v4"):
        model = get_model("cc", load_robot(name))
        for _ in range(100):
            bend = rng.uniform(-1.0, 1.0, 2 * len(model.geometry.lengths))
            u = model.geometry.displacements(bend)
            arcs, _ = model.arcs_from_displacements(u)
            rt = max(rt, float(np.max(np.abs(model.displacements_from_arcs(arcs) - u))))
    cases.append(case("CC displacements -> arcs -> displacements, max error", rt, "m", 1e-9, "lower"))
    return suite_result(SUITE, cases)
