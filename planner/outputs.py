"""The files a plan writes (``trajectory.{json,csv,png}``, optionally a ROS 2 bag) and the summary
that names them: one place shared by ``crp plan``, the local batch and the remote batch, so that
none of them imports another to reach the writers."""

from __future__ import annotations

from pathlib import Path

from planner.trajectory import Trajectory


def write_outputs(traj: Trajectory, out_dir: Path, bag: bool = False) -> dict:
    from planner.plots import plot_trajectory

    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"json": str(traj.write_json(out_dir / "trajectory.json")),
             "csv": str(traj.write_csv(out_dir / "trajectory.csv")),
             "plot": str(plot_trajectory(traj, out_dir / "trajectory.png"))}
    if bag:
        from planner.ros.export import write_trajectory_bag

        files["bag"] = write_trajectory_bag(traj, out_dir / "trajectory_bag", replace=True)["bag"]
    return files


def summarize(traj: Trajectory, files: dict) -> dict:
    cmd = traj.commanded
    return {
        "robot": traj.robot, "model": traj.model, "actuation": traj.actuation,
        "duration_s": traj.duration, "samples": len(traj.time), "checksum": traj.checksum(),
        "joint_names": traj.joint_names,
        "actuator_min": cmd.min(axis=0).tolist(), "actuator_max": cmd.max(axis=0).tolist(),
        "tracking_error_max_m": traj.meta.get("tracking_error_max_m"),
        "optimal_duration_s": traj.meta.get("optimal_duration_s"),
        "timings": traj.meta.get("timings", {}), "files": files,
    }
