"""The executor core on a virtual clock (no zenoh): validation against its own limits, signatures,
safe start, no jumps, safe stops, the crash-safe log and the optional closed loop."""

import copy
import json
import time

import numpy as np
import pytest

from planner.execlog import ExecLog, read_log
from planner.executor.core import Executor, ExecutorConfig, approach_move
from planner.executor.limits import ExecutorLimits
from planner.pipeline import plan
from planner.request import PlanRequest
from planner.security import make_envelope
from planner.trajectory import Trajectory
from robots.adapters.base import Adapter, Feedback
from robots.adapters.sim import ActuatorGain, SimulatedAdapter, TipLoad
from robots.description import load_robot

KEY = b"executor-test-key-0123456789abcdef"
ROBOT = load_robot("seed001-tdcr")
CIRCLE = {"robot": "seed001-tdcr", "model": "cc", "path": {"type": "circle", "center": [-0.01, 0.01], "radius": 0.01},
          "duration": 2.0, "waypoints": 41}


@pytest.fixture(scope="module")
def circle() -> Trajectory:
    return plan(PlanRequest.from_dict(CIRCLE))


def make(tmp_path, adapter=None, name="x.log", **kw) -> Executor:
    adapter = adapter or SimulatedAdapter(ROBOT, "cc")
    return Executor(ROBOT, adapter, log_path=str(tmp_path / name), key=KEY, config=ExecutorConfig(realtime=False, **kw))


def run_command(ex: Executor, name: str) -> dict:
    future = ex.command(name)
    ex.run_offline(lambda e: future.done(), 10)
    return future.result()


def load(ex: Executor, envelope: dict) -> dict:
    verdict = ex.submit(envelope)
    ex.run_offline(lambda e: True, 0)
    ex.run_offline(lambda e: e.mode != "idle" or not verdict.get("accepted"), 5)
    return verdict


def play(ex: Executor, traj: Trajectory, **kw) -> list[dict]:
    assert load(ex, make_envelope(traj.to_dict(), KEY))["accepted"]
    assert run_command(ex, "start")["ok"]
    ex.run_offline(lambda e: e.mode in ("idle", "fault"), 200000)
    return [r for r in read_log(ex.log.path) if r["kind"] == "tick"]


def max_step(ticks: list[dict]) -> np.ndarray:
    sp = np.array([t["sp"] for t in ticks])
    return np.max(np.abs(np.diff(sp, axis=0)), axis=0)


def test_plays_a_signed_trajectory_with_a_safe_approach_and_no_jumps(tmp_path, circle):
    ex = make(tmp_path)
    ticks = play(ex, circle)
    assert ex.completed[-1]["how"] == "completed" and ex.mode == "idle"
    first_moving = [t for t in ticks if t["mode"] == "running"][0]
    assert np.allclose(first_moving["sp"], 0.0, atol=1e-6)      # starts where the robot is (rest), not at q0
    vmax = np.array([t.max_velocity for t in ROBOT.tendons])
    assert np.all(max_step(ticks) <= vmax * ex.period * (1 + 1e-6))
    assert np.allclose(ticks[-1]["sp"], circle.commanded[-1], atol=1e-9)
    ex.close()
    records = list(read_log(ex.log.path))                        # strict: CRCs and seq continuity
    assert records[-1]["kind"] == "shutdown" and records[0]["kind"] == "open"


@pytest.mark.parametrize("mutate, reason, words", [
    (lambda env: env.pop("signature"), "unsigned", "unsigned"),
    (lambda env: env["trajectory"]["points"][5]["positions"].__setitem__(0, 0.001), "bad_signature", "tampered"),
    (lambda env: env.__setitem__("signature", "0" * 64), "bad_signature", "signature does not match"),
])
def test_refuses_unsigned_and_tampered_trajectories(tmp_path, circle, mutate, reason, words):
    ex = make(tmp_path)
    env = make_envelope(circle.to_dict(), KEY)
    mutate(env)
    published = []
    ex.publish = published.append
    verdict = ex.submit(env)
    assert not verdict["accepted"] and verdict["reason"] == reason and words in verdict["message"]
    assert published[-1]["event"]["type"] == "rejected" and published[-1]["event"]["reason"] == reason
    assert ex.mode == "idle" and ex.loaded is None
    other = make_envelope(circle.to_dict(), b"another-key-of-sufficient-length")
    assert ex.submit(other)["reason"] == "bad_signature"
    ex.close()


