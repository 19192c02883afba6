"""``crp bench ros``: ROS 2 bag throughput. A lab-style recording (JointState commands at 200 Hz,
PoseStamped motion capture at 100 Hz, 2000 marker samples, 80 ms tracker delay) converted to
``crp-dataset/1`` with the delay fitted and with it given; a 20 s trajectory at 100 Hz written
as a bag. Baselines in the same run: reading the converted dataset back from its CSV (the
format's own reader) and writing the trajectory's JSON file. Targets (issue 19): convert 2000
samples <= 5 s; write the 20 s trajectory bag <= 1 s.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from planner.bench import bench_result, figure, ratio

BENCH = "ros"
SUMMARY = "rosbag2 in/out: 2000-sample recording -> crp-dataset/1 (delay fit), 20 s trajectory -> bag"
JOINTS = ["t1", "t2", "t3", "t4"]
MAP = """format = "crp-bagmap/1"
robot = "seed001-tdcr"
actuation = "displacement"
[actuators]
topic = "/tendons/command"
names = ["t1", "t2", "t3", "t4"]
[[markers]]
name = "tip"
topic = "/mocap/tip"
s = 0.2
scale = 0.001
[alignment]
delay = {delay}
"""


def _commands(t: np.ndarray) -> np.ndarray:
    f = np.array([0.3, 0.47, 0.21, 0.37])
    return 0.004 * np.sin(2 * np.pi * f * np.asarray(t)[..., None] + np.array([0.0, 1.0, 2.0, 0.5]))


def _tip(u: np.ndarray) -> np.ndarray:
    return np.stack([10 * u[..., 0] - 5 * u[..., 1], 8 * u[..., 1] + 300 * u[..., 2] ** 2 + 2 * u[..., 3],
                     0.2 - 3 * u[..., 0] ** 2 - 2 * u[..., 3] ** 2], axis=-1)


def write_lab_bag(path: Path, samples: int = 2000, marker_hz: float = 100.0, command_hz: float = 200.0,
                  delay_s: float = 0.08) -> Path:
    """A recording as a lab makes one (commands and mocap on separate topics and rates)."""
    from planner.ros import bag as rb

    rng = np.random.default_rng(0)
    seconds = samples / marker_hz
    t0 = 1_700_000_000 * 10**9
    with rb.BagWriter(path) as bag:
        for t in np.arange(0, seconds + 2 * delay_s, 1 / command_hz):
            ns = t0 + rb.stamp_ns(t)
            bag.write("/tendons/command", "sensor_msgs/msg/JointState", ns, rb.joint_state(ns, JOINTS, _commands(t)))
        for t in delay_s + 0.001 + np.arange(samples) / marker_hz:
            ns = t0 + rb.stamp_ns(t)
            p = _tip(_commands(t - delay_s)) + rng.normal(0, 2e-4, 3)
            bag.write("/mocap/tip", "geometry_msgs/msg/PoseStamped", ns, rb.pose_stamped(ns, p * 1e3))
    return path


def run(repeats: int | None = None, progress_factory=None) -> dict:
    from planner.datasets.format import read_dataset
    from planner.datasets.rosbag import convert_bag
    from planner.paths import preset_duration
    from planner.pipeline import plan
    from planner.request import PlanRequest
    from planner.ros.export import write_trajectory_bag

    repeats = repeats or 5
    tmp = Path(tempfile.mkdtemp(prefix="crp-bench-ros-"))
    try:
        bag = write_lab_bag(tmp / "lab")
        (tmp / "fit.toml").write_text(MAP.format(delay='"fit"'))
        (tmp / "given.toml").write_text(MAP.format(delay="0.08"))
        fit, given, csv_read, delays = [], [], [], []
        samples = 0
        for k in range(repeats):
            t = time.perf_counter()
            ds, report = convert_bag(bag, tmp / "fit.toml", tmp / f"fit{k}")
            fit.append(time.perf_counter() - t)
            delays.append(report["alignment"]["delay_s"])
            samples = len(ds)
            t = time.perf_counter()
            convert_bag(bag, tmp / "given.toml", tmp / f"given{k}")
            given.append(time.perf_counter() - t)
            t = time.perf_counter()
            read_dataset(tmp / f"fit{k}")
            csv_read.append(time.perf_counter() - t)
        traj = plan(PlanRequest.from_dict({"robot": "seed001-tdcr", "model": "cc", "path": {"preset": "circle"},
                                           "duration": preset_duration("circle"), "rate": 100}))
        bag_w, json_w = [], []
        for k in range(repeats):
            t = time.perf_counter()
            write_trajectory_bag(traj, tmp / f"traj{k}")
            bag_w.append(time.perf_counter() - t)
            t = time.perf_counter()
            traj.write_json(tmp / f"traj{k}.json")
            json_w.append(time.perf_counter() - t)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    label = f"{samples}-sample bag"
    traj_label = f"{traj.duration:g} s trajectory at 100 Hz ({len(traj.time)} points)"
    figures = [figure(f"convert {label} -> crp-dataset/1, delay fitted", fit, "s"),
               figure(f"convert {label} -> crp-dataset/1, delay given", given, "s"),
               figure("baseline: read the converted dataset (CSV reader)", csv_read, "s"),
               figure(f"write {traj_label} as a bag (MCAP)", bag_w, "s"),
               figure(f"baseline: write {traj_label} as JSON", json_w, "s")]
    ratios = [ratio(f"convert {label}, delay fitted (s)", float(np.median(fit)), 5.0, better="lower"),
              ratio(f"write {traj_label} bag (s)", float(np.median(bag_w)), 1.0, better="lower"),
              ratio("convert (fit) / CSV read", float(np.median(fit) / np.median(csv_read))),
              ratio("bag write / JSON write", float(np.median(bag_w) / np.median(json_w))),
              ratio("fitted delay error (ms), true 80 ms", abs(float(np.median(delays)) - 0.08) * 1e3, 2.0,
                    better="lower")]
    return bench_result(BENCH, figures, ratios)
