"""Reliability of the planning service with real zenoh sessions in separate processes on loopback
(multicast scouting off): concurrent clients, hostile requests, fail-over behind a router. All in
the default run (seconds each); the 1000-example hostile sweep is ``-m slow``.

Run with ``python -m pytest tests/test_service_reliability.py -s`` to see the numbers.
"""

import json
import multiprocessing as mp
import secrets
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.auth import Credentials
from planner.client import PlanClient
from planner.errors import PlanningError
from planner.service.procs import Proc, free_port, start_service

KEY_HEX = secrets.token_hex(32)
SMALL = {"robot": "seed001-tdcr", "model": "cc", "path": {"type": "line", "start": [0.0, 0.0], "end": [0.02, 0.0]},
         "waypoints": 11}
CODES = {"invalid_request", "unauthorized", "too_large", "infeasible", "timed_out"}   # never "internal"


def _client_process(endpoint: str, n: int, out) -> None:
    """One client process: n concurrent plan queries on one session; (ok, code, rtt) each."""
    results = []
    lock = threading.Lock()
    with PlanClient(connect=[endpoint], timeout_s=300) as client:
        def one(k):
            t0 = time.perf_counter()
            try:
                reply = client.plan({**SMALL, "path": {**SMALL["path"], "end": [0.02 + 0.0005 * k, 0.0]}},
                                    time_limit_s=240)
                item = (True, reply.checksum, time.perf_counter() - t0)
            except PlanningError as exc:
                item = (False, exc.code, time.perf_counter() - t0)
            with lock:
                results.append(item)

        threads = [threading.Thread(target=one, args=(k,)) for k in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    out.put(results)


def test_five_client_processes_times_ten_concurrent_queries_all_answered():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = start_service([endpoint], workers=2, key_hex=KEY_HEX, extra=["--max-time-limit", "300"])
    try:
        assert service.wait_stderr("ready:", 120), service.stderr()
        ctx = mp.get_context("spawn")
        out = ctx.Queue()
        procs = [ctx.Process(target=_client_process, args=(endpoint, 10, out)) for _ in range(5)]
        t0 = time.perf_counter()
        for p in procs:
            p.start()
        results = [item for _ in procs for item in out.get(timeout=600)]
        wall = time.perf_counter() - t0
        for p in procs:
            p.join(timeout=30)
    finally:
        service.stop()
    assert len(results) == 50
    failed = [r for r in results if not r[0]]
    assert not failed, failed
    rtt = np.array([r[2] for r in results])
    print(f"\n[5 x 10 concurrent plan queries, 2 workers] answered {len(results)}/50 in {wall:.1f} s; "
          f"latency p50 {np.percentile(rtt, 50) * 1e3:.0f} ms, p99 {np.percentile(rtt, 99) * 1e3:.0f} ms")


# -- hostile requests --------------------------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
junk = st.one_of(st.none(), st.booleans(), st.integers(), finite, st.text(max_size=20),
                 st.lists(st.integers(), max_size=4), st.dictionaries(st.text(max_size=5), st.integers(), max_size=3))


def _defect(kind: str, draw_value, base: dict) -> bytes:
    req = json.loads(json.dumps(base))
    if kind == "wrong_type":
        field, bad = draw_value
        req[field] = bad
    elif kind == "missing_path":
        req.pop("path")
    elif kind == "huge":
        field, value = draw_value
        req[field] = value
    elif kind == "unknown_robot":
        req["robot"] = "robot-" + draw_value
    elif kind == "unknown_field":
        req["zz_" + draw_value] = 1
    elif kind == "bad_limit":
        req["limits"] = {draw_value[0]: draw_value[1]}
    elif kind == "bad_path":
        req["path"] = draw_value
    elif kind == "time_limit":
        req["time_limit_s"] = draw_value
    elif kind == "nan":
        text = json.dumps(req)
        return text.replace('"waypoints": 11', f'"waypoints": {draw_value}').encode()
    elif kind == "oversized":
        req["model_options"] = {"pad": "x" * (70_000 + draw_value)}
    elif kind == "unsigned_publish":
        req["publish"] = True
        req["auth"] = draw_value
    elif kind == "reply_too_large":
        req.update(rate=draw_value[0], duration=draw_value[1])
    elif kind == "model_option":
        req["model_options"] = {draw_value[0]: draw_value[1]}
    elif kind == "bytes":
        return draw_value
    elif kind == "not_object":
        return json.dumps(draw_value).encode()
    return json.dumps(req).encode()


WRONG_TYPES = st.one_of(
    st.tuples(st.just("robot"), st.one_of(st.integers(), st.lists(st.text(max_size=3), max_size=2), st.just(""))),
    st.tuples(st.just("path"), st.one_of(st.integers(), finite, st.lists(st.integers(), max_size=3), st.booleans())),
    st.tuples(st.just("rate"), st.one_of(st.text(max_size=5), st.booleans(), st.lists(st.integers(), max_size=2))),
    st.tuples(st.just("waypoints"), st.one_of(finite.filter(lambda v: v != int(v) if abs(v) < 1e15 else True),
                                              st.text(max_size=5), st.integers(max_value=1))),
    st.tuples(st.just("limits"), st.one_of(st.lists(st.integers(), max_size=3), st.text(max_size=5), st.integers())),
    st.tuples(st.just("model_options"), st.one_of(st.lists(st.integers(), max_size=3), st.integers())),
    st.tuples(st.just("model"), st.one_of(st.integers(), st.lists(st.integers(), max_size=2))),
    st.tuples(st.just("publish"), st.one_of(st.integers(), st.text(max_size=3))),
)
HUGE = st.one_of(
    st.tuples(st.just("rate"), st.floats(min_value=1e4 + 1, max_value=1e308)),
    st.tuples(st.just("waypoints"), st.integers(min_value=20001, max_value=10**30)),
    st.tuples(st.just("duration"), st.floats(min_value=3601, max_value=1e308)),
    st.tuples(st.just("snapshots"), st.integers(min_value=101, max_value=10**20)),
)
BAD_PATHS = st.one_of(
    st.fixed_dictionaries({"type": st.text(max_size=8).filter(lambda t: t not in ("line", "circle", "square",
                                                                                    "s-shape", "polyline", "spline"))}),
    st.fixed_dictionaries({"type": st.just("circle"), "center": junk,
                           "radius": st.one_of(st.text(max_size=3), st.none())}),
    st.fixed_dictionaries({"type": st.just("line"), "start": st.lists(finite, min_size=4, max_size=6), "end": junk}),
    st.fixed_dictionaries({"preset": st.text(max_size=10).filter(
        lambda t: t not in ("horizontal", "vertical", "diagonal", "circle", "square", "s-shape"))}),
)
HOSTILE = st.one_of(
    st.tuples(st.just("wrong_type"), WRONG_TYPES),
    st.tuples(st.just("missing_path"), st.none()),
    st.tuples(st.just("huge"), HUGE),
    st.tuples(st.just("unknown_robot"), st.text(alphabet="abcdefgh-_0123", max_size=12)),
    st.tuples(st.just("unknown_field"), st.text(alphabet="abcxyz", min_size=1, max_size=8)),
    st.tuples(st.just("bad_limit"),
              st.one_of(st.tuples(st.text(max_size=6), st.integers()),
                        st.tuples(st.just("max_tension"), st.one_of(st.text(max_size=3), st.just([]))))),
    st.tuples(st.just("bad_path"), BAD_PATHS),
    st.tuples(st.just("time_limit"), st.one_of(st.floats(max_value=0.0, allow_nan=False),
                                               st.floats(min_value=301, max_value=1e300), st.text(max_size=3))),
    st.tuples(st.just("nan"), st.sampled_from(["NaN", "Infinity", "-Infinity"])),
    st.tuples(st.just("oversized"), st.one_of(st.integers(min_value=0, max_value=10_000),
                                              st.integers(min_value=1 << 20, max_value=3 << 20))),
    st.tuples(st.just("unsigned_publish"), st.one_of(st.none(), junk, st.fixed_dictionaries(
        {"scheme": st.just("ed25519"), "key_id": st.text(max_size=16), "signature": st.text(max_size=90),
         "nonce": st.text(max_size=24), "issued_at": finite}))),
    st.tuples(st.just("reply_too_large"), st.tuples(st.floats(min_value=5000, max_value=10000),
                                                    st.floats(min_value=600, max_value=3600))),
    st.tuples(st.just("model_option"), st.tuples(st.sampled_from(["points_per_section", "zz", "alpha"]),
                                                 st.one_of(st.text(max_size=4), st.lists(st.integers(), max_size=2),
                                                           st.none()))),
    st.tuples(st.just("bytes"), st.binary(max_size=300)),
    st.tuples(st.just("not_object"),
              st.one_of(junk.filter(lambda v: not isinstance(v, dict)), st.lists(junk, max_size=3))),
)


@pytest.fixture(scope="module")
def hostile_target():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = start_service([endpoint], workers=1, key_hex=KEY_HEX, extra=["--max-payload", "65536"])
    assert service.wait_stderr("ready:", 120), service.stderr()
    client = PlanClient(connect=[endpoint], timeout_s=60, credentials=Credentials())
    yield client
    client.close()
    service.stop()


def _hostile(client, case, seen=None):
    kind, value = case
    if kind == "model_option" and value[0] == "alpha" and value[1] is None:
        return    # a valid option of the EC model (None = its default)
    payload = _defect(kind, value, SMALL)
    ok, data, _ = client.query("seed001-tdcr", payload, timeout_s=60)
    assert ok is False, (kind, payload[:200], data)
    assert data["error"]["code"] in CODES and data["error"]["message"], (kind, data)
    assert "\n" not in data["error"]["message"]
    if seen is not None:
        seen["kinds"][kind] = seen["kinds"].get(kind, 0) + 1
        seen["codes"][data["error"]["code"]] = seen["codes"].get(data["error"]["code"], 0) + 1


SEEN = {"kinds": {}, "codes": {}}


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large])
@given(case=HOSTILE)
def test_hostile_requests_each_get_an_error_reply(hostile_target, case):
    _hostile(hostile_target, case, SEEN)


