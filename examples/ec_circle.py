"""EC tendon retractions around a circle of bending planes for the seed000-hose distal section.

Prints, for bending planes every 30 deg at the full pitch envelope, the retraction of each of the
three distal tendons (at 60/180/300 deg) under CC kinematics (alpha = 0) and under the EC model
with alpha = 1. Kinematics pays tendons out (negative values: slack on the robot); EC never does.

Run:  python examples/ec_circle.py
"""

import math

import numpy as np

from robots.description import load_robot
from robots.models.ec import ec_retractions, straight_preload_fraction

robot = load_robot("seed000-hose")
distal = robot.tendons_of_section(1)
angles = [robot.tendons[i].angle for i in distal]
offset = robot.tendons[distal[0]].offset
theta_max = math.radians(60.0)
dl_meas = len(distal) * offset * theta_max / 2  # the EC scale that makes alpha = 0 equal to CC

print(f"{robot.name}: distal tendons at {[round(math.degrees(a)) for a in angles]} deg, "
      f"theta_max = {math.degrees(theta_max):.0f} deg, dl_meas = {dl_meas * 1e3:.1f} mm")
print(f"straight preload (EC, alpha = 1): {straight_preload_fraction(3) * dl_meas * 1e3:.1f} mm on every tendon\n")
print(f"{'phi [deg]':>9} | {'CC (alpha = 0) retraction [mm]':^32} | {'EC (alpha = 1) retraction [mm]':^32}")
for phi_deg in range(0, 361, 30):
    phi = math.radians(phi_deg)
    cc = ec_retractions(phi, 1.0, dl_meas, 0.0, angles) * 1e3
    ec = ec_retractions(phi, 1.0, dl_meas, 1.0, angles) * 1e3
    fmt = lambda v: " ".join(f"{x:9.2f}" for x in v)  # noqa: E731
    print(f"{phi_deg:9d} | {fmt(cc):32s} | {fmt(ec):32s}")
smallest = [min(np.min(ec_retractions(math.radians(p), 1, dl_meas, model, angles)) for p in range(360))
            for model in (0, 1)]
print(f"\nsmallest retraction: CC {smallest[0] * 1e3:.2f} mm, EC {smallest[1] * 1e3:.2f} mm")
