"""The Dynamixel adapter through the real dynamixel-sdk against a protocol-2.0 servo emulator on a
pseudo-terminal (packet format, byte stuffing, CRC, control table): servo-id -> tendon map and
drum radius from the description, position and current control, sync write/read each tick,
hardware faults and silence turned into a safe stop with torque off, the executor playing a
trajectory through it, and `crp execute --adapter dynamixel:PTY` as a process."""

import os
import struct
import subprocess
import sys

import numpy as np
import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

from planner.fitting.output import description_to_toml
from robots.adapters import AdapterFault, open_adapter
from robots.adapters.dynamixel import DynamixelAdapter
from robots.adapters.dynamixel_emulator import ADDR, DynamixelEmulator, crc16, packet, stuff, unstuff
from robots.description import load_robot
from robots.errors import ModelInputError

IDS = [7, 3, 12, 5]          # deliberately not 1..4: the map comes from the description
RADIUS = 0.01                # m
KT = 1.5                     # N m / A
LATENCY_MS = 50.0            # answers time out after 102 ms: a loaded CI machine can stall a process 34 ms


def robot_file(tmp_path, *, actuation="displacement", reverse=(), ids=IDS, drive=None, name="seed001-tdcr"):
    """seed001-tdcr with a Dynamixel drive: servo ids per tendon and a [drive] table."""
    raw = dict(load_robot("seed001-tdcr").raw)
    raw["name"] = name
    raw["tendons"] = [dict(t, servo_id=sid, servo_reverse=i in reverse)
                      for i, (t, sid) in enumerate(zip(raw["tendons"], ids))]
    raw["drive"] = {**raw["drive"], "drum_radius": RADIUS, "torque_constant": KT, "latency_timer_ms": LATENCY_MS,
                    **(drive or {})}
    raw["actuation"] = {"mode": actuation}
    path = tmp_path / f"{name}.toml"
    path.write_text(description_to_toml(raw, ["seed001-tdcr driven by Dynamixel servos (test)"]))
    return path


@pytest.fixture
def bus():
    emu = DynamixelEmulator(IDS)
    emu.start()
    try:
        yield emu
    finally:
        emu.close()


def test_emulator_crc_and_stuffing_match_the_sdk():
    ph = PacketHandler(2.0)
    rng = np.random.default_rng(3)
    for n in (1, 7, 40, 200):
        data = list(rng.integers(0, 256, n))
        assert crc16(bytes(data)) == ph.updateCRC(0, data, n)
    payload = b"\x03\x74\x00\xff\xff\xfd\x00"
    assert stuff(payload) == b"\x03\x74\x00\xff\xff\xfd\xfd\x00" and unstuff(stuff(payload)) == payload
    raw = packet(1, 0x55, b"\x00\xff\xff\xfd")
    assert crc16(raw[:-2]) == struct.unpack("<H", raw[-2:])[0]


def test_sdk_round_trips_values_that_need_stuffing(bus):
    port = PortHandler(bus.path)
    assert port.openPort()
    port.ser.timeout = 0.002     # as the adapter does: sleep in select, leave the emulator thread the GIL
    ph = PacketHandler(2.0)
    try:
        model, result, error = ph.ping(port, 3)
        assert result == COMM_SUCCESS and error == 0 and model == 1020
        value = 0x00FDFFFF                     # little-endian FF FF FD 00: stuffed both ways
        assert ph.write4ByteTxRx(port, 3, ADDR["goal_position"], value)[0] == COMM_SUCCESS
        got, result, _ = ph.read4ByteTxRx(port, 3, ADDR["goal_position"])
        assert result == COMM_SUCCESS and got == value
        # EEPROM is locked while torque is on: access error, as on the real servo
        ph.write1ByteTxRx(port, 3, ADDR["torque"], 1)
        result, error = ph.write1ByteTxRx(port, 3, ADDR["mode"], 0)
        assert result == COMM_SUCCESS and error == 7
        _, result, _ = ph.ping(port, 99)
        assert result != COMM_SUCCESS          # nobody there
    finally:
        port.closePort()


