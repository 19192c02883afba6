"""Starting real `crp serve` / `crp execute` processes on loopback (tests, benchmarks, examples):
free ports, environment with the trajectory key, readiness waits and clean shutdown."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def crp_command() -> list[str]:
    return [sys.executable, "-m", "planner.cli.main"]


class Proc:
    """A child process whose stderr goes to a file (read it with :meth:`stderr`)."""

    def __init__(self, args: list[str], env: dict | None = None, name: str = "proc") -> None:
        self.args = args
        fd, self.err_path = tempfile.mkstemp(prefix=f"crp-{name}-", suffix=".err")
        os.close(fd)
        self._err = open(self.err_path, "wb")
        full_env = {**os.environ, **(env or {})}
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        self.popen = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=self._err, stdin=subprocess.DEVNULL,
                                      env=full_env, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def stderr(self) -> str:
        return Path(self.err_path).read_text(errors="replace")

    def wait_stderr(self, text: str, timeout_s: float = 60.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.stderr():
                return True
            if self.popen.poll() is not None:
                return text in self.stderr()
            time.sleep(0.05)
        return False

    def alive(self) -> bool:
        return self.popen.poll() is None

    def kill(self) -> None:
        """SIGKILL the process (only this one: its own session's group holds its workers too)."""
        if self.alive():
            self.popen.send_signal(signal.SIGKILL)
        self.popen.wait(timeout=10)

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGTERM, wait, SIGKILL if needed; returns the exit code."""
        if self.alive():
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=5)
        self._err.close()
        return self.popen.returncode

    def kill_group(self) -> None:
        """SIGKILL this process and the workers it spawned (its own process group)."""
        try:
            os.killpg(self.popen.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.popen.wait(timeout=10)


def start_service(endpoints: list[str], *, connect: list[str] | None = None, robots=("seed001-tdcr",), workers: int = 1,
                  key_hex: str | None = None, extra: list[str] | None = None, mode: str = "auto",
                  keys_dir: str | None = None) -> Proc:
    args = crp_command() + ["serve", "--robot", *robots, "--workers", str(workers), "--mode", mode, "--no-multicast"]
    for e in endpoints:
        args += ["--listen", e]
    for e in connect or []:
        args += ["--connect", e]
    env = {"CRP_TRAJECTORY_KEY": key_hex} if key_hex else {}
    if keys_dir:
        env["CRP_KEYS_DIR"] = keys_dir
    return Proc(args + list(extra or []), env=env, name="serve")


def start_executor(connect: list[str], *, log: str, executor_id: str, key_hex: str | None = None,
                   robot: str = "seed001-tdcr", adapter: str = "sim", extra: list[str] | None = None,
                   listen: list[str] | None = None, keys_dir: str | None = None) -> Proc:
    """``crp execute``; its keys from ``keys_dir`` (``crp keys init``), the trajectory key from
    ``key_hex`` when given."""
    args = crp_command() + ["execute", "--robot", robot, "--adapter", adapter, "--id", executor_id, "--log", log,
                            "--no-multicast"]
    for e in connect:
        args += ["--connect", e]
    for e in listen or []:
        args += ["--listen", e]
    env = {"CRP_TRAJECTORY_KEY": key_hex} if key_hex else {}
    if keys_dir:
        env["CRP_KEYS_DIR"] = keys_dir
        if not key_hex:
            env["CRP_TRAJECTORY_KEY_FILE"] = str(Path(keys_dir) / "trajectory.key")
    return Proc(args + list(extra or []), env=env, name="execute")


def start_router(endpoint: str) -> Proc:
    """A plain zenoh router process (``python -m planner.service.router``)."""
    return Proc([sys.executable, "-m", "planner.service.router", "--listen", endpoint], name="router")
