"""``crp validate ec-comparison``: seed 000's experiment reproduced in simulation.

The seed000-hose is a Cosserat rod with a highly compressible backbone (axial modulus a tenth of
the bending one), driven as in the paper: its distal tendons (60/180/300 deg) bend the combined
1.2 m section, the proximal ones are paid out (slack). The tip is driven around a circle of
bending planes at constant pitch theta_max by three command sequences of tendon displacements:

1. CC inverse kinematics: dl_j = r theta cos(phi - t_j);
2. the EC model, dl = A(phi)^+ [1; 0; 2 alpha] dl_meas, with dl_meas *measured* on the simulated
   robot (midplane retraction reaching theta_max) and alpha tuned as the paper says: raised from
   0 until no tendon goes slack around the circle;
3. the product's planner: tension inverse statics with the tip *direction* as target and
   tension >= preload, its tensions turned into displacement commands by the model's tendon
   geometry and the tendon stiffness.

Every sequence is then played on the same simulated robot (Cosserat statics under displacement
control: tendon stiffness, slack) and scored: peak-to-peak tip pitch, tip-speed uniformity over
the circle (coefficient of variation of the tip step for equal steps in phi), smallest tension.

Independent reference: none in data. Every command set is played on the planner's own Cosserat
model of the hose, so the cases are the experiment's *ordering* in simulation, not a fidelity
claim. The paper's measured numbers (Figs. 5 and 7, IMU on the real hose: 27 deg peak-to-peak
pitch under kinematics, 9 deg under EC) are reported beside the simulated ones in
``paper_rows``; they are not targets.
"""

from __future__ import annotations

import math

import numpy as np

from planner.validation import case, suite_result
from robots.description import load_robot
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.ec import ec_retractions

SUITE = "ec-comparison"
SUMMARY = "Seed 000 in simulation: CC kinematics vs EC vs the planner on a compressible hose (pitch, speed, slack)"

THETA_MAX = math.radians(40.0)
PAY_OUT = -0.1          # m: proximal tendons let out far enough to stay slack
SLACK = 0.05            # N: below this a tendon is slack (the smooth slack law leaves 0.007 N at zero stretch)
PRELOAD = 1.0           # N: the planner's preload on the distal tendons