@pytest.mark.parametrize("fast", [False, True], ids=["sync-read", "fast-sync-read"])
def test_position_control_maps_servos_to_tendons_through_the_drum(tmp_path, bus, fast):
    robot = load_robot(robot_file(tmp_path, reverse=(1,), drive={"fast_sync_read": fast}))
    ad = open_adapter(f"dynamixel:{bus.path}", robot)
    assert isinstance(ad, DynamixelAdapter) and ad.actuation == "displacement" and ad.control == "position"
    first = ad.connect()
    try:
        np.testing.assert_array_equal(first.actuators, 0.0)         # zero_position 2048 = no displacement
        assert all(s.torque for s in bus.servos.values())
        step = 2 * np.pi * RADIUS / 4096                             # one tick of tendon
        sp = np.array([0.002, 0.002, -0.001, 0.0005])
        ad.send(0, sp)
        fb = ad.read()
        assert fb.seq == 0
        np.testing.assert_allclose(fb.actuators, sp, atol=step / 2 + 1e-12)
        ticks = {sid: bus.servos[sid].get("goal_position", 4, signed=True) for sid in IDS}
        expect = 2048 + np.rint(sp / RADIUS * 4096 / (2 * np.pi) * np.array([1, -1, 1, 1]))
        assert [ticks[sid] for sid in IDS] == expect.astype(int).tolist()    # tendon_2 reversed, ids as described
        assert bus.sync_writes >= 1
        describe = ad.describe()
        assert describe["servo_ids"] == IDS and describe["models"] == {sid: 1020 for sid in IDS}
    finally:
        ad.stop(ad.read().actuators)
        ad.close()
    assert [e for e in bus.events if e[0] == "torque"][-4:] == [("torque", sid, 0) for sid in IDS]


def test_current_control_sets_the_mode_and_commands_tensions(tmp_path, bus):
    robot = load_robot(robot_file(tmp_path, actuation="tension"))
    ad = DynamixelAdapter(bus.path, robot)
    assert ad.control == "current" and ad.actuation == "tension"
    ad.connect()
    try:
        assert all(s.table[ADDR["mode"]] == 0 for s in bus.servos.values())   # set with torque off first
        tensions = np.array([2.0, 0.5, 1.0, 3.0])
        ad.send(4, tensions)
        fb = ad.read()
        unit = 0.00269 * KT / RADIUS                                  # N per current unit
        np.testing.assert_allclose(fb.actuators, tensions, atol=unit / 2)
        assert bus.servos[IDS[0]].get("goal_current", 2, signed=True) == round(2.0 * RADIUS / KT / 0.00269)
    finally:
        ad.close()


@pytest.mark.parametrize("fast", [False, True], ids=["sync-read", "fast-sync-read"])
def test_hardware_error_is_a_fault_naming_servo_and_tendon_then_torque_off(tmp_path, fast):
    emu = DynamixelEmulator(IDS, overload_after=6, fault_id=12)   # connect writes the hold goals once
    emu.start()
    robot = load_robot(robot_file(tmp_path, drive={"fast_sync_read": fast}))
    ad = DynamixelAdapter(emu.path, robot)
    try:
        ad.connect()
        for k in range(5):
            ad.send(k, np.zeros(4))
            ad.read()
        ad.send(5, np.zeros(4))
        with pytest.raises(AdapterFault,
                           match=r"servo 12 \(tendon_3\): hardware error: overload \(during (fast )?sync read"):
            ad.read()
        ad.stop(np.zeros(4))                                          # what the executor does next
        assert all(not s.torque for s in emu.servos.values())
    finally:
        ad.close()
        emu.close()


def test_silent_bus_is_a_fault(tmp_path):
    emu = DynamixelEmulator(IDS, silent_after=40)
    emu.start()
    ad = DynamixelAdapter(emu.path, load_robot(robot_file(tmp_path)))
    try:
        ad.connect()
        with pytest.raises(AdapterFault, match="no answer to sync read"):
            for k in range(100):
                ad.send(k, np.zeros(4))
                ad.read()
    finally:
        ad.close()
        emu.close()


