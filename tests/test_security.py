"""Authentication and robustness of the executor and the service, without a network: signed
commands (who may reset after an e-stop, replayed and forged commands), trajectory ids played
once (also across a restart), the envelope's target, the intake's size cap and hostile
trajectories, link loss and heartbeat deadman, and the planning pool's deadlines and fairness.

The attacker model (docs/service.md, "Roles and credentials"): anyone who reaches the zenoh
network, without the operator's private key or the trajectory key. The zenoh-level versions of
these attacks (real processes, real router) are in tests/test_security_zenoh.py."""

import json
import time

import numpy as np
import pytest

from planner.auth import AuthError, ReplayGuard, Signer, Verifier, throwaway_keys
from planner.execlog import read_log
from planner.executor.core import Executor, ExecutorConfig
from planner.executor.intake import Intake, parse_and_check
from planner.executor.limits import ExecutorLimits
from planner.pipeline import plan
from planner.request import PlanRequest
from planner.security import make_envelope
from planner.service.pool import Job, WorkerPool
from robots.adapters.sim import SimulatedAdapter
from robots.description import load_robot

ROBOT = load_robot("seed001-tdcr")
CIRCLE = {"robot": "seed001-tdcr", "model": "cc", "path": {"type": "circle", "center": [-0.01, 0.01], "radius": 0.01},
          "duration": 2.0, "waypoints": 41}
KEYS = throwaway_keys()
KEY = KEYS.trajectory_key
OPERATOR = KEYS.operator.operator
ATTACKER = Signer.generate("operator")          # a well-formed key nobody trusts


@pytest.fixture(scope="module")
def circle():
    return plan(PlanRequest.from_dict(CIRCLE))


def make(tmp_path, name="x.log", **kw) -> Executor:
    return Executor(ROBOT, SimulatedAdapter(ROBOT, "cc"), log_path=str(tmp_path / name), key=KEY,
                    operators=Verifier.of(OPERATOR), config=ExecutorConfig(realtime=False, executor_id="ex1", **kw))


def send(ex: Executor, message) -> dict:
    future = ex.command_message(message)
    ex.run_offline(lambda e: future.done(), 10)
    return future.result()


def signed(command: str, signer: Signer = OPERATOR, **fields) -> dict:
    return signer.sign({"command": command, "robot": "seed001-tdcr", "executor": "ex1", **fields})


def load(ex: Executor, envelope: dict) -> dict:
    verdict = ex.submit(envelope)
    ex.run_offline(lambda e: False, 3)      # the loop takes the load command
    return verdict


# -- signed messages ------------------------------------------------------------------------------
def test_signature_binds_every_field_the_time_and_the_nonce():
    trusted = Verifier.of(OPERATOR)
    guard = ReplayGuard(30.0)
    message = signed("start")
    assert trusted.verify(message, guard=guard, expect={"executor": "ex1"}) == OPERATOR.key_id
    cases = [
        ({**message, "command": "reset"}, "bad_signature"),
        ({k: v for k, v in message.items() if k != "auth"}, "unauthenticated"),
        (signed("start", ATTACKER), "unknown_key"),
        (OPERATOR.sign({"command": "start", "executor": "ex1"}, issued_at=time.time() - 120), "stale"),
        (signed("start", executor="ex2"), "wrong_target"),
        ({**message, "auth": "x"}, "malformed"),
        (message, "replay"),
    ]
    for msg, reason in cases:
        with pytest.raises(AuthError) as err:
            trusted.verify(msg, guard=guard, expect={"executor": "ex1"})
        assert err.value.reason == reason, (reason, str(err.value))


# -- commands -------------------------------------------------------------------------------------
def test_unsigned_and_foreign_commands_are_refused_and_audited(tmp_path, circle):
    ex = make(tmp_path)
    load(ex, make_envelope(circle.to_dict(), KEY))
    assert ex.mode == "ready"
    for message, reason in (({"command": "start"}, "unauthenticated"), (signed("start", ATTACKER), "unknown_key"),
                            ({**signed("stop"), "command": "start"}, "bad_signature"), ("start", "malformed")):
        answer = send(ex, message)
        assert not answer["ok"] and answer["reason"] == reason, answer
        assert ex.mode == "ready"
    assert send(ex, {"command": "status"})["ok"]            # read-only: anyone
    ex.close()
    refused = [r for r in read_log(ex.log.path) if r["kind"] == "refused"]
    assert [r["reason"] for r in refused] == ["unauthenticated", "unknown_key", "bad_signature", "malformed"]
    assert refused[0]["by"] == "anonymous" and refused[1]["by"] == ATTACKER.key_id