def test_rejects_a_validly_signed_trajectory_beyond_its_own_limits_whole(tmp_path, circle):
    ex = make(tmp_path)
    fast = plan(PlanRequest.from_dict({**CIRCLE, "duration": None, "limits": {"max_velocity": 0.05,
                                                                             "max_acceleration": 1.0}}))
    verdict = ex.submit(make_envelope(fast.to_dict(), KEY))
    assert not verdict["accepted"] and verdict["reason"] in ("rate", "acceleration")
    assert "exceeds the limit" in verdict["message"] and "tendon_" in verdict["message"]
    far = fast.to_dict()
    for p in far["points"]:
        p["positions"] = [v * 0 + 0.04 for v in p["positions"]]
    verdict = ex.submit(make_envelope(far, KEY))
    assert verdict["reason"] == "range" and "[-0.03, 0.03] m" in verdict["message"]
    ex.run_offline(lambda e: False, 20)
    assert ex.mode == "idle" and ex.loaded is None and ex.playback is None
    assert not [r for r in read_log(ex.log.path) if r["kind"] == "tick" and r["mode"] != "idle"]
    ex.close()


def test_rejects_other_robots_stale_and_badly_timed_trajectories(tmp_path, circle):
    ex = make(tmp_path, max_age_s=60)
    assert ex.submit(make_envelope(circle.to_dict(), KEY, issued_at=time.time() - 120))["reason"] == "stale"
    data = circle.to_dict()
    data["robot"] = "seed000-hose"
    assert ex.submit(make_envelope(data, KEY))["reason"] == "robot"
    data = circle.to_dict()
    data["points"][3]["time_from_start"] = data["points"][2]["time_from_start"]
    assert ex.submit(make_envelope(data, KEY))["reason"] == "time"
    data = circle.to_dict()
    data["joint_names"] = data["joint_names"][::-1]
    assert ex.submit(make_envelope(data, KEY))["reason"] == "joints"
    ex.close()


def test_estop_holds_the_last_setpoint_and_latches(tmp_path, circle):
    sim = SimulatedAdapter(ROBOT, "cc")
    ex = make(tmp_path, sim)
    load(ex, make_envelope(circle.to_dict(), KEY))
    run_command(ex, "start")
    ex.run_offline(lambda e: e.tau > 1.0, 100000)
    before = ex.setpoint.copy()
    assert run_command(ex, "e-stop")["mode"] == "fault"
    assert np.allclose(sim.stopped_at, before) and np.allclose(ex.hold, before)
    ex.run_offline(lambda e: False, 50)
    assert np.allclose(ex.setpoint, before)
    assert not run_command(ex, "start")["ok"]
    assert run_command(ex, "reset")["ok"] and ex.mode == "idle"
    ex.close()


def test_pause_resume_and_stop_ramp_without_jumps(tmp_path, circle):
    ex = make(tmp_path)
    load(ex, make_envelope(circle.to_dict(), KEY))
    run_command(ex, "start")
    ex.run_offline(lambda e: e.tau > 0.8, 100000)
    run_command(ex, "pause")
    ex.run_offline(lambda e: e.mode == "paused", 10000)
    held = ex.setpoint.copy()
    ex.run_offline(lambda e: False, 100)
    assert np.allclose(ex.setpoint, held)
    run_command(ex, "resume")
    ex.run_offline(lambda e: e.tau > 1.5, 100000)
    run_command(ex, "stop")
    ex.run_offline(lambda e: e.mode == "idle", 10000)
    assert ex.completed[-1]["how"] == "stopped" and ex.completed[-1]["tau"] < ex.completed[-1]["duration_s"]
    ticks = [r for r in read_log(ex.log.path) if r["kind"] == "tick"]
    vmax = np.array([t.max_velocity for t in ROBOT.tendons])
    assert np.all(max_step(ticks) <= vmax * ex.period * (1 + 1e-6))
    ex.close()


