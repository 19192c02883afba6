"""The planning pipeline with the Cosserat model: every tendon taut, every limit honoured on every
sample, infeasible requests explained."""

import json

import numpy as np
import pytest

from planner.batch import run_batch
from planner.errors import PlanningError
from planner.pipeline import plan
from planner.request import PlanRequest
from robots.description import load_robot

ROBOT = load_robot("seed001-tdcr")


def request(**kw):
    base = {"robot": "seed001-tdcr", "path": {"type": "circle", "center": [-0.03, 0.03], "radius": 0.02},
            "duration": 10.0, "waypoints": 41, "rate": 50.0, "snapshots": 2}
    base.update(kw)
    return PlanRequest.from_dict(base)


@pytest.fixture(scope="module")
def circle():
    return plan(request())


def test_tendons_stay_taut_and_within_limits(circle):
    lo, hi = ROBOT.tension_bounds()
    assert circle.model == "cosserat" and circle.actuation == "tension"
    assert np.all(circle.efforts >= lo - 1e-9), circle.efforts.min()
    assert np.all(circle.efforts <= hi + 1e-9)
    rate = np.array([t.max_tension_rate for t in ROBOT.tendons])
    assert np.all(np.abs(circle.effort_rates) <= rate * (1 + 1e-6))
    fd = np.diff(circle.efforts, axis=0) / np.diff(circle.time)[:, None]
    assert np.all(np.abs(fd) <= rate * (1 + 1e-6))


def test_displacement_channel_is_planned_and_limited(circle):
    v = np.array([t.max_velocity for t in ROBOT.tendons])
    a = np.array([t.max_acceleration for t in ROBOT.tendons])
    assert circle.positions is not None
    assert np.all(np.abs(circle.velocities) <= v * (1 + 1e-6))
    assert np.all(np.abs(circle.accelerations) <= a * (1 + 1e-6))
    # pulled tendons shorten, slack-side tendons lengthen
    assert circle.positions[:, 1].max() > 0 and circle.positions[:, 3].min() < 0


def test_predicted_tip_tracks_the_path(circle):
    assert circle.meta["tracking_error_max_m"] < 2e-5
    assert circle.duration == pytest.approx(10.0)


def test_square_corners_are_met_time_optimally():
    """Seed 001's square, no duration given (time-optimal): the tip stops at each corner instead
    of cutting it, stays within the path tolerance, and every tendon limit holds on every sample."""
    traj = plan(PlanRequest.from_dict({"robot": "seed001-tdcr", "path": "square", "rate": 100.0}))
    assert traj.meta["tracking_error_max_m"] < 2e-6
    tip_speed = np.linalg.norm(np.diff(traj.tip_planned[:, :2], axis=0), axis=1) / np.diff(traj.time)
    for corner in ([-0.08, 0.0], [-0.08, 0.08], [0.0, 0.08]):
        k = int(np.argmin(np.linalg.norm(traj.tip_planned[:, :2] - corner, axis=1)))
        assert np.linalg.norm(traj.tip_planned[k, :2] - corner) < 1e-4
        assert tip_speed[max(k - 2, 0):k + 2].min() < 0.05 * tip_speed.max()   # decelerates to rest
    lo, _ = ROBOT.tension_bounds()
    v = np.array([t.max_velocity for t in ROBOT.tendons])
    assert np.all(traj.efforts >= lo - 1e-9) and np.all(np.abs(traj.velocities) <= v * (1 + 1e-6))


def test_the_same_request_gives_the_same_trajectory_whatever_was_planned_before():
    """The model is cached between plans (and between service queries) with its warm-start state;
    a plan must not depend on it: identical requests, identical checksums."""
    first = plan(request())
    plan(PlanRequest.from_dict({"robot": "seed001-tdcr", "path": {"preset": "diagonal"}, "waypoints": 21}))
    again = plan(request())
    assert again.checksum() == first.checksum()


def test_preload_override_is_honoured():
    traj = plan(request(limits={"min_tension": 0.5}))
    assert traj.efforts.min() >= 0.5 - 1e-9
    assert np.isclose(traj.efforts.min(), 0.5, atol=1e-6)  # antagonists sit at the preload


def test_too_fast_reports_fastest_duration():
    with pytest.raises(PlanningError) as err:
        plan(request(duration=0.2))
    assert err.value.details["constraint"] == "duration"
    assert err.value.details["closest"]["duration_s"] > 0.2


def test_unreachable_reports_where_and_reachable_portion():
    with pytest.raises(PlanningError) as err:
        plan(request(path={"type": "line", "start": [0.0, 0.0], "end": [-0.2, 0.0]}))
    d = err.value.details
    assert "maximum tension" in d["constraint"] and "tendon_3" in d["constraint"]
    assert 0.0 < d["closest"]["reachable_until_u"] < d["where"]["u"] < 1.0
    assert "feasible up to u" in str(err.value)


def test_batch_plans_in_parallel_and_skips_on_rerun(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text('''
[defaults]
robot = "seed001-tdcr"
waypoints = 21
rate = 20
snapshots = 0

[[jobs]]
name = "small-circle"
path = { type = "circle", center = [-0.02, 0.02], radius = 0.01 }
duration = 5

[[jobs]]
name = "line"
path = { type = "line", start = [0.0, 0.0], end = [-0.02, 0.01] }
duration = 4

[[jobs]]
name = "too-far"
path = { type = "line", start = [0.0, 0.0], end = [0.3, 0.0] }
duration = 4
''')
    first = run_batch(spec, tmp_path / "out", workers=2)
    assert (first["done"], first["failed"]) == (2, 1)
    index = json.loads((tmp_path / "out" / "index.json").read_text())
    assert [j["status"] for j in index["jobs"]] == ["done", "done", "failed"]
    assert "unreachable" in index["jobs"][2]["error"]
    second = run_batch(spec, tmp_path / "out", workers=2)
    assert second["skipped"] == 2 and second["failed"] == 1


def test_dynamics_refinement_keeps_limits_and_tracks():
    traj = plan(request(path={"type": "circle", "center": [-0.02, 0.02], "radius": 0.01}, duration=4.0,
                        options={"refine": "dynamics"}))
    lo, hi = ROBOT.tension_bounds()
    assert traj.efforts.min() >= lo.min() - 1e-9 and traj.efforts.max() <= hi.max() + 1e-9
    assert traj.meta["tracking_error_max_m"] < 1e-6
    assert "dynamics" in traj.meta["prediction"]["method"]
