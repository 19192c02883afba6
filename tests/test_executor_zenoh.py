"""The executor daemon as its own process (`crp execute`) over real zenoh on loopback: signed
trajectories in, state out, commands, rejection on its own limits, kill -9 and restart, and a
serial device (fake microcontroller process on a pty) that stops answering."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from planner.auth import throwaway_keys
from planner.client import PlanClient, StateWatcher
from planner.execlog import read_log
from planner.pipeline import plan
from planner.request import PlanRequest
from planner.security import make_envelope
from planner.service.procs import free_port, start_executor

KEYS = throwaway_keys()
KEY = KEYS.trajectory_key
ROBOT = "seed001-tdcr"
CIRCLE = {"robot": ROBOT, "model": "cc", "path": {"type": "circle", "center": [-0.01, 0.01], "radius": 0.01},
          "duration": 2.0, "waypoints": 41}


@pytest.fixture(scope="module")
def circle():
    return plan(PlanRequest.from_dict(CIRCLE))


class Rig:
    """One executor process listening on loopback and a client session connected to it."""

    def __init__(self, tmp_path, executor_id="ex1", adapter="sim", extra=None):
        # A loaded 2-core CI machine can stall a tick by more than the default 50 ms; these tests
        # exercise other faults, so the stalled-loop guard is widened (tests/test_executor.py covers it).
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.log = str(tmp_path / f"{executor_id}.log")
        self.id = executor_id
        self.extra = extra or []
        self.adapter = adapter
        self.client = None
        self.proc = None
        self.start()

    def start(self):
        """(Re)start the executor, then connect a fresh client session to it."""
        if self.client is not None:
            self.client.close()
        self.proc = start_executor([], listen=[self.endpoint], log=self.log, executor_id=self.id,
                                   keys_dir=KEYS.directory, adapter=self.adapter,
                                   extra=["--state-every", "25", "--max-late", "1.0", *self.extra])
        assert self.proc.wait_stderr("ready:", 60), self.proc.stderr()
        self.client = PlanClient(connect=[self.endpoint], timeout_s=10, credentials=KEYS.operator)
        self.watch = StateWatcher(self.client, ROBOT, self.id)
        assert self.watch.wait_for(lambda m: True, 20), "no state message from the executor"

    def send(self, envelope, expect=("accepted", "rejected"), timeout_s=10):
        """Publish until the executor answers with an event about this envelope (discovery of
        the subscription can lag the first state message)."""
        for _ in range(5):
            mark = len(self.watch.messages)
            self.client.publish_trajectory(ROBOT, envelope)
            msg = self.watch.wait_for(lambda m: m.get("event") and m["event"]["type"] in expect
                                      and m["event"].get("id") == envelope.get("id")
                                      and self.watch.messages.index(m) >= mark, timeout_s / 5)
            if msg:
                return msg["event"]
        raise AssertionError(f"no {expect} event for {envelope.get('id')}: {self.proc.stderr()[-2000:]}")

    def close(self):
        self.watch.close()
        code = self.proc.stop() if self.proc.alive() else None
        self.client.close()
        return code


def test_executor_process_plays_signed_trajectories_and_refuses_others(tmp_path, circle):
    rig = Rig(tmp_path)
    try:
        assert rig.client.executors(ROBOT) == ["ex1"]
        unsigned = make_envelope(circle.to_dict(), None)
        event = rig.send(unsigned)
        assert event["type"] == "rejected" and event["reason"] == "unsigned"
        tampered = make_envelope(circle.to_dict(), KEY)
        tampered["trajectory"]["points"][10]["positions"][1] += 1e-4
        assert rig.send(tampered)["reason"] == "bad_signature"
        fast = plan(PlanRequest.from_dict({**CIRCLE, "duration": None,
                                           "limits": {"max_velocity": 0.05, "max_acceleration": 1.0}}))
        event = rig.send(make_envelope(fast.to_dict(), KEY))       # validly signed, beyond this robot's limits
        assert event["reason"] in ("rate", "acceleration") and "exceeds the limit" in event["message"]
        assert rig.client.command(ROBOT, "ex1", "status")["state"]["mode"] == "idle"
        good = make_envelope(circle.to_dict(), KEY)
        assert rig.send(good)["type"] == "accepted"
        answer = rig.client.command(ROBOT, "ex1", "start")
        assert answer["ok"], answer
        done = rig.watch.wait_for(lambda m: m.get("event") and m["event"]["type"] in ("completed", "fault"), 30)
        assert done and done["event"]["type"] == "completed", done
        assert rig.client.command(ROBOT, "ex1", "fly")["message"].startswith("command: got 'fly'")
    finally:
        assert rig.close() == 0
    records = list(read_log(rig.log))
    rejected = [r for r in records if r["kind"] == "rejected"]
    assert {r["reason"] for r in rejected} >= {"unsigned", "bad_signature"}
    moving = [r for r in records if r["kind"] == "tick" and r["mode"] == "running"]
    assert len(moving) > 900 and records[-1]["kind"] == "shutdown"
    played = np.array([r["sp"] for r in moving])
    assert np.allclose(played[-1], circle.commanded[-1], atol=1e-9)   # the accepted one, and only it, was played


def test_pause_resume_estop_over_zenoh(tmp_path, circle):
    rig = Rig(tmp_path, "ex2")
    try:
        rig.send(make_envelope(circle.to_dict(), KEY))
        rig.client.command(ROBOT, "ex2", "start")
        assert rig.watch.wait_for(lambda m: (m.get("progress") or 0) > 0.2, 20)
        assert rig.client.command(ROBOT, "ex2", "pause")["ok"]
        assert rig.watch.wait_for(lambda m: m["mode"] == "paused", 10)
        assert rig.client.command(ROBOT, "ex2", "resume")["ok"]
        assert rig.watch.wait_for(lambda m: m["mode"] == "running", 10)
        answer = rig.client.command(ROBOT, "ex2", "e-stop")
        assert answer["mode"] == "fault"
        state = rig.watch.wait_for(lambda m: m.get("fault") and m["fault"]["kind"] == "e-stop", 10)
        assert state["setpoint"] == state["fault"]["hold"]
        assert not rig.client.command(ROBOT, "ex2", "start")["ok"]
    finally:
        rig.close()


def test_sigkill_mid_trajectory_keeps_the_log_and_restarts_safe(tmp_path):
    # still running when killed, even on a loaded machine
    slow_circle = plan(PlanRequest.from_dict({**CIRCLE, "duration": 8.0}))
    rig = Rig(tmp_path, "ex3")
    try:
        rig.send(make_envelope(slow_circle.to_dict(), KEY))
        rig.client.command(ROBOT, "ex3", "start")
        state = rig.watch.wait_for(lambda m: (m.get("progress") or 0) > 0.2, 30)
        assert state and state["log"]["synced_seq"] > 0
        time.sleep(0.3)                                   # let the sync thread pass again
        synced = rig.watch.last["log"]["synced_seq"]
        rig.proc.kill()                                   # SIGKILL, mid-trajectory
        records = list(read_log(rig.log))                 # strict: every CRC, no gaps in seq
        assert records[-1]["seq"] >= synced and records[-1]["kind"] != "shutdown"
        assert records[-1]["kind"] == "tick" and records[-1]["mode"] == "running"
        rig.watch.close()
        rig.start()                                       # restart on the same log
        first = rig.watch.wait_for(lambda m: True, 10)
        assert first["mode"] == "idle" and first["recovered_from_crash"] and first["trajectory"] is None
        assert not rig.client.command(ROBOT, "ex3", "start")["ok"]   # nothing to resume by itself
    finally:
        rig.close()
    records = list(read_log(rig.log))
    opens = [r for r in records if r["kind"] == "open"]
    assert len(opens) == 2 and opens[1]["previous"]["clean_shutdown"] is False


def test_serial_device_that_stops_answering_mid_trajectory(tmp_path, circle):
    link = tmp_path / "tty"
    record = tmp_path / "device.txt"
    device = subprocess.Popen([sys.executable, "-m", "robots.adapters.fake_device", "--n", "4", "--link", str(link),
                               "--silent-after", "700", "--record", str(record)], stdout=subprocess.PIPE, text=True)
    try:
        assert device.stdout.readline().startswith("READY")
        rig = Rig(tmp_path, "ex4", adapter=f"serial:{link}")
        try:
            rig.send(make_envelope(circle.to_dict(), KEY))
            rig.client.command(ROBOT, "ex4", "start")
            state = rig.watch.wait_for(lambda m: m.get("fault") is not None, 30)
            assert state["fault"]["kind"] == "adapter" and "stopped answering" in state["fault"]["message"]
            assert state["mode"] == "fault" and 0 < state["fault"]["tau"] < 2.5
        finally:
            rig.close()
    finally:
        device.kill()
        device.wait()
    lines = record.read_text().splitlines()
    stops = [line for line in lines if line.startswith("STOP")]
    sets = [line for line in lines if line.startswith("SET")]
    assert stops, "the executor never told the device to stop"
    held = np.array([float(v) for v in stops[0].split()[1:]])
    last_set = np.array([float(v) for v in sets[-1].split()[2:]])
    assert np.allclose(held, last_set)                   # holds the last setpoint: no jump
    ticks = [r for r in read_log(rig.log) if r["kind"] == "tick"]
    assert ticks[-1]["fb"] is None and json.dumps(ticks[-1]["sp"]) == json.dumps(held.tolist())