class HoseBench:
    """The simulated hose and the helpers the three methods share."""

    def __init__(self) -> None:
        self.robot = load_robot("seed000-hose")
        self.sim = get_model("cosserat", self.robot, actuation="displacement", gravity=False)
        self.distal = self.robot.tendons_of_section(1)
        self.proximal = self.robot.tendons_of_section(0)
        self.angles = np.array([self.robot.tendons[i].angle for i in self.distal])
        self.offset = self.robot.tendons[self.distal[0]].offset
        self.k = self.sim.problem().nominal_params()[self.sim.problem().P["k"]]

    def command(self, distal_dl: np.ndarray) -> np.ndarray:
        u = np.full(self.robot.n_tendons, PAY_OUT)
        u[self.distal] = distal_dl
        return u

    def play(self, distal_dl: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        """Simulate one displacement command: (tip pitch, bending plane, distal tensions, tip)."""
        shape = self.sim.forward(self.command(distal_dl))
        t = shape.tip_tangent
        tensions = np.array(shape.info["tensions"])[self.distal]
        return math.acos(min(1.0, t[2])), math.atan2(t[1], t[0]), tensions, shape.tip_position

    def score(self, commands: list[np.ndarray]) -> dict:
        """Play a command sequence around the circle; pitch spread, speed uniformity, tensions.
        ``pay_out_m``: the most negative commanded retraction (a tendon let out beyond its initial
        length, which the robot's spool cannot tension); ``slack_share``: the share of the circle
        with some distal tendon below the slack threshold in the simulation."""
        pitches, tensions, tips = [], [], []
        for dl in commands:
            pitch, _, tau, tip = self.play(dl)
            pitches.append(pitch)
            tensions.append(tau)
            tips.append(tip)
        tips = np.array(tips)
        steps = np.linalg.norm(np.diff(np.vstack([tips, tips[:1]]), axis=0), axis=1)
        tensions = np.array(tensions)
        slack = np.any(tensions < SLACK, axis=1)
        return {"pitch_p2p_deg": math.degrees(max(pitches) - min(pitches)),
                "pitch_mean_deg": math.degrees(float(np.mean(pitches))),
                "speed_cv_pct": 100 * float(np.std(steps) / np.mean(steps)),
                "min_tension_N": [float(max(v, 0.0)) for v in tensions.min(axis=0)],
                "pay_out_m": float(min(0.0, np.min(commands))),
                "slack_share": float(np.mean(slack)), "slack": bool(np.any(slack))}

    def measured_dl(self) -> float:
        """The paper's dl_meas: equal retraction of the two tendons beside a midplane (third at its
        initial length) that brings the simulated tip to theta_max. Bisection on the real model."""
        mid = 0.5 * (self.angles[0] + self.angles[2] - 2 * math.pi)  # midplane between 300 and 60 deg
        side = [j for j in range(3) if math.cos(self.angles[j] - mid) > 0.1]  # the two beside it
        lo, hi = 0.0, float(self.robot.displacement_bounds()[1][self.distal].min())
        for _ in range(40):
            x = 0.5 * (lo + hi)
            dl = np.zeros(3)
            dl[side] = x
            pitch = self.play(dl)[0]
            lo, hi = (x, hi) if pitch < THETA_MAX else (lo, x)
        return 0.5 * (lo + hi)


def _phis(count: int) -> np.ndarray:
    return np.linspace(0.0, 2 * math.pi, count, endpoint=False)


def run(progress_factory=None, quick: bool = False) -> dict:
    bench = HoseBench()
    phis = _phis(24 if quick else 72)
    r, th = bench.offset, bench.angles
    cc_cmd = [r * THETA_MAX * np.cos(phi - th) for phi in phis]
    cc = bench.score(cc_cmd)

    dl_meas = bench.measured_dl()
    # the paper's tuning: move around the circle and raise alpha from 0 while tendons go slack or
    # the tip slows down near tendon planes; here: the alpha in [0, 1] with the least slack, ties
    # broken by the most uniform tip speed (the two symptoms the paper names), never the pitch
    tuning = []
    for a in np.round(np.arange(0.0, 1.0001, 0.1), 2):
        trial = bench.score([ec_retractions(phi, 1.0, dl_meas, a, th) for phi in _phis(12)])
        tuning.append({"alpha": float(a), "slack_share": trial["slack_share"], "speed_cv_pct": trial["speed_cv_pct"],
                       "pitch_p2p_deg": trial["pitch_p2p_deg"]})
    alpha = min(tuning, key=lambda r: (round(r["slack_share"], 9), r["speed_cv_pct"]))["alpha"]
    ec = bench.score([ec_retractions(phi, 1.0, dl_meas, alpha, th) for phi in phis])
    ec1 = bench.score([ec_retractions(phi, 1.0, dl_meas, 1.0, th) for phi in phis])

    planner = get_model("cosserat", bench.robot, actuation="tension", gravity=False)
    lo = np.zeros(bench.robot.n_tendons)
    hi = np.zeros(bench.robot.n_tendons)
    lo[bench.distal], hi[bench.distal] = PRELOAD, 400.0
    commands, guess = [], None
    for phi in phis:
        d = [math.sin(THETA_MAX) * math.cos(phi), math.sin(THETA_MAX) * math.sin(phi), math.cos(THETA_MAX)]
        res = planner.inverse(TipTarget([0, 0, 0], free_axes=(0, 1, 2), direction=d), guess=guess, bounds=(lo, hi))
        guess = res.actuation
        tau = res.actuation
        commands.append((planner.tendon_displacements(tau) + tau / bench.k)[bench.distal])
    plan = bench.score(commands)
    straight = (planner.tendon_displacements(np.where(hi > 0, PRELOAD, 0.0))[bench.distal]
                + PRELOAD / bench.k[bench.distal])

    cases = [
        case("kinematics (CC IK): peak-to-peak tip pitch", cc["pitch_p2p_deg"], "deg", 0.0, "higher"),
        case("EC (tuned alpha): peak-to-peak tip pitch, below kinematics", ec["pitch_p2p_deg"], "deg",
             cc["pitch_p2p_deg"], "lower"),
        case("planner: peak-to-peak tip pitch, below EC", plan["pitch_p2p_deg"], "deg", ec["pitch_p2p_deg"], "lower"),
        case("planner: peak-to-peak tip pitch", plan["pitch_p2p_deg"], "deg", 1.0, "lower"),
        case("kinematics pays tendons out (most negative retraction)", cc["pay_out_m"], "m", 0.0, "lower"),
        case("kinematics goes slack: share of the circle with a slack tendon", cc["slack_share"], "1", 0.1, "higher"),
        case("EC alpha = 1: no tendon let out beyond its initial length", ec1["pay_out_m"], "m", -1e-9, "higher"),
        case("planner: smallest tension >= preload", min(plan["min_tension_N"]), "N", PRELOAD * 0.99, "higher"),
        case("planner: tip-speed variation below EC's", plan["speed_cv_pct"], "%", ec["speed_cv_pct"], "lower"),
    ]
    paper_rows = [
        {"quantity": "kinematics: peak-to-peak tip pitch", "paper_measured_deg": 27.0,
         "simulated_deg": cc["pitch_p2p_deg"], "source": "seed 000, Fig. 5 (IMU on the hose)"},
        {"quantity": "EC: peak-to-peak tip pitch", "paper_measured_deg": 9.0, "simulated_deg": ec["pitch_p2p_deg"],
         "source": "seed 000, Fig. 7 (IMU on the hose)"},
    ]
    return suite_result(SUITE, cases, paper_rows=paper_rows, theta_max_deg=math.degrees(THETA_MAX), dl_meas_m=dl_meas,
                        ec_alpha=float(alpha), alpha_tuning=tuning, kinematics=cc, ec=ec, ec_alpha_1=ec1, planner=plan,
                        preload={"ec_rule_straight_retraction_m": 2 / 3 * dl_meas,
                                 "planner_straight_retraction_m": float(np.mean(straight)),
                                 "planner_preload_N": PRELOAD,
                                 "note": "EC must pre-retract every tendon by 2/3 dl_meas to reach theta_max "
                                         "without slack; the model-based plan keeps every tendon at >= the preload "
                                         "it is given, which costs only the retraction listed"})
