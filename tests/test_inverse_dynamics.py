"""Inverse dynamics of tip paths: every plan checked by an independent forward simulation at a
finer time step, and against its limits."""

import json
import subprocess

import numpy as np
import pytest

from planner.errors import PlanningError, RequestError
from planner.inverse_dynamics import TensionLimits, dynamics_model, inverse_dynamics, timed_targets, verify
from planner.paths import build_path, preset
from robots.description import load_robot
from tests.conftest import crp_command


@pytest.fixture(scope="module")
def robot():
    return load_robot("seed001-tdcr")


@pytest.fixture(scope="module")
def short_line(robot):
    """A 30 mm line in the top-left quadrant over 3 s at 50 Hz (min-jerk)."""
    path = build_path({"type": "line", "start": [0.0, 0.0], "end": [-0.02, 0.02]})
    return timed_targets(path, 3.0, 0.02)


def test_per_step_plan_tracks_and_replays(robot, short_line):
    times, targets = short_line
    plan = inverse_dynamics(robot, times, targets)
    lo, hi = robot.tension_bounds()
    assert plan.status == "ok" and plan.max_tracking_error < 1e-8
    assert np.all(plan.tensions >= lo - 1e-12) and np.all(plan.tensions <= hi + 1e-12)
    check = verify(plan, robot, refine=2)
    assert check["max_error_m"] < 1e-5          # 0.01 mm: an independent replay at half the step
    # only the two tendons of the quadrant pull; the others stay at their preload
    assert np.allclose(plan.tensions[:, [0, 3]], lo[[0, 3]], atol=1e-5)


def test_dynamics_matter_but_are_small_for_slow_paths(robot, short_line):
    """The quasi-static inverse replayed in the dynamics leaves an error the dynamic plan does not."""
    times, targets = short_line
    plan = inverse_dynamics(robot, times, targets)
    dyn = dynamics_model(robot, 0.02)
    static = np.array([dyn.statics.inverse(_target(t)).actuation for t in targets])
    replay_static = dyn.simulate(times, static).tips
    replay_plan = dyn.simulate(times, plan.tensions).tips
    err_static = np.max(np.linalg.norm(replay_static[:, :2] - targets[:, :2], axis=1))
    err_plan = np.max(np.linalg.norm(replay_plan[:, :2] - targets[:, :2], axis=1))
    assert err_plan < 1e-8 < err_static


def _target(t):
    from robots.models.base import TipTarget
    return TipTarget(np.nan_to_num(t), free_axes=(2,))


def test_full_3d_demand(robot):
    """All three axes constrained: targets are the tips of a feasible motion."""
    dyn = dynamics_model(robot, 0.02)
    times = np.arange(0, 1.0 + 1e-9, 0.02)
    s = np.clip(times / 0.8, 0, 1)
    tens = np.array([0.2, 0.5, 0.2, 0.2]) + (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None] * np.array([0, 1.0, 0.6, 0])
    demand = dyn.simulate(times, tens).tips
    plan = inverse_dynamics(robot, times, demand)
    assert plan.status == "ok" and plan.max_tracking_error < 1e-8
    assert np.max(np.abs(plan.tensions - tens)) < 1e-3   # 3 constraints, 2 pulling tendons: unique


def test_rate_limit_holds_and_horizon_anticipates(robot):
    times, targets = timed_targets(preset("vertical"), 10.0, 0.05)
    limits = TensionLimits.of(robot, max_rate=0.5)
    per = inverse_dynamics(robot, times, targets, limits, mode="per-step")
    hor = inverse_dynamics(robot, times, targets, limits, mode="horizon")
    for plan in (per, hor):
        assert np.max(np.abs(np.diff(plan.tensions, axis=0))) <= 0.5 * 0.05 + 1e-12
        assert plan.tensions.min() >= 0.2 - 1e-12
    assert per.status == "limited" and per.max_tracking_error > 1e-3
    assert hor.max_tracking_error < 0.8 * per.max_tracking_error
    replay = verify(hor, robot, refine=2)
    assert replay["max_error_m"] < 0.8 * per.max_tracking_error


def test_horizon_without_binding_limits_is_the_per_step_plan(robot, short_line):
    times, targets = short_line
    per = inverse_dynamics(robot, times, targets)
    hor = inverse_dynamics(robot, times, targets, mode="horizon")
    assert np.allclose(per.tensions, hor.tensions, atol=1e-7) and hor.status == "ok"
    assert hor.stats["horizon_iterations"] == 0


