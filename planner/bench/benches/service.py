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
  SCHED_FIFO 50 when the process may) and once more at normal priority. Targets: zenoh overhead
  p50 <= 1 ms; executor p99 jitter <= 1 ms at 500 Hz.
* Flood: the same 500 Hz run while another zenoh session sends 17 MB messages on the trajectory
  key and the load queryable back to back; target p99 jitter <= 1 ms and no fault.
* Idle: an executor holding (nothing loaded) at 500 Hz, CPU over 5 s; target <= 5 % of a core.
"""

from __future__ import annotations

import os
import secrets
import sys
import tempfile
import time

import numpy as np

from planner.bench import bench_result, figure, plain_loop, played_lateness, ratio

BENCH = "service"
SUMMARY = ("zenoh plan round trip (overhead isolated), executor loop jitter at 500 Hz / 1 kHz vs plain Python, "
           "under a 17 MB message flood, and idle CPU")
SMALL = {"robot": "seed001-tdcr", "model": "cc", "path": {"type": "line", "start": [0.0, 0.0], "end": [0.02, 0.0]},
         "waypoints": 11}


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
            hol = head_of_line(client)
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
               _fig("zenoh overhead = round trip - service time", over),
               _fig("zenoh ping round trip (no planning)", ping),
               _fig("baseline: same plan in-process", local)]
    return figures, {"overhead_p50_ms": _pct(over, 50) * 1e3, "overhead_p99_ms": _pct(over, 99) * 1e3,
                     "rtt_vs_local": float(np.median(rtt) / np.median(local)), "head_of_line_s": hol}


def head_of_line(client) -> float:
    """Seconds until a request with a 1 s limit, queued behind a 12 s one on the 1-worker
    service, is answered (planned or timed_out); target <= 1.1 s."""
    import threading

    from planner.errors import PlanningError

    heavy = {**SMALL, "path": "circle", "waypoints": 20000, "duration": 20, "rate": 1000}

    def long_request():
        try:
            client.plan(heavy, time_limit_s=12)
        except PlanningError:
            pass

    thread = threading.Thread(target=long_request)
    thread.start()
    time.sleep(0.5)
    t0 = time.perf_counter()
    try:
        client.plan(SMALL, time_limit_s=1.0)
    except PlanningError:
        pass
    answered = time.perf_counter() - t0
    thread.join()
    return answered


FLOOD_SCRIPT = """
import sys, time, zenoh
from planner.service import keys
from planner.service.config import ZenohOptions, open_session
session = open_session(ZenohOptions(mode="peer", connect=[sys.argv[1]]))
garbage = b"[" + b"1," * (17 << 19) + b"1]"
print("flooding", file=sys.stderr, flush=True)
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    session.put(keys.trajectory_key("seed001-tdcr"), garbage, congestion_control=zenoh.CongestionControl.BLOCK)
    for _ in session.get(keys.executor_load_key("seed001-tdcr", "bench"), payload=garbage, timeout=5.0):
        pass
    print("sent", file=sys.stderr, flush=True)
