"""Trajectory ids this executor has received, kept on disk beside its log, so that a captured
signed envelope cannot be played twice, not even after a restart.

An id is claimed once its signature verified (accepted or refused on the limits alike). Ids older
than the acceptance horizon (``--max-age`` + clock skew) need not be kept: the age check refuses
those envelopes anyway. The file is JSON Lines ``{"id", "issued_at"}``, appended with one
``os.write`` per id and compacted when opened.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

from planner.fileio import atomic_write_text


class SeenIds:
    def __init__(self, path: str | Path, horizon_s: float) -> None:
        self.path = Path(path)
        self.horizon_s = float(horizon_s)
        self._ids: dict[str, float] = {}
        self._lock = threading.Lock()
        now = time.time()
        if self.path.exists():
            for line in self.path.read_text(errors="replace").splitlines():
                try:
                    rec = json.loads(line)
                    if now - float(rec["issued_at"]) <= self.horizon_s:
                        self._ids[str(rec["id"])] = float(rec["issued_at"])
                except (ValueError, KeyError, TypeError):
                    continue   # a torn last line after a crash
        atomic_write_text(self.path,
                          "".join(json.dumps({"id": i, "issued_at": t}) + "\n" for i, t in self._ids.items()))
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)

    def claim(self, traj_id: str, issued_at: float | None) -> bool:
        """True the first time ``traj_id`` is seen (and remember it), False on a repeat."""
        issued = time.time() if not isinstance(issued_at, (int, float)) else float(issued_at)
        with self._lock:
            if traj_id in self._ids:
                return False
            if len(self._ids) > 10_000:
                cutoff = time.time() - self.horizon_s
                self._ids = {i: t for i, t in self._ids.items() if t >= cutoff}
            self._ids[traj_id] = issued
            try:
                os.write(self._fd, (json.dumps({"id": traj_id, "issued_at": issued}) + "\n").encode())
            except OSError:
                pass   # still refused in memory for this run
            return True

    def __contains__(self, traj_id: str) -> bool:
        return traj_id in self._ids

    def close(self) -> None:
        try:
            os.close(self._fd)
        except OSError:
            pass
