"""Batch trajectory generation: many robot/path pairs planned in parallel over the cores.

A batch spec (TOML or JSON) lists jobs, each a plan request plus an optional ``name``::

    [defaults]            # merged into every job
    robot = "seed001-tdcr"
    rate = 100

    [[jobs]]
    name = "circle"
    path = "circle"       # a preset name or a path object

    [[jobs]]
    path = { type = "line", start = [0, 0], end = [-0.05, 0.02] }
    duration = 10

Each job writes ``OUT/<name>/trajectory.{json,csv,png}``. A job whose trajectory already exists
with the same request is skipped on rerun; ``OUT/index.json`` (written atomically after every
job) lists every job with its status, files, checksum or error. Workers use the ``spawn`` start
method (a forked child inherits zenoh/casadi state and was seen to hang). The same batch spread
over planning services on other machines: :mod:`planner.remote_batch` (``--remote``).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import tomllib
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from planner.errors import PlanningError, RequestError
from planner.fileio import atomic_write_json
from planner.outputs import summarize, write_outputs
from planner.request import PlanRequest


def read_spec(path: str | Path) -> list[dict[str, Any]]:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise RequestError(f"{path}: no such batch spec") from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise RequestError(f"{path}: cannot parse ({exc})") from None
    unknown = set(data) - {"defaults", "jobs"}
    if unknown:
        raise RequestError(f"{path}: unknown top-level key '{sorted(unknown)[0]}'; allowed: defaults, jobs")
    jobs = data.get("jobs")
    if not isinstance(jobs, list) or not jobs:
        raise RequestError(f"{path}: 'jobs' must be a non-empty list of [[jobs]] tables")
    defaults = data.get("defaults", {})
    out, names = [], set()
    for i, job in enumerate(jobs):
        if not isinstance(job, dict):
            raise RequestError(f"{path}: jobs[{i}] must be a table")
        merged = {**defaults, **job}
        name = str(merged.pop("name", "")) or _default_name(merged, i)
        if name in names or not name.replace("-", "").replace("_", "").isalnum():
            raise RequestError(f"{path}: jobs[{i}].name {name!r} must be unique and use letters, digits, - or _")
        names.add(name)
        try:
            request = PlanRequest.from_dict(merged)
        except RequestError as exc:
            raise RequestError(f"{path}: jobs[{i}] ({name}): {exc}") from None
        out.append({"name": name, "request": request.to_dict()})
    return out


def _default_name(job: dict, i: int) -> str:
    digest = hashlib.sha256(json.dumps(job, sort_keys=True, default=str).encode()).hexdigest()[:8]
    path = job.get("path")
    label = path if isinstance(path, str) else (path or {}).get("type", (path or {}).get("preset", "path"))
    return f"{i:03d}-{job.get('robot', 'robot')}-{label}-{digest}".replace("/", "_")


def _run_job(name: str, request: dict, out_dir: str) -> dict:
    """Worker: plan one job and write its files (runs in a spawned process)."""
    from planner.pipeline import plan
    from robots.errors import DescriptionError, ModelInputError
    from solvers.errors import SolverError

    job_dir = Path(out_dir) / name
    try:
        traj = plan(PlanRequest.from_dict(request))
        files = write_outputs(traj, job_dir)
        summary = summarize(traj, files)
        return {"name": name, "status": "done", "checksum": summary["checksum"], "files": files,
                "duration_s": summary["duration_s"], "plan_time_s": summary["timings"].get("total_s")}
    except (PlanningError, DescriptionError, ModelInputError, SolverError) as exc:
        return {"name": name, "status": "failed", "error": str(exc),
                "code": getattr(exc, "code", "infeasible")}
    except Exception as exc:  # a bug must not take the batch down
        return {"name": name, "status": "failed", "error": f"internal: {type(exc).__name__}: {exc}", "code": "internal"}


def _already_done(job: dict, out_dir: Path) -> dict | None:
    path = out_dir / job["name"] / "trajectory.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if data.get("meta", {}).get("request") != job["request"]:
        return None
    files = {k: str(out_dir / job["name"] / f"trajectory.{ext}")
             for k, ext in (("json", "json"), ("csv", "csv"), ("plot", "png"))}
    return {"name": job["name"], "status": "skipped", "checksum": data.get("checksum"), "files": files}


def skip_finished(jobs: list[dict], out: Path, progress=None) -> tuple[dict[str, dict], list[dict]]:
    """(results of jobs already done with the same request, jobs still to plan)."""
    results: dict[str, dict] = {}
    todo = []
    for job in jobs:
        done = _already_done(job, out)
        if done:
            results[job["name"]] = done
            if progress:
                progress.update(1, f"skip {job['name']}")
        else:
            todo.append(job)
    return results, todo


def write_batch_index(out: Path, spec: str | Path, jobs: list[dict], results: dict[str, dict], **extra) -> None:
    """``OUT/index.json``: every job in spec order, ``pending`` until it has a result (atomic)."""
    atomic_write_json(out / "index.json", {"format": "crp-batch-index/1", "spec": str(spec), **extra,
                                           "jobs": [results.get(j["name"], {"name": j["name"], "status": "pending"})
                                                    for j in jobs]})


def run_batch(spec: str | Path, out_dir: str | Path, workers: int | None = None, progress=None) -> dict:
    jobs = read_spec(spec)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results, todo = skip_finished(jobs, out, progress)

    def write_index():
        write_batch_index(out, spec, jobs, results)

    write_index()
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    if todo:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {pool.submit(_run_job, j["name"], j["request"], str(out)): j for j in todo}
            for fut in as_completed(futures):
                res = fut.result()
                results[res["name"]] = res
                write_index()
                if progress:
                    progress.update(1, res["name"])
    counts = {s: sum(1 for r in results.values() if r["status"] == s) for s in ("done", "skipped", "failed")}
    return {"index": str(out / "index.json"), "jobs": len(jobs), "workers": workers, **counts,
            "results": [results[j["name"]] for j in jobs]}
