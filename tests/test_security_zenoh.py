"""The attacks of an unauthenticated client on a real deployment, on loopback: a router process,
`crp serve` and `crp execute` processes behind it, the operator and an attacker as two client
sessions in this process (multicast scouting off). The attacker follows docs/service.md and holds
no private key (the independent reference: the attack sequences reported against the service).

Each test passes alone (``-k``): the shared rig is brought back to idle before each one."""

import json
import time

import pytest

from planner.auth import Credentials, throwaway_keys
from planner.client import PlanClient, StateWatcher
from planner.errors import PlanningError
from planner.execlog import read_log
from planner.service import keys
from planner.service.procs import free_port, start_executor, start_router, start_service

ROBOT = "seed001-tdcr"
KEYS = throwaway_keys()
CIRCLE = {"robot": ROBOT, "model": "cc", "path": {"type": "circle", "center": [-0.01, 0.01], "radius": 0.01},
          "duration": 3.0, "waypoints": 41}


class Deployment:
    def __init__(self, tmp, executor_id="ex1", service=True, extra=()):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.id = executor_id
        self.log = str(tmp / f"{executor_id}.log")
        self.router = start_router(self.endpoint)
        assert self.router.wait_stderr("router ready", 60), self.router.stderr()
        self.service = start_service([], connect=[self.endpoint], keys_dir=KEYS.directory,
                                     extra=["--time-limit", "20"]) if service else None
        self.executor = start_executor([self.endpoint], log=self.log, executor_id=executor_id, keys_dir=KEYS.directory,
                                       extra=["--state-every", "10", "--max-late", "1.0", *extra])
        assert self.executor.wait_stderr("ready:", 90), self.executor.stderr()
        if self.service is not None:
            assert self.service.wait_stderr("ready:", 120), self.service.stderr()
        self.operator = PlanClient(connect=[self.endpoint], timeout_s=30, credentials=KEYS.operator)
        self.attacker = PlanClient(connect=[self.endpoint], timeout_s=10, credentials=Credentials())
        self.watch = StateWatcher(self.operator, ROBOT, executor_id)
        assert self.watch.wait_for(lambda m: True, 20), "no state from the executor"
        if self.service is not None:
            self.operator.wait_for_service(ROBOT, 60)

    def command(self, name, client=None):
        return (client or self.operator).command(ROBOT, self.id, name)

    def to_idle(self):
        mode = self.command("status")["state"]["mode"]
        if mode == "fault":
            self.command("reset")
        elif mode != "idle":
            self.command("stop")
        assert self.watch.wait_for(lambda m: m["mode"] == "idle", 10), self.watch.last

    def deliver(self, request=CIRCLE):
        reply = self.operator.plan(request, publish=True)
        assert reply.data["published"], reply.data["delivery"]
        return reply

    def records(self, kind):
        return [r for r in read_log(self.log) if r["kind"] == kind]

    def close(self):
        self.watch.close()
        for client in (self.operator, self.attacker):
            client.close()
        for proc in (self.executor, self.service, self.router):
            if proc is not None:
                proc.stop()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    dep = Deployment(tmp_path_factory.mktemp("deployment"))
    try:
        yield dep
    finally:
        dep.close()


@pytest.fixture
def idle(rig):
    rig.to_idle()
    return rig


def test_published_means_received_and_validated_by_that_executor(idle):
    reply = idle.deliver()
    delivery = reply.data["delivery"]
    assert delivery["accepted"] and delivery["executor"] == "ex1" and delivery["checksum"] == reply.checksum
    assert reply.envelope["executor"] == "ex1"          # the signature names the one executor that may play it
    state = idle.command("status")["state"]
    assert state["mode"] == "ready" and state["trajectory"]["id"] == reply.id


def test_an_attacker_cannot_publish_start_reset_or_replay(idle):
    with pytest.raises(PlanningError) as err:
        idle.attacker.plan(CIRCLE, publish=True)
    assert err.value.code == "unauthorized"
    anonymous = idle.attacker.plan(CIRCLE)                # planning is open; signing is not
    assert anonymous.envelope is None and not anonymous.data["signed"]
    reply = idle.deliver()
    for name in ("start", "reset", "stop"):
        answer = idle.command(name, idle.attacker)
        assert not answer["ok"] and answer["reason"] == "unauthenticated", answer
    assert idle.command("status")["state"]["mode"] == "ready"
    assert idle.command("start")["ok"]
    assert idle.command("e-stop")["mode"] == "fault"
    assert idle.command("reset", idle.attacker)["reason"] == "unauthenticated"   # e-stop -> reset by anyone: no
    assert idle.command("status")["state"]["mode"] == "fault"
    idle.command("reset")
    # the captured envelope, republished by the attacker on both ways in
    idle.attacker.publish_trajectory(ROBOT, reply.envelope)
    verdict = idle.attacker.deliver(ROBOT, "ex1", reply.envelope)
    assert not verdict["accepted"] and verdict["reason"] == "replay", verdict
    assert idle.command("status")["state"]["mode"] == "idle"
    refused = idle.records("refused")
    assert {r["by"] for r in refused} == {"anonymous"} and {r["command"] for r in refused} >= {"start", "reset", "stop"}


