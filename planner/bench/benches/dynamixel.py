"""``crp bench dynamixel``: the Dynamixel adapter at the executor's 500 Hz on four emulated
servos (protocol 2.0 on a pseudo-terminal, the bus in its own process as real servos need no
host CPU), through the real ``dynamixel-sdk``.

* exchange: one tick's SYNC_WRITE of the goals + SYNC_READ of present current/velocity/position,
  timed back to back; also with the port left non-blocking as the SDK opens it (its reader then
  spins a core), to show why the adapter gives the port a short read timeout;
* the bus process runs at SCHED_FIFO 49 where permitted: real servos answer without the host's CPU,
  an emulator queued behind other processes would measure the machine's load, not the adapter;
* jitter: the executor (``crp execute``'s default: control thread at SCHED_FIFO 50 when the
  process may) playing a 4 s trajectory at 500 Hz through the adapter; jitter = |actual -
  scheduled| tick start. Baseline in the same run: a plain Python loop sleeping to each
  deadline, same rate and duration. Target (issue 19): p99 tick jitter <= 1 ms at 500 Hz.
"""

from __future__ import annotations

import os
import secrets
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from planner.bench import bench_result, figure, plain_loop, played_lateness, ratio

BENCH = "dynamixel"
SUMMARY = "Dynamixel adapter: sync write + read exchange and executor tick jitter at 500 Hz, 4 emulated servos"
IDS = [1, 2, 3, 4]


def _fig(name: str, samples, unit: str = "ms") -> dict:
    out = figure(name, samples, unit)
    scale = {"ms": 1e3, "us": 1e6, "s": 1.0}[unit]
    out["p50"] = float(np.percentile(samples, 50)) * scale
    out["p99"] = float(np.percentile(samples, 99)) * scale
    return out


def robot_with_drive(directory: Path, fast_sync_read: bool = False) -> Path:
    """seed001-tdcr (displacement control) with servos 1-4 on 10 mm drums."""
    from planner.fitting.output import description_to_toml
    from robots.description import load_robot

    raw = dict(load_robot("seed001-tdcr").raw)
    raw["tendons"] = [dict(t, servo_id=sid) for t, sid in zip(raw["tendons"], IDS)]
    raw["drive"] = {**raw["drive"], "drum_radius": 0.01, "fast_sync_read": fast_sync_read}
    raw["actuation"] = {"mode": "displacement"}
    path = directory / ("seed001-tdcr-fast" if fast_sync_read else "seed001-tdcr") / "seed001-tdcr.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(description_to_toml(raw, ["seed001-tdcr on Dynamixel servos (bench)"]))
    return path


