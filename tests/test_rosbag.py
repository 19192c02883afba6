"""ROS 2 bags in and out with the real `rosbags` library: a lab-style recording (commands and
motion capture on separate clocks and rates) converted to crp-dataset/1 with a fitted delay;
plans and executor logs written as bags and read back with rosbags' own reader; the OpenCR
recording round-tripped through a bag to the same calibration numbers."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from planner.datasets.format import read_dataset
from planner.datasets.rosbag import convert_bag
from planner.ros.bag import BagError
from planner.ros.export import write_dataset_bag, write_trajectory_bag
from tests.conftest import crp_command

TS = get_typestore(Stores.ROS2_HUMBLE)
T0 = 1_700_000_000 * 10**9
DELAY = 0.08           # s: the markers lag the commands (a tracker pipeline)
JOINTS = ["t1", "t2", "t3", "t4"]


def commands(t):
    t = np.asarray(t, dtype=float)[..., None]
    f = np.array([0.3, 0.47, 0.21, 0.37])
    return 0.004 * np.sin(2 * np.pi * f * t + np.array([0.0, 1.0, 2.0, 0.5]))


def tip(u):
    """A smooth, nonlinear stand-in for the robot (m)."""
    return np.stack([10 * u[..., 0] - 5 * u[..., 1], 8 * u[..., 1] + 300 * u[..., 2] ** 2 + 2 * u[..., 3],
                     0.2 - 3 * u[..., 0] ** 2 - 2 * u[..., 3] ** 2], axis=-1)


def stamp(ns):
    return TS.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def hdr(ns, frame=""):
    return TS.types["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame)


def record_lab_bag(path: Path, storage=StoragePlugin.MCAP, actuator_type="JointState", seconds=10.0, noise=2e-4):
    """What a lab records: commands at 200 Hz (with one extra joint), mocap in mm at 120 Hz as
    PoseStamped, a second marker in a MarkerArray with two ids, and a trial topic."""
    rng = np.random.default_rng(1)
    JS = TS.types["sensor_msgs/msg/JointState"]
    F64 = TS.types["std_msgs/msg/Float64MultiArray"]
    Layout = TS.types["std_msgs/msg/MultiArrayLayout"]
    Pose = TS.types["geometry_msgs/msg/Pose"]
    Point = TS.types["geometry_msgs/msg/Point"]
    Quat = TS.types["geometry_msgs/msg/Quaternion"]
    PS = TS.types["geometry_msgs/msg/PoseStamped"]
    Marker = TS.types["visualization_msgs/msg/Marker"]
    MarkerArray = TS.types["visualization_msgs/msg/MarkerArray"]
    String = TS.types["std_msgs/msg/String"]
    with Writer(path, version=9, storage_plugin=storage) as w:
        if actuator_type == "JointState":
            cmd = w.add_connection("/tendons/command", JS.__msgtype__, typestore=TS)
        else:
            cmd = w.add_connection("/tendons/command", F64.__msgtype__, typestore=TS)
        mocap = w.add_connection("/mocap/tip", PS.__msgtype__, typestore=TS)
        arr = w.add_connection("/mocap/markers", MarkerArray.__msgtype__, typestore=TS)
        trial = w.add_connection("/experiment/trial", String.__msgtype__, typestore=TS)
        w.write(trial, T0, TS.serialize_cdr(String(data="circle-1"), String.__msgtype__))
        w.write(trial, T0 + int(seconds / 2 * 1e9), TS.serialize_cdr(String(data="circle-2"), String.__msgtype__))
        for t in np.arange(0, seconds, 1 / 200):
            ns = T0 + int(round(t * 1e9))
            u = commands(t)
            if actuator_type == "JointState":
                m = JS(header=hdr(ns), name=["gripper", *JOINTS], position=np.r_[0.5, u],
                       velocity=np.zeros(0), effort=np.zeros(0))
                w.write(cmd, ns + 300_000, TS.serialize_cdr(m, JS.__msgtype__))
            else:
                m = F64(layout=Layout(dim=[], data_offset=0), data=u * 1000.0)   # mm
                w.write(cmd, ns, TS.serialize_cdr(m, F64.__msgtype__))
        for t in np.arange(0.013, seconds, 1 / 120):
            ns = T0 + int(round(t * 1e9))
            p = tip(commands(t - DELAY)) + rng.normal(0, noise, 3)
            pose = Pose(position=Point(x=p[0] * 1e3, y=p[1] * 1e3, z=p[2] * 1e3),
                        orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0))
            w.write(mocap, ns + 2_000_000, TS.serialize_cdr(PS(header=hdr(ns, "mocap"), pose=pose), PS.__msgtype__))
            markers = []
            for mid, off in ((0, 0.05), (1, 0.0)):
                q = p * 0.5 + off
                markers.append(Marker(header=hdr(ns, "mocap"), ns="body", id=mid, type=2, action=0,
                                      pose=Pose(position=Point(x=q[0] * 1e3, y=q[1] * 1e3, z=q[2] * 1e3),
                                                orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)),
                                      scale=TS.types["geometry_msgs/msg/Vector3"](x=0.01, y=0.01, z=0.01),
                                      color=TS.types["std_msgs/msg/ColorRGBA"](r=1.0, g=0.0, b=0.0, a=1.0),
                                      lifetime=TS.types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                                      frame_locked=False, points=[], colors=[], texture_resource="",
                                      texture=TS.types["sensor_msgs/msg/CompressedImage"](
                                          header=hdr(0), format="", data=np.zeros(0, dtype=np.uint8)),
                                      uv_coordinates=[], text="", mesh_resource="",
                                      mesh_file=TS.types["visualization_msgs/msg/MeshFile"](
                                          filename="", data=np.zeros(0, dtype=np.uint8)),
                                      mesh_use_embedded_materials=False))
            w.write(arr, ns, TS.serialize_cdr(MarkerArray(markers=markers), MarkerArray.__msgtype__))
    return path


MAP = """format = "crp-bagmap/1"
robot = "seed001-tdcr"
actuation = "displacement"
name = "lab-circle"

