"""The executor on zenoh.

Key expressions (``crp/@v1/<robot>/...``):

* ``executor/<id>``: liveliness token;
* ``trajectory``: subscription to signed envelopes (anyone with the planner's key may publish);
* ``executor/<id>/load``: queryable taking one signed envelope and answering with the verdict
  (id, checksum, accepted or the reason): the planner's acknowledged delivery;
* ``executor/<id>/cmd``: queryable for commands, signed by an operator key (``status`` is free);
* ``executor/<id>/state``: state messages, each signed with the executor's key when it has one.

What the network can and cannot do to the control loop: payload sizes are checked before a byte
is copied out of zenoh; parsing, authentication and validation of trajectories run in the intake
process (:mod:`.intake`); commands are small (capped) and verified on the zenoh thread; state is
signed and published by a publisher thread that coalesces periodic states to at most 100 Hz
(events are never dropped), so the control thread only hands over a dict. Losing the link to the router while
moving is a safe hold (deadman).
"""

from __future__ import annotations

import collections
import json
import threading
import time
from typing import Any

from planner.auth import Signer
from planner.executor.core import Executor
from planner.executor.intake import Checked, Intake
from planner.service import keys
from planner.service.config import ZenohOptions, close_quietly, open_session

MAX_COMMAND_BYTES = 16 << 10
CONNECT_WAIT_MS = 60_000


class StatePublisher(threading.Thread):
    """Signs and publishes state messages off the control thread: the latest periodic state
    replaces an unsent one, events queue (bounded) and go first."""

    def __init__(self, publisher, signer: Signer | None, max_rate_hz: float = 100.0) -> None:
        super().__init__(name="executor-state", daemon=True)
        self.publisher = publisher
        self.signer = signer
        self.min_interval = 1.0 / max_rate_hz     # periodic states; events go at once
        self._last_periodic = 0.0
        self._cond = threading.Condition()
        self._events: collections.deque = collections.deque(maxlen=1000)
        self._latest: dict | None = None
        self._closing = False
        self.sent = 0

    def offer(self, message: dict) -> None:
        with self._cond:
            if message.get("event") is not None:
                self._events.append(message)
            else:
                self._latest = message
            self._cond.notify()

    def encode(self, message: dict) -> bytes:
        if self.signer is not None:
            message = self.signer.sign(message)
        return json.dumps(message, allow_nan=False, separators=(",", ":")).encode("utf-8")

    def run(self) -> None:
        while True:
            with self._cond:
                while not self._events and self._latest is None and not self._closing:
                    self._cond.wait()
                if self._events:
                    message = self._events.popleft()
                elif self._latest is not None:
                    wait = self._last_periodic + self.min_interval - time.monotonic()
                    if wait > 0 and not self._closing:
                        self._cond.wait(wait)     # a newer state may replace it meanwhile
                        continue
                    message, self._latest = self._latest, None
                    self._last_periodic = time.monotonic()
                else:
                    return
            try:
                self.publisher.put(self.encode(message))
                self.sent += 1
            except Exception:
                pass

    def close(self) -> None:
        with self._cond:
            self._closing = True
            self._cond.notify()
        self.join(timeout=2)


