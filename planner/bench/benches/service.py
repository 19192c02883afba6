"""``crp bench service``: the zenoh plan query round trip with the zenoh overhead isolated, and the
executor's control-loop jitter at 500 Hz and 1 kHz beside a plain-Python loop, in the same run.

* Round trip: a real ``crp serve`` process (1 worker) on loopback, this process as client, a small
  plan. The service reports its own receipt-to-reply time in each reply, so
  ``zenoh overhead = round trip - service time`` (transport, serialisation, scheduling), also
  shown by a ``?ping`` query that does no planning. The baseline is the same plan in-process.
* Jitter: the executor (simulated adapter on the CC model, state published on zenoh every tick,
  log written) plays a trajectory in real time; jitter = |actual - scheduled| tick start. The
  baseline is a plain Python loop (``time.sleep`` to the next deadline) doing nothing, same rate
  and duration. The executor runs as ``crp execute`` does by default (control thread at
  SCHED_FIFO 50 when the process may) and once more at normal priority. Targets: zenoh overhead p50 <= 1 ms; executor p99 jitter <= 1 ms at 500 Hz.
"""

from __future__ import annotations

import os
import secrets
import tempfile
import time

import numpy as np

from planner.bench import bench_result, figure, ratio

BENCH = "service"
SUMMARY = "zenoh plan round trip (overhead isolated) and executor loop jitter at 500 Hz / 1 kHz vs plain Python"
SMALL = {"robot": "seed001-tdcr", "model": "cc", "path": {"type": "line", "start": [0.0, 0.0], "end": [0.02, 0.0]}, "waypoints": 11}


def _pct(samples, q) -> float:
    return float(np.percentile(np.asarray(samples), q))


def _fig(name: str, samples, unit: str = "ms") -> dict:
    out = figure(name, samples, unit)
    scale = {"ms": 1e3, "us": 1e6, "s": 1.0}[unit]
    out["p50"] = _pct(samples, 50) * scale
    out["p99"] = _pct(samples, 99) * scale
    return out


