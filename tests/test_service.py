"""The planning service over real zenoh: `crp serve` in its own process, this test process as the
client (peers on loopback, multicast scouting off)."""

import json

import pytest

from planner.auth import Credentials, throwaway_keys
from planner.client import PlanClient
from planner.errors import PlanningError
from planner.security import verify_envelope
from planner.service import keys
from planner.service.config import ZenohOptions
from planner.service.procs import free_port, start_service
from planner.service.server import PlanService, ServiceConfig

KEYS = throwaway_keys()
KEY = KEYS.trajectory_hex
SMALL = {"robot": "seed001-tdcr", "model": "cc", "path": {"type": "line", "start": [0.0, 0.0], "end": [0.02, 0.0]},
         "waypoints": 11}


@pytest.fixture(scope="module")
def service():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_service([endpoint], keys_dir=KEYS.directory, extra=["--time-limit", "20"])
    try:
        assert proc.wait_stderr("ready:", 120), proc.stderr()
        client = PlanClient(connect=[endpoint], timeout_s=30, credentials=KEYS.operator)
        client.wait_for_service("seed001-tdcr", 30)
        yield endpoint, client, proc
        client.close()
    finally:
        proc.stop()


def test_plans_a_small_request_and_reports_timing(service):
    _, client, _ = service
    reply = client.plan(SMALL)
    traj = reply.trajectory
    assert traj.robot == "seed001-tdcr" and traj.checksum() == reply.checksum
    assert reply.data["signed"] and reply.service_s > 0 and reply.round_trip_s >= reply.service_s
    env = reply.envelope
    assert verify_envelope(env, bytes.fromhex(KEY))["checksum"] == reply.checksum


@pytest.mark.parametrize("request_, code, words", [
    ({"robot": "seed001-tdcr", "path": "nowhere"}, "invalid_request", "preset"),
    ({"robot": "seed001-tdcr", "path": "circle", "rate": -3}, "invalid_request", "rate"),
    ({"robot": "seed001-tdcr", "model": "cc", "path": {"type": "circle", "center": [0, 0], "radius": 5.0}},
     "infeasible", "unreachable"),
    ({"robot": "seed001-tdcr", "path": "circle", "time_limit_s": 1e9}, "invalid_request", "time_limit_s"),
])
def test_error_replies_carry_a_code_and_a_clear_message(service, request_, code, words):
    _, client, _ = service
    with pytest.raises(PlanningError) as err:
        client.plan(request_)
    assert err.value.code == code and words in str(err.value)


def test_raw_hostile_payloads_get_error_replies(service):
    _, client, _ = service
    for payload, words in ((b"{not json", "not valid JSON"), (b'{"robot": "seed001-tdcr", "path": NaN}', "NaN"),
                           (b"[1, 2]", "JSON object"), (b"", "empty"), (b"x" * (2 << 20), "limit"),
                           (json.dumps({"robot": "other-robot", "path": "circle"}).encode(), "other-robot")):
        ok, data, _ = client.query("seed001-tdcr", payload)
        assert ok is False, payload[:40]
        assert data["error"]["code"] == "invalid_request" and words in data["error"]["message"]


def test_time_limit_kills_the_worker_and_the_service_recovers(service):
    _, client, _ = service
    heavy = {**SMALL, "path": "circle", "waypoints": 20000, "duration": 20, "rate": 1000}
    with pytest.raises(PlanningError) as err:
        client.plan(heavy, time_limit_s=0.5)
    assert err.value.code == "timed_out" and "time limit" in str(err.value)
    assert client.plan(SMALL).trajectory.duration > 0   # a fresh worker answers


def test_only_the_operator_gets_a_signed_envelope_and_may_publish(service):
    endpoint, operator, _ = service
    with PlanClient(connect=[endpoint], timeout_s=30, credentials=Credentials()) as anonymous:
        reply = anonymous.plan(SMALL)
        assert not reply.data["signed"] and reply.envelope is None     # nothing an executor would play
        with pytest.raises(PlanningError) as err:
            anonymous.plan(SMALL, publish=True)
        assert err.value.code == "unauthorized" and "signed by a trusted operator" in str(err.value)
    got = []
    sub = operator.session.declare_subscriber(keys.trajectory_key("seed001-tdcr"), lambda s: got.append(s))
    try:
        reply = operator.plan(SMALL, publish=True)        # signed: planned, but no executor is alive to take it
    finally:
        sub.undeclare()
    assert reply.data["signed"] and not reply.data["published"]
    assert reply.data["delivery"]["reason"] == "no_executor" and not got   # never broadcast
    verify_envelope(reply.envelope, bytes.fromhex(KEY))


def test_cli_plan_remote(service, tmp_path):
    import subprocess

    from planner.service.procs import crp_command

    endpoint, _, _ = service
    out = subprocess.run(crp_command() + ["plan", "--remote", endpoint, "--model", "cc", "--path", "line",
                                          "--start", "0,0", "--end", "0.02,0", "--waypoints", "11",
                                          "--out", str(tmp_path), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["remote"]["endpoint"] == endpoint and (tmp_path / "trajectory.json").is_file()
    bad = subprocess.run(crp_command() + ["plan", "--remote", endpoint, "--model", "cc", "--path", "circle",
                                          "--radius", "5", "--center", "0,0", "--out", str(tmp_path), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and json.loads(bad.stdout)["error"]["code"] == "infeasible"


def test_service_refuses_an_unknown_robot_at_start():
    from robots.errors import DescriptionError

    with pytest.raises(DescriptionError, match="unknown robot"):
        PlanService(ServiceConfig(robots=["no-such-robot"], zenoh=ZenohOptions()))