class ExecutorNode:
    def __init__(self, executor: Executor, options: ZenohOptions, *, signer: Signer | None = None,
                 max_trajectory_bytes: int | None = None) -> None:
        self.executor = executor
        self.options = options
        self.signer = signer
        self.session = None
        self._entities: list[Any] = []
        ex = executor
        kw = {} if max_trajectory_bytes is None else {"max_bytes": max_trajectory_bytes}
        self.intake = Intake(ex.key, ex.limits, allow_unsigned=ex.allow_unsigned, **kw)
        self._routers: set[str] = set()
        self._had_link = False

    def start(self) -> "ExecutorNode":
        ex = self.executor
        robot = ex.robot.name
        self.intake.start()
        # zenoh itself drops a message over twice the intake's cap while it arrives, before it is
        # assembled (the link stays up); between the cap and twice it, the intake refuses it by
        # its size, with a record in the log
        settings = {"transport/link/rx/max_message_size": 2 * self.intake.max_bytes}
        if self.options.connect:
            settings["connect/timeout_ms"] = CONNECT_WAIT_MS   # a daemon waits for its router to come up
        self.session = open_session(self.options, settings)
        publisher = self.session.declare_publisher(keys.executor_state_key(robot, ex.id))
        self.states = StatePublisher(publisher, self.signer)
        self.states.start()
        self._entities = [publisher]
        if self.options.connect:
            # the deadman watches the links this executor opened (to its router or peers)
            self._entities.append(self.session.info.declare_transport_events_listener(self._on_transport, history=True))
        self._entities += [
            self.session.declare_subscriber(keys.trajectory_key(robot), self._on_trajectory),
            self.session.declare_queryable(keys.executor_load_key(robot, ex.id), self._on_load),
            self.session.declare_queryable(keys.executor_cmd_key(robot, ex.id), self._on_command),
            self.session.liveliness().declare_token(keys.executor_key(robot, ex.id)),
        ]
        ex.attach(self.states.offer)   # now the events from start-up ('recovered') reach the state topic
        ex.start()
        ex._publish_state()
        return self

    # -- link (deadman) -------------------------------------------------------------------------
    def _on_transport(self, event) -> None:
        try:
            zid = str(event.transport.zid)
            if str(event.kind).endswith("PUT"):
                self._routers.add(zid)
                if self._had_link and len(self._routers) == 1:
                    self.executor.link_event("restored", f"link to {event.transport.whatami} {zid[:12]} up")
                self._had_link = True
            else:
                self._routers.discard(zid)
                if self._had_link and not self._routers:
                    self.executor.link_event("lost", f"link to {event.transport.whatami} {zid[:12]} closed")
        except Exception:
            pass

    # -- trajectories ---------------------------------------------------------------------------
    def _admit(self, result) -> dict:
        if isinstance(result, Checked):
            return self.executor.accept(result)
        return self.executor.reject(result)

    def _on_trajectory(self, sample) -> None:
        try:
            oversized = self.intake.too_large(len(sample.payload))   # before any copy
            if oversized:
                self.executor.reject(oversized)
                return
            if not self.intake.submit(sample.payload.to_bytes(), self._admit):
                self.executor.reject({"id": None, "reason": "busy",
                                      "message": "too many trajectories waiting for validation"})
        except Exception:
            pass

    def _on_load(self, query) -> None:
        """Acknowledged delivery: the verdict goes back to the querier (the planner)."""
        def answer(verdict: dict, query=query) -> None:
            try:
                query.reply(query.key_expr, json.dumps(verdict, allow_nan=False, default=str).encode())
            except Exception:
                pass
            finally:
                query.drop()

        try:
            size = len(query.payload) if query.payload is not None else 0
            oversized = self.intake.too_large(size)
            if oversized:
                return answer(self.executor.reject(oversized))
            raw = query.payload.to_bytes() if query.payload is not None else b""
            if not self.intake.submit(raw, lambda result: answer(self._admit(result))):
                answer(self.executor.reject({"id": None, "reason": "busy",
                                             "message": "too many trajectories waiting for validation"}))
        except Exception as exc:
            answer({"accepted": False, "id": None, "reason": "malformed", "message": f"{type(exc).__name__}: {exc}"})

    # -- commands -------------------------------------------------------------------------------
    def _on_command(self, query) -> None:
        def fail(message: str, reason: str = "malformed") -> None:
            try:
                query.reply_err(json.dumps({"ok": False, "reason": reason, "message": message}).encode())
            finally:
                query.drop()

        try:
            size = len(query.payload) if query.payload is not None else 0
            if size > MAX_COMMAND_BYTES:
                self.executor._audit_refusal({"ok": False, "command": None, "reason": "too_large", "by": "anonymous",
                                              "message": f"command of {size} bytes"})
                return fail(f"command: {size} bytes, limit {MAX_COMMAND_BYTES}", "too_large")
            raw = query.payload.to_bytes() if query.payload is not None else b""
            try:
                data = json.loads(raw.decode("utf-8")) if raw else {}
            except (UnicodeDecodeError, ValueError, RecursionError):
                data = None
            future = self.executor.command_message(data)

            def answer(f, query=query):
                try:
                    query.reply(query.key_expr, json.dumps(f.result(), allow_nan=False, default=str).encode())
                except Exception as exc:
                    try:
                        query.reply_err(json.dumps({"ok": False, "message": str(exc)}).encode())
                    except Exception:
                        pass
                finally:
                    query.drop()

            future.add_done_callback(answer)
        except Exception as exc:
            try:
                fail(f"{type(exc).__name__}: {exc}", "internal")
            except Exception:
                pass

    def close(self) -> None:
        self.executor.close()
        close_quietly(self.session, reversed(self._entities))
        self.session = None
        self.states.close()
        self.intake.close()