def start_bus(directory: Path) -> tuple[subprocess.Popen, str]:
    link = directory / "dxl"
    proc = subprocess.Popen([sys.executable, "-m", "robots.adapters.dynamixel_emulator", "--ids",
                             ",".join(map(str, IDS)), "--link", str(link)], stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if not line.startswith("READY"):
        proc.kill()
        raise RuntimeError(f"dynamixel emulator did not start: {line!r}")
    try:   # real servos answer without the host's CPU: the emulated bus must not queue behind other work
        os.sched_setscheduler(proc.pid, os.SCHED_FIFO, os.sched_param(49))
        start_bus.priority = "SCHED_FIFO 49"
    except (AttributeError, PermissionError, OSError):
        start_bus.priority = "normal (no permission for SCHED_FIFO)"
    return proc, str(link)


def exchanges(adapter, n: int) -> np.ndarray:
    out = np.empty(n)
    for k in range(n):
        sp = np.full(len(IDS), 0.002 * np.sin(k / 50))
        t0 = time.perf_counter()
        adapter.send(k, sp)
        adapter.read()
        out[k] = time.perf_counter() - t0
    return out


def executor_jitter(robot, link: str, traj, rate_hz: float, tmp: Path) -> tuple[np.ndarray, dict]:
    from planner.executor.core import Executor, ExecutorConfig
    from planner.security import make_envelope
    from robots.adapters.dynamixel import DynamixelAdapter

    key = secrets.token_bytes(32)
    ex = Executor(robot, DynamixelAdapter(link, robot), log_path=str(tmp / "bench.log"), key=key,
                  config=ExecutorConfig(rate_hz=rate_hz, rt_priority=50, max_late_s=1.0)).start()
    try:
        samples = played_lateness(ex, make_envelope(traj.to_dict(), key))
        info = {"mode": ex.mode, "fault": ex.fault}
    finally:
        ex.close()
    return samples, info


def run(repeats: int | None = None, progress_factory=None) -> dict:
    from planner.pipeline import plan
    from planner.request import PlanRequest
    from robots.adapters.dynamixel import DynamixelAdapter
    from robots.description import load_robot

    n = (repeats or 2000)
    rate = 500.0
    with tempfile.TemporaryDirectory(prefix="crp-bench-dxl-") as name:
        tmp = Path(name)
        robot = load_robot(robot_with_drive(tmp))
        bus, link = start_bus(tmp)
        try:
            ad = DynamixelAdapter(link, robot)
            ad.connect()
            try:
                exchanges(ad, 100)
                blocking = exchanges(ad, n)
                ad.fast_sync_read = True
                fast = exchanges(ad, n)
                ad.fast_sync_read = False
                ad.port.ser.timeout = 0            # as the SDK opens the port
                polling = exchanges(ad, n)
            finally:
                ad.close()
            traj = plan(PlanRequest.from_dict({"robot": "seed001-tdcr", "model": "cc", "duration": 4.0, "waypoints": 41,
                                               "path": {"type": "circle", "center": [-0.01, 0.01], "radius": 0.01}}))
            base = np.abs(plain_loop(rate, traj.duration))
            jitter, info = executor_jitter(robot, link, traj, rate, tmp)
            fast_robot = load_robot(robot_with_drive(tmp, fast_sync_read=True))
            jitter_fast, info_fast = executor_jitter(fast_robot, link, traj, rate, tmp)
        finally:
            bus.kill()
            bus.wait()
    jitter, jitter_fast = np.abs(jitter), np.abs(jitter_fast)
    figures = [_fig("sync write + sync read, 4 servos (adapter: blocking reads)", blocking),
               _fig("sync write + fast sync read, 4 servos", fast),
               _fig("sync write + sync read, 4 servos (SDK default: polling reads)", polling),
               _fig("plain Python loop jitter at 500 Hz (baseline)", base, "us"),
               _fig("executor tick jitter at 500 Hz through the Dynamixel adapter", jitter, "us"),
               _fig("executor tick jitter at 500 Hz, fast sync read", jitter_fast, "us")]
    ratios = [ratio("executor p99 tick jitter at 500 Hz, Dynamixel adapter (ms)",
                    float(np.percentile(jitter, 99)) * 1e3, 1.0, better="lower"),
              ratio("exchange p99 (ms), of the 2 ms tick", float(np.percentile(blocking, 99)) * 1e3, 2.0,
                    better="lower"),
              ratio("plain loop p99 jitter at 500 Hz (ms)", float(np.percentile(base, 99)) * 1e3),
              ratio("executor p99 tick jitter at 500 Hz, fast sync read (ms)",
                    float(np.percentile(jitter_fast, 99)) * 1e3),
              ratio("executor / plain loop p99 jitter",
                    float(np.percentile(jitter, 99) / max(np.percentile(base, 99), 1e-9))),
              ratio("polling / blocking exchange p99", float(np.percentile(polling, 99) / np.percentile(blocking, 99)))]
    return bench_result(BENCH, figures, ratios, ticks=int(jitter.size), playback=info, playback_fast=info_fast,
                        bus_priority=getattr(start_bus, "priority", "normal"),
                        load_average=[round(v, 2) for v in os.getloadavg()],
                        realtime_priority="SCHED_FIFO 50 granted (root)" if os.geteuid() == 0 else "normal priority",
                        notes="the bus is emulated on a pseudo-terminal (no baud-rate transfer time: a real 1 Mbps "
                              "bus adds ~0.4 ms per exchange for 4 servos); numbers depend on machine load")