def test_reset_after_an_estop_needs_the_operator_and_a_captured_command_cannot_be_replayed(tmp_path, circle):
    ex = make(tmp_path)
    load(ex, make_envelope(circle.to_dict(), KEY))
    start = signed("start")
    assert send(ex, start)["ok"]
    ex.run_offline(lambda e: e.tau > 0.5, 100000)
    assert send(ex, signed("e-stop"))["mode"] == "fault"
    assert send(ex, {"command": "reset"})["reason"] == "unauthenticated"       # the attacker's reset
    assert ex.mode == "fault"
    reset = signed("reset")
    assert send(ex, reset)["ok"] and ex.mode == "idle"
    assert send(ex, reset)["reason"] == "replay"                               # the same message again
    assert send(ex, start)["reason"] == "replay"
    ex.close()
    cmds = [r for r in read_log(ex.log.path) if r["kind"] == "cmd"]
    assert {c["command"]: c["by"] for c in cmds} == {"start": OPERATOR.key_id, "e-stop": OPERATOR.key_id,
                                                      "reset": OPERATOR.key_id}


def test_an_unsigned_estop_is_obeyed_only_when_allowed(tmp_path, circle):
    strict = make(tmp_path, "a.log")
    assert send(strict, {"command": "e-stop"})["reason"] == "unauthenticated" and strict.mode == "idle"
    strict.close()
    lenient = make(tmp_path, "b.log", anonymous_estop=True)
    assert send(lenient, {"command": "e-stop"})["ok"] and lenient.mode == "fault"
    assert send(lenient, {"command": "reset"})["reason"] == "unauthenticated"
    lenient.close()


# -- trajectories ---------------------------------------------------------------------------------
def test_a_trajectory_id_is_played_once_also_after_a_restart(tmp_path, circle):
    envelope = make_envelope(circle.to_dict(), KEY)
    ex = make(tmp_path)
    assert load(ex, envelope)["accepted"]
    assert load(ex, json.loads(json.dumps(envelope)))["reason"] == "replay"
    ex.close()
    again = make(tmp_path)                         # a restart on the same log: the ids are on disk
    assert load(again, envelope)["reason"] == "replay"
    assert load(again, make_envelope(circle.to_dict(), KEY))["accepted"]      # a new id plays
    again.close()


def test_an_envelope_for_another_executor_is_refused(tmp_path, circle):
    ex = make(tmp_path)
    assert load(ex, make_envelope(circle.to_dict(), KEY, executor="ex2"))["reason"] == "wrong_target"
    assert load(ex, make_envelope(circle.to_dict(), KEY, executor="ex1"))["accepted"]
    forged = make_envelope(circle.to_dict(), KEY, executor="ex2")
    forged["executor"] = "ex1"                     # retargeted after signing
    assert load(ex, forged)["reason"] == "bad_signature"
    ex.close()


def test_checksum_mismatch_and_null_values_are_refused_by_name(tmp_path, circle):
    ex = make(tmp_path)
    data = circle.to_dict()
    envelope = make_envelope(data, KEY)
    envelope["checksum"] = "0" * 64
    from planner.security import _mac
    envelope["signature"] = _mac(KEY, envelope)    # validly signed, but the content is not what was signed for
    assert load(ex, envelope)["reason"] == "checksum_mismatch"
    data = circle.to_dict()
    data["points"][5]["positions"][2] = None       # null tension/displacement
    verdict = load(ex, make_envelope(data, KEY))
    assert verdict["reason"] == "malformed" and "points[5].positions[2]" in verdict["message"]
    ex.close()
    reasons = [r["reason"] for r in read_log(ex.log.path) if r["kind"] == "rejected"]
    assert reasons == ["checksum_mismatch", "malformed"]