def test_adapter_fault_mid_trajectory_stops_safely(tmp_path, circle):
    sim = SimulatedAdapter(ROBOT, "cc", fail_after=600)
    ex = make(tmp_path, sim)
    ticks = play(ex, circle)
    assert ex.mode == "fault" and ex.fault["kind"] == "adapter" and "stopped answering" in ex.fault["message"]
    assert np.allclose(sim.stopped_at, ticks[-1]["sp"], atol=1e-12)   # holds where it was: no jump
    faults = [r for r in read_log(ex.log.path) if r["kind"] == "fault"]
    assert faults and faults[-1]["fault"]["kind"] == "adapter"
    ex.close()


def test_a_stalled_control_loop_stops_in_a_safe_hold(tmp_path, circle):
    sim = SimulatedAdapter(ROBOT, "cc")
    ex = make(tmp_path, sim, max_late_s=0.05)
    assert load(ex, make_envelope(circle.to_dict(), KEY))["accepted"]
    assert run_command(ex, "start")["ok"]
    ex.run_offline(lambda e: e.k > 300, 1000)
    before = ex.setpoint.copy()
    ex.tick(late=0.049)                                   # late, but within the guard
    assert ex.mode != "fault"
    ex.tick(late=0.2)                                     # a 200 ms stall while moving
    assert ex.mode == "fault" and ex.fault["kind"] == "stale" and "stalled 200.0 ms" in ex.fault["message"]
    assert np.allclose(sim.stopped_at, ex.setpoint) and np.max(np.abs(ex.setpoint - before)) < 1e-3
    ex.close()


class StallingSim(SimulatedAdapter):
    """The digital twin, but its read blocks once for ``stall_s`` (a drive answering late)."""

    def __init__(self, *args, stall_after: int, stall_s: float, **kw):
        super().__init__(*args, **kw)
        self.stall_after, self.stall_s = stall_after, stall_s

    def read(self):
        if self._reads == self.stall_after:
            time.sleep(self.stall_s)
        return super().read()


@pytest.mark.parametrize("where", ["inside a tick (adapter)", "GIL held by another thread"])
def test_the_real_loop_measures_a_stall_from_the_last_completed_tick(tmp_path, circle, where):
    """The real control thread on the real clock: a stall inside a tick, or the GIL held for
    ~0.3 s elsewhere in the process, ends in a safe hold (never erased by re-anchoring)."""
    import threading

    sim = StallingSim(ROBOT, "cc", stall_after=10 ** 9, stall_s=0.3)
    ex = Executor(ROBOT, sim, log_path=str(tmp_path / "rt.log"), key=KEY,
                  config=ExecutorConfig(max_late_s=0.05, rt_priority=None))
    ex.start()
    try:
        assert ex.submit(make_envelope(circle.to_dict(), KEY))["accepted"]
        assert ex.command("start").result(timeout=5)["ok"]
        deadline = time.monotonic() + 5
        while ex.tau < 0.3 and time.monotonic() < deadline:
            time.sleep(0.01)
        if where.startswith("inside"):
            sim.stall_after = sim._reads + 5
        else:
            big = "[" + "1," * 1_500_000 + "1]"
            threading.Thread(target=json.loads, args=(big,)).start()   # C code: holds the GIL throughout
        while ex.mode == "running" and time.monotonic() < deadline + 5:
            time.sleep(0.01)
        assert ex.mode == "fault" and ex.fault["kind"] == "stale", (ex.mode, ex.fault)
        assert np.allclose(sim.stopped_at, ex.hold)
    finally:
        ex.close()