session.close()
"""


def _executor_node(rate_hz: float, key: bytes, tmp: str, rt_priority: int | None, endpoint: str | None):
    from planner.auth import Signer
    from planner.executor.core import Executor, ExecutorConfig
    from planner.executor.node import ExecutorNode
    from planner.service.config import ZenohOptions
    from robots.adapters.sim import SimulatedAdapter
    from robots.description import load_robot

    robot = load_robot("seed001-tdcr")
    ex = Executor(robot, SimulatedAdapter(robot, "cc"), log_path=os.path.join(tmp, "bench.log"), key=key,
                  config=ExecutorConfig(executor_id="bench", rate_hz=rate_hz, state_every=1, rt_priority=rt_priority))
    options = ZenohOptions(mode="peer", listen=[endpoint] if endpoint else [])
    return ex, ExecutorNode(ex, options, signer=Signer.generate("executor")).start()


def executor_loop(rate_hz: float, traj, key: bytes, rt_priority: int | None = None,
                  flood: bool = False) -> tuple[np.ndarray, dict]:
    """Lateness of the executor's ticks while it plays ``traj`` on the sim adapter, publishing
    its signed state on zenoh every tick and writing its log. ``flood``: meanwhile another zenoh
    session sends 17 MB messages on the trajectory key and the load queryable, as fast as it can."""
    from planner.security import make_envelope
    from planner.service.procs import Proc, free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}" if flood else None
    info = {"floods_sent": 0}
    with tempfile.TemporaryDirectory() as tmp:
        ex, node = _executor_node(rate_hz, key, tmp, rt_priority, endpoint)
        attacker = None
        try:
            time.sleep(0.2)

            def flood_on():
                nonlocal attacker
                attacker = Proc([sys.executable, "-c", FLOOD_SCRIPT, endpoint, str(traj.duration + 2.0)], name="flood")
                if not attacker.wait_stderr("flooding", 30):
                    raise RuntimeError(f"flood process did not start: {attacker.stderr()[-500:]}")
                time.sleep(0.3)

            # the attacker is its own process: its own GIL, as on the network
            samples = played_lateness(ex, make_envelope(traj.to_dict(), key), flood_on if flood else None)
            info["fault"] = ex.fault
            info["completed"] = bool(ex.completed and ex.completed[-1]["how"] == "completed")
        finally:
            node.close()
            if attacker is not None:
                attacker.stop()
                info["floods_sent"] = attacker.stderr().count("sent")
        if flood:
            from planner.execlog import read_log

            info["refused_too_large"] = sum(1 for r in read_log(os.path.join(tmp, "bench.log"))
                                            if r["kind"] == "rejected" and r.get("reason") == "too_large")
    return samples, info


def idle_cpu(rate_hz: float, key: bytes, seconds: float = 5.0) -> float:
    """CPU used by an idle executor (sim adapter, nothing loaded, state signed and published),
    as a fraction of one core: process CPU time over wall time (this thread only sleeps)."""
    with tempfile.TemporaryDirectory() as tmp:
        ex, node = _executor_node(rate_hz, key, tmp, None, None)
        try:
            time.sleep(1.0)
            c0, w0 = time.process_time(), time.perf_counter()
            time.sleep(seconds)
            return (time.process_time() - c0) / (time.perf_counter() - w0)
        finally:
            node.close()


def run(repeats: int | None = None, progress_factory=None) -> dict:
    from planner.pipeline import plan
    from planner.request import PlanRequest

    repeats = repeats or 30
    figures, rt = round_trip(repeats)
    traj = plan(PlanRequest.from_dict({"robot": "seed001-tdcr", "model": "cc",
                                       "path": {"type": "circle", "center": [-0.01, 0.01], "radius": 0.01},
                                       "duration": 3.0, "waypoints": 41}))
    key = secrets.token_bytes(32)
    ratios = [ratio("zenoh overhead p50 (ms)", rt["overhead_p50_ms"], 1.0, better="lower"),
              ratio("zenoh overhead p99 (ms)", rt["overhead_p99_ms"]),
              ratio("round trip / in-process plan (median)", rt["rtt_vs_local"]),
              ratio("1 s request behind a 12 s one on 1 worker: answered after (s)", rt["head_of_line_s"], 1.1,
                    better="lower")]
    for rate in (500.0, 1000.0):
        label = f"{rate:g} Hz"
        base = np.abs(plain_loop(rate, 3.0))
        ex = np.abs(executor_loop(rate, traj, key, rt_priority=50)[0])      # crp execute's default
        normal = np.abs(executor_loop(rate, traj, key, rt_priority=None)[0])
        figures.append(_fig(f"plain Python loop jitter at {label} (baseline)", base, "us"))
        figures.append(_fig(f"executor loop jitter at {label} (default: SCHED_FIFO 50 when permitted)", ex, "us"))
        figures.append(_fig(f"executor loop jitter at {label}, normal priority", normal, "us"))
        ratios.append(ratio(f"executor p99 jitter at {label} (ms)", _pct(ex, 99) * 1e3,
                            1.0 if rate == 500.0 else None, better="lower"))
        ratios.append(ratio(f"executor p99 jitter at {label}, normal priority (ms)", _pct(normal, 99) * 1e3))
        ratios.append(ratio(f"plain loop p99 jitter at {label} (ms)", _pct(base, 99) * 1e3))
        ratios.append(ratio(f"executor / plain loop p99 jitter at {label}", _pct(ex, 99) / max(_pct(base, 99), 1e-9)))
        if rate == 500.0:
            flooded, info = executor_loop(rate, traj, key, rt_priority=50, flood=True)
            flooded = np.abs(flooded)
            figures.append(_fig("executor loop jitter at 500 Hz under a 17 MB message flood", flooded, "us"))
            ratios.append(ratio("executor p99 jitter at 500 Hz under a 17 MB flood (ms)", _pct(flooded, 99) * 1e3, 1.0,
                                better="lower"))
            ratios.append(ratio("17 MB flood: p99 jitter / same run without flood",
                                _pct(flooded, 99) / max(_pct(ex, 99), 1e-9)))
            flood_info = {**info, "fault": info["fault"]["kind"] if info.get("fault") else None}
    cpu = idle_cpu(500.0, key)
    ratios.append(ratio("idle executor CPU at 500 Hz (% of one core)", cpu * 100, 5.0, better="lower"))
    load = os.getloadavg()
    fifo = os.geteuid() == 0
    return bench_result(BENCH, figures, ratios, load_average=[round(v, 2) for v in load], flood=flood_info,
                        realtime_priority="SCHED_FIFO 50 granted (root)" if fifo else "not permitted: normal priority",
                        notes="jitter = |actual - scheduled| tick start; the executor spins the last 0.2 ms "
                              "before each deadline; numbers depend on machine load (load_average)")
