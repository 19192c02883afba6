"""A pool of planning worker processes with a hard per-request time limit.

Why processes, not threads: zenoh callbacks share one thread, planning is CPU-bound Python and
IPOPT cannot be interrupted from outside, so the only reliable time limit is to kill the worker
that overruns and start a fresh one. Each slot is a thread that owns one ``spawn``-started
process (``fork`` hangs zenoh) and feeds it one job at a time over a pipe. The deadline counts
from when the request arrived, queueing included, so every request is answered within its limit.
"""

from __future__ import annotations

import collections
import multiprocessing as mp
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable


def _error(code: str, message: str, details: dict | None = None) -> dict:
    return {"ok": False, "error": {"code": code, "message": message, "details": details or {}}}


def plan_job(request: dict) -> dict:
    """Run one plan in a worker: a JSON-ready result, never an exception."""
    from planner.errors import PlanningError
    from planner.pipeline import plan
    from planner.request import PlanRequest
    from robots.errors import DescriptionError, ModelInputError
    from solvers.errors import SolverError

    t0 = time.perf_counter()
    try:
        traj = plan(PlanRequest.from_dict(request))
        data = traj.to_dict()
        return {"ok": True, "trajectory": data, "planning_s": time.perf_counter() - t0}
    except PlanningError as exc:
        return _error(exc.code, str(exc), _jsonable(exc.details))
    except (DescriptionError, ModelInputError) as exc:
        return _error("invalid_request", str(exc))
    except SolverError as exc:
        return _error("infeasible", str(exc))
    except MemoryError:
        return _error("internal", "planner ran out of memory on this request")
    except Exception as exc:  # a bug: say so, in one line
        last = traceback.extract_tb(exc.__traceback__)[-1]
        return _error("internal", f"{type(exc).__name__}: {exc} (at {last.filename.rsplit('/', 1)[-1]}:{last.lineno})")


def _jsonable(value: Any) -> Any:
    import json

    try:
        json.dumps(value, allow_nan=False)
        return value
    except (TypeError, ValueError):
        return {"repr": repr(value)[:500]}


def _worker_main(conn, warm: bool) -> None:
    """Worker process: warm the imports, then answer jobs until the pipe closes."""
    if warm:
        import planner.pipeline  # noqa: F401  (numpy, scipy, casadi, toppra: seconds, once)
    conn.send("ready")
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        fn, payload = job
        try:
            result = fn(payload)
        except BaseException as exc:  # noqa: BLE001 - the parent must always get an answer
            result = _error("internal", f"{type(exc).__name__}: {exc}")
        try:
            conn.send(result)
        except (OSError, ValueError) as exc:
            conn.send(_error("internal", f"result could not be sent back: {exc}"))


@dataclass
class Job:
    payload: Any
    deadline: float          # time.monotonic()
    done: Callable[[dict, dict], None]  # (result, timing)
    received: float
    fn: Callable[[Any], dict] = plan_job
    client: str = "anonymous"   # fairness: queued jobs are taken round-robin over clients
    _answered: bool = False
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def answer(self, result: dict, timing: dict) -> bool:
        """Call ``done`` once: the deadline watchdog and the worker may both try."""
        with self._lock:
            if self._answered:
                return False
            self._answered = True
        self.done(result, timing)
        return True


