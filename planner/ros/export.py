"""Plans, executions and recordings written as rosbag2 bags (topics in docs/ros.md).

* :func:`write_trajectory_bag`: a ``crp-trajectory/1`` as one ``trajectory_msgs/JointTrajectory``,
  the planned and predicted tip as ``nav_msgs/Path``, and the same samples as time series
  (``sensor_msgs/JointState`` commands, ``geometry_msgs/PointStamped`` tip) so plot panels show
  them over time;
* :func:`write_log_bag`: the executor log (``planner/execlog.py``) as setpoint/feedback
  ``JointState``, measured tip, mode changes, tick lateness and every event as JSON text, at the
  log's own (unix) time stamps: a plan and its execution open side by side in Foxglove;
* :func:`write_dataset_bag`: a ``crp-dataset/1`` recording as the bag a lab would record
  (actuators as ``JointState``, markers as ``PointStamped``, trial and label as ``std_msgs/String``
  state topics) plus the map that converts it back (:mod:`planner.datasets.rosbag`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from planner.ros import bag as rb
from planner.ros.bag import BagError, BagWriter

TRAJ = "/crp/trajectory"
LOG = "/crp/executor"
DATA = "/crp/data"


def _tip_rows(planned: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """The planned tip for display: free (NaN) axes take the predicted value."""
    planned = np.asarray(planned, dtype=float)
    predicted = np.asarray(predicted, dtype=float)
    return np.where(np.isfinite(planned), planned, np.nan_to_num(predicted))


def write_trajectory_bag(traj, path: str | Path, *, start_s: float = 0.0, storage: str = "mcap",
                         frame_id: str = "base", replace: bool = False) -> dict[str, Any]:
    """Write ``traj`` (a :class:`planner.trajectory.Trajectory`) as a bag at ``path``; returns the
    topics and message counts. Time stamps are ``start_s`` + ``time_from_start``."""
    t0 = rb.stamp_ns(start_s)
    times = [t0 + rb.stamp_ns(t) for t in traj.time]
    names = list(traj.joint_names)
    pos, vel, acc, eff = traj.positions, traj.velocities, traj.accelerations, traj.efforts
    point_type = rb.typestore().types["trajectory_msgs/msg/JointTrajectoryPoint"]
    f64 = rb._f64
    points = [point_type(positions=f64(None if pos is None else pos[k]),
                         velocities=f64(None if vel is None else vel[k]),
                         accelerations=f64(None if acc is None else acc[k]),
                         effort=f64(None if eff is None else eff[k]),
                         time_from_start=rb.duration_msg(traj.time[k])) for k in range(len(traj.time))]
    jt = rb.msg("trajectory_msgs/msg/JointTrajectory", header=rb.header(t0, frame_id), joint_names=names, points=points)
    predicted = np.nan_to_num(np.asarray(traj.tip_predicted, dtype=float))
    planned = _tip_rows(traj.tip_planned, traj.tip_predicted)
    info = rb.string(json.dumps({"robot": traj.robot, "model": traj.model, "actuation": traj.actuation,
                                 "checksum": traj.checksum(), "duration_s": traj.duration,
                                 "joint_names": names}, sort_keys=True))
    with BagWriter(path, storage=storage, replace=replace) as bag:
        bag.write(f"{TRAJ}/info", "std_msgs/msg/String", t0, info)
        bag.write(TRAJ, "trajectory_msgs/msg/JointTrajectory", t0, jt)
        bag.write(f"{TRAJ}/tip_predicted", "nav_msgs/msg/Path", t0, rb.nav_path(t0, times, predicted, frame_id))
        bag.write(f"{TRAJ}/tip_planned", "nav_msgs/msg/Path", t0, rb.nav_path(t0, times, planned, frame_id))
        for k, ns in enumerate(times):
            bag.write(f"{TRAJ}/joint_command", "sensor_msgs/msg/JointState", ns,
                      rb.joint_state(ns, names, None if pos is None else pos[k], None if vel is None else vel[k],
                                     None if eff is None else eff[k]))
            bag.write(f"{TRAJ}/tip", "geometry_msgs/msg/PointStamped", ns, rb.point_stamped(ns, predicted[k], frame_id))
    return {"bag": str(path), "storage": storage, "topics": dict(bag.counts)}


def write_log_bag(log_path: str | Path, out: str | Path, *, storage: str = "mcap", frame_id: str = "base",
                  replace: bool = False) -> dict[str, Any]:
    """Export an executor log (JSON Lines, CRC-checked: a corrupt middle line is an error) as a bag."""
    from planner.execlog import LogError, read_log

    log_path = Path(log_path)
    if not log_path.is_file():
        raise BagError(f"{log_path}: no such executor log")
    names: list[str] = []
    actuation = "displacement"
    counts = {"ticks": 0, "events": 0}
    first_t = last_t = None
    try:
        with BagWriter(out, storage=storage, replace=replace) as bag:
            for rec in read_log(log_path):
                ns = rb.stamp_ns(rec.get("t", 0.0))
                first_t = rec.get("t") if first_t is None else first_t
                last_t = rec.get("t", last_t)
                kind = rec.get("kind")
                if kind == "open":
                    adapter = rec.get("adapter") or {}
                    names = list(adapter.get("names") or [])
                    actuation = adapter.get("actuation") or actuation
                if kind == "tick":
                    counts["ticks"] += 1
                    for field, topic in (("sp", "setpoint"), ("fb", "feedback")):
                        values = rec.get(field)
                        if values is None:
                            continue
                        vals = rb.finite_or_nan(values)
                        joint = names if len(names) == len(vals) else [f"act_{i + 1}" for i in range(len(vals))]
                        effort = actuation == "tension"
                        bag.write(f"{LOG}/{topic}", "sensor_msgs/msg/JointState", ns,
                                  rb.joint_state(ns, joint, None if effort else vals, None, vals if effort else None))
                    if rec.get("tip") is not None:
                        bag.write(f"{LOG}/tip", "geometry_msgs/msg/PointStamped", ns,
                                  rb.point_stamped(ns, rb.finite_or_nan(rec["tip"]), frame_id))
                    if rec.get("late_us") is not None:
                        bag.write(f"{LOG}/late_us", "std_msgs/msg/Float64", ns, rb.msg("std_msgs/msg/Float64",
                                                                                        data=float(rec["late_us"])))
                    continue
                counts["events"] += 1
                if kind in ("mode", "open") and rec.get("mode"):
                    bag.write(f"{LOG}/mode", "std_msgs/msg/String", ns, rb.string(rec["mode"]))
                bag.write(f"{LOG}/events", "std_msgs/msg/String", ns,
                          rb.string(json.dumps({k: v for k, v in rec.items() if k != "crc"}, sort_keys=True)))
    except LogError as exc:
        raise BagError(str(exc)) from None
    duration = (last_t - first_t) if first_t is not None and last_t is not None else 0.0
    return {"bag": str(out), "storage": storage, "log": str(log_path), "actuation": actuation, "names": names,
            "duration_s": duration, **counts, "topics": dict(bag.counts)}


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(value)) if isinstance(value, float) else str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml(v)}" for k, v in value.items()) + "}"
    return json.dumps(str(value))


def dataset_map_toml(ds, actuator_topic: str, marker_topics: dict[str, str]) -> str:
    """The ``crp-bagmap/1`` that reads the bag :func:`write_dataset_bag` wrote back into ``ds``."""
    meta = ds.meta
    lines = ['format = "crp-bagmap/1"', f"robot = {_toml(meta.robot)}", f"actuation = {_toml(meta.actuation)}"]
    for key in ("name", "description", "source"):
        if getattr(meta, key):
            lines.append(f"{key} = {_toml(getattr(meta, key))}")
    if meta.provenance:
        lines.append(f"provenance = {_toml(meta.provenance)}")
    names = list(meta.actuators) or [f"act_{i + 1}" for i in range(ds.n_actuators)]
    lines += ["", "[actuators]", f"topic = {_toml(actuator_topic)}", 'field = "position"', f"names = {_toml(names)}",
              "", "[alignment]", f"reference = {_toml(meta.markers[0].name)}", "delay = 0.0",
              "", "[segments]", f'topic = "{DATA}/trial"', 'time = "trial"']
    if ds.label is not None:
        lines += ["", "[labels]", f'topic = "{DATA}/label"']
    for m in meta.markers:
        lines += ["", "[[markers]]", f"name = {_toml(m.name)}", f"topic = {_toml(marker_topics[m.name])}",
                  f"s = {_toml(float(m.s))}", f"offset = {_toml([float(v) for v in m.offset])}"]
    for tr in meta.trials:
        lines += ["", "[[trials]]", f"id = {_toml(tr.id)}"]
        for key in ("split", "pattern", "label", "description"):
            if getattr(tr, key):
                lines.append(f"{key} = {_toml(getattr(tr, key))}")
    return "\n".join(lines) + "\n"


def write_dataset_bag(ds, out: str | Path, *, storage: str = "mcap", gap_s: float = 1.0,
                      replace: bool = False) -> dict[str, Any]:
    """Write a ``crp-dataset/1`` recording as a bag plus ``<out>/crp-map.toml`` (the map that
    converts it back). Trials are laid end to end, ``gap_s`` apart; within a trial a sample's
    stamp is the trial start + its ``t`` (so the trial-relative times come back exactly)."""
    from planner.fileio import atomic_write_text

    if ds.loads is not None:
        raise BagError("bag export: datasets with load columns (load_fx..load_s) are not supported; "
                       "export a subset without loads")
    if ds.mount is not None and ds.meta.mounts:
        raise BagError("bag export: datasets with mounts are not supported yet (one mount per bag)")
    names = list(ds.meta.actuators) or [f"act_{i + 1}" for i in range(ds.n_actuators)]
    act_topic = f"{DATA}/actuators"
    marker_topics = {m.name: f"{DATA}/markers/{m.name}" for m in ds.meta.markers}
    order = ds.trial_order()
    cursor = 0
    counts: dict[str, int] = {}
    with BagWriter(out, storage=storage, replace=replace) as bag:
        label_now = None
        for tid in ds.trial_ids():
            rows = order[ds.trial[order] == tid]
            t = np.asarray(ds.t[rows], dtype=float)
            start = cursor + max(0, -rb.stamp_ns(float(t.min())))
            bag.write(f"{DATA}/trial", "std_msgs/msg/String", start, rb.string(tid))
            for i, k in zip(rows, t):
                ns = start + rb.stamp_ns(k)
                bag.write(act_topic, "sensor_msgs/msg/JointState", ns, rb.joint_state(ns, names, ds.act[i]))
                for m in ds.meta.markers:
                    bag.write(marker_topics[m.name], "geometry_msgs/msg/PointStamped", ns,
                              rb.point_stamped(ns, ds.markers[m.name][i]))
                if ds.label is not None and ds.label[i] != label_now:
                    label_now = ds.label[i]
                    bag.write(f"{DATA}/label", "std_msgs/msg/String", ns, rb.string(label_now or ""))
            cursor = start + rb.stamp_ns(float(t.max())) + rb.stamp_ns(gap_s)
        counts = dict(bag.counts)
    map_path = atomic_write_text(Path(out) / "crp-map.toml", dataset_map_toml(ds, act_topic, marker_topics))
    return {"bag": str(out), "storage": storage, "map": str(map_path), "samples": len(ds),
            "trials": len(ds.trial_ids()), "topics": counts}