def round_trip(repeats: int) -> tuple[list[dict], dict]:
    from planner.client import PlanClient
    from planner.pipeline import plan
    from planner.request import PlanRequest
    from planner.service.procs import free_port, start_service

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = start_service([endpoint], workers=1, key_hex=secrets.token_hex(32))
    try:
        if not service.wait_stderr("ready:", 180):
            raise RuntimeError(f"crp serve did not start: {service.stderr()[-500:]}")
        with PlanClient(connect=[endpoint], timeout_s=60) as client:
            client.wait_for_service("seed001-tdcr", 60)
            for _ in range(3):
                client.plan(SMALL)           # warm the worker
            rtt, svc, over, ping = [], [], [], []
            for _ in range(repeats):
                reply = client.plan(SMALL)
                rtt.append(reply.round_trip_s)
                svc.append(reply.service_s)
                over.append(reply.round_trip_s - reply.service_s)
                t0 = time.perf_counter()
                client.ping("seed001-tdcr")
                ping.append(time.perf_counter() - t0)
    finally:
        service.stop()
    local = []
    request = PlanRequest.from_dict(SMALL)
    plan(request)
    for _ in range(max(5, repeats // 3)):
        t0 = time.perf_counter()
        plan(request)
        local.append(time.perf_counter() - t0)
    figures = [_fig("plan query round trip (small plan)", rtt), _fig("service time, receipt to reply", svc),
               _fig("zenoh overhead = round trip - service time", over), _fig("zenoh ping round trip (no planning)", ping),
               _fig("baseline: same plan in-process", local)]
    return figures, {"overhead_p50_ms": _pct(over, 50) * 1e3, "overhead_p99_ms": _pct(over, 99) * 1e3,
                     "rtt_vs_local": float(np.median(rtt) / np.median(local))}


def plain_loop(rate_hz: float, seconds: float) -> np.ndarray:
    """The baseline: sleep to each deadline, do nothing; lateness of every wake-up."""
    period = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    late = np.empty(n)
    next_t = time.perf_counter()
    for k in range(n):
        next_t += period
        remaining = next_t - time.perf_counter()
        if remaining > 0:
            time.sleep(remaining)
        late[k] = time.perf_counter() - next_t
    return late


def executor_loop(rate_hz: float, traj, key: bytes, rt_priority: int | None = None) -> np.ndarray:
    """Lateness of the executor's ticks while it plays ``traj`` on the sim adapter, publishing
    its state on zenoh every tick and writing its log."""
    from planner.executor.core import Executor
    from planner.executor.node import ExecutorNode
    from planner.security import make_envelope
    from planner.service.config import ZenohOptions
    from robots.adapters.sim import SimulatedAdapter
    from robots.description import load_robot

    robot = load_robot("seed001-tdcr")
    with tempfile.TemporaryDirectory() as tmp:
        ex = Executor(robot, SimulatedAdapter(robot, "cc"), log_path=os.path.join(tmp, "bench.log"), key=key,
                      rate_hz=rate_hz, state_every=1, rt_priority=rt_priority)
        node = ExecutorNode(ex, ZenohOptions(mode="peer")).start()
        try:
            time.sleep(0.2)
            verdict = ex.submit(make_envelope(traj.to_dict(), key))
            if not verdict.get("accepted"):
                raise RuntimeError(f"bench trajectory rejected: {verdict}")
            ex.command("start").result(timeout=5)
            mark = len(ex.lateness)
            deadline = time.monotonic() + traj.duration + 10
            while ex.mode != "idle" and time.monotonic() < deadline:
                time.sleep(0.05)
            samples = np.array(list(ex.lateness)[mark:])
        finally:
            node.close()
    return samples


def run(repeats: int | None = None, progress_factory=None) -> dict:
    from planner.pipeline import plan
    from planner.request import PlanRequest

    repeats = repeats or 30
    figures, rt = round_trip(repeats)
    traj = plan(PlanRequest.from_dict({"robot": "seed001-tdcr", "model": "cc", "path": {"type": "circle", "center": [-0.01, 0.01],
                                                                          "radius": 0.01}, "duration": 3.0,
                                       "waypoints": 41}))
    key = secrets.token_bytes(32)
    ratios = [ratio("zenoh overhead p50 (ms)", rt["overhead_p50_ms"], 1.0, better="lower"),
              ratio("zenoh overhead p99 (ms)", rt["overhead_p99_ms"]),
              ratio("round trip / in-process plan (median)", rt["rtt_vs_local"])]
    for rate in (500.0, 1000.0):
        label = f"{rate:g} Hz"
        base = np.abs(plain_loop(rate, 3.0))
        ex = np.abs(executor_loop(rate, traj, key, rt_priority=50))      # crp execute's default
        normal = np.abs(executor_loop(rate, traj, key, rt_priority=None))
        figures.append(_fig(f"plain Python loop jitter at {label} (baseline)", base, "us"))
        figures.append(_fig(f"executor loop jitter at {label} (default: SCHED_FIFO 50 when permitted)", ex, "us"))
        figures.append(_fig(f"executor loop jitter at {label}, normal priority", normal, "us"))
        ratios.append(ratio(f"executor p99 jitter at {label} (ms)", _pct(ex, 99) * 1e3,
                            1.0 if rate == 500.0 else None, better="lower"))
        ratios.append(ratio(f"executor p99 jitter at {label}, normal priority (ms)", _pct(normal, 99) * 1e3))
        ratios.append(ratio(f"plain loop p99 jitter at {label} (ms)", _pct(base, 99) * 1e3))
        ratios.append(ratio(f"executor / plain loop p99 jitter at {label}", _pct(ex, 99) / max(_pct(base, 99), 1e-9)))
    load = os.getloadavg()
    fifo = os.geteuid() == 0
    return bench_result(BENCH, figures, ratios, load_average=[round(v, 2) for v in load],
                        realtime_priority="SCHED_FIFO 50 granted (root)" if fifo else "not permitted: normal priority",
                        notes="jitter = |actual - scheduled| tick start; the executor spins the last 0.2 ms "
                              "before each deadline; numbers depend on machine load (load_average)")