def test_non_uniform_times_are_resampled(robot, short_line):
    times, targets = short_line
    t2 = np.concatenate([times[:10], times[11:]])
    plan = inverse_dynamics(robot, t2, np.delete(targets, 10, axis=0), dt=0.02)
    assert plan.times.size == t2.size and plan.tensions.shape == (t2.size, 4) and plan.status == "ok"
    assert plan.stats["grid_times"].size == times.size          # planned on the uniform 20 ms grid


def test_timed_targets_min_jerk_stops_at_corners():
    times, targets = timed_targets(preset("square"), 40.0, 0.01)
    assert np.allclose(targets[[0, 1000, 2000, 3000, 4000], :2],
                       [[0, 0], [-0.08, 0], [-0.08, 0.08], [0, 0.08], [0, 0]], atol=1e-12)
    v = np.linalg.norm(np.diff(targets[:, :2], axis=0), axis=1) / 0.01
    assert v[0] < 1e-6 and v[999] < 1e-6 and v[-1] < 1e-6     # at rest at the corners
    assert np.all(np.isnan(targets[:, 2]))


@pytest.mark.parametrize("kwargs, match", [
    ({"mode": "greedy"}, "mode 'greedy' unknown"),
    ({"tip_targets": np.zeros((3, 3))}, r"expected shape \(4, 3\)"),
    ({"tip_targets": np.full((4, 3), np.nan)}, "every axis is free"),
    ({"times": [0.0, 0.1, 0.1, 0.2]}, "strictly increasing"),
])
def test_bad_requests(robot, kwargs, match):
    args = {"times": [0.0, 0.02, 0.04, 0.06], "tip_targets": np.tile([0.0, 0.0, np.nan], (4, 1))}
    args.update(kwargs)
    with pytest.raises(RequestError, match=match):
        inverse_dynamics(robot, **args)


def test_unreachable_start_is_a_planning_error(robot):
    with pytest.raises(PlanningError, match="first target .* not reachable"):
        inverse_dynamics(robot, [0.0, 0.02], np.array([[0.3, 0.0, np.nan], [0.3, 0.0, np.nan]]))


def test_limits_outside_the_description_are_rejected(robot):
    with pytest.raises(RequestError, match=r"limits for tendon_1: \[0.1, 9\] N must lie within"):
        TensionLimits.of(robot, min_tension=0.1)


def test_cli_track(tmp_path):
    out = subprocess.run(crp_command() + ["track", "--path", "horizontal", "--duration", "2", "--dt", "0.05",
                                          "--verify-refine", "2", "--json", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["status"] == "ok" and data["min_tension_N"] >= data["preload_N"]
    assert data["verification"]["max_error_m"] < 1e-4
    assert (tmp_path / "tensions.csv").is_file() and (tmp_path / "track.png").stat().st_size > 1000
    tips = np.loadtxt(tmp_path / "tip_path.csv", delimiter=",", skiprows=1, usecols=(1, 2, 4, 5))
    assert np.max(np.abs(tips[:, :2] - tips[:, 2:])) < 1e-6


def test_cli_simulate_replays_a_plan(robot, short_line, tmp_path):
    times, targets = short_line
    plan = inverse_dynamics(robot, times, targets)
    csv = tmp_path / "tensions.csv"
    csv.write_text("time,tendon_1,tendon_2,tendon_3,tendon_4\n"
                   + "".join(f"{t:.6f},{','.join(f'{v:.12g}' for v in row)}\n" for t, row in zip(times, plan.tensions)))
    sim = subprocess.run(crp_command() + ["simulate", "--tensions", str(csv), "--json", "--points", "3"],
                         capture_output=True, text=True, timeout=300)
    assert sim.returncode == 0, sim.stderr
    replay = json.loads(sim.stdout)
    assert np.linalg.norm(np.array(replay["final_tip_m"][:2]) - targets[-1, :2]) < 1e-6


def test_cli_simulate_bad_csv(tmp_path):
    bad = tmp_path / "t.csv"
    bad.write_text("time,tendon_1\n0,0.5\n1,0.5\n")
    out = subprocess.run(crp_command() + ["simulate", "--tensions", str(bad)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2
    assert "expected columns time, tendon_1, tendon_2, tendon_3, tendon_4" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_seed001_paths_suite():
    from planner.validation.suites.seed001_paths import run
    assert run()["pass"]