def test_intake_refuses_oversized_and_garbage_payloads_without_parsing_them(circle):
    limits = ExecutorLimits.from_robot(ROBOT, "displacement")
    intake = Intake(KEY, limits, max_bytes=1 << 20)
    assert intake.too_large(17 << 20)["reason"] == "too_large"        # decided from the size alone
    assert parse_and_check(b"\xff" * 1000, KEY, limits)["reason"] == "malformed"
    assert parse_and_check(b"[" * 100000, KEY, limits)["reason"] == "malformed"   # deep nesting
    ok = parse_and_check(json.dumps(make_envelope(circle.to_dict(), KEY)).encode(), KEY, limits)
    assert ok.header["checksum"] == circle.checksum() and np.allclose(ok.traj.commanded, circle.commanded)
    intake.start()
    try:
        results = []
        for raw in (b"not json", json.dumps(make_envelope(circle.to_dict(), KEY)).encode()):
            assert intake.submit(raw, results.append)
        deadline = time.monotonic() + 30
        while len(results) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert results[0]["reason"] == "malformed" and results[1].header["id"]
    finally:
        intake.close()


# -- deadman ----------------------------------------------------------------------------------------
def test_link_loss_while_moving_is_a_safe_hold(tmp_path, circle):
    ex = make(tmp_path)
    load(ex, make_envelope(circle.to_dict(), KEY))
    ex.link_event("lost", "link to router closed")          # while idle: logged, nothing moves
    ex.run_offline(lambda e: False, 2)
    assert ex.mode == "ready"
    send(ex, signed("start"))
    ex.run_offline(lambda e: e.tau > 0.5, 100000)
    before = ex.setpoint.copy()
    ex.link_event("lost", "link to router closed")
    ex.run_offline(lambda e: False, 1)
    assert ex.mode == "fault" and ex.fault["kind"] == "link" and np.allclose(ex.hold, before)
    ex.close()
    links = [r for r in read_log(ex.log.path) if r["kind"] == "link"]
    assert [r["mode"] for r in links] == ["ready", "running"]


def test_no_heartbeat_while_moving_is_a_safe_hold(tmp_path, circle):
    ex = make(tmp_path, heartbeat_timeout_s=0.3)
    load(ex, make_envelope(circle.to_dict(), KEY))
    send(ex, signed("start"))
    for _ in range(3):                                      # heartbeats keep it running
        ex.run_offline(lambda e: False, 100)                # 0.2 s at 500 Hz
        assert send(ex, signed("heartbeat"))["ok"]
    assert ex.mode == "running"
    ex.run_offline(lambda e: e.mode == "fault", 1000)
    assert ex.fault["kind"] == "deadman" and 0.3 <= ex.tau - 0.6 <= 0.35
    ex.close()


def test_events_before_the_transport_exists_are_delivered_when_it_attaches(tmp_path):
    first = make(tmp_path)
    first.log.close()                                       # no clean shutdown: the next start recovers
    second = make(tmp_path)
    got = []
    second.attach(got.append)
    assert got and got[0]["event"]["type"] == "recovered"
    second.close()


# -- planning pool ----------------------------------------------------------------------------------
def _sleep_job(seconds):
    time.sleep(seconds)
    return {"ok": True, "slept": seconds}


def test_a_queued_request_times_out_at_its_deadline_and_clients_take_turns():
    pool = WorkerPool(1, warm=False)
    pool.wait_ready()
    answers = []

    def job(seconds, limit, client, tag):
        t0 = time.monotonic()
        return Job(seconds, t0 + limit, lambda result, timing: answers.append((tag, result, time.monotonic() - t0)),
                   t0, fn=_sleep_job, client=client)

    try:
        pool.submit(job(3.0, 10.0, "a", "long"))               # takes the only worker
        time.sleep(0.3)
        pool.submit(job(0.01, 1.0, "b", "short"))              # waits behind it, limit 1 s
        for k in range(3):
            pool.submit(job(0.01, 30.0, "a", f"a{k}"))         # client a queues more
        pool.submit(job(0.01, 30.0, "c", "c0"))
        deadline = time.monotonic() + 30
        while len(answers) < 6 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        pool.close()
    tags = [a[0] for a in answers]
    assert tags[0] == "short" and answers[0][1]["error"]["code"] == "timed_out"   # at its limit, before "long"
    assert tags.index("c0") < tags.index("a1")               # c is not stuck behind all of a's requests
    assert sorted(tags) == sorted(["long", "short", "a0", "a1", "a2", "c0"])     # each answered exactly once
