"""The executor's crash-safe, append-only log (JSON Lines with a CRC per line).

Every record is one line ``{"seq": 17, "t": <unix s>, "kind": "tick", ..., "crc": "1a2b3c4d"}``;
``crc`` is CRC-32 of the line's bytes before ``,"crc"`` so a torn or corrupted line is detected,
and ``seq`` counts records without gaps.

Sync policy (why it survives ``kill -9``):

* each record is handed to the kernel with a single ``os.write`` on an ``O_APPEND`` descriptor at
  the moment it is produced (no user-space buffer). A killed process loses nothing it has
  written: the page cache belongs to the kernel;
* a sync thread calls ``fsync`` every ``sync_interval_s`` (default 0.1 s) and at once after
  events that matter (trajectory accepted or rejected, command, fault, shutdown), without
  blocking the control loop. ``synced_seq`` is the last record known to be on disk: after a power
  loss or kernel crash at most the records after it are lost;
* on open, the tail is checked: a last line without its newline, or whose CRC fails (a write torn
  by the crash), is cut off and reported (``recovered`` record, :attr:`ExecLog.recovery`);
  ``seq`` continues after the last good record.
"""

from __future__ import annotations

import json
import os
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

LOG_FORMAT = "crp-exec-log/1"
TAIL_BYTES = 1 << 20


class LogError(Exception):
    """The log is corrupt in the middle (not just a torn last line)."""


def encode(record: dict) -> bytes:
    body = json.dumps(record, separators=(",", ":"), allow_nan=False)[:-1]
    crc = zlib.crc32(body.encode("utf-8")) & 0xFFFFFFFF
    return f'{body},"crc":"{crc:08x}"}}\n'.encode("utf-8")


def decode(line: bytes) -> dict | None:
    """A record, or None when the line is torn or corrupt."""
    text = line.rstrip(b"\n")
    marker = text.rfind(b',"crc":"')
    if marker < 0 or not text.endswith(b'"}') or len(text) - marker != len(b',"crc":"') + 10:
        return None
    body, crc = text[:marker], text[marker + 8:marker + 16]
    try:
        if int(crc, 16) != zlib.crc32(body) & 0xFFFFFFFF:
            return None
        return json.loads(text)
    except ValueError:
        return None


@dataclass
class Recovery:
    """What opening an existing log found."""

    existed: bool = False
    dropped_bytes: int = 0
    dropped_lines: int = 0
    last_seq: int = -1
    last_kind: str | None = None
    clean_shutdown: bool = True
    last_state: dict = field(default_factory=dict)


def _scan_tail(fd: int, size: int) -> tuple[int, Recovery]:
    """The offset just after the last good record in the tail, and what was found."""
    rec = Recovery(existed=size > 0)
    start = max(0, size - TAIL_BYTES)
    data = os.pread(fd, size - start, start)
    if start > 0:  # skip the first, possibly cut, line of the window
        cut = data.find(b"\n")
        data, start = (data[cut + 1:], start + cut + 1) if cut >= 0 else (b"", size)
    lines = data.split(b"\n")
    complete = lines[:-1]
    tail = lines[-1]
    good_end = start + sum(len(x) + 1 for x in complete)
    dropped = len(tail)
    dropped_lines = 1 if tail else 0
    # walk back over complete lines whose CRC fails (torn writes that left a newline)
    while complete:
        record = decode(complete[-1] + b"\n")
        if record is not None:
            rec.last_seq = int(record.get("seq", -1))
            rec.last_kind = record.get("kind")
            rec.clean_shutdown = record.get("kind") == "shutdown"
            break
        bad = complete.pop()
        good_end -= len(bad) + 1
        dropped += len(bad) + 1
        dropped_lines += 1
    for line in reversed(complete):
        record = decode(line + b"\n")
        if record and record.get("kind") in ("state", "open", "recovered"):
            rec.last_state = {k: record.get(k) for k in ("mode", "trajectory", "setpoint") if k in record}
            break
    rec.dropped_bytes = dropped
    rec.dropped_lines = dropped_lines
    return good_end, rec


class ExecLog:
    """Append-only log; thread-safe :meth:`append`; background fsync (see the module docstring)."""

    def __init__(self, path: str | Path, sync_interval_s: float = 0.1) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.sync_interval_s = float(sync_interval_s)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            size = os.fstat(fd).st_size
            good_end, self.recovery = _scan_tail(fd, size)
            if good_end < size:
                os.ftruncate(fd, good_end)
                os.fsync(fd)
        finally:
            os.close(fd)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        self._lock = threading.Lock()
        self.seq = self.recovery.last_seq + 1
        self.written_seq = self.recovery.last_seq
        self.synced_seq = self.recovery.last_seq
        self._wake = threading.Event()
        self._closing = False
        self._sync_lock = threading.Lock()
        self._thread = threading.Thread(target=self._sync_loop, name="execlog-sync", daemon=True)
        self._thread.start()

    def append(self, kind: str, urgent: bool = False, **fields: Any) -> int:
        """Write one record now (one ``os.write``); ``urgent`` asks the sync thread to fsync soon."""
        with self._lock:
            seq = self.seq
            line = encode({"seq": seq, "t": time.time(), "kind": kind, **fields})
            os.write(self._fd, line)
            self.seq += 1
            self.written_seq = seq
        if urgent:
            self._wake.set()
        return seq

    def sync(self) -> int:
        """fsync now; returns the seq known to be on disk."""
        with self._sync_lock:
            upto = self.written_seq
            if self._fd >= 0:
                os.fsync(self._fd)
            self.synced_seq = max(self.synced_seq, upto)
            return self.synced_seq

    def _sync_loop(self) -> None:
        while not self._closing:
            self._wake.wait(self.sync_interval_s)
            self._wake.clear()
            if self._closing:
                return
            try:
                if self.written_seq > self.synced_seq:
                    self.sync()
            except OSError:
                return

    def close(self) -> None:
        if self._fd < 0:
            return
        self._closing = True
        self._wake.set()
        self._thread.join(timeout=2.0)
        self.sync()
        os.close(self._fd)
        self._fd = -1


def read_log(path: str | Path, strict: bool = True) -> Iterator[dict]:
    """Every record in order. ``strict``: a bad line anywhere but at the very end, or a gap in
    ``seq``, raises LogError (the end may hold one torn line, skipped)."""
    expected = None
    with open(path, "rb") as handle:
        lines = handle.read().split(b"\n")
    last_index = len(lines) - 2 if lines and lines[-1] == b"" else len(lines) - 1
    for i, line in enumerate(lines):
        if not line:
            continue
        record = decode(line + b"\n")
        last = i == last_index
        if record is None:
            if strict and not last:
                raise LogError(f"{path}: line {i + 1} is corrupt (CRC mismatch or cut)")
            continue
        if strict and expected is not None and record["seq"] != expected:
            raise LogError(f"{path}: line {i + 1} has seq {record['seq']}, expected {expected} (records missing)")
        expected = record["seq"] + 1
        yield record
