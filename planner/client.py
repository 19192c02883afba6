"""Python client of the planning service and of executors (zenoh), used by ``crp plan --remote``.

    with PlanClient(connect=["tcp/127.0.0.1:7447"]) as client:
        reply = client.plan({"robot": "seed001-tdcr", "path": "circle"}, publish=True)
        traj = reply.trajectory            # planner.trajectory.Trajectory

Errors from the service arrive as :class:`~planner.errors.PlanningError` with the service's code
(invalid_request, infeasible, timed_out, internal); no answer in time is ``timed_out`` too.
TLS settings come from :class:`~planner.service.config.ZenohOptions` (or its environment
variables ``CRP_TLS_CA``, ``CRP_TLS_CERT``, ``CRP_TLS_KEY``).

Credentials (:mod:`planner.auth`, default: the files of ``$CRP_KEYS_DIR``): with the operator's
key, commands and ``publish`` requests are signed; with the executor's public key, state messages
that are not signed by it are dropped (counted in :attr:`StateWatcher.dropped`).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

from planner.auth import AuthError, Credentials, load_credentials
from planner.errors import PlanningError, RequestError
from planner.service import keys
from planner.service.config import ZenohOptions, open_session
from planner.trajectory import Trajectory


@dataclass
class PlanReply:
    """A successful reply: the trajectory, its id and checksum, the signed envelope header (when
    the service signs), timings as measured by the service and the round trip seen here."""

    data: dict
    round_trip_s: float

    @property
    def trajectory(self) -> Trajectory:
        return Trajectory.from_dict(self.data["trajectory"])

    @property
    def id(self) -> str:
        return self.data["id"]

    @property
    def checksum(self) -> str:
        return self.data["checksum"]

    @property
    def envelope(self) -> dict | None:
        """The signed envelope (as published), or None when the service does not sign."""
        header = self.data.get("envelope")
        return None if header is None else {**header, "trajectory": self.data["trajectory"]}

    @property
    def service_s(self) -> float:
        return float(self.data.get("timing", {}).get("service_s", float("nan")))


def _decode(payload) -> Any:
    raw = payload.to_bytes() if payload is not None else b""
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return {"raw": raw[:200].decode("utf-8", "replace")}


class PlanClient:
    """One zenoh session; thread-safe (zenoh sessions are)."""

    def __init__(self, connect: list[str] | None = None, options: ZenohOptions | None = None,
                 timeout_s: float = 60.0, credentials: Credentials | None = None) -> None:
        self.credentials = credentials if credentials is not None else load_credentials()
        self.options = options or ZenohOptions.from_env(connect=list(connect or []))
        if connect and not self.options.connect:
            self.options.connect = list(connect)
        self.timeout_s = float(timeout_s)
        self.session = open_session(self.options)

    def __enter__(self) -> "PlanClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None

    def query(self, robot: str, payload: bytes, *, timeout_s: float | None = None,
              parameters: str = "") -> tuple[bool, Any, float]:
        """Raw query: (ok, decoded reply, round trip s). ok is None when nobody answered."""
        selector = keys.plan_key(robot) + (f"?{parameters}" if parameters else "")
        t0 = time.perf_counter()
        replies = self.session.get(selector, payload=payload, timeout=timeout_s or self.timeout_s)
        for reply in replies:
            rtt = time.perf_counter() - t0
            if reply.ok is not None:
                return True, _decode(reply.ok.payload), rtt
            return False, _decode(reply.err.payload), rtt
        return None, None, time.perf_counter() - t0

    def ping(self, robot: str, timeout_s: float = 2.0) -> dict | None:
        ok, data, _ = self.query(robot, b"", timeout_s=timeout_s, parameters="ping")
        return data if ok else None

    def wait_for_service(self, robot: str, timeout_s: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            answer = self.ping(robot, timeout_s=min(1.0, max(0.1, deadline - time.monotonic())))
            if answer:
                return answer
            time.sleep(0.05)
        raise PlanningError(f"no planning service answered on {keys.plan_key(robot)} within {timeout_s:g} s",
                            code="timed_out")

    def plan(self, request: dict, *, publish: bool = False, executor: str | None = None,
             time_limit_s: float | None = None, timeout_s: float | None = None) -> PlanReply:
        """Plan remotely; raises PlanningError with the service's code on an error reply.
        ``publish``: the service delivers the signed plan to ``executor`` (default: the one
        executor alive for the robot) and waits for its verdict (``reply.data["delivery"]``);
        needs the operator's key (signed request)."""
        if not isinstance(request, dict) or not isinstance(request.get("robot"), str):
            raise RequestError("request: expected a plan request object with a 'robot' name")
        body = dict(request)
        if publish:
            body["publish"] = True
        if executor is not None:
            body["executor"] = executor
        if time_limit_s is not None:
            body["time_limit_s"] = time_limit_s
        if self.credentials.operator is not None:
            body = self.credentials.operator.sign(body)
        wait = timeout_s or ((time_limit_s or 0.0) + self.timeout_s)
        ok, data, rtt = self.query(request["robot"], json.dumps(body, allow_nan=False).encode("utf-8"), timeout_s=wait)
        if ok is None:
            raise PlanningError(f"no planning service answered on {keys.plan_key(request['robot'])} within "
                                f"{wait:g} s (is `crp serve` running and reachable via {self.options.connect}?)",
                                code="timed_out")
        if not ok:
            err = data.get("error", {}) if isinstance(data, dict) else {}
            raise PlanningError(f"service: {err.get('message', data)}", code=err.get("code", "internal"),
                                details=err.get("details") or {})
        return PlanReply(data, rtt)

    # -- executors ---------------------------------------------------------------------------
    def executors(self, robot: str, timeout_s: float = 2.0) -> list[str]:
        """Ids of the executors whose liveliness tokens are alive for ``robot``."""
        prefix = f"{keys.PREFIX}/{keys.check_chunk(robot)}/executor/"
        found = []
        for reply in self.session.liveliness().get(prefix + "*", timeout=timeout_s):
            if reply.ok is not None:
                found.append(str(reply.ok.key_expr)[len(prefix):])
        return sorted(found)

    def command(self, robot: str, executor_id: str, command: str, timeout_s: float = 5.0, *,
                sign: bool = True, **args: Any) -> dict:
        """Send start/pause/resume/stop/e-stop/reset/heartbeat/status, signed with the operator's
        key when this client has one (``sign=False``: as an anonymous client would); the
        executor's JSON answer."""
        body = {"command": command, "robot": robot, "executor": executor_id, **args}
        if sign and self.credentials.operator is not None:
            body = self.credentials.operator.sign(body)
        payload = json.dumps(body).encode()
        for reply in self.session.get(keys.executor_cmd_key(robot, executor_id), payload=payload, timeout=timeout_s):
            if reply.ok is not None:
                return _decode(reply.ok.payload)
            return _decode(reply.err.payload)
        raise PlanningError(f"executor {executor_id} of {robot} did not answer '{command}' within {timeout_s:g} s",
                            code="timed_out")

    def publish_trajectory(self, robot: str, envelope: dict) -> None:
        """Put a signed envelope on the robot's trajectory key (no acknowledgement: :meth:`deliver`
        gets one); blocking congestion control, so zenoh does not drop it under load."""
        import zenoh

        self.session.put(keys.trajectory_key(robot), json.dumps(envelope, allow_nan=False).encode("utf-8"),
                         congestion_control=zenoh.CongestionControl.BLOCK)

    def deliver(self, robot: str, executor_id: str, envelope: dict | bytes, timeout_s: float = 10.0) -> dict:
        """Hand a signed envelope to one executor and return its verdict (accepted, id, checksum
        or reason): delivery that is acknowledged."""
        payload = envelope if isinstance(envelope, bytes) else json.dumps(envelope, allow_nan=False).encode("utf-8")
        for reply in self.session.get(keys.executor_load_key(robot, executor_id), payload=payload, timeout=timeout_s):
            verdict = _decode(reply.ok.payload if reply.ok is not None else reply.err.payload)
            if isinstance(verdict, dict) and "accepted" in verdict:
                return verdict
            break     # zenoh's own error reply (e.g. 'Timeout'): no verdict from the executor
        raise PlanningError(f"executor {executor_id} of {robot} did not acknowledge the trajectory within "
                            f"{timeout_s:g} s", code="delivery_failed")

    def keep_alive(self, robot: str, executor_id: str, period_s: float = 0.2) -> Callable[[], None]:
        """Send a signed heartbeat every ``period_s`` (for an executor run with
        ``--heartbeat-timeout``); returns the function that stops it."""
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(period_s):
                try:
                    self.command(robot, executor_id, "heartbeat", timeout_s=max(1.0, 2 * period_s))
                except Exception:
                    pass

        threading.Thread(target=beat, name="crp-heartbeat", daemon=True).start()
        return stop.set

    def state_checker(self, robot: str, executor_id: str) -> Callable[[Any], dict | None]:
        """A function payload -> state dict, or None for a message that is not this executor's
        own (bad or missing signature with an executor key configured, wrong executor, stale,
        or older than one already seen)."""
        trusted = self.credentials.trusted_executors
        last: dict[str, int] = {}

        def check(payload) -> dict | None:
            msg = _decode(payload)
            if not isinstance(msg, dict) or msg.get("executor") != executor_id or msg.get("robot") != robot:
                return None
            if trusted:
                try:
                    trusted.verify(msg, window_s=30.0)
                except AuthError:
                    return None
                boot, k = msg.get("boot"), msg.get("k")
                if not isinstance(boot, str) or not isinstance(k, int) or k < last.get(boot, -1):
                    return None
                last[boot] = k
            return msg

        return check

    def watch_state(self, robot: str, executor_id: str, callback: Callable[[dict], None],
                    on_dropped: Callable[[Any], None] | None = None):
        """Subscribe to an executor's state (only its own, signed messages when this client has
        its public key); returns the subscriber (undeclare it, or close)."""
        check = self.state_checker(robot, executor_id)

        def on_sample(sample) -> None:
            msg = check(sample.payload)
            if msg is not None:
                callback(msg)
            elif on_dropped is not None:
                on_dropped(sample)

        return self.session.declare_subscriber(keys.executor_state_key(robot, executor_id), on_sample)