def test_forged_state_messages_are_dropped_by_the_operator(idle):
    before = idle.watch.dropped
    forged = {"format": "crp-executor-state/1", "executor": "ex1", "robot": ROBOT, "k": 10 ** 9, "mode": "idle",
              "boot": "x", "t": time.time(), "event": None}
    for _ in range(5):
        idle.attacker.session.put(keys.executor_state_key(ROBOT, "ex1"), json.dumps(forged).encode())
        time.sleep(0.05)
    time.sleep(0.3)
    assert idle.watch.dropped >= before + 5
    assert not any(m.get("boot") == "x" for m in idle.watch.messages)


def test_12_and_17_mb_messages_during_a_run_do_not_stall_or_fault_the_loop(idle):
    idle.deliver()
    mark = len(idle.watch.messages)
    assert idle.command("start")["ok"]
    assert idle.watch.wait_for(lambda m: m["mode"] == "running", 10)
    # 12 MB: refused by the executor from its size alone (cap 8 MiB), with a record in the log;
    # 17 MB: the same, or dropped by zenoh's transport cap (twice the executor's) while it arrives
    refusable, huge = (b"[" + b"1," * (n << 19) + b"1]" for n in (12, 17))   # valid-looking JSON
    for _ in range(3):
        idle.attacker.session.put(keys.trajectory_key(ROBOT), refusable)   # zenoh may drop some (congestion)
        assert idle.attacker.deliver(ROBOT, "ex1", refusable)["reason"] == "too_large"
        idle.attacker.session.put(keys.trajectory_key(ROBOT), huge)
        try:
            verdict = idle.attacker.deliver(ROBOT, "ex1", huge, timeout_s=2.0)
            assert verdict.get("reason") == "too_large", verdict
        except PlanningError as exc:
            assert exc.code == "delivery_failed"      # dropped by zenoh's transport cap (direct peer links)
    done = idle.watch.wait_for(lambda m: m.get("event") and m["event"]["type"] in ("completed", "fault")
                               and idle.watch.messages.index(m) >= mark, 60)
    assert done and done["event"]["type"] == "completed", done
    too_large = [r for r in idle.records("rejected") if r["reason"] == "too_large"]
    assert len(too_large) >= 3
    assert idle.command("status")["ok"]          # the link survived


def test_a_queued_request_is_answered_at_its_limit_not_behind_a_long_one(idle):
    import threading

    long_result = {}

    def long_request():
        heavy = {**CIRCLE, "waypoints": 20000, "duration": 20, "rate": 1000}
        try:
            idle.operator.plan(heavy, time_limit_s=6)
        except PlanningError as exc:
            long_result["code"] = exc.code
        long_result["t"] = time.monotonic()

    thread = threading.Thread(target=long_request)
    thread.start()
    time.sleep(0.5)
    t0 = time.monotonic()
    with pytest.raises(PlanningError) as err:
        idle.attacker.plan({**CIRCLE, "duration": 1.0}, time_limit_s=1)
    answered = time.monotonic()
    thread.join()
    assert err.value.code == "timed_out" and "queue" in str(err.value)
    assert answered < long_result["t"], (answered - t0, long_result)   # not held until the long one ended


def test_killing_the_router_while_running_holds_the_robot(tmp_path):
    dep = Deployment(tmp_path, "ex9", service=False)
    try:
        from planner.pipeline import plan
        from planner.request import PlanRequest
        from planner.security import make_envelope

        envelope = make_envelope(plan(PlanRequest.from_dict({**CIRCLE, "duration": 8.0})).to_dict(),
                                 KEYS.trajectory_key, executor="ex9")
        assert dep.operator.deliver(ROBOT, "ex9", envelope)["accepted"]
        assert dep.command("start")["ok"]
        assert dep.watch.wait_for(lambda m: (m.get("progress") or 0) > 0.1, 20)
        killed = time.time()
        dep.router.kill()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not dep.records("fault"):
            time.sleep(0.05)
        faults = dep.records("fault")
        assert faults and faults[0]["fault"]["kind"] == "link", faults
        print(f"\n[router kill] safe hold {(faults[0]['t'] - killed) * 1e3:.0f} ms after the kill")
        assert dep.executor.alive() and not any(r["how"] == "completed" for r in dep.records("playback"))
        assert [r["link"] for r in dep.records("link")] == ["lost"]
    finally:
        dep.close()


def test_crp_command_is_the_operators_console(idle):
    """`crp command` signs with $CRP_KEYS_DIR's operator key; without it, it refuses to send."""
    import subprocess

    from planner.service.procs import crp_command

    idle.deliver()
    env = {**__import__("os").environ, "CRP_KEYS_DIR": KEYS.directory}
    listed = subprocess.run(crp_command() + ["command", "list", "--connect", idle.endpoint, "--json"], env=env,
                            capture_output=True, text=True, timeout=60)
    assert json.loads(listed.stdout)["executors"] == ["ex1"], listed.stderr
    started = subprocess.run(crp_command() + ["command", "start", "--connect", idle.endpoint, "--follow", "--json"],
                             env=env, capture_output=True, text=True, timeout=120)
    data = json.loads(started.stdout)
    assert started.returncode == 0 and data["answer"]["ok"] and data["final"]["event"] == "completed", started.stderr
    env["CRP_KEYS_DIR"] = ""
    anonymous = subprocess.run(crp_command() + ["command", "reset", "--connect", idle.endpoint, "--executor", "ex1",
                                                "--json"], env=env, capture_output=True, text=True, timeout=60)
    assert anonymous.returncode != 0 and json.loads(anonymous.stdout)["error"]["code"] == "unauthorized"
