"""Trajectory intake: everything a received trajectory goes through before the control loop may
see it (parse, authenticate, validate against this robot's limits), run in its own process.

Why a process: ``json.loads`` and the whole-trajectory check of a multi-megabyte payload hold the
GIL for tens of milliseconds, and anyone who reaches the zenoh network can send one. In a
spawned process they cannot delay a control tick; what comes back is a compact, already
validated :class:`Checked` (the arrays the executor plays, the signed header), unpickled in well
under a millisecond. The size of a payload is checked before it is even copied out of zenoh.

``check_envelope`` is the same check, callable in-process (tests, the offline digital twin).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import queue
import threading
from dataclasses import dataclass
from typing import Any, Callable

from planner.executor.limits import ExecutorLimits, Rejected
from planner.security import SecurityError, verify_envelope
from planner.trajectory import Trajectory

DEFAULT_MAX_BYTES = 8 << 20     # a 3600 s, 4-tendon trajectory at 100 Hz is ~ 60 MB; at 10 Hz ~ 6 MB
HEADER_FIELDS = ("format", "id", "robot", "executor", "issued_at", "checksum", "key_id")


@dataclass
class Checked:
    """A trajectory that passed authentication and validation, and its signed header."""

    header: dict             # the envelope without its trajectory (id, issued_at, executor, checksum, key_id)
    traj: Trajectory


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def check_envelope(envelope: Any, key: bytes | None, limits: ExecutorLimits, *,
                   allow_unsigned: bool = False) -> Checked:
    """Authenticate (HMAC envelope) and validate a parsed envelope; raises Rejected."""
    if key is None:
        if not allow_unsigned:
            raise Rejected("unsigned", "executor has no trajectory key; it refuses every trajectory")
        data = envelope.get("trajectory") if isinstance(envelope, dict) and "trajectory" in envelope else envelope
    else:
        try:
            data = verify_envelope(envelope, key)
        except SecurityError as exc:
            raise Rejected(exc.reason, str(exc)) from None
    try:
        traj = limits.validate(data)
    except Rejected:
        raise
    except Exception as exc:  # anything a hostile trajectory provokes is its own fault, not ours
        raise Rejected("malformed", f"trajectory: {type(exc).__name__}: {exc}") from None
    traj.shapes = []          # not played; keeps what crosses the process boundary small
    header = {k: envelope.get(k) for k in HEADER_FIELDS if isinstance(envelope, dict) and k in envelope}
    if "checksum" not in header:
        header["checksum"] = traj.checksum()
    return Checked(header, traj)


def rejection(envelope: Any, exc: Rejected) -> dict:
    """The verdict for a refused envelope (parsed, or None when it never parsed)."""
    traj_id = envelope.get("id") if isinstance(envelope, dict) and isinstance(envelope.get("id"), str) else None
    return {"accepted": False, "id": traj_id, "reason": exc.reason, "message": str(exc),
            "key_id": envelope.get("key_id") if isinstance(envelope, dict) else None}


def too_large(size: int, max_bytes: int) -> Rejected | None:
    """Refusal of a payload by its size alone (decided before it is copied or parsed)."""
    if size > max_bytes:
        return Rejected("too_large", f"payload of {size} bytes; this executor takes at most {max_bytes} bytes")
    return None


def parse_and_check(raw: bytes, key: bytes | None, limits: ExecutorLimits, *, allow_unsigned: bool = False,
                    max_bytes: int = DEFAULT_MAX_BYTES) -> Checked | dict:
    """Raw bytes -> Checked, or a rejection verdict ``{"accepted": False, "id", "reason", "message"}``."""
    envelope = None
    try:
        oversized = too_large(len(raw), max_bytes)
        if oversized:
            raise oversized
        try:
            envelope = json.loads(raw.decode("utf-8"), parse_constant=_reject_constant)
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            raise Rejected("malformed", f"not JSON: {str(exc)[:200]}") from None
        return check_envelope(envelope, key, limits, allow_unsigned=allow_unsigned)
    except Rejected as exc:
        return rejection(envelope, exc)


def _intake_main(conn, key, limits, allow_unsigned, max_bytes) -> None:
    """The intake process: one payload in, one verdict out, until the pipe closes."""
    while True:
        try:
            raw = conn.recv_bytes()
        except (EOFError, OSError):
            return
        try:
            result = parse_and_check(raw, key, limits, allow_unsigned=allow_unsigned, max_bytes=max_bytes)
        except BaseException as exc:  # noqa: BLE001 - the executor must always get an answer
            result = {"accepted": False, "id": None, "reason": "malformed", "message": f"{type(exc).__name__}: {exc}"}
        try:
            conn.send(result)
        except (OSError, ValueError):
            return


class Intake:
    """A spawned intake process and the thread that feeds it. :meth:`submit` never blocks: a
    payload over ``max_bytes`` is refused before it is copied, and at most ``max_pending``
    payloads wait (beyond that: ``busy``). ``done(result)`` runs on the feeder thread."""

    def __init__(self, key: bytes | None, limits: ExecutorLimits, *, allow_unsigned: bool = False,
                 max_bytes: int = DEFAULT_MAX_BYTES, max_pending: int = 4, start_timeout_s: float = 60.0) -> None:
        self.key = key
        self.limits = limits
        self.allow_unsigned = allow_unsigned
        self.max_bytes = int(max_bytes)
        self.start_timeout_s = start_timeout_s
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(max_pending)))
        self._proc = None
        self._conn = None
        self._thread = threading.Thread(target=self._feed, name="executor-intake", daemon=True)
        self._closing = False
        self.restarts = 0

    def start(self) -> "Intake":
        self._spawn()
        self._thread.start()
        return self

    def _spawn(self) -> None:
        ctx = mp.get_context("spawn")   # fork hangs zenoh
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_intake_main, name="crp-executor-intake", daemon=True,
                           args=(child, self.key, self.limits, self.allow_unsigned, self.max_bytes))
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent

    def too_large(self, size: int) -> dict | None:
        """The rejection verdict for a payload of ``size`` bytes over the cap, else None."""
        oversized = too_large(size, self.max_bytes)
        return rejection(None, oversized) if oversized else None

    def submit(self, raw: bytes, done: Callable[[Any], None]) -> bool:
        """Queue a payload; False when the intake is full (the caller answers ``busy``)."""
        try:
            self._queue.put_nowait((raw, done))
            return True
        except queue.Full:
            return False

    def _feed(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            raw, done = item
            try:
                self._conn.send_bytes(raw)
                result = self._conn.recv()
            except (EOFError, OSError, BrokenPipeError) as exc:
                if self._closing:
                    return
                result = {"accepted": False, "id": None, "reason": "malformed",
                          "message": f"intake process died on this payload ({type(exc).__name__}); restarted"}
                self.restarts += 1
                self._kill()
                self._spawn()
            try:
                done(result)
            except Exception:
                pass

    def _kill(self) -> None:
        if self._proc is not None:
            self._proc.kill()
            self._proc.join(timeout=5)
        if self._conn is not None:
            self._conn.close()

    def close(self) -> None:
        self._closing = True
        try:
            self._queue.put_nowait(None)
        except queue.Full:
            pass
        self._kill()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
