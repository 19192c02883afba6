"""The planning service: a zenoh queryable ``crp/@v1/<robot>/plan`` per served robot.

A query's payload is a JSON plan request (``crp-plan-request/1``, see planner/request.py) plus
two service fields: ``publish`` (bool: also publish the plan on ``crp/@v1/<robot>/trajectory``
as a signed envelope) and ``time_limit_s`` (at most the service's ``--max-time-limit``). The reply
is ``crp-plan-reply/1`` JSON: on success ``{"ok": true, "id", "checksum", "trajectory",
"published", "timing", "solver"}``; otherwise an error reply (``reply_err``) ``{"ok": false,
"error": {"code", "message", "details"}}`` with code invalid_request, infeasible, timed_out or
internal. Every query gets exactly one reply, whatever its payload (the zenoh callback catches
everything: a query whose handler raises would get no reply at all).

Cheap checks (size, JSON, request fields, robot) run on the zenoh callback thread; planning runs
in the :class:`~planner.service.pool.WorkerPool`.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

from planner.errors import PlanningError, RequestError
from planner.request import PlanRequest
from planner.security import key_id, make_envelope
from planner.service import keys
from planner.service.config import ZenohOptions, close_quietly, open_session
from planner.service.pool import Job, WorkerPool

REPLY_FORMAT = "crp-plan-reply/1"
SERVICE_FIELDS = ("publish", "time_limit_s")


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed in a request (numbers must be finite)")


def one_line(message: str, limit: int = 2000) -> str:
    """Error messages are one line whatever the request echoed into them (control characters escaped)."""
    text = "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in str(message))
    return text if len(text) <= limit else text[:limit] + "..."


def error_payload(code: str, message: str, details: dict | None = None) -> bytes:
    return json.dumps({"format": REPLY_FORMAT, "ok": False,
                       "error": {"code": code, "message": one_line(message), "details": details or {}}},
                      allow_nan=False, default=str).encode("utf-8")


@dataclass
class ServiceConfig:
    robots: list[str]
    workers: int = 1
    time_limit_s: float = 30.0
    max_time_limit_s: float = 300.0
    max_payload_bytes: int = 1 << 20
    max_pending: int = 256
    key: bytes | None = None
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    service_id: str = field(default_factory=lambda: uuid.uuid4().hex[:12])


class PlanService:
    """Serve plans for ``config.robots`` until :meth:`close`."""

    def __init__(self, config: ServiceConfig, log=None) -> None:
        from robots.description import load_robot

        self.config = config
        self.log = log or (lambda msg: print(f"crp serve: {msg}", file=sys.stderr, flush=True))
        self.robots: dict[str, str] = {}  # robot name -> how to load it (builtin name or .toml path)
        for source in config.robots:
            robot = load_robot(source)  # DescriptionError: a clear CLI error
            keys.check_chunk(robot.name)
            self.robots[robot.name] = str(source)
        self.counts: dict[str, int] = {"ok": 0, "invalid_request": 0, "infeasible": 0, "timed_out": 0, "internal": 0}
        self._lock = threading.Lock()
        self.pool = WorkerPool(config.workers, max_pending=config.max_pending)
        self.session = None
        self._queryables = []
        self._publishers: dict[str, Any] = {}
        self._tokens = []
        self.started = time.time()

    def start(self) -> "PlanService":
        self.pool.wait_ready()
        self.session = open_session(self.config.zenoh)
        for name in self.robots:
            self._publishers[name] = self.session.declare_publisher(keys.trajectory_key(name))
            self._queryables.append(self.session.declare_queryable(
                keys.plan_key(name), lambda q, robot=name: self._on_query(q, robot)))
            self._tokens.append(self.session.liveliness().declare_token(
                keys.planner_token(name, self.config.service_id)))
        self.log(f"ready: {', '.join(keys.plan_key(n) for n in self.robots)} "
                 f"({self.config.workers} workers, time limit {self.config.time_limit_s:g} s, "
                 f"{'signing with key ' + key_id(self.config.key) if self.config.key else 'NOT signing (no key)'}, "
                 f"zenoh {self.config.zenoh.describe()})")
        return self

    # -- query handling ----------------------------------------------------------------------
    def _count(self, code: str) -> None:
        with self._lock:
            self.counts[code] = self.counts.get(code, 0) + 1

    def _reply_error(self, query, code: str, message: str, details: dict | None = None) -> None:
        self._count(code)
        try:
            query.reply_err(error_payload(code, message, details))
        finally:
            query.drop()

    def _on_query(self, query, robot: str) -> None:
        received = time.monotonic()
        try:
            self._handle(query, robot, received)
        except Exception as exc:  # never leave a query without a reply
            try:
                self._reply_error(query, "internal", f"{type(exc).__name__}: {exc}")
            except Exception:
                pass

    def _handle(self, query, robot: str, received: float) -> None:
        params = str(query.parameters) if query.parameters is not None else ""
        if params.split(";")[0].split("=")[0] == "ping":
            self._count("ok")
            body = {"format": REPLY_FORMAT, "ok": True, "pong": True, "service": self.config.service_id,
                    "robot": robot, "pool": self.pool.stats(), "counts": dict(self.counts)}
            try:
                query.reply(query.key_expr, json.dumps(body).encode())
            finally:
                query.drop()
            return
        raw = query.payload.to_bytes() if query.payload is not None else b""
        limit = self.config.max_payload_bytes
        if len(raw) > limit:
            return self._reply_error(query, "invalid_request", f"payload: {len(raw)} bytes, limit {limit} bytes")
        if not raw:
            return self._reply_error(query, "invalid_request", "payload: empty; expected a JSON plan request")
        try:
            data = json.loads(raw.decode("utf-8"), parse_constant=_reject_constant)
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            return self._reply_error(query, "invalid_request", f"payload: not valid JSON ({str(exc)[:200]})")
        try:
            request, publish, time_limit = self.parse(data, robot)
        except PlanningError as exc:
            return self._reply_error(query, exc.code, str(exc), exc.details)
        job_request = request.to_dict()
        job_request["robot"] = self.robots[request.robot]
        self.pool.submit(Job(job_request, received + time_limit,
                             lambda result, timing: self._finish(query, robot, result, timing, publish, received),
                             received))

    def parse(self, data: Any, robot: str) -> tuple[PlanRequest, bool, float]:
        """Service fields + a validated request for ``robot`` (RequestError on anything wrong)."""
        if not isinstance(data, dict):
            raise RequestError(f"request: expected a JSON object, got {type(data).__name__}")
        data = dict(data)
        publish = data.pop("publish", False)
        if not isinstance(publish, bool):
            raise RequestError(f"publish: got {publish!r}, expected true or false")
        time_limit = data.pop("time_limit_s", self.config.time_limit_s)
        if (not isinstance(time_limit, (int, float)) or isinstance(time_limit, bool) or not math.isfinite(time_limit)
                or not 0 < time_limit <= self.config.max_time_limit_s):
            raise RequestError(f"time_limit_s: got {time_limit!r}, expected a number in (0, {self.config.max_time_limit_s:g}] s")
        data.setdefault("robot", robot)
        request = PlanRequest.from_dict(data)
        if request.robot != robot:
            raise RequestError(f"robot: got {request.robot!r} on the key of '{robot}' "
                               f"({keys.plan_key(robot)}); send it to {keys.PREFIX}/<robot>/plan")
        return request, publish, float(time_limit)

    def _finish(self, query, robot: str, result: dict, timing: dict, publish: bool, received: float) -> None:
        try:
            if not result.get("ok"):
                err = result.get("error", {})
                return self._reply_error(query, err.get("code", "internal"), err.get("message", "unknown error"),
                                         err.get("details"))
            traj = result["trajectory"]
            envelope = make_envelope(traj, self.config.key)
            published = False
            if publish:
                self._publishers[robot].put(json.dumps(envelope, allow_nan=False).encode("utf-8"))
                published = True
            body = {"format": REPLY_FORMAT, "ok": True, "id": envelope["id"], "checksum": envelope["checksum"],
                    "signed": "signature" in envelope, "published": published,
                    "published_on": keys.trajectory_key(robot) if published else None,
                    "service": self.config.service_id,
                    "solver": traj.get("meta", {}).get("timings", {}), "trajectory": traj}
            if "signature" in envelope:
                body["envelope"] = {k: v for k, v in envelope.items() if k != "trajectory"}
            text = json.dumps(body, allow_nan=False)
            self._count("ok")
            # service_s is taken after the reply is serialised, just before it is handed to zenoh,
            # so that round trip - service_s is the transport's share alone
            timing = {**timing, "planning_s": result.get("planning_s"), "service_s": time.monotonic() - received}
            text = text[:-1] + ',"timing":' + json.dumps(timing, allow_nan=False) + "}"
            try:
                query.reply(query.key_expr, text.encode("utf-8"))
            finally:
                query.drop()
        except Exception as exc:
            try:
                self._reply_error(query, "internal", f"{type(exc).__name__}: {exc}")
            except Exception:
                pass

    def stats(self) -> dict:
        return {"service": self.config.service_id, "robots": list(self.robots), "counts": dict(self.counts),
                "pool": self.pool.stats(), "uptime_s": time.time() - self.started}

    def close(self) -> None:
        close_quietly(self.session, self._queryables + self._tokens + list(self._publishers.values()))
        self.session = None
        self.pool.close()
