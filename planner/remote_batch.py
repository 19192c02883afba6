"""A batch spread over every planning service behind a zenoh router (``crp plan --batch SPEC
--remote ENDPOINT``): the way to scale offline generation beyond one machine.

Same spec, same ``OUT/<name>/trajectory.{json,csv,png}``, same resumable ``OUT/index.json`` and
the same checksums as a local batch (:mod:`planner.batch`): a plan depends on its request only,
wherever it runs. How the work is spread:

* services are found by their liveliness tokens ``crp/@v1/<robot>/planner/<id>``, re-read as the
  batch runs, so services may join and leave; ``capacity`` queries are kept in flight (live
  services x ``per_service``);
* **addressing**: a service that also answers on its own key ``crp/@v1/<robot>/plan/<id>``
  (probed once with ``?ping``) gets jobs there, least loaded first: each job is planned by one
  service and N services give N times the throughput (``crp serve`` declares that key). A service
  that only has the shared key ``crp/@v1/<robot>/plan`` is queried there, and zenoh delivers such
  a query to *every* matching queryable (they are not declared complete): all services plan every
  job and the first answer is kept. That is fail-over, not load sharing (the batch is correct, not
  faster); the result's ``addressing`` says which mode ran;
* a query that nobody answers (its service died: zenoh finalises the query when the link drops,
  in tens of ms) or that fails with ``internal`` is put back and retried, after a short backoff,
  on whichever service is alive, up to ``max_attempts``; a deterministic failure
  (``infeasible``, ``invalid_request``, the service's ``timed_out``) is the job's result;
* only this process records results and the index, each job once: a job is never lost (it stays
  ``pending`` in the index until it has a result; a rerun resumes it) and never recorded twice,
  even when a service planned it just before dying. The PNG/JSON/CSV files are written by a few
  spawned writer processes (a plot costs more than a small remote plan).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any, Callable

from planner.batch import read_spec, skip_finished, write_batch_index
from planner.errors import PlanningError, RequestError

RETRY_CODES = ("internal",)


class ServiceCount:
    """Live planning services per robot, from liveliness tokens (cached ``ttl_s``)."""

    def __init__(self, client, robots: set[str], ttl_s: float = 0.5) -> None:
        self.client = client
        self.robots = sorted(robots)
        self.ttl_s = ttl_s
        self._at = -1e9
        self._ids: set[str] = set()
        self.seen: set[str] = set()
        self.direct: dict[str, bool] = {}

    def invalidate(self) -> None:
        self._at = -1e9

    def addressable(self, service_id: str) -> bool:
        """Whether ``service_id`` answers on its own plan key (probed once per service)."""
        if service_id not in self.direct:
            ok, data, _ = _get(self.client, service_plan_key(self.robots[0], service_id) + "?ping", None, 1.0)
            self.direct[service_id] = bool(ok and isinstance(data, dict) and data.get("service") == service_id)
        return self.direct[service_id]

    def ids(self) -> set[str]:
        from planner.service import keys

        now = time.monotonic()
        if now - self._at >= self.ttl_s:
            found: set[str] = set()
            for robot in self.robots:
                prefix = f"{keys.PREFIX}/{keys.check_chunk(robot)}/planner/"
                for reply in self.client.session.liveliness().get(prefix + "*", timeout=1.0):
                    if reply.ok is not None:
                        found.add(str(reply.ok.key_expr)[len(prefix):])
            self._ids, self._at = found, now
            self.seen |= found
        return self._ids


def service_plan_key(robot: str, service_id: str) -> str:
    """``crp/@v1/<robot>/plan/<service id>`` (:func:`planner.service.keys.service_plan_key`)."""
    from planner.service import keys

    return keys.service_plan_key(robot, service_id)


def _decode(payload) -> Any:
    raw = payload.to_bytes() if payload is not None else b""
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return {"error": {"code": "internal", "message": f"undecodable reply {raw[:100]!r}"}}


def _get(client, selector: str, payload: bytes | None, timeout_s: float) -> tuple[bool | None, Any, float]:
    """One query, the first reply: (ok, decoded, round trip); ok None when nobody answered."""
    t0 = time.perf_counter()
    try:
        for reply in client.session.get(selector, payload=payload, timeout=timeout_s):
            if reply.ok is not None:
                return True, _decode(reply.ok.payload), time.perf_counter() - t0
            return False, _decode(reply.err.payload), time.perf_counter() - t0
    except Exception as exc:   # a session error is a lost answer: retry
        return (None, {"error": {"code": "internal", "message": f"{type(exc).__name__}: {exc}"}},
                time.perf_counter() - t0)
    return None, None, time.perf_counter() - t0


def _ask(client, job: dict, service: str | None, timeout_s: float) -> tuple[bool | None, Any, float]:
    from planner.service import keys

    robot = job["request"]["robot"]
    selector = keys.plan_key(robot) if service is None else service_plan_key(robot, service)
    return _get(client, selector, json.dumps(job["request"], allow_nan=False).encode("utf-8"), timeout_s)


def _write_job(name: str, trajectory: dict, request: dict, out_dir: str) -> dict:
    """Writer process: a reply's trajectory -> OUT/<name>/trajectory.{json,csv,png} (the PNG costs
    ~1 s, more than a small remote plan: the writers run in parallel, off the dispatch loop)."""
    from planner.outputs import summarize, write_outputs
    from planner.trajectory import Trajectory

    traj = Trajectory.from_dict(trajectory)
    traj.meta["request"] = request          # what a rerun compares (planner.batch)
    files = write_outputs(traj, Path(out_dir) / name)
    summary = summarize(traj, files)
    return {"checksum": summary["checksum"], "files": files, "duration_s": summary["duration_s"],
            "plan_time_s": summary["timings"].get("total_s")}


def _warm_writer() -> None:
    """Import the plotting stack while the first queries are out (a spawn start costs seconds)."""
    import planner.outputs  # noqa: F401
    import planner.plots  # noqa: F401


def run_remote_batch(spec: str | Path, out_dir: str | Path, endpoint: str, *, per_service: int = 2,
                     capacity: int | None = None, max_attempts: int = 5, wait_s: float = 60.0,
                     timeout_s: float = 600.0, progress=None,
                     on_sent: Callable[[str, int], None] | None = None, client=None) -> dict:
    """Plan every job of ``spec`` on the services reachable at ``endpoint``; see the module doc.
    ``capacity`` fixes the number of queries in flight (default: live services x ``per_service``);
    ``wait_s``: how long to wait for a service when none is alive before giving up (jobs left
    ``pending``); ``on_sent(name, attempt)`` is called as each query leaves (tests, progress)."""
    from planner.trajectory import Trajectory

    jobs = read_spec(spec)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results, todo = skip_finished(jobs, out, progress)
    own_client = client is None
    if own_client:
        from planner.client import PlanClient

        client = PlanClient(connect=[endpoint], timeout_s=timeout_s)
    services = ServiceCount(client, {j["request"]["robot"] for j in jobs})
    attempts: dict[str, int] = {}

    def write_index() -> None:
        write_batch_index(out, spec, jobs, results, remote=endpoint)

    write_index()
    pending = deque(todo)
    not_before: dict[str, float] = {}            # a retried job waits a little (backoff)
    in_flight: dict[Future, dict] = {}
    idle_since = time.monotonic()
    gave_up = None
    pool = ThreadPoolExecutor(max_workers=64, thread_name_prefix="remote-batch")
    n_writers = max(1, min(4, os.cpu_count() or 1))
    writers = ProcessPoolExecutor(max_workers=n_writers, mp_context=multiprocessing.get_context("spawn"))
    writing: dict[Future, dict] = {}
    if todo:
        for _ in range(n_writers):
            writers.submit(_warm_writer)

    def record_written(block: bool) -> None:
        if not writing:
            return
        finished, _ = wait(list(writing), timeout=None if block else 0, return_when=FIRST_COMPLETED)
        for fut in finished:
            info = writing.pop(fut)
            try:
                written = fut.result()
                results[info["name"]] = {"name": info["name"], "status": "done", **written, **info["extra"]}
            except Exception as exc:   # a full disk: the job is planned but not saved
                results[info["name"]] = {"name": info["name"], "status": "failed", "code": "internal",
                                         "error": f"writing the files: {type(exc).__name__}: {exc}"}
            write_index()
            if progress:
                progress.update(1, info["name"])

    try:
        while pending or in_flight or writing:
            record_written(block=not pending and not in_flight)
            if not pending and not in_flight:
                continue
            live = services.ids()
            cap = capacity or len(live) * max(1, per_service)
            while pending and len(in_flight) < cap and live:
                if not_before.get(pending[0]["name"], 0.0) > time.monotonic():
                    pending.rotate(-1)
                    if all(not_before.get(j["name"], 0.0) > time.monotonic() for j in pending):
                        break
                    continue
                job = pending.popleft()
                attempts[job["name"]] = attempts.get(job["name"], 0) + 1
                direct = sorted(sid for sid in live if services.addressable(sid))
                target = None
                if direct and len(services.robots) == 1:   # least loaded first, then by id
                    load = {sid: 0 for sid in direct}
                    for sid in in_flight.values():
                        if sid.get("_service") in load:
                            load[sid["_service"]] += 1
                    target = min(direct, key=lambda sid: (load[sid], sid))
                if on_sent:
                    on_sent(job["name"], attempts[job["name"]])
                in_flight[pool.submit(_ask, client, job, target, timeout_s)] = {**job, "_service": target}
            if not in_flight:
                if not live:
                    services.invalidate()
                if time.monotonic() - idle_since > wait_s:
                    gave_up = f"no planning service alive at {endpoint} for {wait_s:g} s"
                    break
                time.sleep(0.1)
                continue
            idle_since = time.monotonic()
            done, _ = wait(list(in_flight), timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in done:
                job = in_flight.pop(fut)
                job.pop("_service", None)
                name = job["name"]
                ok, data, rtt = fut.result()
                if ok:
                    try:
                        traj = Trajectory.from_dict(data["trajectory"])
                        if traj.checksum() != data.get("checksum"):
                            raise RequestError("reply checksum does not match its trajectory")
                    except (PlanningError, KeyError, TypeError) as exc:
                        ok, data = False, {"error": {"code": "internal", "message": f"malformed reply: {exc}"}}
                    else:
                        extra = {"service": data.get("service"), "attempts": attempts[name], "round_trip_s": rtt}
                        writing[writers.submit(_write_job, name, data["trajectory"], job["request"], str(out))] = \
                            {"name": name, "extra": extra}
                        continue
                if not ok:
                    err = (data or {}).get("error", {}) if isinstance(data, dict) else {}
                    code = err.get("code", "internal") if ok is False else "no_answer"
                    retry = ok is None or code in RETRY_CODES
                    if retry and attempts[name] < max_attempts:
                        if ok is None:
                            services.invalidate()             # its service may be gone: recount
                        not_before[name] = time.monotonic() + min(5.0, 0.25 * 2 ** attempts[name])
                        pending.append(job)
                        continue
                    message = (err.get("message") if ok is False
                               else f"no planning service answered ({attempts[name]} attempts)")
                    results[name] = {"name": name, "status": "failed", "error": message, "code": code,
                                     "attempts": attempts[name]}
                write_index()
                if progress:
                    progress.update(1, name)
        while writing:
            record_written(block=True)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
        writers.shutdown(wait=True, cancel_futures=True)
        if own_client:
            client.close()
    write_index()
    counts = {s: sum(1 for r in results.values() if r["status"] == s) for s in ("done", "skipped", "failed")}
    counts["pending"] = len(jobs) - sum(counts.values())
    by_service: dict[str, int] = {}
    for r in results.values():
        if r.get("service"):
            by_service[r["service"]] = by_service.get(r["service"], 0) + 1
    direct = sorted(sid for sid, yes in services.direct.items() if yes)
    addressing = ("per-service" if direct and len(direct) == len(services.direct) else
                  "shared key: every service plans each query, the first answer is kept" if not direct else "mixed")
    out_data = {"index": str(out / "index.json"), "jobs": len(jobs), "remote": endpoint, **counts,
                "addressing": addressing,
                "services_seen": sorted(services.seen), "jobs_by_service": by_service,
                "retries": sum(max(0, a - 1) for a in attempts.values()),
                "results": [results.get(j["name"], {"name": j["name"], "status": "pending"}) for j in jobs]}
    if gave_up:
        out_data["error"] = gave_up
    return out_data
