"""The executor: plays validated trajectories through a hardware adapter at a fixed control rate,
safely, and logs every setpoint and feedback sample (transport-free; :mod:`.node` wires zenoh).

Modes::

    idle ──load──> ready ──start──> running ──(end)──> idle
                     │                │  ↑ pause/resume (ramped)
                     └───────start────┴──stop (ramped) ──> idle
    any ──e-stop / adapter fault / limit violation / stale──> fault ──reset──> idle

Safety rules, each of which a test exercises:

* the setpoint never jumps: playback time advances by at most one control period per tick (a
  late tick slows playback, never skips ahead); pause, resume and stop ramp the playback speed;
  starting from elsewhere than the trajectory's first point inserts an approach move (cosine
  profile within the rate and acceleration limits) computed here;
* a fault (e-stop, adapter fault, a setpoint outside the limits, a stalled loop, a stale
  trajectory) holds the last commanded setpoint, clamped into the actuator range - for tension
  control that range starts at the preload, so no tendon goes slack - tells the adapter to stop
  there and latches until ``reset``;
* on start-up the executor holds where the adapter says the robot is and waits (it never resumes
  a trajectory after a restart).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import queue
import sys
import threading
import time
import traceback
import uuid
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from planner.auth import AuditThrottle, AuthError, ReplayGuard, Verifier, claimed_key_id
from planner.execlog import ExecLog
from planner.executor.intake import Checked, check_envelope, rejection
from planner.executor.limits import ExecutorLimits, Rejected
from planner.executor.seen import SeenIds
from planner.trajectory import Trajectory
from robots.adapters.base import Adapter, AdapterFault, Feedback

STATE_FORMAT = "crp-executor-state/1"
MOVING = ("running", "pausing", "resuming", "stopping")
COMMANDS = ("start", "pause", "resume", "stop", "e-stop", "reset", "status", "heartbeat")
READ_ONLY = ("status",)       # commands anyone may send; every other one needs the operator's signature


def _clean(a) -> list | None:
    if a is None:
        return None
    return [None if not math.isfinite(v) else float(v) for v in np.asarray(a, dtype=float).reshape(-1)]


@dataclass
class Playback:
    """What is being played: the approach move followed by the trajectory, as one sampled table."""

    traj: Trajectory
    envelope: dict
    times: np.ndarray          # (N,) playback time, s
    values: np.ndarray         # (N, n)
    approach_s: float          # the first approach_s seconds are the executor's approach move
    tip_planned: np.ndarray    # (M, 3) over traj.time (NaN: free axes)
    cursor: int = 0
    checksum: str = ""         # computed once (canonical JSON of a long trajectory costs ms)

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def at(self, tau: float) -> np.ndarray:
        """Linear interpolation (what validation checked) with a moving cursor, O(1) per tick."""
        times = self.times
        if tau <= times[0]:
            return self.values[0].copy()
        if tau >= times[-1]:
            return self.values[-1].copy()
        c = self.cursor
        if times[c] > tau:
            c = 0
        while times[c + 1] < tau:
            c += 1
        self.cursor = c
        w = (tau - times[c]) / (times[c + 1] - times[c])
        return self.values[c] + w * (self.values[c + 1] - self.values[c])

    def velocity(self, tau: float) -> np.ndarray:
        c = min(self.cursor, len(self.times) - 2)
        return (self.values[c + 1] - self.values[c]) / (self.times[c + 1] - self.times[c])

    def tip_at(self, tau: float) -> np.ndarray:
        t = tau - self.approach_s
        tt = self.traj.time
        return np.array([np.interp(t, tt, self.tip_planned[:, k]) if np.any(np.isfinite(self.tip_planned[:, k]))
                         else np.nan for k in range(3)])


def approach_move(start: np.ndarray, goal: np.ndarray, limits: ExecutorLimits, rate_hz: float = 100.0,
                  margin: float = 1.1) -> tuple[np.ndarray, np.ndarray]:
    """A synchronised cosine move start -> goal within the rate and acceleration limits:
    x(t) = start + (goal - start)(1 - cos(pi t / T)) / 2, peak rate pi d / 2T, peak acceleration
    pi^2 d / 2T^2; T is the smallest that keeps every actuator within both (times a margin)."""
    d = np.abs(goal - start)
    T = 0.0
    for i in range(d.size):
        if d[i] <= 0:
            continue
        if np.isfinite(limits.rate[i]):
            T = max(T, math.pi * d[i] / (2.0 * limits.rate[i]))
        if np.isfinite(limits.accel[i]):
            T = max(T, math.pi * math.sqrt(d[i] / (2.0 * limits.accel[i])))
    if T == 0.0 and np.any(d > 0):
        T = 0.1
    T *= margin
    if T == 0.0:
        return np.zeros(1), start.reshape(1, -1).copy()
    n = max(2, int(math.ceil(T * rate_hz)) + 1)
    t = np.linspace(0.0, T, n)
    shape = (1.0 - np.cos(np.pi * t / T)) / 2.0
    return t, start[None, :] + shape[:, None] * (goal - start)[None, :]


@dataclass
class ExecutorConfig:
    """How an executor runs (everything but the robot, the adapter, the log and the keys).
    ``crp execute`` fills it from its flags; tests and the digital twin from keywords."""

    executor_id: str | None = None       # default: random; part of the key expressions
    rate_hz: float = 500.0               # control rate while moving
    idle_rate_hz: float = 25.0           # while holding (commands wake the loop at once)
    state_every: int = 1                 # state message every N ticks (the publisher caps at 100 Hz)
    idle_log_every: int = 50             # tick record every N ticks while holding
    ramp_s: float | None = None          # pause/stop ramp (default 0.05 s or what the acceleration needs)
    max_age_s: float = 300.0             # trajectories issued longer ago are refused
    max_clock_skew_s: float = 60.0       # ... and those issued further in the future
    max_late_s: float = 0.05             # a stall beyond this while moving is a safe hold
    sync_interval_s: float = 0.1         # log fsync period
    closed_loop: bool = False            # correct setpoints from the measured tip
    correction_every: int = 10
    correction_gain: float = 0.5
    spin_s: float = 0.0002               # spin the last part of each period instead of sleeping
    allow_unsigned: bool = False         # tests only: play trajectories without a signature
    realtime: bool = True                # False: virtual clock (tests, digital twin)
    rt_priority: int | None = None       # SCHED_FIFO priority of the control thread, when permitted
    anonymous_estop: bool = False        # obey an unsigned e-stop
    command_window_s: float = 30.0       # signed commands accepted within +- this of our clock
    heartbeat_timeout_s: float = 0.0     # > 0: no operator heartbeat this long while moving = safe hold

    def check(self) -> "ExecutorConfig":
        if not 0 < self.rate_hz <= 20000:
            raise ValueError(f"control rate {self.rate_hz} Hz: expected (0, 20000] Hz")
        return self


class Executor:
    """One robot, one adapter, one log. See the module docstring for the rules. ``key`` verifies
    trajectories (the planner role's HMAC key), ``operators`` the signed commands; ``config`` says
    how it runs; a transport attaches its publisher with :meth:`attach`."""

    def __init__(self, robot: Any, adapter: Adapter, *, log_path: str, key: bytes | None,
                 operators: Verifier | None = None, config: ExecutorConfig | None = None) -> None:
        cfg = dataclasses.replace(config or ExecutorConfig()).check()
        self.config = cfg
        self.robot = robot
        self.adapter = adapter
        self.key = key
        self.allow_unsigned = cfg.allow_unsigned
        self.id = cfg.executor_id or uuid.uuid4().hex[:12]
        self.rate_hz = float(cfg.rate_hz)
        self.period = 1.0 / self.rate_hz
        self.publish: Callable[[dict], None] | None = None   # until a transport attaches: events wait in _early
        self._early: list[dict] = []
        self.boot = uuid.uuid4().hex[:12]   # tells a client this run's state messages from a previous run's
        self.operators = operators or Verifier("operator")
        self.anonymous_estop = bool(cfg.anonymous_estop)
        self.replay = ReplayGuard(cfg.command_window_s)
        self._refusal_audit = AuditThrottle(20)
        self.command_window_s = float(cfg.command_window_s)
        self.heartbeat_timeout_s = float(cfg.heartbeat_timeout_s)
        self.idle_period = 1.0 / max(1.0, min(float(cfg.idle_rate_hz), self.rate_hz))
        self._last_heartbeat = 0.0
        self._link_event: tuple[str, str] | None = None
        self._wake = threading.Event()
        self.state_every = max(1, int(cfg.state_every))
        self.idle_log_every = max(1, int(cfg.idle_log_every))
        self.ramp_min_s = 0.05 if cfg.ramp_s is None else float(cfg.ramp_s)
        self.max_age_s = float(cfg.max_age_s)
        self.max_clock_skew_s = float(cfg.max_clock_skew_s)
        self.max_late_s = float(cfg.max_late_s)
        self.closed_loop = bool(cfg.closed_loop)
        self.correction_every = max(1, int(cfg.correction_every))
        self.correction_gain = float(cfg.correction_gain)
        self.spin_s = float(cfg.spin_s)
        self.realtime = cfg.realtime
        self.rt_priority = cfg.rt_priority
        self.log = ExecLog(log_path, sync_interval_s=cfg.sync_interval_s)
        self.seen = SeenIds(str(log_path) + ".ids", horizon_s=self.max_age_s + self.max_clock_skew_s)
        self._commands: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self.k = 0
        self.clock = time.perf_counter if self.realtime else self._virtual_clock
        self._vt = 0.0
        self.lateness = collections.deque(maxlen=200000)   # s, per tick (for the benchmark)
        self.mode = "idle"
        self.fault: dict | None = None
        self.playback: Playback | None = None
        self.loaded: Playback | None = None
        self.tau = 0.0
        self.scale = 0.0
        self.ramp_s = self.ramp_min_s
        self.correction = None
        self.tracking: dict | None = None
        self.last_feedback: Feedback | None = None
        self.last_event: dict | None = None
        self.completed: list[dict] = []
        self._model = None

        recovery = self.log.recovery
        try:
            first = adapter.connect()
        except AdapterFault as exc:
            self.log.append("fault", urgent=True, fault={"kind": "adapter", "message": str(exc)})
            self.log.close()
            raise
        if not self.realtime and hasattr(adapter, "clock"):
            adapter.clock = self._virtual_clock
        actuation = getattr(adapter, "actuation", "")
        self.limits = ExecutorLimits.from_robot(robot, actuation)
        if list(adapter.names) != self.limits.names:
            raise AdapterFault(f"adapter actuators {list(adapter.names)} differ from robot '{robot.name}' tendons "
                               f"{self.limits.names}")
        self.last_feedback = first
        measured = np.asarray(first.actuators, dtype=float)
        self.hold = measured.copy()          # safe start: hold where the robot is, never jump
        self.setpoint = measured.copy()
        self.log.append("open", urgent=True, executor=self.id, robot=robot.name, adapter=adapter.describe(),
                        rate_hz=self.rate_hz, config=dataclasses.asdict(self.config), limits=self.limits.describe(),
                        operators=self.operators.describe(), mode="idle", setpoint=_clean(measured),
                        previous={"existed": recovery.existed, "clean_shutdown": recovery.clean_shutdown,
                                  "last_seq": recovery.last_seq, "dropped_bytes": recovery.dropped_bytes,
                                  "dropped_lines": recovery.dropped_lines})
        self.recovered = recovery.existed and not recovery.clean_shutdown
        if recovery.existed:
            self._event("recovered", clean_shutdown=recovery.clean_shutdown, dropped_bytes=recovery.dropped_bytes,
                        dropped_lines=recovery.dropped_lines, last_seq=recovery.last_seq)
        if not self.limits.in_range(measured):
            self._enter_fault("limit", f"robot is outside its limits at start: {_clean(measured)} not in "
                                       f"[{_clean(self.limits.lower)}, {_clean(self.limits.upper)}] {self.limits.unit}")

    # -- clocks ----------------------------------------------------------------------------
    def _virtual_clock(self) -> float:
        return self._vt

    # -- public API (any thread) -------------------------------------------------------------
    def submit(self, envelope: Any) -> dict:
        """Authenticate and validate a parsed envelope here, then :meth:`accept` it (in-process
        callers; the zenoh node runs the same check in its intake process)."""
        try:
            checked = check_envelope(envelope, self.key, self.limits, allow_unsigned=self.allow_unsigned)
        except Rejected as exc:
            return self.reject(rejection(envelope, exc))
        return self.accept(checked)

    def reject(self, verdict: dict) -> dict:
        """Log and publish a refused trajectory (``verdict`` from the intake)."""
        verdict = {"accepted": False, **verdict}
        self.log.append("rejected", urgent=True, **verdict)
        self._event("rejected", **verdict)
        return verdict

    def accept(self, checked: Checked) -> dict:
        """Checks that need this executor's state (target, replay, age, busy), then hand the
        authenticated, validated trajectory to the loop. Returns the verdict."""
        header = checked.header
        traj_id = header.get("id")
        try:
            target = header.get("executor")
            if target is not None and target != self.id:
                raise Rejected("wrong_target", f"trajectory {traj_id} is signed for executor {target!r}, "
                                               f"this is {self.id!r}")
            if "issued_at" in header:      # always there when signed (verify_envelope requires it)
                self._check_age(header)
            if traj_id is not None and self.key is not None and not self.seen.claim(traj_id, header.get("issued_at")):
                raise Rejected("replay", f"trajectory {traj_id} was already received: ids are played once "
                                         "(a replayed message, or publish it again under a new id)")
            if self.mode in MOVING:
                raise Rejected("busy", f"executor is {self.mode} trajectory "
                                       f"{self.playback.envelope.get('id') if self.playback else '?'}; stop it first")
            playback = self._playback_for(checked.traj, header)
        except Rejected as exc:
            return self.reject({"id": traj_id, "reason": exc.reason, "message": str(exc),
                                "key_id": header.get("key_id")})
        future = self._enqueue("load", playback=playback)
        if not self.realtime:
            return {"accepted": True, "id": traj_id, "pending": True}
        try:
            return future.result(timeout=5.0)
        except Exception as exc:
            return {"accepted": False, "id": traj_id, "reason": "internal", "message": str(exc)}

    def authorize(self, message: Any) -> tuple[str, str]:
        """A command message from the network -> (command, who). Anything but ``status``
        (and ``e-stop`` with ``anonymous_estop``) must be signed by a trusted operator key, for
        this robot and executor, fresh and not seen before; else AuthError."""
        if not isinstance(message, dict):
            raise AuthError("malformed", f"command: expected a JSON object, got {type(message).__name__}")
        name = message.get("command")
        if name not in COMMANDS:
            raise AuthError("malformed", f"command: got {name!r}; allowed: {', '.join(COMMANDS)}")
        unknown = sorted(set(message) - {"command", "auth", "robot", "executor"})
        if unknown:
            raise AuthError("malformed", f"command {name}: unknown field '{unknown[0]}'")
        if message.get("auth") is None and (name in READ_ONLY or (name == "e-stop" and self.anonymous_estop)):
            return name, "anonymous"
        who = self.operators.verify(message, window_s=self.command_window_s, guard=self.replay,
                                    expect={"robot": self.robot.name, "executor": self.id})
        return name, who

    def command_message(self, message: Any) -> Future:
        """The network's way in: :meth:`authorize`, then :meth:`command`. A refusal is logged
        (naming the credential, or its absence) and answered without touching the loop."""
        try:
            name, who = self.authorize(message)
        except AuthError as exc:
            name = message.get("command") if isinstance(message, dict) else None
            answer = {"ok": False, "command": name if isinstance(name, str) else None, "mode": self.mode,
                      "reason": exc.reason, "message": str(exc), "by": claimed_key_id(message)}
            self._audit_refusal(answer)
            f: Future = Future()
            f.set_result(answer)
            return f
        return self.command(name, by=who)

    def _audit_refusal(self, answer: dict) -> None:
        """Log refused commands, at most 20 per second (a flood must not fill the disk)."""
        logged, held_back = self._refusal_audit.admit()
        if held_back:
            self.log.append("note", message=f"{held_back} more refused commands in the last second were not logged")
        if logged:
            self.log.append("refused", urgent=True, **answer)

    def link_event(self, kind: str, message: str) -> None:
        """The transport reports ``lost`` or ``restored`` (any thread). Losing the link while
        moving is a safe hold (deadman): nobody could e-stop a robot they cannot reach."""
        self._link_event = (kind, message)
        self._wake.set()

    def command(self, name: str, **args: Any) -> Future:
        """Queue a command for the control loop; the Future resolves with its answer."""
        if name not in COMMANDS:
            f: Future = Future()
            f.set_result({"ok": False, "command": name,
                          "message": f"unknown command {name!r}; allowed: {', '.join(COMMANDS)}"})
            return f
        if name == "e-stop" and self.realtime:
            # e-stop does not wait for the queue: it takes effect on the next tick at the latest
            self._estop_requested = True
        return self._enqueue(name, **args)

    def state(self, event: dict | None = None) -> dict:
        pb = self.playback or self.loaded
        fb = self.last_feedback
        return {"format": STATE_FORMAT, "executor": self.id, "robot": self.robot.name, "boot": self.boot, "k": self.k,
                "t": time.time(),
                "mode": self.mode, "rate_hz": self.rate_hz,
                "trajectory": None if pb is None else {"id": pb.envelope.get("id"), "checksum": pb.checksum,
                                                       "duration_s": pb.traj.duration, "approach_s": pb.approach_s},
                "tau": self.tau,
                "progress": None if self.playback is None else min(1.0, self.tau / self.playback.duration),
                "setpoint": _clean(self.setpoint), "feedback": _clean(fb.actuators) if fb else None,
                "tip": _clean(fb.tip) if fb is not None and fb.tip is not None else None,
                "fault": self.fault, "tracking": self.tracking, "recovered_from_crash": self.recovered,
                "log": {"path": str(self.log.path), "seq": self.log.written_seq, "synced_seq": self.log.synced_seq},
                "event": event}

    # -- loop ----------------------------------------------------------------------------------
    _estop_requested = False

    def start(self) -> "Executor":
        """Start the real-time control thread. A thread that holds the GIL (the zenoh callbacks,
        the state publisher) must hand it over within 0.5 ms, not Python's default 5 ms."""
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0005))
        self._thread = threading.Thread(target=self._run, name=f"executor-{self.id}", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        if self.rt_priority:
            # SCHED_FIFO for this thread only (pid 0 = the calling thread on Linux); needs root or
            # CAP_SYS_NICE. The loop sleeps most of each period, so it cannot starve the machine.
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(self.rt_priority)))
                self.log.append("note", message=f"control thread at SCHED_FIFO priority {self.rt_priority}")
            except (AttributeError, OSError) as exc:
                self.log.append("note", message=f"real-time priority refused ({exc}); running at normal priority")
        period = self.period
        next_t = last_done = time.perf_counter()
        while not self._closing.is_set():
            if self.mode not in MOVING:
                # holding: tick at the idle rate (keeps the drive's watchdog fed, costs little CPU),
                # at once when a command or a link event arrives
                self._wake.wait(self.idle_period)
                self._wake.clear()
                self._guarded_tick(0.0)
                next_t = last_done = time.perf_counter()
                continue
            next_t += period
            remaining = next_t - time.perf_counter()
            if remaining > self.spin_s:
                time.sleep(remaining - self.spin_s)
            while time.perf_counter() < next_t:
                pass
            now = time.perf_counter()
            # lateness against the schedule, and against the end of the last completed tick: a
            # tick that stalled inside itself (GIL held elsewhere, a slow adapter) is never erased
            late = max(now - next_t, now - last_done - period)
            self._guarded_tick(late)
            last_done = time.perf_counter()
            if late > 4 * period:
                next_t = last_done  # re-anchor after it was reported: never burst to catch up

    def _guarded_tick(self, late: float) -> None:
        try:
            self.tick(late)
        except Exception as exc:  # a bug in the loop must still end in a safe hold
            self._enter_fault("internal", f"{type(exc).__name__}: {exc} "
                                          f"({traceback.extract_tb(exc.__traceback__)[-1].lineno})")

    def run_offline(self, until: Callable[["Executor"], bool], max_ticks: int = 10_000_000) -> int:
        """Tick on a virtual clock as fast as possible until ``until(self)`` (tests, digital twin)."""
        n = 0
        while n < max_ticks and not until(self):
            self._vt += self.period
            self.tick(0.0)
            n += 1
        return n

    def tick(self, late: float = 0.0) -> None:
        self.lateness.append(late)
        self._drain_commands()
        if self._estop_requested:
            self._estop_requested = False
            if self.mode != "fault":
                self._enter_fault("e-stop", "emergency stop commanded")
        if self._link_event is not None:
            (kind, message), self._link_event = self._link_event, None
            self.log.append("link", urgent=True, link=kind, message=message, mode=self.mode)
            if kind == "lost" and self.mode in MOVING:
                self._enter_fault("link", f"link lost while {self.mode}: {message}; holding (deadman)")
        if (self.heartbeat_timeout_s > 0 and self.mode in MOVING
                and self.clock() - self._last_heartbeat > self.heartbeat_timeout_s):
            self._enter_fault("deadman", f"no operator heartbeat for {self.clock() - self._last_heartbeat:.2f} s "
                                         f"(limit {self.heartbeat_timeout_s:g} s) while {self.mode}; holding")
        if self.mode == "fault":
            if self.k % self.idle_log_every == 0:
                self._publish_state()
            self.k += 1
            return
        moving = self.mode in MOVING
        if moving and late > self.max_late_s:
            self._enter_fault("stale", f"control loop stalled {late * 1e3:.1f} ms (> {self.max_late_s * 1e3:.0f} ms): "
                                       "setpoints would be stale")
            self.k += 1
            return
        previous = self.setpoint
        sp = self._next_setpoint() if moving else self.hold.copy()
        if not self.limits.in_range(sp):
            self._enter_fault("limit", f"setpoint {_clean(sp)} outside [{_clean(self.limits.lower)}, "
                                       f"{_clean(self.limits.upper)}] {self.limits.unit}")
            self.k += 1
            return
        step = np.abs(sp - previous) / self.period
        tol = self.limits.rate * (1 + 1e-3) + 1e-9
        if np.any(step > tol):
            i = int(np.argmax(step / np.where(np.isfinite(tol), tol, np.inf)))
            self._enter_fault("limit", f"{self.limits.names[i]}: setpoint would move at {step[i]:.6g} "
                                       f"{self.limits.unit}/s, limit {self.limits.rate[i]:.6g}")
            self.k += 1
            return
        try:
            self.adapter.send(self.k, sp)
            fb = self.adapter.read()
        except AdapterFault as exc:
            self.setpoint = sp  # it may have reached the drive: hold it (one step from the last, no jump)
            self.log.append("tick", k=self.k, mode=self.mode, tau=self.tau, sp=_clean(sp), fb=None, tip=None,
                            late_us=round(late * 1e6, 1))
            self._enter_fault("adapter", str(exc))
            self.k += 1
            return
        self.setpoint = sp
        self.last_feedback = fb
        if self.closed_loop and self.mode == "running" and self.playback is not None:
            self._correct(fb)
        if self.playback is not None and fb.tip is not None and self.tau >= self.playback.approach_s:
            self._track(fb.tip)
        if moving or self.k % self.idle_log_every == 0:
            self.log.append("tick", k=self.k, mode=self.mode, tau=self.tau, sp=_clean(sp), fb=_clean(fb.actuators),
                            tip=_clean(fb.tip) if fb.tip is not None else None, late_us=round(late * 1e6, 1))
        if self.k % self.state_every == 0:
            self._publish_state()
        if moving and self.mode in MOVING and self.tau >= self.playback.duration:
            self._finish_playback()
        self.k += 1

    def _next_setpoint(self) -> np.ndarray:
        pb = self.playback
        if self.mode in ("pausing", "stopping"):
            self.scale = max(0.0, self.scale - self.period / self.ramp_s)
        elif self.mode == "resuming":
            self.scale = min(1.0, self.scale + self.period / self.ramp_s)
            if self.scale >= 1.0:
                self._set_mode("running")
        self.tau = min(pb.duration, self.tau + self.scale * self.period)
        sp = pb.at(self.tau)
        if self.correction is not None:
            c = self.correction
            c["phase"] = min(1.0, c["phase"] + 1.0 / self.correction_every)
            sp = self.limits.clamp(sp + c["from"] + c["phase"] * (c["to"] - c["from"]))
        if self.scale <= 0.0 and self.mode in ("pausing", "stopping"):
            if self.mode == "pausing":
                self.hold = sp.copy()
                self._set_mode("paused")
            else:
                self.hold = sp.copy()
                self._end_playback("stopped")
        return sp

    # -- closed loop (optional) ------------------------------------------------------------
    def _correct(self, fb: Feedback) -> None:
        from solvers.qp import QPBounds, shared_qp

        pb = self.playback
        if fb.tip is None or self._model is None or self.tau < pb.approach_s:
            return
        c = self.correction
        if c is not None and c["phase"] < 1.0:
            return
        if self.k % self.correction_every:
            return
        target = pb.tip_at(self.tau)
        if not np.any(np.isfinite(target)):
            return
        current = c["to"] if c is not None else np.zeros(self.limits.lower.size)
        plan_sp = pb.at(self.tau)
        x = plan_sp + current
        try:
            J = self._model.tip_jacobian(x)
        except Exception:
            return
        period = self.correction_every * self.period
        headroom = np.maximum(0.0, self.limits.rate - np.abs(pb.velocity(self.tau))) * period * 0.9
        headroom = np.where(np.isfinite(headroom), headroom, np.abs(self.limits.upper - self.limits.lower) * 0.01)
        w = np.where(np.isfinite(target), 1.0, 0.0)
        e = np.where(np.isfinite(target), target - fb.tip, 0.0)
        bounds = QPBounds(self.limits.lower, self.limits.upper, -headroom, headroom)
        lo, hi = bounds.relative(x)
        try:
            res = shared_qp(x.size).solve(J, e, lo, hi, w)
        except Exception:
            return
        new = current + self.correction_gain * res.du
        # keep the corrected setpoint inside the range at every planned point ahead
        self.correction = {"from": current, "to": new, "phase": 0.0}

    def _track(self, tip: np.ndarray) -> None:
        target = self.playback.tip_at(self.tau)
        axes = np.isfinite(target)
        if not np.any(axes):
            return
        err = float(np.linalg.norm((tip - target)[axes]))
        t = self.tracking or {"n": 0, "sum_sq": 0.0, "max": 0.0}
        t["n"] += 1
        t["sum_sq"] += err * err
        t["max"] = max(t["max"], err)
        t["rms"] = math.sqrt(t["sum_sq"] / t["n"])
        t["last"] = err
        self.tracking = t

    # -- transitions (loop thread) -----------------------------------------------------------
    def _set_mode(self, mode: str) -> None:
        if mode != self.mode:
            old, self.mode = self.mode, mode
            self.log.append("mode", urgent=True, mode=mode, previous=old, k=self.k, tau=self.tau)
            self._event("mode", mode=mode, previous=old)

    def _event(self, kind: str, **fields: Any) -> None:
        event = {"type": kind, **fields}
        self.last_event = event
        if self.publish is None:
            self._early.append(self.state(event))   # e.g. 'recovered': sent once a transport is attached
            return
        try:
            self.publish(self.state(event))
        except Exception:
            pass

    def attach(self, publish: Callable[[dict], None]) -> None:
        """Attach the transport's publisher and send the events produced before it existed."""
        self.publish = publish
        early, self._early = self._early, []
        for message in early:
            try:
                publish(message)
            except Exception:
                pass

    def _publish_state(self) -> None:
        if self.publish is None:
            return
        try:
            self.publish(self.state())
        except Exception:
            pass

    def _enter_fault(self, kind: str, message: str) -> None:
        """Safe stop: hold the last setpoint (clamped into the range, so >= preload), tell the
        adapter, latch."""
        self.hold = self.limits.clamp(np.asarray(self.setpoint, dtype=float))
        self.setpoint = self.hold.copy()
        self.fault = {"kind": kind, "message": message, "k": self.k, "tau": self.tau,
                      "hold": _clean(self.hold),
                      "trajectory": self.playback.envelope.get("id") if self.playback else None}
        try:
            self.adapter.stop(self.hold)
        except Exception:
            pass
        self.log.append("fault", urgent=True, fault=self.fault)
        self.scale = 0.0
        self.playback = None
        self.correction = None
        self._set_mode("fault")
        self._event("fault", fault=self.fault)

    def _finish_playback(self) -> None:
        self.hold = np.asarray(self.setpoint, dtype=float).copy()  # incl. any closed-loop correction
        self._end_playback("completed")

    def _end_playback(self, how: str) -> None:
        pb = self.playback
        summary = {"id": pb.envelope.get("id"), "how": how, "tau": self.tau, "duration_s": pb.duration,
                   "tracking": dict(self.tracking) if self.tracking else None}
        self.completed.append(summary)
        self.log.append("playback", urgent=True, **summary)
        self.playback = None
        self.correction = None
        self.scale = 0.0
        self._set_mode("idle")
        self._event(how, **summary)

    def _enqueue(self, name: str, **args: Any) -> Future:
        future: Future = Future()
        self._commands.put((name, args, future))
        self._wake.set()
        return future

    def _drain_commands(self) -> None:
        while True:
            try:
                name, args, future = self._commands.get_nowait()
            except queue.Empty:
                return
            by = args.pop("by", "local")
            try:
                answer = self._apply(name, args)
            except Exception as exc:
                answer = {"ok": False, "message": f"{type(exc).__name__}: {exc}"}
            answer = {"command": name, "mode": self.mode, **answer}
            if name not in ("status", "load", "heartbeat"):
                self.log.append("cmd", urgent=True, command=name, by=by, answer=answer)
            future.set_result(answer)

    def _apply(self, name: str, args: dict) -> dict:
        mode = self.mode
        if name == "status":
            return {"ok": True, "state": self.state()}
        if name == "load":
            pb: Playback = args["playback"]
            if mode in MOVING or mode == "paused":
                verdict = {"accepted": False, "id": pb.envelope.get("id"), "reason": "busy",
                           "message": f"executor is {mode}; stop it first"}
                self.log.append("rejected", urgent=True, **verdict)
                self._event("rejected", **verdict)
                return verdict
            self.loaded = pb
            info = {"id": pb.envelope.get("id"), "checksum": pb.checksum, "duration_s": pb.traj.duration,
                    "points": int(pb.traj.time.size), "key_id": pb.envelope.get("key_id")}
            self.log.append("trajectory", urgent=True, accepted=True, **info)
            if mode == "idle":
                self._set_mode("ready")
            self._event("accepted", **info)
            return {"accepted": True, **info}
        if name == "heartbeat":
            self._last_heartbeat = self.clock()
            return {"ok": True}
        if name == "e-stop":
            if mode != "fault":
                self._enter_fault("e-stop", "emergency stop commanded")
            return {"ok": True, "message": "stopped, holding"}
        if name == "reset":
            if mode != "fault":
                return {"ok": False, "message": f"nothing to reset (mode {mode})"}
            try:
                self.adapter.send(self.k, self.hold)
                self.last_feedback = self.adapter.read()
            except AdapterFault as exc:
                return {"ok": False, "message": f"adapter still faulty: {exc}"}
            self.fault = None
            self.loaded = None
            self._set_mode("idle")
            return {"ok": True, "message": "fault cleared; holding; load a trajectory to move"}
        if mode == "fault":
            return {"ok": False, "message": f"in fault ({self.fault.get('kind')}: {self.fault.get('message')}); "
                                            "send 'reset' first"}
        if name == "start":
            if mode != "ready" or self.loaded is None:
                return {"ok": False, "message": f"cannot start in mode {mode}: no trajectory loaded"}
            pb = self.loaded
            try:
                self._check_age(pb.envelope)
            except Rejected as exc:
                self.loaded = None
                self._set_mode("idle")
                self.log.append("rejected", urgent=True, id=pb.envelope.get("id"), reason=exc.reason, message=str(exc))
                return {"ok": False, "reason": exc.reason, "message": str(exc)}
            pb = self._with_approach(pb)
            self.playback, self.loaded = pb, None
            self.tau = 0.0
            self.scale = 1.0
            self.tracking = None
            self.correction = None
            vpeak = np.max(np.abs(np.diff(pb.values, axis=0)) / np.diff(pb.times)[:, None], axis=0)
            accel = np.where(np.isfinite(self.limits.accel), self.limits.accel, np.inf)
            self.ramp_s = float(max(self.ramp_min_s, np.max(2.0 * vpeak / accel)))
            self._model = self._tracking_model(pb.traj) if self.closed_loop else None
            self._last_heartbeat = self.clock()     # starting counts as the operator being there
            self._set_mode("running")
            return {"ok": True, "message": f"playing {pb.envelope.get('id')} ({pb.approach_s:.3g} s approach, "
                                           f"{pb.traj.duration:.3g} s trajectory)"}
        if name == "pause":
            if mode not in ("running", "resuming"):
                return {"ok": False, "message": f"cannot pause in mode {mode}"}
            self._set_mode("pausing")
            return {"ok": True}
        if name == "resume":
            if mode not in ("paused", "pausing"):
                return {"ok": False, "message": f"cannot resume in mode {mode}"}
            self._set_mode("resuming")
            return {"ok": True}
        if name == "stop":
            if mode in MOVING:
                self._set_mode("stopping")
                return {"ok": True, "message": "ramping down, then holding"}
            if mode == "paused":
                self._end_playback("stopped")
                return {"ok": True}
            if mode == "ready":
                self.loaded = None
                self._set_mode("idle")
                return {"ok": True, "message": "trajectory unloaded"}
            return {"ok": True, "message": f"already {mode}"}
        return {"ok": False, "message": f"unknown command {name!r}"}

    # -- helpers -----------------------------------------------------------------------------
    def _check_age(self, envelope: dict) -> None:
        issued = envelope.get("issued_at")
        if not isinstance(issued, (int, float)) or isinstance(issued, bool):
            if self.key is None and self.allow_unsigned:
                return
            raise Rejected("stale", "trajectory has no issued_at time")
        age = time.time() - float(issued)
        if age > self.max_age_s:
            raise Rejected("stale", f"trajectory {envelope.get('id')} was issued {age:.1f} s ago; this executor plays "
                                    f"trajectories at most {self.max_age_s:g} s old")
        if age < -self.max_clock_skew_s:
            raise Rejected("stale", f"trajectory {envelope.get('id')} is issued {-age:.1f} s in the future "
                                    f"(clock skew beyond {self.max_clock_skew_s:g} s)")

    def _playback_for(self, traj: Trajectory, envelope: dict) -> Playback:
        tip = traj.tip_planned if traj.tip_planned is not None else np.full((traj.time.size, 3), np.nan)
        return Playback(traj, envelope, traj.time.copy(), np.asarray(traj.commanded, dtype=float).copy(), 0.0, tip,
                        checksum=envelope.get("checksum") or traj.checksum())

    def _with_approach(self, pb: Playback) -> Playback:
        t_ap, q_ap = approach_move(self.hold, pb.traj.commanded[0], self.limits)
        if t_ap.size < 2:
            return Playback(pb.traj, pb.envelope, pb.traj.time.copy(), pb.traj.commanded.copy(), 0.0, pb.tip_planned,
                            checksum=pb.checksum)
        T = float(t_ap[-1])
        times = np.concatenate([t_ap, T + pb.traj.time[1:]])
        values = np.vstack([q_ap, pb.traj.commanded[1:]])
        return Playback(pb.traj, pb.envelope, times, values, T, pb.tip_planned, checksum=pb.checksum)

    def _tracking_model(self, traj: Trajectory):
        """The model named by the trajectory, built on THIS executor's robot description."""
        from robots.models import get_model

        try:
            model = get_model(traj.model, self.robot)
        except Exception as exc:
            self.log.append("note", message=f"closed loop off: model {traj.model!r}: {exc}")
            return None
        if model.actuation != self.limits.actuation:
            self.log.append("note", message=f"closed loop off: model {traj.model} is {model.actuation}-driven")
            return None
        return model

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop (ramped if moving), hold, log a clean shutdown, release the adapter."""
        if self._thread is not None and self.mode in MOVING:
            self.command("stop")
            deadline = time.monotonic() + timeout_s
            while self.mode in MOVING and time.monotonic() < deadline:
                time.sleep(0.01)
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
        try:
            self.adapter.stop(self.limits.clamp(np.asarray(self.setpoint, dtype=float)))
        finally:
            self.adapter.close()
            self.log.append("shutdown", mode=self.mode, setpoint=_clean(self.setpoint))
            self.log.close()
            self.seen.close()

