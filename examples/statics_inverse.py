"""Forward and inverse Cosserat statics of the seed 001 robot, with a tip load.

Run:  python examples/statics_inverse.py
"""

import numpy as np

from robots.description import load_robot
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.loads import Loads

robot = load_robot("seed001-tdcr")
model = get_model("cosserat", robot)              # shear + extension, gravity from the description

tensions = np.array([0.2, 2.5, 1.0, 0.2])         # N, tendons at 0/90/180/270 deg
shape = model.forward(tensions)
print("tip at", np.round(shape.tip_position * 1e3, 3), "mm; tendon displacements",
      np.round(np.array(shape.info["tendon_displacements"]) * 1e3, 3), "mm")

load = Loads.tip(robot.length, force=(0.0, -0.05, 0.0))  # 5 g hanging from the tip
print("with 50 mN at the tip:", np.round(model.tip(tensions, loads=load) * 1e3, 3), "mm")

target = TipTarget([-0.04, 0.04, 0.0], free_axes=(2,))  # x, y demanded, z left to the rod
result = model.inverse(target)
print(f"inverse: {result.status}, tensions {np.round(result.actuation, 4)} N, "
      f"tip error {result.tip_error:.1e} m, {result.stats['seconds'] * 1e3:.1f} ms")