class TensionLoopback(Adapter):
    """A tension-controlled drive that reaches its setpoint exactly (tests the tension rules)."""

    kind = "loopback"
    actuation = "tension"

    def __init__(self, start):
        self.names = ROBOT.tendon_names()
        self.value = np.asarray(start, dtype=float)
        self.held = None

    def connect(self):
        return Feedback(0.0, -1, self.value.copy())

    def send(self, seq, setpoint):
        self.value, self.seq = np.asarray(setpoint, dtype=float).copy(), seq

    def read(self):
        return Feedback(0.0, self.seq, self.value.copy())

    def stop(self, hold):
        self.held = np.asarray(hold, dtype=float).copy()


def tension_trajectory(values: np.ndarray, dt: float = 0.01) -> dict:
    t = np.arange(values.shape[0]) * dt
    traj = Trajectory(robot="seed001-tdcr", model="cosserat", actuation="tension", joint_names=ROBOT.tendon_names(),
                      time=t, positions=None, velocities=None, accelerations=None, efforts=values, effort_rates=None,
                      tip_planned=np.full((t.size, 3), np.nan), tip_predicted=np.full((t.size, 3), np.nan))
    return traj.to_dict()


def test_tension_trajectories_keep_the_preload_and_the_rate(tmp_path):
    lim = ExecutorLimits.from_robot(ROBOT, "tension")
    assert np.allclose(lim.lower, 0.2) and np.allclose(lim.rate, 20.0)
    ex = make(tmp_path, TensionLoopback(np.full(4, 0.5)))
    s = np.linspace(0, 1, 201)[:, None]
    smooth = 0.5 + 1.0 * (1 - np.cos(np.pi * s)) / 2 * np.array([[1, 0.5, 0.2, 0.0]])
    slack = smooth.copy()
    slack[100, 3] = 0.1
    verdict = ex.submit(make_envelope(tension_trajectory(slack), KEY))
    assert verdict["reason"] == "range" and "tension 0.1 N" in verdict["message"] and "[0.2, 9] N" in verdict["message"]
    jerky = smooth.copy()
    jerky[50:, 0] += 1.0
    assert ex.submit(make_envelope(tension_trajectory(jerky), KEY))["reason"] == "rate"
    assert load(ex, make_envelope(tension_trajectory(smooth), KEY))["accepted"]
    run_command(ex, "start")
    ex.run_offline(lambda e: e.tau > 1.0, 100000)
    run_command(ex, "e-stop")
    assert np.all(ex.adapter.held >= 0.2) and np.allclose(ex.adapter.held, ex.setpoint)
    ex.close()


def test_approach_move_is_within_limits():
    lim = ExecutorLimits.from_robot(ROBOT, "displacement")
    start, goal = np.zeros(4), np.array([0.01, -0.004, 0.0, 0.002])
    t, q = approach_move(start, goal, lim, rate_hz=1000)
    v = np.diff(q, axis=0) / np.diff(t)[:, None]
    a = np.diff(v, axis=0) / np.diff(t)[1:, None]
    assert np.allclose(q[0], start) and np.allclose(q[-1], goal)
    assert np.all(np.abs(v) <= lim.rate) and np.all(np.abs(a) <= lim.accel * 1.01)


def test_restart_after_a_crash_drops_the_torn_line_and_starts_safe(tmp_path, circle):
    ex = make(tmp_path, SimulatedAdapter(ROBOT, "cc"))
    load(ex, make_envelope(circle.to_dict(), KEY))
    run_command(ex, "start")
    ex.run_offline(lambda e: e.tau > 1.0, 100000)
    where = ex.setpoint.copy()
    ex.log.sync()
    last = ex.log.written_seq
    ex.log._closing = True            # the process "dies": no shutdown record, a torn last write
    with open(ex.log.path, "ab") as handle:
        handle.write(b'{"seq":%d,"t":1.0,"kind":"tick","sp":[0.00' % (last + 1))
    again = make(tmp_path, SimulatedAdapter(ROBOT, "cc", initial=where))
    assert again.recovered and again.log.recovery.dropped_bytes > 0 and again.log.recovery.last_seq == last
    assert again.mode == "idle" and np.allclose(again.hold, where)      # holds where the robot is
    again.run_offline(lambda e: False, 20)
    assert np.allclose(again.setpoint, where)
    again.close()
    seqs = [r["seq"] for r in read_log(again.log.path)]
    assert seqs == list(range(len(seqs)))