[actuators]
topic = "/tendons/command"
names = ["t1", "t2", "t3", "t4"]
{act_extra}

[[markers]]
name = "tip"
topic = "/mocap/tip"
s = 0.2
scale = 0.001

[[markers]]
name = "mid"
topic = "/mocap/markers"
id = 1
s = 0.1
scale = 0.001

[segments]
topic = "/experiment/trial"

[[trials]]
id = "circle-1"
split = "train"

[[trials]]
id = "circle-2"
split = "val"
"""


def _marker_fields_ok():
    """The recorder fills the Marker fields of the Humble type store (texture/mesh included)."""
    return "texture" in TS.types["visualization_msgs/msg/Marker"].__dataclass_fields__


@pytest.fixture(scope="module")
def lab_bag(tmp_path_factory):
    if not _marker_fields_ok():
        pytest.skip("typestore Marker lacks the fields this recorder fills")
    root = tmp_path_factory.mktemp("lab")
    return record_lab_bag(root / "lab.bag", seconds=10.0)   # a rosbag2 directory named like a ROS 1 file: still read


@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_lab_bag_converts_with_the_delay_fitted(tmp_path, storage):
    if not _marker_fields_ok():
        pytest.skip("typestore Marker lacks the fields this recorder fills")
    bag = record_lab_bag(tmp_path / "bag", storage=storage, seconds=10.0)
    (tmp_path / "map.toml").write_text(MAP.format(act_extra=""))
    ds, report = convert_bag(bag, tmp_path / "map.toml", tmp_path / "ds")
    assert report["alignment"]["mode"] == "fit" and report["alignment"]["observable"]
    assert report["alignment"]["delay_s"] == pytest.approx(DELAY, abs=0.004)
    assert report["alignment"]["residual_at_delay_m"] < 0.2 * report["alignment"]["residual_at_zero_m"]
    assert ds.meta.actuators == tuple(JOINTS) and ds.n_actuators == 4
    assert [t.id for t in ds.meta.trials] == ["circle-1", "circle-2"]
    assert [t.split for t in ds.meta.trials] == ["train", "val"]
    # t counts from the bag start (header stamps, not receive times); each sample carries the
    # commands read `delay` earlier, linearly interpolated between the 200 Hz messages
    np.testing.assert_allclose(ds.act, commands(ds.t - report["alignment"]["delay_s"]), atol=1e-6)
    # marker samples before the first command + delay have no command: dropped, and said so
    assert ds.t[0] == pytest.approx(0.013 + 9 / 120, abs=1e-9) and report["dropped"] == 9 and report["warnings"]
    # the second marker (MarkerArray id 1, same stamps) is taken as recorded
    np.testing.assert_allclose(ds.markers["mid"], ds.markers["tip"] * 0.5, atol=1e-12)
    again = read_dataset(tmp_path / "ds")
    assert len(again) == len(ds) and again.meta.name == "lab-circle"


def test_a_delay_the_data_cannot_show_is_reported_as_such(tmp_path):
    if not _marker_fields_ok():
        pytest.skip("typestore Marker lacks the fields this recorder fills")
    bag = record_lab_bag(tmp_path / "bag", seconds=4.0)       # no pose revisited: any shift fits
    (tmp_path / "map.toml").write_text(MAP.format(act_extra=""))
    _, report = convert_bag(bag, tmp_path / "map.toml", tmp_path / "ds")
    assert report["alignment"]["observable"] is False
    assert any("delay poorly determined" in w for w in report["warnings"])


def test_float64_multiarray_commands_in_mm_and_a_given_delay(tmp_path):
    if not _marker_fields_ok():
        pytest.skip("typestore Marker lacks the fields this recorder fills")
    bag = record_lab_bag(tmp_path / "bag", actuator_type="F64", seconds=4.0, noise=0.0)
    text = MAP.format(act_extra="scale = 0.001").replace('[segments]\ntopic = "/experiment/trial"',
                                                         "[alignment]\ndelay = 0.08")
    text = text.split("[[trials]]")[0]
    (tmp_path / "map.toml").write_text(text)
    ds, report = convert_bag(bag, tmp_path / "map.toml", tmp_path / "ds")
    assert report["alignment"] == {"reference": "tip", "mode": "given", "delay_s": 0.08}
    np.testing.assert_allclose(ds.act, commands(ds.t - 0.08), atol=2e-6)     # 200 Hz linear interpolation
    assert ds.trial_ids() == ["run001"]


@pytest.mark.parametrize("edit, words", [
    (lambda m: m.replace('topic = "/mocap/tip"', 'topic = "/mocap/nope"'),
     ["marker 'tip' topic '/mocap/nope'", "not in the bag", "/mocap/tip (geometry_msgs/msg/PoseStamped)"]),
    (lambda m: m.replace('topic = "/tendons/command"', 'topic = "/experiment/trial"'),
     ["actuator topic '/experiment/trial' has type std_msgs/msg/String", "allowed: sensor_msgs/msg/JointState"]),
    (lambda m: m.replace('"t4"]', '"t9"]'), ["'t9' is not a joint of /tendons/command", "gripper, t1"]),
    (lambda m: m.replace("id = 1\n", ""), ["marker 'mid'", "marker ids [0, 1]; give 'id'"]),
    (lambda m: m.replace('name = "lab-circle"', 'name = "lab-circle"\ncolour = 3'),
     ["unknown key 'colour'", "allowed:"]),
    (lambda m: m.replace("[segments]", "[alignment]\ndelay = \"auto\"\n[segments]"),
     ["key 'delay': got 'auto'", "'fit' or seconds"]),
    (lambda m: m.replace('actuation = "displacement"', 'actuation = "angle"'), ["'actuation': got 'angle'", "tension"]),
])
def test_map_and_bag_errors_are_one_line_naming_the_field(tmp_path, lab_bag, edit, words, capsys):
    from planner.cli.main import main

    (tmp_path / "map.toml").write_text(edit(MAP.format(act_extra="")))
    code = main(["dataset", "convert", "--from-bag", str(lab_bag), "--map", str(tmp_path / "map.toml"),
                 str(tmp_path / "ds")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err


def test_cli_convert_json(tmp_path, lab_bag):
    (tmp_path / "map.toml").write_text(MAP.format(act_extra=""))
    proc = subprocess.run(crp_command() + ["dataset", "convert", "--from-bag", str(lab_bag), "--map",
                                           str(tmp_path / "map.toml"), str(tmp_path / "ds"), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["format"] == "crp-dataset/1" and data["trials"] == 2
    assert data["conversion"]["alignment"]["delay_s"] == pytest.approx(DELAY, abs=0.004)
    assert data["conversion"]["streams"]["actuators"]["rate_hz"] == pytest.approx(200, rel=1e-3)


# -- out: plans and executions ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_plan():
    from planner.pipeline import plan
    from planner.request import PlanRequest

    return plan(PlanRequest.from_dict({"robot": "seed001-tdcr", "model": "cc", "duration": 2.0, "waypoints": 21,
                                       "path": {"type": "circle", "center": [-0.01, 0.01], "radius": 0.01}}))


def read_all(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=TS) as reader:
        for conn, ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((ns, reader.deserialize(raw, conn.msgtype)))
    return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_trajectory_bag_reads_back_with_rosbags(tmp_path, small_plan, storage):
    traj = small_plan
    info = write_trajectory_bag(traj, tmp_path / "plan", storage=storage)
    assert info["topics"]["/crp/trajectory/joint_command"] == len(traj.time)
    msgs = read_all(tmp_path / "plan")
    (_, jt), = msgs["/crp/trajectory"]
    assert list(jt.joint_names) == traj.joint_names and len(jt.points) == len(traj.time)
    got = np.array([p.positions for p in jt.points])
    np.testing.assert_array_equal(got, traj.positions)
    t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in jt.points])
    np.testing.assert_allclose(t, traj.time, atol=1e-9)
    (_, path), = msgs["/crp/trajectory/tip_predicted"]
    xyz = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path.poses])
    np.testing.assert_allclose(xyz, traj.tip_predicted, atol=1e-15)
    assert json.loads(msgs["/crp/trajectory/info"][0][1].data)["checksum"] == traj.checksum()
    times = [ns for ns, _ in msgs["/crp/trajectory/joint_command"]]
    assert times == sorted(times) and times[-1] - times[0] == round(traj.duration * 1e9)


def test_cli_plan_bag(tmp_path):
    proc = subprocess.run(crp_command() + ["plan", "--model", "cc", "--path", "line", "--start=0,0", "--end=0.02,0",
                                           "--waypoints", "11", "--out", str(tmp_path), "--bag", "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    bag = Path(data["files"]["bag"])
    assert bag == tmp_path / "trajectory_bag" and (bag / "metadata.yaml").is_file()
    assert len(read_all(bag)["/crp/trajectory/tip"]) == data["samples"]


def test_executor_log_exports_as_a_bag(tmp_path, small_plan):
    from planner.execlog import read_log
    from planner.executor.core import Executor, ExecutorConfig
    from planner.security import make_envelope
    from robots.adapters.sim import SimulatedAdapter
    from robots.description import load_robot

    robot = load_robot("seed001-tdcr")
    key = b"rosbag-test-key-0123456789abcdef"
    ex = Executor(robot, SimulatedAdapter(robot, "cc"), log_path=str(tmp_path / "x.log"), key=key,
                  config=ExecutorConfig(realtime=False))
    try:
        verdict = ex.submit(make_envelope(small_plan.to_dict(), key))
        ex.run_offline(lambda e: e.mode != "idle" or not verdict.get("accepted"), 5)
        assert verdict["accepted"], verdict
        future = ex.command("start")
        ex.run_offline(lambda e: future.done(), 10)
        ex.run_offline(lambda e: e.mode in ("idle", "fault"), 200000)
    finally:
        ex.close()
    ticks = [r for r in read_log(tmp_path / "x.log") if r["kind"] == "tick"]
    proc = subprocess.run(crp_command() + ["log", "export", str(tmp_path / "x.log"), "--bag", str(tmp_path / "run"),
                                           "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["ticks"] == len(ticks) and data["names"] == robot.tendon_names()
    msgs = read_all(tmp_path / "run")
    sp = np.array([m.position for _, m in msgs["/crp/executor/setpoint"]])
    np.testing.assert_array_equal(sp, np.array([r["sp"] for r in ticks]))
    modes = [m.data for _, m in msgs["/crp/executor/mode"]]
    assert "running" in modes and modes[-1] in ("idle", "ready")
    kinds = {json.loads(m.data)["kind"] for _, m in msgs["/crp/executor/events"]}
    assert {"open", "trajectory", "cmd", "shutdown"} <= kinds
    # an existing bag is never overwritten
    again = subprocess.run(crp_command() + ["log", "export", str(tmp_path / "x.log"), "--bag", str(tmp_path / "run")],
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "exists already" in again.stderr


def test_writer_refuses_an_existing_path(tmp_path, small_plan):
    (tmp_path / "b").mkdir()
    with pytest.raises(BagError, match="exists already"):
        write_trajectory_bag(small_plan, tmp_path / "b")


# -- the OpenCR recording through a bag ----------------------------------------------------------------
@pytest.fixture(scope="module")
def opencr_round_trip(tmp_path_factory):
    from planner.datasets.sources import converted
    from planner.shared import shared_path

    if not shared_path("data").is_dir():
        pytest.skip("reference data ../shared/data not found")
    ds = read_dataset(converted("opencr-v4"))
    root = tmp_path_factory.mktemp("opencr")
    info = write_dataset_bag(ds, root / "v4")
    back, report = convert_bag(root / "v4", None, root / "v4-back")      # the map inside the bag
    return ds, back, info, report


def test_opencr_round_trips_through_a_bag_exactly(opencr_round_trip):
    ds, back, info, report = opencr_round_trip
    order = ds.trial_order()
    assert len(back) == len(ds) == info["samples"] and report["dropped"] == 0
    assert list(back.trial) == list(ds.trial[order]) and list(back.label) == list(ds.label[order])
    np.testing.assert_array_equal(back.act, ds.act[order])
    np.testing.assert_array_equal(back.markers["tip"], ds.markers["tip"][order])
    np.testing.assert_allclose(back.t, ds.t[order], atol=1e-9)
    assert back.meta.trials == ds.meta.trials and back.meta.markers == ds.meta.markers
    assert back.meta.actuators == ds.meta.actuators and back.meta.robot == ds.meta.robot


def _calibrate(ds, nfev):
    from planner.fitting.calibrate import CalibrationOptions, calibrate, thin_train
    from robots.description import load_robot

    sub = ds.subset(thin_train(ds, 8))
    return calibrate(sub, load_robot("opencr-ftdcr-v4"), options=CalibrationOptions(max_nfev=nfev))


def test_opencr_bag_gives_the_same_calibration_numbers(opencr_round_trip):
    ds, back, _, _ = opencr_round_trip
    a, b = _calibrate(ds, 4), _calibrate(back, 4)
    for split in ("train", "val"):
        assert b.errors[split]["rms_mm"] == pytest.approx(a.errors[split]["rms_mm"], rel=1e-9)
        assert b.errors[split]["mean_mm"] == pytest.approx(a.errors[split]["mean_mm"], rel=1e-9)
    np.testing.assert_allclose(b.rotation, a.rotation, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_opencr_bag_gives_the_same_full_calibration(opencr_round_trip):
    from planner.fitting.calibrate import calibrate
    from robots.description import load_robot

    ds, back, _, _ = opencr_round_trip
    robot = load_robot("opencr-ftdcr-v4")
    a, b = calibrate(ds, robot), calibrate(back, robot)
    assert b.errors["val"]["rms_mm"] == pytest.approx(a.errors["val"]["rms_mm"], rel=1e-9)
    assert b.errors["val"]["mean_mm"] == pytest.approx(a.errors["val"]["mean_mm"], rel=1e-9)
