"""The planning service: a zenoh queryable ``crp/@v1/<robot>/plan`` per served robot.

A query's payload is a JSON plan request (``crp-plan-request/1``, see planner/request.py) plus
service fields: ``publish`` (bool: deliver the signed plan to an executor and wait for its
verdict), ``executor`` (which one; default the one alive for the robot), ``time_limit_s`` (at
most ``--max-time-limit``, counted from receipt, queueing included) and ``auth`` (the operator's
signature, :mod:`planner.auth`; required for ``publish``, and the only way to get the signed
envelope back). The reply is ``crp-plan-reply/1`` JSON: on success ``{"ok": true, "id",
"checksum", "signed", "published", "delivery", "trajectory", "timing", "solver"}``; otherwise an
error reply (``reply_err``) ``{"ok": false, "error": {"code", "message", "details"}}`` with code
invalid_request, unauthorized, too_large, infeasible, timed_out or internal. Every query gets
exactly one reply, whatever its payload (the zenoh callback catches everything: a query whose
handler raises would get no reply at all).

Cheap checks (size, JSON, signature, request fields, robot) run on the zenoh callback thread;
planning runs in the :class:`~planner.service.pool.WorkerPool`.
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

from planner.auth import AuditThrottle, AuthError, ReplayGuard, Verifier, claimed_key_id
from planner.errors import PlanningError, RequestError
from planner.request import PlanRequest
from planner.security import key_id, make_envelope
from planner.service import keys
from planner.service.config import ZenohOptions, close_quietly, open_session
from planner.service.pool import Job, WorkerPool

REPLY_FORMAT = "crp-plan-reply/1"
BYTES_PER_SAMPLE = 700   # a 4-tendon sample in crp-trajectory/1 JSON with its predicted tip: ~ 500-600 bytes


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
    operators: Verifier = field(default_factory=lambda: Verifier("operator"))  # who may have plans published
    max_reply_bytes: int = 32 << 20
    delivery_timeout_s: float = 10.0
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    service_id: str = field(default_factory=lambda: uuid.uuid4().hex[:12])


def _too_large(rate: float, duration: float, size: float, limit: int) -> str:
    return (f"reply would be {size / 1e6:.1f} MB ({rate:g} Hz x {duration:g} s = {int(rate * duration) + 1} samples), "
            f"limit {limit / 1e6:.1f} MB (--max-reply): lower the rate or the duration, or split the path")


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
        self.counts: dict[str, int] = {"ok": 0, "invalid_request": 0, "unauthorized": 0, "too_large": 0,
                                       "infeasible": 0, "timed_out": 0, "internal": 0}
        self.replay = ReplayGuard()
        self._refusal_audit = AuditThrottle(10)
        self._lock = threading.Lock()
        self.pool = WorkerPool(config.workers, max_pending=config.max_pending)
        self.session = None
        self._queryables = []
        self._tokens = []
        self.started = time.time()

    def start(self) -> "PlanService":
        self.pool.wait_ready()
        # a daemon waits for its router to come up (a client, e.g. crp plan --remote, fails at once)
        self.session = open_session(self.config.zenoh,
                                    {"connect/timeout_ms": 60_000} if self.config.zenoh.connect else None)
        for name in self.robots:
            # the shared key (any service answers: fail-over) and this service's own key (a client
            # that spreads a batch over services sends each job to one of them)
            for key in (keys.plan_key(name), keys.service_plan_key(name, self.config.service_id)):
                self._queryables.append(self.session.declare_queryable(
                    key, lambda q, robot=name: self._on_query(q, robot)))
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
            request, service = self.parse(data, robot)
        except PlanningError as exc:
            if exc.code == "unauthorized":
                self._audit(data, exc)
            return self._reply_error(query, exc.code, str(exc), exc.details)
        job_request = request.to_dict()
        job_request["robot"] = self.robots[request.robot]
        self.pool.submit(Job(job_request, received + service["time_limit_s"],
                             lambda result, timing: self._finish(query, robot, result, timing, service, received),
                             received, client=service["client"]))

    def _audit(self, data: Any, exc: PlanningError) -> None:
        """One line per refused credential on the service log (stderr), at most 10 per second."""
        logged, held_back = self._refusal_audit.admit()
        if held_back:
            self.log(f"audit: {held_back} more refused requests in the last second not shown")
        if logged:
            self.log(f"audit: refused {'publish ' if isinstance(data, dict) and data.get('publish') else ''}request "
                     f"from {one_line(claimed_key_id(data))}: {exc.details.get('reason')}")

    def parse(self, data: Any, robot: str) -> tuple[PlanRequest, dict]:
        """A validated request for ``robot`` and the service fields (publish, executor,
        time_limit_s, who signed it); PlanningError on anything wrong, ``unauthorized`` for a
        publish request without a trusted operator's signature."""
        if not isinstance(data, dict):
            raise RequestError(f"request: expected a JSON object, got {type(data).__name__}")
        signer = None
        if data.get("auth") is not None or data.get("publish") is True:
            try:
                signer = self.config.operators.verify(data, guard=self.replay, expect={"robot": robot})
            except AuthError as exc:
                if data.get("publish") is True:
                    raise PlanningError(f"publish: refused ({exc.reason}): {exc}; only requests signed by a trusted "
                                        "operator key are published", code="unauthorized",
                                        details={"reason": exc.reason}) from None
                raise PlanningError(f"auth: {exc}", code="unauthorized", details={"reason": exc.reason}) from None
        data = dict(data)
        data.pop("auth", None)
        publish = data.pop("publish", False)
        if not isinstance(publish, bool):
            raise RequestError(f"publish: got {publish!r}, expected true or false")
        executor = data.pop("executor", None)
        if executor is not None:
            try:
                keys.check_chunk(executor, "executor")
            except ValueError as exc:
                raise RequestError(f"executor: {exc}") from None
        time_limit = data.pop("time_limit_s", self.config.time_limit_s)
        if (not isinstance(time_limit, (int, float)) or isinstance(time_limit, bool) or not math.isfinite(time_limit)
                or not 0 < time_limit <= self.config.max_time_limit_s):
            raise RequestError(f"time_limit_s: got {time_limit!r}, "
                               f"expected a number in (0, {self.config.max_time_limit_s:g}] s")
        data.setdefault("robot", robot)
        request = PlanRequest.from_dict(data)
        if request.robot != robot:
            raise RequestError(f"robot: got {request.robot!r} on the key of '{robot}' "
                               f"({keys.plan_key(robot)}); send it to {keys.PREFIX}/<robot>/plan")
        if request.duration is not None:
            estimate = (request.rate * request.duration + 1) * BYTES_PER_SAMPLE
            if estimate > self.config.max_reply_bytes:
                raise PlanningError(_too_large(request.rate, request.duration, estimate, self.config.max_reply_bytes),
                                    code="too_large")
        return request, {"publish": publish, "executor": executor, "time_limit_s": float(time_limit),
                         "signer": signer, "client": signer or "anonymous"}

    def _finish(self, query, robot: str, result: dict, timing: dict, service: dict, received: float) -> None:
        try:
            if not result.get("ok"):
                err = result.get("error", {})
                return self._reply_error(query, err.get("code", "internal"), err.get("message", "unknown error"),
                                         err.get("details"))
            traj = result["trajectory"]
            signed = service["signer"] is not None and self.config.key is not None
            target, problem = service["executor"], None
            if service["publish"]:
                target, problem = self._target(robot, target)
            envelope = make_envelope(traj, self.config.key if signed else None, executor=target)
            body = {"format": REPLY_FORMAT, "ok": True, "id": envelope["id"], "checksum": envelope["checksum"],
                    "signed": signed, "published": False, "published_on": None, "delivery": None,
                    "service": self.config.service_id,
                    "solver": traj.get("meta", {}).get("timings", {}), "trajectory": traj}
            if service["publish"]:
                delivery = problem or self._deliver(robot, envelope, target)
                body["delivery"] = delivery
                body["published"] = bool(delivery.get("accepted"))
                body["published_on"] = delivery.get("key")
            if signed:
                # only the operator who signed the request gets the signed envelope (an anonymous
                # client gets the trajectory, but nothing an executor would play)
                body["envelope"] = {k: v for k, v in envelope.items() if k != "trajectory"}
            text = json.dumps(body, allow_nan=False)
            if len(text) > self.config.max_reply_bytes:
                n = len(traj.get("points", []))
                duration = traj["points"][-1]["time_from_start"] if n else 0.0
                return self._reply_error(query, "too_large", _too_large(n / duration if duration else 0.0, duration,
                                                                        len(text), self.config.max_reply_bytes))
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

    def _target(self, robot: str, executor: str | None) -> tuple[str | None, dict | None]:
        """The executor to deliver to (the named one, else the one alive), or why there is none."""
        if self.config.key is None:
            return executor, {"accepted": False, "reason": "unsigned",
                              "message": "this service has no trajectory key; executors refuse unsigned trajectories"}
        if executor is not None:
            return executor, None
        alive = self._executors(robot)
        if len(alive) == 1:
            return alive[0], None
        return None, {"accepted": False, "reason": "no_executor" if not alive else "ambiguous",
                      "message": (f"no executor of {robot} is alive" if not alive else
                                  f"{len(alive)} executors of {robot} are alive ({', '.join(alive)}): name one with "
                                  "'executor'")}

    def _deliver(self, robot: str, envelope: dict, executor: str) -> dict:
        """Hand the signed envelope to one executor over its load queryable and return its
        verdict: "published" means received and validated by that executor."""
        key = keys.executor_load_key(robot, executor)
        payload = json.dumps(envelope, allow_nan=False).encode("utf-8")
        try:
            for reply in self.session.get(key, payload=payload, timeout=self.config.delivery_timeout_s):
                raw = reply.ok.payload if reply.ok is not None else reply.err.payload
                verdict = json.loads(raw.to_bytes().decode("utf-8"))
                return {"executor": executor, "key": key, **verdict} if isinstance(verdict, dict) else \
                    {"executor": executor, "accepted": False, "reason": "malformed", "message": "bad acknowledgement"}
        except Exception as exc:
            return {"executor": executor, "accepted": False, "reason": "delivery_failed", "message": str(exc)}
        return {"executor": executor, "accepted": False, "reason": "no_answer",
                "message": f"executor {executor} did not acknowledge within {self.config.delivery_timeout_s:g} s"}

    def _executors(self, robot: str) -> list[str]:
        prefix = keys.executors_selector(robot)[:-1]
        found = []
        for reply in self.session.liveliness().get(keys.executors_selector(robot), timeout=2.0):
            if reply.ok is not None:
                found.append(str(reply.ok.key_expr)[len(prefix):])
        return sorted(set(found))

    def stats(self) -> dict:
        return {"service": self.config.service_id, "robots": list(self.robots), "counts": dict(self.counts),
                "pool": self.pool.stats(), "uptime_s": time.time() - self.started}

    def close(self) -> None:
        close_quietly(self.session, self._queryables + self._tokens)
        self.session = None
        self.pool.close()
