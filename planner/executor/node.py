"""The executor on zenoh: liveliness token ``crp/@v1/<robot>/executor/<id>``, subscription to
``crp/@v1/<robot>/trajectory``, state on ``.../executor/<id>/state`` (every ``state_every``
control ticks, and at once on every event), commands on the queryable ``.../executor/<id>/cmd``
(JSON ``{"command": "start" | "pause" | "resume" | "stop" | "e-stop" | "reset" | "status"}``).

Trajectories are authenticated and validated on a helper thread (zenoh callbacks share one
thread; a big trajectory takes milliseconds to check) and handed to the control loop.
"""

from __future__ import annotations

import json
import queue
import threading
from typing import Any

from planner.executor.core import COMMANDS, Executor
from planner.service import keys
from planner.service.config import ZenohOptions, close_quietly, open_session


class ExecutorNode:
    def __init__(self, executor: Executor, options: ZenohOptions) -> None:
        self.executor = executor
        self.options = options
        self.session = None
        self._entities: list[Any] = []
        self._inbox: queue.Queue = queue.Queue(maxsize=16)
        self._worker = threading.Thread(target=self._verify_loop, name="executor-verify", daemon=True)
        self._closing = False

    def start(self) -> "ExecutorNode":
        ex = self.executor
        robot = ex.robot.name
        self.session = open_session(self.options)
        self._publisher = self.session.declare_publisher(keys.executor_state_key(robot, ex.id))
        ex.publish = self._publish
        self._entities = [
            self._publisher,
            self.session.declare_subscriber(keys.trajectory_key(robot), self._on_trajectory),
            self.session.declare_queryable(keys.executor_cmd_key(robot, ex.id), self._on_command),
            self.session.liveliness().declare_token(keys.executor_key(robot, ex.id)),
        ]
        self._worker.start()
        ex.start()
        ex._publish_state()
        return self

    def _publish(self, message: dict) -> None:
        self._publisher.put(json.dumps(message, allow_nan=False).encode("utf-8"))

    def _on_trajectory(self, sample) -> None:
        try:
            raw = sample.payload.to_bytes()
            self._inbox.put_nowait(raw)
        except queue.Full:
            self.executor._event("rejected", accepted=False, id=None, reason="busy",
                                 message="too many trajectories waiting for validation")
        except Exception:
            pass

    def _verify_loop(self) -> None:
        while not self._closing:
            raw = self._inbox.get()
            if raw is None:
                return
            try:
                envelope = json.loads(raw.decode("utf-8"))
            except (UnicodeDecodeError, ValueError) as exc:
                verdict = {"accepted": False, "id": None, "reason": "malformed", "message": f"not JSON: {exc}"}
                self.executor.log.append("rejected", urgent=True, **verdict)
                self.executor._event("rejected", **verdict)
                continue
            try:
                self.executor.submit(envelope)
            except Exception as exc:  # never let a hostile message kill the verifier
                self.executor._event("rejected", accepted=False, id=None, reason="internal",
                                     message=f"{type(exc).__name__}: {exc}")

    def _on_command(self, query) -> None:
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            try:
                data = json.loads(raw.decode("utf-8")) if raw else {}
            except (UnicodeDecodeError, ValueError):
                data = None
            name = data.get("command") if isinstance(data, dict) else None
            if name not in COMMANDS:
                query.reply_err(json.dumps({"ok": False, "message": f"command: got {name!r}; allowed: "
                                                                    f"{', '.join(COMMANDS)}"}).encode())
                query.drop()
                return
            future = self.executor.command(name)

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
                query.reply_err(json.dumps({"ok": False, "message": f"{type(exc).__name__}: {exc}"}).encode())
                query.drop()
            except Exception:
                pass

    def close(self) -> None:
        self._closing = True
        try:
            self._inbox.put_nowait(None)
        except queue.Full:
            pass
        self.executor.close()
        close_quietly(self.session, reversed(self._entities))
        self.session = None