@pytest.mark.slow
@settings(max_examples=1000, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large])
@given(case=HOSTILE)
def test_hostile_requests_sweep_of_1000(hostile_target, case):
    _hostile(hostile_target, case, SEEN)


def test_service_still_answers_after_hostile_requests(hostile_target):
    """Independent of the other tests: its own hostile burst (every kind of defect), then a valid plan."""
    cases = [("oversized", 3 << 20), ("bytes", b"\xff" * 300), ("nan", "NaN"), ("unsigned_publish", None),
             ("reply_too_large", (10000.0, 3600.0)), ("model_option", ("points_per_section", "abc")),
             ("not_object", [1, 2]), ("huge", ("waypoints", 10 ** 30)), ("missing_path", None)]
    seen = {"kinds": {}, "codes": {}}
    for case in cases:
        _hostile(hostile_target, case, seen)
    assert set(seen["codes"]) == {"invalid_request", "unauthorized", "too_large"}, seen
    reply = hostile_target.plan(SMALL)
    assert reply.trajectory.duration > 0
    print(f"\n[hostile] codes {seen['codes']}; a valid request afterwards was planned; sweep so far {SEEN}")


# -- fail-over -------------------------------------------------------------------------------
def test_two_services_behind_a_router_one_killed_queries_keep_being_answered():
    import sys

    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = Proc([sys.executable, "-m", "planner.service.router", "--listen", router_ep], name="router")
    services = []
    try:
        assert router.wait_stderr("router ready", 30), router.stderr()
        services = [start_service([], connect=[router_ep], workers=1, key_hex=KEY_HEX, extra=["--id", f"svc{i}"])
                    for i in range(2)]
        for s in services:
            assert s.wait_stderr("ready:", 120), s.stderr()
        answered_by: dict[str, int] = {}
        outcomes = []
        with PlanClient(connect=[router_ep], timeout_s=20) as client:
            client.wait_for_service("seed001-tdcr", 30)
            time.sleep(1.0)   # both services' queryables known to the router

            def one():
                for attempt in range(2):   # a query in flight to the killed one may get no answer: retry once
                    t0 = time.perf_counter()
                    try:
                        reply = client.plan(SMALL, timeout_s=20)
                        answered_by[reply.data["service"]] = answered_by.get(reply.data["service"], 0) + 1
                        return ("ok", attempt, time.perf_counter() - t0)
                    except PlanningError as exc:
                        if exc.code != "timed_out" or attempt == 1:
                            return (exc.code, attempt, time.perf_counter() - t0)
                return ("lost", 1, 0.0)

            phase = ["before"]
            stop = threading.Event()

            def traffic():
                while not stop.is_set():
                    outcomes.append((phase[0],) + one())

            workers = [threading.Thread(target=traffic) for _ in range(3)]   # queries in flight during the kill
            for w in workers:
                w.start()
            deadline = time.monotonic() + 60     # a loaded CI machine answers the first plans slowly
            while len(answered_by) < 2 and time.monotonic() < deadline:
                time.sleep(0.1)
            busiest = max(answered_by, key=answered_by.get)
            killed = services[int(busiest[3:])]
            killed.kill_group()                       # SIGKILL the service that was answering, and its worker
            phase[0] = "after"
            time.sleep(3.0)
            stop.set()
            for w in workers:
                w.join(timeout=60)
    finally:
        for s in services:
            if s.alive():
                s.stop()
        router.stop()
    after = [o for o in outcomes if o[0] == "after"]
    assert all(o[1] == "ok" for o in outcomes), outcomes
    assert not killed.alive() and len(after) >= 3 and len(answered_by) == 2
    print(f"\n[fail-over] {len(outcomes)} queries, all answered; killed {busiest}; {sum(o[2] for o in after)} retried "
          f"after the kill; answered by {answered_by}; "
          f"worst latency after the kill {max(o[3] for o in after) * 1e3:.0f} ms")