def test_log_detects_corruption_in_the_middle(tmp_path):
    log = ExecLog(tmp_path / "c.log")
    for k in range(5):
        log.append("tick", k=k)
    log.close()
    lines = (tmp_path / "c.log").read_bytes().split(b"\n")
    lines[2] = lines[2].replace(b'"k":2', b'"k":7')
    (tmp_path / "c.log").write_bytes(b"\n".join(lines))
    from planner.execlog import LogError

    with pytest.raises(LogError, match="line 3 is corrupt"):
        list(read_log(tmp_path / "c.log"))


@pytest.mark.parametrize("effect", [ActuatorGain(0.8), TipLoad((0.0, -0.005, 0.0))], ids=["stiffness", "tip-load"])
def test_closed_loop_reduces_tracking_error_under_an_unmodelled_effect(tmp_path, circle, effect, capsys):
    errors = {}
    for closed in (False, True):
        ex = make(tmp_path, SimulatedAdapter(ROBOT, "cc", effects=[copy.deepcopy(effect)], noise_tip=2e-5, seed=1),
                  name=f"{closed}.log", closed_loop=closed)
        play(ex, circle)
        assert ex.completed[-1]["how"] == "completed"
        errors[closed] = ex.completed[-1]["tracking"]
        ticks = [r for r in read_log(ex.log.path) if r["kind"] == "tick"]
        vmax = np.array([t.max_velocity for t in ROBOT.tendons])
        assert np.all(max_step(ticks) <= vmax * ex.period * (1 + 1e-3))
        ex.close()
    with capsys.disabled():
        print(f"\n[closed loop, {effect.name}] tip tracking error rms/max: open {errors[False]['rms'] * 1e3:.3f}/"
              f"{errors[False]['max'] * 1e3:.3f} mm, "
              f"corrected {errors[True]['rms'] * 1e3:.3f}/{errors[True]['max'] * 1e3:.3f} mm")
    assert errors[True]["rms"] < 0.5 * errors[False]["rms"]


def test_state_messages_are_json(tmp_path, circle):
    published = []
    ex = make(tmp_path)
    ex.attach(lambda m: published.append(json.dumps(m, allow_nan=False)))
    load(ex, make_envelope(circle.to_dict(), KEY))
    events = [json.loads(m)["event"] for m in published if json.loads(m)["event"]]
    assert any(e["type"] == "accepted" for e in events)
    ex.close()


def test_plays_a_cosserat_tension_plan_on_the_tension_twin(tmp_path):
    traj = plan(PlanRequest.from_dict({"robot": "seed001-tdcr", "model": "cosserat", "waypoints": 11,
                                       "path": {"type": "line", "start": [0.0, 0.0], "end": [0.02, 0.0]}}))
    assert traj.actuation == "tension"
    sim = SimulatedAdapter(ROBOT, "cosserat", tip_every=25)   # a Cosserat solve costs ms: not every tick
    ex = make(tmp_path, sim)
    assert ex.limits.actuation == "tension" and np.allclose(ex.limits.lower, 0.2)
    ticks = play(ex, traj)
    assert ex.completed[-1]["how"] == "completed"
    sp = np.array([t["sp"] for t in ticks])
    assert np.all(sp >= 0.2 - 1e-9)                            # never below the preload: no slack
    assert np.all(np.max(np.abs(np.diff(sp, axis=0)), axis=0) <= 20.0 * ex.period * (1 + 1e-6))
    ex.close()
