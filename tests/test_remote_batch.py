"""Batch planning across machines: real `crp serve` processes behind a zenoh router on loopback
(multicast scouting off), this process as the batch client. Every job exactly once in the
index, the same checksums as planning here, a service killed mid-batch (its job retried
elsewhere), a service joining late, and the resumable index."""

import json
import sys
import threading
import time

import pytest

from planner.batch import read_spec, run_batch
from planner.pipeline import plan
from planner.remote_batch import run_remote_batch
from planner.request import PlanRequest
from planner.service.procs import Proc, free_port, start_service


def write_spec(path, n, model="cc"):
    jobs = "\n".join(f'[[jobs]]\nname = "line-{k:02d}"\npath = {{ type = "line", start = [0.0, 0.0], '
                     f'end = [{0.004 + 0.001 * k:.3f}, {0.001 * (k % 5):.3f}] }}\n' for k in range(n))
    path.write_text(f'[defaults]\nrobot = "seed001-tdcr"\nmodel = "{model}"\nwaypoints = 11\n\n{jobs}')
    return path


def start_router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = Proc([sys.executable, "-m", "planner.service.router", "--listen", endpoint], name="router")
    assert proc.wait_stderr("router ready", 60), proc.stderr()
    return endpoint, proc


def start(endpoint, workers=1):
    return start_service([], connect=[endpoint], workers=workers)


def ready(*procs):
    for p in procs:
        assert p.wait_stderr("ready:", 180), p.stderr()


class Progress:
    """Counts results; calls ``hook(count)`` after each."""

    def __init__(self, hook=None):
        self.count, self.hook = 0, hook

    def update(self, n, note=""):
        self.count += n
        if self.hook:
            self.hook(self.count)


def local_checksums(spec) -> dict[str, str]:
    return {j["name"]: plan(PlanRequest.from_dict(j["request"])).checksum() for j in read_spec(spec)}


def index_jobs(out) -> list[dict]:
    return json.loads((out / "index.json").read_text())["jobs"]


def stop_all(procs):
    for p in procs:
        try:
            p.kill_group()
        except Exception:
            pass


def test_batch_over_two_services_survives_one_killed_and_resumes(tmp_path):
    """The default-set version of the 40-job case below (two service start-ups make it ~15 s)."""
    n = 4
    spec = write_spec(tmp_path / "spec.toml", n)
    router, rproc = start_router()
    a, b = start(router), start(router)
    procs = [rproc, a, b]
    try:
        ready(a, b)
        killed = threading.Event()

        def kill_b(count):
            if count == 1 and not killed.is_set():
                b.kill_group()            # SIGKILL mid-batch: whatever it was planning is lost with it
                killed.set()

        data = run_remote_batch(spec, tmp_path / "out", router, progress=Progress(kill_b), wait_s=60, timeout_s=120)
        assert killed.is_set()
        assert data["done"] == n and data["failed"] == 0 and data["pending"] == 0, data
        jobs = index_jobs(tmp_path / "out")
        assert [j["name"] for j in jobs] == [f"line-{k:02d}" for k in range(n)]          # each exactly once
        assert all(j["status"] == "done" for j in jobs)
        expected = local_checksums(spec)
        assert {j["name"]: j["checksum"] for j in jobs} == expected
        for j in jobs:
            saved = json.loads((tmp_path / "out" / j["name"] / "trajectory.json").read_text())
            assert saved["checksum"] == expected[j["name"]]
        assert len(data["services_seen"]) == 2
        # resumable: a rerun plans nothing
        again = run_remote_batch(spec, tmp_path / "out", router, wait_s=10)
        assert again["skipped"] == n and again["done"] == 0
    finally:
        stop_all(procs)


@pytest.mark.slow
def test_a_job_whose_service_died_is_retried_on_a_service_that_joins_later(tmp_path):
    spec = tmp_path / "one.toml"
    spec.write_text('[[jobs]]\nname = "circle"\nrobot = "seed001-tdcr"\nmodel = "cosserat"\npath = "circle"\n'
                    'waypoints = 41\n')
    router, rproc = start_router()
    first = start(router)
    procs = [rproc, first]
    try:
        ready(first)
        late: list[Proc] = []

        def on_sent(name, attempt):
            if attempt == 1:
                def swap():
                    time.sleep(0.5)         # the query is with the first service now
                    first.kill_group()
                    late.append(start(router))
                    procs.append(late[0])
                threading.Thread(target=swap, daemon=True).start()

        data = run_remote_batch(spec, tmp_path / "out", router, on_sent=on_sent, wait_s=180, timeout_s=300)
        (job,) = index_jobs(tmp_path / "out")
        assert job["status"] == "done" and job["attempts"] >= 2, job
        assert data["retries"] >= 1 and len(data["services_seen"]) == 2
        assert job["service"] in data["services_seen"]
        assert job["checksum"] == local_checksums(spec)["circle"]
    finally:
        stop_all(procs)


