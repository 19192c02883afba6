"""A small progress bar on stderr (stdout stays clean for ``--json``). Silent when stderr is not a
terminal unless forced, so logs and CI output are not flooded."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, label: str = "", enabled: bool | None = None, stream=None) -> None:
        self.total = max(1, int(total))
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.count = 0
        self.start = time.perf_counter()
        self._last = 0.0

    def update(self, step: int = 1, note: str = "") -> None:
        self.count = min(self.total, self.count + step)
        now = time.perf_counter()
        if not self.enabled or (now - self._last < 0.1 and self.count < self.total):
            return
        self._last = now
        frac = self.count / self.total
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        elapsed = now - self.start
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        self.stream.write(f"\r{self.label} [{bar}] {self.count}/{self.total} {elapsed:5.1f}s "
                          f"eta {eta:5.1f}s {note[:30]:30s}")
        if self.count >= self.total:
            self.stream.write("\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.count < self.total:
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def null_progress(total: int = 1, label: str = "") -> Progress:
    return Progress(total, label, enabled=False)
