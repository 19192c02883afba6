"""Benchmarks in the fixed JSON shape of ``crp bench NAME --json``. Each benchmark measures its
baseline in the same run and reports ratios, never absolute pass/fail timings in tests.

A benchmark is a module in :mod:`planner.bench.benches` defining ``BENCH``, ``SUMMARY`` and
``run(repeats: int | None, progress_factory) -> dict`` (use :func:`figure`, :func:`ratio` and
:func:`bench_result`). Scripts under ``benchmarks/`` call the same functions.
"""

from __future__ import annotations

import os
import platform
import time
from types import ModuleType
from typing import Callable

import numpy as np

from planner.errors import RequestError
from robots.plugins import constant, discover


def _bench_modules() -> dict[str, ModuleType]:
    return discover("planner.bench.benches", constant("BENCH"))


def bench_names() -> dict[str, str]:
    return {name: module.SUMMARY for name, module in sorted(_bench_modules().items())}


def get_bench(name: str) -> ModuleType:
    modules = _bench_modules()
    if name not in modules:
        raise RequestError(f"unknown benchmark '{name}'; benchmarks: {', '.join(sorted(modules)) or 'none'}")
    return modules[name]


def machine() -> str:
    import casadi

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, python {platform.python_version()}, numpy {np.__version__}, "
            f"casadi {casadi.__version__}")


def time_calls(fn: Callable[[], object], n: int, warmup: int = 1) -> np.ndarray:
    """Wall times (s) of n calls after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        fn()
        out[k] = time.perf_counter() - t0
    return out


def figure(name: str, samples_s, unit: str = "ms") -> dict:
    scale = {"ms": 1e3, "s": 1.0, "us": 1e6}[unit]
    arr = np.asarray(samples_s, dtype=float) * scale
    return {"name": name, "unit": unit, "median": float(np.median(arr)), "min": float(np.min(arr)),
            "max": float(np.max(arr)), "n": int(arr.size)}


def ratio(name: str, value: float, target: float | None = None, better: str = "higher") -> dict:
    out = {"name": name, "value": float(value)}
    if target is not None:
        out["target"] = float(target)
        out["pass"] = bool(value >= target if better == "higher" else value <= target)
    return out


def bench_result(bench: str, figures: list[dict], ratios: list[dict], **extra) -> dict:
    out = {"bench": bench, "machine": machine(), "figures": figures, "ratios": ratios}
    out.update(extra)
    return out


def played_lateness(executor, envelope: dict, before_start: Callable[[], object] | None = None,
                    extra_s: float = 10.0) -> np.ndarray:
    """Submit ``envelope`` to a started real-time executor, start it and wait until it is idle
    or faulted again; the lateness (s) of every tick of the playback. ``before_start`` runs
    between loading and starting (e.g. to start a flood)."""
    verdict = executor.submit(envelope)
    if not verdict.get("accepted"):
        raise RuntimeError(f"bench trajectory rejected: {verdict}")
    deadline = time.monotonic() + 5
    while executor.mode != "ready" and time.monotonic() < deadline:
        time.sleep(0.01)
    if before_start is not None:
        before_start()
    executor.command("start").result(timeout=5)
    mark = len(executor.lateness)
    duration = float(envelope["trajectory"]["points"][-1]["time_from_start"])
    deadline = time.monotonic() + duration + extra_s
    while executor.mode not in ("idle", "fault") and time.monotonic() < deadline:
        time.sleep(0.05)
    return np.array(list(executor.lateness)[mark:])


def plain_loop(rate_hz: float, seconds: float) -> np.ndarray:
    """The control-loop baseline: sleep to each deadline, do nothing; lateness (s) of every
    wake-up (what the machine gives any Python loop right now)."""
    period = 1.0 / rate_hz
    late = np.empty(int(seconds * rate_hz))
    next_t = time.perf_counter()
    for k in range(late.size):
        next_t += period
        remaining = next_t - time.perf_counter()
        if remaining > 0:
            time.sleep(remaining)
        late[k] = time.perf_counter() - next_t
    return late