def test_no_service_leaves_the_jobs_pending_for_a_rerun(tmp_path):
    spec = write_spec(tmp_path / "spec.toml", 2)
    router, rproc = start_router()
    try:
        data = run_remote_batch(spec, tmp_path / "out", router, wait_s=1.0)
        assert data["pending"] == 2 and "no planning service alive" in data["error"]
        assert [j["status"] for j in index_jobs(tmp_path / "out")] == ["pending", "pending"]
    finally:
        stop_all([rproc])


@pytest.mark.slow
def test_forty_jobs_over_two_services_match_a_local_batch_with_one_killed(tmp_path):
    spec = write_spec(tmp_path / "spec.toml", 40)
    local = run_batch(spec, tmp_path / "local", workers=2)
    assert local["done"] == 40
    router, rproc = start_router()
    a, b = start(router, workers=2), start(router, workers=2)
    procs = [rproc, a, b]
    try:
        ready(a, b)

        def kill_b(count):
            if count == 15:
                b.kill_group()

        data = run_remote_batch(spec, tmp_path / "remote", router, progress=Progress(kill_b), wait_s=60, timeout_s=300)
        assert data["done"] == 40 and data["failed"] == 0 and data["pending"] == 0
        remote = index_jobs(tmp_path / "remote")
        assert sorted(j["name"] for j in remote) == sorted(f"line-{k:02d}" for k in range(40))
        assert len({j["name"] for j in remote}) == 40
        local = index_jobs(tmp_path / "local")
        assert {j["name"]: j["checksum"] for j in remote} == {j["name"]: j["checksum"] for j in local}
        assert data["addressing"].startswith(("per-service", "shared key"))
    finally:
        stop_all(procs)


@pytest.mark.slow
def test_cli_remote_batch_json(tmp_path):
    import subprocess

    from tests.conftest import crp_command

    spec = write_spec(tmp_path / "spec.toml", 2)
    router, rproc = start_router()
    svc = start(router)
    try:
        ready(svc)
        proc = subprocess.run(crp_command() + ["plan", "--batch", str(spec), "--remote", router,
                                               "--out", str(tmp_path / "o"), "--json"],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        data = json.loads(proc.stdout)
        assert data["done"] == 2 and data["remote"] == router and sum(data["jobs_by_service"].values()) == 2
    finally:
        stop_all([rproc, svc])


@pytest.mark.slow
def test_services_with_their_own_key_each_plan_their_share_once(tmp_path):
    """`crp serve` answers on its own key plan/<id> too: every job is planned by exactly one
    service, spread over both (on the shared key every service plans each job)."""
    from planner.client import PlanClient
    from planner.remote_batch import service_plan_key

    spec = write_spec(tmp_path / "spec.toml", 8)
    router, rproc = start_router()
    ids = ["svc-a", "svc-b"]
    services = [start_service([], connect=[router], extra=["--id", sid]) for sid in ids]
    try:
        ready(*services)
        data = run_remote_batch(spec, tmp_path / "out", router, wait_s=60, timeout_s=120)
        assert data["done"] == 8 and data["addressing"] == "per-service", data
        assert set(data["jobs_by_service"]) == set(ids)
        assert {j["name"]: j["checksum"] for j in index_jobs(tmp_path / "out")} == local_checksums(spec)
        with PlanClient(connect=[router], timeout_s=10) as client:
            for sid in ids:
                (reply,) = [r for r in client.session.get(service_plan_key("seed001-tdcr", sid) + "?ping", timeout=3)]
                planned = json.loads(reply.ok.payload.to_bytes())["counts"]["ok"] - 2   # minus the probe and this ping
                assert planned == data["jobs_by_service"][sid]                        # nobody planned a job twice
    finally:
        stop_all([rproc, *services])