def test_connect_refuses_missing_servos_and_servos_in_error(tmp_path):
    robot = load_robot(robot_file(tmp_path))
    emu = DynamixelEmulator(IDS[:3])
    emu.start()
    try:
        with pytest.raises(AdapterFault, match=r"servo 5 \(tendon_4\) does not answer ping"):
            DynamixelAdapter(emu.path, robot).connect()
    finally:
        emu.close()
    emu = DynamixelEmulator(IDS)
    emu.servos[3].table[ADDR["hw_error"]] = 0x04
    emu.start()
    try:
        with pytest.raises(AdapterFault, match=r"servo 3 \(tendon_2\) is in hardware error \(overheating\)"):
            DynamixelAdapter(emu.path, robot).connect()
    finally:
        emu.close()
    with pytest.raises(AdapterFault, match="cannot open"):
        DynamixelAdapter(str(tmp_path / "no-such-tty"), robot).connect()


def test_description_errors_are_one_line_user_errors(tmp_path):
    plain = load_robot("seed001-tdcr")
    with pytest.raises(ModelInputError, match="tendon 'tendon_1' of robot 'seed001-tdcr' has no servo_id"):
        open_adapter("dynamixel:/dev/null", plain)
    with pytest.raises(ModelInputError, match="give the port"):
        open_adapter("dynamixel", plain)
    raw = dict(plain.raw)
    raw["tendons"] = [dict(t, servo_id=1) for t in raw["tendons"]]
    (tmp_path / "dup.toml").write_text(description_to_toml(raw, ["dup"]))
    with pytest.raises(Exception, match=r"servo_id values must be unique, got \[1, 1, 1, 1\]"):
        load_robot(tmp_path / "dup.toml")
    no_kt = load_robot(robot_file(tmp_path, actuation="tension", drive={"torque_constant": None}, name="nokt"))
    with pytest.raises(ModelInputError, match="torque_constant"):
        DynamixelAdapter("/dev/null", no_kt)