class _Slot(threading.Thread):
    def __init__(self, pool: "WorkerPool", index: int) -> None:
        super().__init__(name=f"plan-slot-{index}", daemon=True)
        self.pool = pool
        self.index = index
        self.proc = None
        self.conn = None
        self.restarts = 0

    def start_worker(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker_main, args=(child, self.pool.warm), name=f"crp-plan-worker-{self.index}",
                           daemon=True)
        proc.start()
        child.close()
        self.proc, self.conn = proc, parent
        if not parent.poll(self.pool.start_timeout_s):
            raise RuntimeError(f"planning worker {self.index} did not start within {self.pool.start_timeout_s} s")
        parent.recv()

    def kill_worker(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.join(timeout=5)
        if self.conn is not None:
            self.conn.close()
        self.proc = self.conn = None

    def run(self) -> None:
        try:
            self.start_worker()
        except Exception as exc:
            self.pool._startup_errors.append(str(exc))
        self.pool._ready.release()
        while True:
            job = self.pool._take()
            if job is None:
                break
            self.pool._active += 1
            try:
                self._run_job(job)
            finally:
                self.pool._active -= 1
        if self.conn is not None:
            try:
                self.conn.send(None)
            except OSError:
                pass
        self.kill_worker()

    def _run_job(self, job: Job) -> None:
        started = time.monotonic()
        timing = {"queue_s": started - job.received}
        remaining = job.deadline - started
        if remaining <= 0:
            job.answer(_error("timed_out", f"request waited {timing['queue_s']:.2f} s in the queue, beyond its "
                                         f"time limit; the service is busy"), timing)
            return
        try:
            if self.proc is None or not self.proc.is_alive():
                self.kill_worker()
                self.start_worker()
            self.conn.send((job.fn, job.payload))
            if self.conn.poll(max(0.0, job.deadline - time.monotonic())):
                result = self.conn.recv()
            else:
                limit = job.deadline - job.received
                self.kill_worker()
                self.restarts += 1
                result = _error("timed_out", f"planning took longer than the time limit of {limit:.3g} s "
                                             "(raise time_limit_s, or simplify the request)")
                self._restart_soon()
        except (EOFError, OSError, BrokenPipeError) as exc:
            self.kill_worker()
            self.restarts += 1
            result = _error("internal", f"planning worker died ({type(exc).__name__}); it was restarted")
            self._restart_soon()
        except Exception as exc:
            result = _error("internal", f"{type(exc).__name__}: {exc}")
        timing["worker_s"] = time.monotonic() - started
        job.answer(result, timing)

    def _restart_soon(self) -> None:
        try:
            self.start_worker()
        except Exception as exc:
            self.pool._startup_errors.append(str(exc))


class WorkerPool:
    """``size`` worker processes; :meth:`submit` never blocks (at most ``max_pending`` queued:
    beyond it a job is answered ``timed_out`` at once). Queued jobs are taken round-robin over
    clients, so one client's long requests cannot hold back another's, and a queued job whose
    deadline passes is answered ``timed_out`` at that moment by a watchdog, not when a worker
    frees up."""

    def __init__(self, size: int = 1, *, warm: bool = True, max_pending: int = 256,
                 start_timeout_s: float = 120.0) -> None:
        self.size = max(1, int(size))
        self.warm = warm
        self.max_pending = max_pending
        self.start_timeout_s = start_timeout_s
        self._queues: dict[str, collections.deque] = {}
        self._order: collections.deque = collections.deque()   # clients with queued jobs, next first
        self._cond = threading.Condition()
        self._closing = False
        self._ready = threading.Semaphore(0)
        self._startup_errors: list[str] = []
        self._active = 0
        self.expired = 0
        self._slots = [_Slot(self, i) for i in range(self.size)]
        for slot in self._slots:
            slot.start()
        self._watchdog = threading.Thread(target=self._expire_loop, name="plan-deadlines", daemon=True)
        self._watchdog.start()

    def wait_ready(self) -> None:
        for _ in self._slots:
            self._ready.acquire()
        if len(self._startup_errors) == self.size:
            raise RuntimeError("no planning worker started: " + "; ".join(self._startup_errors))

    @property
    def pending(self) -> int:
        with self._cond:
            return sum(len(q) for q in self._queues.values())

    def submit(self, job: Job) -> None:
        with self._cond:
            pending = sum(len(q) for q in self._queues.values())
            if pending < self.max_pending:
                queue_ = self._queues.setdefault(job.client, collections.deque())
                if not queue_:
                    self._order.append(job.client)
                queue_.append(job)
                self._cond.notify_all()
                return
        job.answer(_error("timed_out", f"service busy: {pending} requests queued (limit {self.max_pending}); "
                                       "retry later"), {"queue_s": 0.0})

    def _take(self) -> Job | None:
        """The next job, round-robin over clients (blocks; None when closing)."""
        with self._cond:
            while True:
                if self._closing:
                    return None
                while self._order:
                    client = self._order.popleft()
                    queue_ = self._queues.get(client)
                    if not queue_:
                        continue
                    job = queue_.popleft()
                    if queue_:
                        self._order.append(client)
                    else:
                        del self._queues[client]
                    return job
                self._cond.wait()

    def _expire_loop(self) -> None:
        while True:
            expired = []
            with self._cond:
                if self._closing:
                    return
                now = time.monotonic()
                next_deadline = now + 1.0
                for client, queue_ in list(self._queues.items()):
                    keep = collections.deque()
                    for job in queue_:
                        if job.deadline <= now:
                            expired.append(job)
                        else:
                            keep.append(job)
                            next_deadline = min(next_deadline, job.deadline)
                    if keep:
                        self._queues[client] = keep
                    else:
                        del self._queues[client]
                if not expired:
                    self._cond.wait(max(0.001, next_deadline - now))
            for job in expired:
                self.expired += 1
                waited = time.monotonic() - job.received
                job.answer(_error("timed_out", f"request waited {waited:.2f} s in the queue and reached its time "
                                               f"limit of {job.deadline - job.received:.3g} s; the service is busy"),
                           {"queue_s": waited})

    def close(self) -> None:
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        for slot in self._slots:
            slot.join(timeout=10)

    def stats(self) -> dict:
        return {"workers": self.size, "pending": self.pending, "active": self._active,
                "restarts": sum(s.restarts for s in self._slots), "expired_in_queue": self.expired}
