"""Plan the seed 001 circle with the Cosserat model from Python and inspect the result.

Run:  python examples/plan_circle.py
Writes out/example-circle/trajectory.{json,csv,png}.
"""

from pathlib import Path

from planner.outputs import write_outputs
from planner.pipeline import plan
from planner.request import PlanRequest

request = PlanRequest.from_dict({
    "robot": "seed001-tdcr",
    "path": {"type": "circle", "center": [-0.04, 0.04], "radius": 0.04},
    "duration": 20.0,
    "rate": 100.0,
    "limits": {"min_tension": 0.3},   # a stiffer preload than the description's 0.2 N
})
traj = plan(request)
files = write_outputs(traj, Path("out/example-circle"))

print(f"{traj.robot}: {traj.duration:.1f} s, {len(traj.time)} samples at {request.rate:g} Hz")
for i, name in enumerate(traj.joint_names):
    print(f"  {name}: tension {traj.efforts[:, i].min():.3f}..{traj.efforts[:, i].max():.3f} N, "
          f"displacement {traj.positions[:, i].min() * 1e3:+.2f}..{traj.positions[:, i].max() * 1e3:+.2f} mm")
print(f"  predicted tip within {traj.meta['tracking_error_max_m'] * 1e6:.2f} um of the path; "
      f"planned in {traj.meta['timings']['total_s']:.2f} s")
print(f"  files: {', '.join(files.values())}")