def bus_process(tmp_path, name, *args):
    """The servo bus in its own process (as real servos are: they need no host CPU), its torque
    changes and faults appended to a record file."""
    link, record = tmp_path / f"{name}.tty", tmp_path / f"{name}.txt"
    proc = subprocess.Popen([sys.executable, "-m", "robots.adapters.dynamixel_emulator",
                             "--ids", ",".join(map(str, IDS)), "--link", str(link), "--record", str(record), *args],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().startswith("READY")
    return proc, link, record


def final_torque(record) -> dict[int, int]:
    torque = {sid: 0 for sid in IDS}
    for what, sid, value in (e.split(":") for e in record.read_text().split()):
        torque[int(sid)] = int(value) if what == "torque" else 0        # an overload drops torque too
    return torque


def test_executor_plays_a_trajectory_through_the_servos_and_stops_safely_on_fault(tmp_path):
    from planner.execlog import read_log
    from planner.executor.core import Executor, ExecutorConfig
    from planner.pipeline import plan
    from planner.request import PlanRequest
    from planner.security import make_envelope

    key = b"dynamixel-test-key-0123456789abcd"
    robot = load_robot(robot_file(tmp_path))
    traj = plan(PlanRequest.from_dict({"robot": "seed001-tdcr", "model": "cc", "duration": 1.0, "waypoints": 21,
                                       "path": {"type": "circle", "center": [-0.005, 0.005], "radius": 0.005}}))
    for name, bus_args in (("ok", ()), ("fault", ("--overload-after", "200", "--fault-id", "3"))):
        bus, link, record = bus_process(tmp_path, name, *bus_args)
        ex = None
        try:
            ex = Executor(robot, DynamixelAdapter(str(link), robot), log_path=str(tmp_path / f"{name}.log"), key=key,
                          config=ExecutorConfig(realtime=False))
            verdict = ex.submit(make_envelope(traj.to_dict(), key))
            ex.run_offline(lambda e: e.mode != "idle" or not verdict.get("accepted"), 5)
            assert verdict["accepted"], verdict
            future = ex.command("start")
            ex.run_offline(lambda e: future.done(), 10)
            ex.run_offline(lambda e: e.mode in ("idle", "fault"), 200000)
            ticks = [r for r in read_log(ex.log.path) if r["kind"] == "tick" and r["fb"] is not None]
            if name == "ok":
                assert ex.mode == "idle" and ex.fault is None and len(ticks) > 500, ex.fault
                fb, sp = np.array([t["fb"] for t in ticks]), np.array([t["sp"] for t in ticks])
                assert np.max(np.abs(fb - sp)) <= np.pi * RADIUS / 4096 + 1e-12     # within half a tick
                assert np.max(np.abs(sp)) > 5e-4                                       # it moved (0.7 mm)
            else:
                assert ex.mode == "fault" and ex.fault["kind"] == "adapter"
                assert "servo 3 (tendon_2): hardware error: overload" in ex.fault["message"]
                assert ex.adapter.torque_confirmed_off is True
                assert final_torque(record) == {sid: 0 for sid in IDS}                  # torque off on fault
        finally:
            if ex is not None:
                ex.close()
            bus.kill()
            bus.wait()


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")
def test_crp_execute_with_the_dynamixel_adapter_faults_safely(tmp_path):
    """`crp execute --adapter dynamixel:PTY` as its own process, the servo bus in another:
    the robot's servos overload mid-trajectory; the executor stops in fault and the bus ends with
    every servo's torque off."""
    from planner.auth import throwaway_keys
    from planner.client import PlanClient, StateWatcher
    from planner.pipeline import plan
    from planner.request import PlanRequest
    from planner.security import make_envelope
    from planner.service.procs import free_port, start_executor

    keys = throwaway_keys()
    robot = robot_file(tmp_path)
    bus, link, record = bus_process(tmp_path, "bus", "--overload-after", "400", "--fault-id", "12")
    proc = client = watch = None
    try:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        proc = start_executor([], listen=[endpoint], log=str(tmp_path / "ex.log"), executor_id="dx1",
                              keys_dir=keys.directory, robot=str(robot), adapter=f"dynamixel:{link}",
                              extra=["--state-every", "25", "--max-late", "1.0"])
        assert proc.wait_stderr("ready:", 60), proc.stderr()
        client = PlanClient(connect=[endpoint], timeout_s=10, credentials=keys.operator)
        watch = StateWatcher(client, "seed001-tdcr", "dx1")
        assert watch.wait_for(lambda m: True, 20), "no state from the executor"
        traj = plan(PlanRequest.from_dict({"robot": "seed001-tdcr", "model": "cc", "duration": 2.0, "waypoints": 21,
                                           "path": {"type": "circle", "center": [-0.005, 0.005], "radius": 0.005}}))
        envelope = make_envelope(traj.to_dict(), keys.trajectory_key)
        for _ in range(5):
            client.publish_trajectory("seed001-tdcr", envelope)
            if watch.wait_for(lambda m: (m.get("event") or {}).get("type") == "accepted", 2):
                break
        client.command("seed001-tdcr", "dx1", "start")
        state = watch.wait_for(lambda m: m.get("fault") is not None, 30)
        assert state and state["mode"] == "fault"
        assert "servo 12 (tendon_3): hardware error: overload" in state["fault"]["message"]
    finally:
        if watch is not None:
            watch.close()
        if proc is not None:
            proc.stop()
        if client is not None:
            client.close()
        bus.kill()
        bus.wait()
    events = [e.split(":") for e in record.read_text().split()]
    assert final_torque(record) == {sid: 0 for sid in IDS}
    overload = events.index(["overload", "12", "32"])
    assert {int(sid) for what, sid, value in events[overload:] if what == "torque" and value == "0"} == {7, 3, 5}
