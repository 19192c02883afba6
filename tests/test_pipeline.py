"""The foundation pipeline with the CC and EC models: files, limits, errors."""

import json

import numpy as np
import pytest

from planner.errors import PlanningError, RequestError
from planner.pipeline import plan
from planner.request import PlanRequest
from planner.trajectory import read_trajectory


def request(**kw):
    base = {"robot": "seed001-tdcr", "path": {"preset": "circle"}, "duration": 20.0, "model": "cc"}
    base.update(kw)
    return PlanRequest.from_dict(base)


def test_circle_plan_tracks_and_respects_limits():
    traj = plan(request())
    assert traj.duration == pytest.approx(20.0)
    assert len(traj.time) == 2001
    assert traj.meta["tracking_error_max_m"] < 1e-6
    robot_v, robot_a = 0.01, 0.1
    assert np.all(np.abs(traj.velocities) <= robot_v * (1 + 1e-6))
    assert np.all(np.abs(traj.accelerations) <= robot_a * (1 + 1e-6))


def test_ec_plan_never_pays_out():
    traj = plan(request(model="ec", model_options={"alpha": 1.0, "theta_max": 1.2}))
    assert traj.positions.min() >= -1e-12
    cc = plan(request())
    assert cc.positions.min() < -1e-3  # kinematics pays tendons out


def test_json_roundtrip_and_checksum(tmp_path):
    traj = plan(request(path={"preset": "horizontal"}))
    path = traj.write_json(tmp_path / "t.json")
    back = read_trajectory(path)
    assert back.checksum() == traj.checksum()
    np.testing.assert_allclose(back.positions, traj.positions)
    data = json.loads(path.read_text())
    data["points"][3]["positions"][0] += 1e-3
    path.write_text(json.dumps(data))
    with pytest.raises(RequestError, match="checksum mismatch"):
        read_trajectory(path)


def test_csv_has_named_columns(tmp_path):
    traj = plan(request(path={"preset": "vertical"}))
    text = traj.write_csv(tmp_path / "t.csv").read_text().splitlines()
    assert text[0].startswith("# crp-trajectory/1")
    header = text[1].split(",")
    assert header[0] == "time_from_start" and "tendon_3_position" in header
    assert len(text) == 2 + len(traj.time)


def test_too_fast_names_duration_and_fastest():
    with pytest.raises(PlanningError) as err:
        plan(request(duration=0.5))
    assert err.value.details["constraint"] == "duration"
    assert err.value.details["closest"]["duration_s"] > 0.5


def test_unreachable_names_where():
    with pytest.raises(PlanningError) as err:
        plan(request(path={"type": "line", "start": [0, 0], "end": [0.3, 0.0]}))
    assert err.value.details["constraint"] == "workspace"
    assert 0 < err.value.details["where"]["u"] < 1


def test_displacement_limit_names_tendon():
    with pytest.raises(PlanningError, match="tendon_2") as err:
        plan(request(path={"preset": "vertical"}, limits={"max_displacement": 0.003}))
    assert "maximum" in err.value.details["constraint"]
    assert 0 < err.value.details["where"]["u"] < 1


@pytest.mark.parametrize("bad, field", [
    ({"robot": 3}, "robot"), ({"duration": -1}, "duration"), ({"rate": float("nan")}, "rate"),
    ({"waypoints": 1}, "waypoints"), ({"limits": {"speed": 1}}, "limits.speed"), ({"colour": 1}, "colour"),
])
def test_bad_requests(bad, field):
    with pytest.raises(RequestError, match=field):
        request(**bad)