class StateWatcher:
    """Collects an executor's state messages; :meth:`wait_for` blocks until a predicate holds."""

    def __init__(self, client: PlanClient, robot: str, executor_id: str) -> None:
        self.messages: list[dict] = []
        self.dropped = 0          # messages on the state key that were not this executor's own
        self._cond = threading.Condition()
        self.sub = client.watch_state(robot, executor_id, self._on, on_dropped=self._drop)

    def _drop(self, _sample) -> None:
        self.dropped += 1

    def _on(self, msg: dict) -> None:
        with self._cond:
            self.messages.append(msg)
            self._cond.notify_all()

    def wait_for(self, predicate: Callable[[dict], bool], timeout_s: float = 10.0) -> dict | None:
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._cond:
            while True:
                for msg in self.messages[seen:]:
                    if predicate(msg):
                        return msg
                seen = len(self.messages)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)

    @property
    def last(self) -> dict | None:
        with self._cond:
            return self.messages[-1] if self.messages else None

    def close(self) -> None:
        try:
            self.sub.undeclare()
        except Exception:
            pass


def remote_plan(endpoint: str, request: dict, *, publish: bool = False, executor: str | None = None,
                timeout_s: float = 120.0) -> PlanReply:
    """One-shot remote plan (``crp plan --remote ENDPOINT``)."""
    with PlanClient(connect=[endpoint], timeout_s=timeout_s) as client:
        return client.plan(request, publish=publish, executor=executor)
