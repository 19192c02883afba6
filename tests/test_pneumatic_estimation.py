"""Seed 003 contact-force estimation on synthetic measurements made by a finer model, and the
`crp soft` / `crp validate stiff-flop` / `crp bench soft` entry points."""

import json
import subprocess

import numpy as np
import pytest

from robots.description import load_robot
from robots.errors import ModelInputError
from robots.models.pneumatic.estimation import Measurement, estimate_contact_force, quarter_of, synthetic_measurement
from robots.models.pneumatic.model import PneumaticModel
from tests.conftest import crp_command


@pytest.fixture(scope="module")
def robot():
    return load_robot("seed003-stiff-flop")


@pytest.fixture(scope="module")
def model(robot):
    return PneumaticModel(robot)


def markers(robot, k=10):
    return robot.length * np.arange(1, k + 1) / k


def test_quarters_count_from_the_tip(robot):
    L = robot.length
    assert [quarter_of(s, L) for s in (L, 0.9 * L, 0.6 * L, 0.3 * L, 0.05 * L, 0.0)] == [1, 1, 2, 3, 4, 4]


def test_recovers_tip_force_and_location_with_small_noise(robot, model):
    rng = np.random.default_rng(3)
    meas = synthetic_measurement(robot, [1.2e5, 0.0, 0.0], [0.6, -0.9, 0.0], robot.length, markers(robot), 5e-5, rng,
                                 frame="body")
    est = estimate_contact_force(model, meas)
    assert np.linalg.norm(est.force - meas.truth["force"]) < 0.02
    assert abs(est.s - robot.length) < 1e-3
    assert est.quarter == 1


def test_body_load_with_base_force_sensor(robot, model):
    """Near the base the shape barely shows the load; a base force/torque sensor pins it."""
    rng = np.random.default_rng(4)
    meas = synthetic_measurement(robot, [0.0, 0.9e5, 0.0], [1.1, 0.4, 0.0], 0.15 * robot.length, markers(robot), 5e-4,
                                 rng, frame="body", tip_angle_noise=0.005, wrench_noise=(0.02, 5e-4))
    est = estimate_contact_force(model, meas)
    assert abs(est.magnitude - np.linalg.norm(meas.truth["force"])) < 0.05
    assert est.quarter == 4


def test_base_frame_indenter_with_free_axial_component(robot, model):
    """A fixed-direction indenter (base frame) and contact='any': the axial component is estimated
    too (weakly observable, hence the low noise here)."""
    rng = np.random.default_rng(5)
    F = np.array([0.3, 0.5, -0.4])
    meas = synthetic_measurement(robot, [0.6e5, 0.6e5, 0.6e5], F, robot.length, markers(robot, 20), 2e-5, rng)
    est = estimate_contact_force(model, meas, contact="any")
    assert np.linalg.norm(est.force - F) < 0.03


def test_typical_noise_distal_quarter(robot, model):
    rng = np.random.default_rng(6)
    L = robot.length
    errs = []
    for k in range(3):
        az = rng.uniform(0, 2 * np.pi)
        f = rng.uniform(0.4, 1.8) * np.array([np.cos(az), np.sin(az), 0.0])
        meas = synthetic_measurement(robot, [1.33e5, 0, 0], f, 0.85 * L, markers(robot), 5e-4, rng, frame="body",
                                     tip_angle_noise=0.005)
        est = estimate_contact_force(model, meas)
        errs.append(abs(est.magnitude - np.linalg.norm(meas.truth["force"])))
        assert est.quarter == 1
    assert np.mean(errs) < 0.1


def test_estimation_input_errors(robot, model):
    with pytest.raises(ModelInputError, match="marker positions"):
        Measurement([0, 0, 0], [0.01, 0.02], np.zeros((3, 3)))
    meas = Measurement([0, 0, 0], [0.01], np.zeros((1, 3)))
    with pytest.raises(ModelInputError, match="contact"):
        estimate_contact_force(model, meas, contact="sticky")
    with pytest.raises(ModelInputError, match="s_range"):
        estimate_contact_force(model, meas, s_range=(0.0, 1.0))


def crp(*args):
    return subprocess.run(crp_command() + list(args), capture_output=True, text=True, timeout=600)


def test_cli_soft_json():
    proc = crp("soft", "--robot", "seed003-stiff-flop", "--pressures", "1.2e5,0,0", "--load", "0,0.3,0@0.04", "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["model"] == "pneumatic" and data["sections"] == 100
    assert len(data["shape"]["positions_m"]) == 101
    assert data["base_reaction"]["force_N"] == pytest.approx([0.0, -0.3, 0.0], abs=1e-9)
    assert 0 < data["tip"]["bend_angle_deg"] < 180


def test_cli_soft_inverse_and_errors():
    proc = crp("soft", "--target=-0.02,0.0,0.05", "--json")
    data = json.loads(proc.stdout)
    assert "inverse" in data and data["inverse"]["status"] in ("ok", "unreachable")
    assert all(0 <= p <= 1.5e5 for p in data["pressures_Pa"])
    bad = crp("soft", "--pressures", "2e5,0,0")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "allowed range" in bad.stderr


def test_suite_and_bench_are_registered():
    from planner.bench import bench_names
    from planner.validation import suite_names
    assert "stiff-flop" in suite_names()
    assert "soft" in bench_names()


def test_bench_soft_shape():
    from planner.bench.benches.soft import run
    result = run(repeats=20)
    names = [f["name"] for f in result["figures"]]
    assert any("numpy loop" in n for n in names) and any("pressures only" in n for n in names)
    assert result["max_position_difference_model_vs_loop_m"] < 1e-12
    assert {r["name"] for r in result["ratios"]} >= {"forward rate, pressures only (Hz)",
                                                       "forward rate, pressures + tip force (Hz)"}


@pytest.mark.slow
def test_validate_stiff_flop_quick_json():
    proc = crp("validate", "stiff-flop", "--quick", "--json")
    data = json.loads(proc.stdout)
    assert data["suite"] == "stiff-flop"
    groups = {c["group"] for c in data["cases"]}
    assert groups == {"chamber laws", "discretisation", "implementation", "force estimation", "inverse"}
    assert data["quick"] is True
    assert data["pass"], [c["name"] for c in data["cases"] if not c["pass"]]   # force estimation included


def test_force_estimation_main_variant_meets_target(robot):
    """The suite's main variant (markers + EM tip + base F/T) on friction-indenter data from a
    400-section model: one sample per location, each within the suite's 0.05 N target."""
    from planner.validation.suites import stiff_flop
    cases, info = stiff_flop._force_cases(robot, 1, None)
    assert all(c["pass"] for c in cases), [(c["name"], c["value"]) for c in cases if not c["pass"]]
    assert set(info[stiff_flop.NO_FT]) == set(stiff_flop.LOCATIONS)
    assert all(v["mean_cramer_rao_std_N"] > 0 for v in info[stiff_flop.NO_FT].values())
