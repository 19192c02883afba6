"""Calibration: recovers known parameters and registration from synthetic data, works through the
plain Model interface, writes a calibrated description that reproduces its predictions, and the
CLI reports train and held-out errors."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from planner.datasets import Dataset, Marker, Meta, Trial, read_dataset, write_dataset
from planner.fitting.calibrate import CalibrationOptions, calibrate, error_stats, evaluate
from planner.fitting.output import load_calibrated, write_calibrated
from planner.fitting.registration import kabsch
from robots.description import load_robot
from robots.models import get_model
from robots.models.base import Model, ParamSpec, Shape
from robots.models.so3 import rotvec_to_matrix
from tests.conftest import crp_command

TRUE = {"bending_stiffness_scale": [1.2, 0.9, 1.1], "tendon_angle_offset": np.linspace(-0.04, 0.05, 9),
        "zero_offset": np.linspace(-3e-4, 4e-4, 9), "tendon_stiffness": [6500.0, 7500.0, 7000.0],
        "gravity": [0.5, -1.0, -6.0]}
ROT = rotvec_to_matrix([0.05, -0.03, 2.0])
TRANS = np.array([0.01, -0.02, 0.005])


def synthetic(robot, model, n_trials=12, per=16, noise=2e-4, seed=0) -> Dataset:
    rng = np.random.default_rng(seed)
    U, trial, t = [], [], []
    for k in range(n_trials):
        a, b = rng.uniform(-0.003, 0.008, 9), rng.uniform(-0.003, 0.008, 9)
        s = np.linspace(0, 1, per)[:, None]
        U.append(a * (1 - s) + b * s)
        trial += [f"run{k}"] * per
        t += list(np.arange(per) * 0.5)
    U = np.vstack(U)
    res = model.solve_batch(U, TRUE, stations=(robot.length,))
    tip = res.positions[:, 0] + res.rotations[:, 0, :, 2] * 0.008      # 8 mm stalk
    meas = tip @ ROT.T + TRANS + rng.normal(0, noise, tip.shape)
    trials = tuple(Trial(f"run{k}", split="val" if k % 4 == 3 else "train", pattern="line") for k in range(n_trials))
    meta = Meta(robot.name, "displacement", (Marker("tip", robot.length, (0.0, 0.0, 0.005)),), trials=trials)
    return Dataset(meta, np.arange(len(U)), np.array(trial, dtype=object), np.array(t), U, {"tip": meas})


@pytest.fixture(scope="module")
def setup():
    robot = load_robot("opencr-ftdcr-v4")
    model = get_model("pcc-statics", robot)
    ds = synthetic(robot, model)
    cal = calibrate(ds, robot, model=model, options=CalibrationOptions(loss="linear"))
    return robot, model, ds, cal


def test_recovers_known_parameters(setup):
    robot, model, ds, cal = setup
    e = cal.errors
    assert e["train"]["rms_mm"] < 0.45 and e["val"]["rms_mm"] < 0.7          # noise 0.35 mm (3-D rms)
    np.testing.assert_allclose(cal.rotation, ROT, atol=5e-3)
    # the stalk the dataset understates by 3 mm is found along the tangent
    assert cal.marker_offsets["tip"][2] == pytest.approx(0.003, abs=1e-3)
    # angle offsets are known up to the common turn the base rotation absorbs (a gauge)
    d = np.asarray(cal.params["tendon_angle_offset"]) - TRUE["tendon_angle_offset"]
    assert np.ptp(d) < 0.02
    assert any("tendon_angle_offset" in g and "reg_rotation" in g for g in cal.identifiability["gauges"])
    np.testing.assert_allclose(cal.params["zero_offset"], TRUE["zero_offset"], atol=2e-4)


def test_summary_is_json(setup):
    *_, cal = setup
    data = json.loads(json.dumps(cal.summary()))
    assert data["model"] == "pcc-statics" and data["errors"]["val"]["n"] > 0
    assert set(data["errors"]["train"]) >= {"mean_mm", "rms_mm", "p95_mm", "max_mm", "mean_pct", "by_pattern"}


def test_calibrated_description_reproduces_predictions(setup, tmp_path):
    robot, model, ds, cal = setup
    files = write_calibrated(cal, tmp_path / "cal.toml")
    again = load_robot(files["robot"])
    assert again.name == "opencr-ftdcr-v4-calibrated"
    back = load_calibrated(files["robot"])
    np.testing.assert_allclose(back.predict(ds), cal.predict(ds), atol=1e-9)
    assert evaluate(back, ds)["val"]["mean_mm"] == pytest.approx(cal.errors["val"]["mean_mm"], rel=1e-6)


def test_fit_uses_train_only(setup):
    """Corrupting the held-out trials changes nothing in the fit."""
    robot, model, ds, cal = setup
    bad = Dataset(ds.meta, ds.sample, ds.trial, ds.t, ds.act, {"tip": ds.markers["tip"].copy()})
    bad.markers["tip"][bad.split_mask("val")] += 0.05
    cal2 = calibrate(bad, robot, model=model, options=CalibrationOptions(loss="linear"))
    np.testing.assert_allclose(cal2.predict(ds), cal.predict(ds), atol=1e-9)
    assert cal2.errors["val"]["mean_mm"] > 40


class Planar(Model):
    """A toy displacement model with no fast path: the tip of a rigid link whose angle is
    gain * (u1 - u2); calibration must reach it through forward() alone."""

    name = "planar-toy"
    actuation = "displacement"
    unit = "m"

    def actuator_names(self):
        return ["a", "b"]

    def actuator_bounds(self):
        return np.array([-1.0, -1.0]), np.array([1.0, 1.0])

    def parameters(self):
        return {"gain": ParamSpec(50.0, 1.0, 500.0, "rad/m")}

    def forward(self, u, params=None, **options):
        g = (params or {}).get("gain", 50.0)
        a = g * (u[0] - u[1])
        s = np.array([0.0, 0.1])
        pos = np.array([[0, 0, 0], [0.1 * np.sin(a), 0, 0.1 * np.cos(a)]])
        c, sn = np.cos(a), np.sin(a)
        R = np.array([[c, 0, sn], [0, 1, 0], [-sn, 0, c]])
        return Shape(s, pos, np.stack([np.eye(3), R]))


def test_model_agnostic_path():
    class R:
        name, kind, length, description = "toy", "toy", 0.1, ""

    rng = np.random.default_rng(2)
    U = rng.uniform(-0.01, 0.01, (40, 2))
    true = Planar(R())
    tips = np.array([true.forward(u, params={"gain": 80.0}).tip_position for u in U])
    meas = tips @ ROT.T + TRANS
    meta = Meta("toy", "displacement", (Marker("tip", 0.1),),
                trials=(Trial("a", split="train"), Trial("b", split="test")))
    ds = Dataset(meta, np.arange(40), np.array(["a"] * 30 + ["b"] * 10, dtype=object), np.arange(40.0), U,
                 {"tip": meas})
    cal = calibrate(ds, R(), model=Planar(R()), options=CalibrationOptions(loss="linear", marker_offset="none"))
    assert cal.params["gain"] == pytest.approx(80.0, rel=1e-4)
    assert cal.errors["test"]["max_mm"] < 5e-3 and cal.timing["fast_path"] is False   # the weak prior pulls a little


def test_kabsch_and_stats():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(20, 3))
    R, t = kabsch(x, x @ ROT.T + TRANS)
    np.testing.assert_allclose(R, ROT, atol=1e-12)
    np.testing.assert_allclose(t, TRANS, atol=1e-12)
    s = error_stats(np.array([0.001, 0.002, 0.003, np.nan]), 0.2)
    assert s["n"] == 3 and s["mean_mm"] == pytest.approx(2.0) and s["mean_pct"] == pytest.approx(1.0)


def test_cli_calibrate(setup, tmp_path):
    robot, model, ds, cal = setup
    write_dataset(ds, tmp_path / "data")
    out = tmp_path / "out" / "calibrated.toml"
    proc = subprocess.run(crp_command() + ["calibrate", "--data", str(tmp_path / "data"), "--robot", robot.name,
                                           "--out", str(out), "--loss", "linear", "--json"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["train"]["rms_mm"] < 0.45 and data["heldout"]["val"]["n"] == 48
    assert out.is_file() and (tmp_path / "out" / "calibrated.calibration.json").is_file()
    assert (tmp_path / "out" / "calibrated.png").stat().st_size > 10000
    load_robot(out)
    proc = subprocess.run(crp_command() + ["calibrate", "--data", str(tmp_path / "data"), "--fit", "nope", "--json"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2 and "no parameter 'nope'" in json.loads(proc.stdout)["error"]["message"]
    proc = subprocess.run(crp_command() + ["calibrate", "--data", str(tmp_path / "data"), "--effect", "tendon_friction",
                                           "--json"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2 and "crp diagnose" in json.loads(proc.stdout)["error"]["message"]
    read_dataset(tmp_path / "data")


def test_thin_train_keeps_all_held_out(setup):
    from planner.fitting.calibrate import thin_train

    *_, ds, _ = setup
    keep = thin_train(ds, 3)
    assert keep[ds.split_mask("val")].all()
    assert keep[ds.split_mask("train")].sum() == sum(len(range(0, 16, 3)) for _ in range(9))
    with pytest.raises(Exception, match="stride must be >= 1"):
        thin_train(ds, 0)


def test_backlash_input_effect_is_fitted_with_the_model(tmp_path):
    """Data made with a 0.6 mm drive play on every tendon (out-and-back strokes, so the play shows
    as a loading/unloading gap): the calibration with ``effects=["backlash"]`` finds the width,
    reaches the noise, and the calibration files reproduce its predictions, rows in any order."""
    from planner.fitting.inputs import InputEffects
    from robots.effects import get_effect

    robot = load_robot("opencr-ftdcr-v4")
    model = get_model("pcc-statics", robot)
    rng = np.random.default_rng(3)
    U, trial, t = [], [], []
    for k in range(10):
        b = rng.uniform(0.0, 0.006, 9)
        s = np.r_[np.linspace(0, 1, 10), np.linspace(1, 0, 10)[1:]][:, None]
        U.append(b * s)
        trial += [f"run{k}"] * len(s)
        t += list(np.arange(len(s)) * 0.5)
    U = np.vstack(U)
    trials = tuple(Trial(f"run{k}", split="val" if k % 5 == 4 else "train", pattern="stroke") for k in range(10))
    meta = Meta(robot.name, "displacement", (Marker("tip", robot.length, (0.0, 0.0, 0.0)),), trials=trials)
    ds = Dataset(meta, np.arange(len(U)), np.array(trial, dtype=object), np.array(t), U, {"tip": np.zeros((len(U), 3))})
    chain = InputEffects(["backlash"], "displacement")
    ctx = chain.context(ds, robot)
    chain.parameters(ctx)
    felt = chain.apply(ctx, {"backlash.width": 6e-4, "backlash.spread": 0.0})
    assert np.max(np.abs(felt - U)) == pytest.approx(6e-4, rel=1e-9) and get_effect("backlash").name == "backlash"
    res = model.solve_batch(felt, TRUE, stations=(robot.length,))
    ds.markers["tip"] = res.positions[:, 0] + rng.normal(0, 1e-4, (len(U), 3))
    options = CalibrationOptions(loss="linear", fit_names=["bending_stiffness_scale", "zero_offset"],
                                 fixed={k: TRUE[k] for k in ("tendon_angle_offset", "tendon_stiffness", "gravity")},
                                 marker_offset="none")
    plain = calibrate(ds, robot, model=model, options=options)
    cal = calibrate(ds, robot, model=model, options=replace(options, effects=["backlash"]))
    width = cal.input_effect_table()["backlash"]["width"]
    assert width == pytest.approx(6e-4, rel=0.1)
    assert cal.errors["val"]["rms_mm"] < 0.25 < plain.errors["val"]["rms_mm"]      # noise 0.17 mm (3-D rms)
    files = write_calibrated(cal, tmp_path / "bl.toml")
    back = load_calibrated(files["robot"])
    shuffled = ds.subset(rng.permutation(len(ds)))
    np.testing.assert_allclose(back.predict(shuffled), cal.predict(shuffled), atol=1e-9)
    np.testing.assert_allclose(np.sort(cal.predict(shuffled)[:, 0, 0]), np.sort(cal.predict(ds)[:, 0, 0]), atol=1e-9)


def test_calibration_refuses_effects_that_need_the_model_state():
    from planner.errors import RequestError
    from planner.fitting.inputs import InputEffects

    with pytest.raises(RequestError, match="tendon_friction.*crp diagnose"):
        InputEffects(["tendon_friction"], "displacement")
    with pytest.raises(RequestError, match="unknown effect 'glue'"):
        InputEffects(["glue"], "displacement")


def test_fitting_does_not_import_the_diagnosis():
    """planner.fitting is what the diagnosis consumes, never the other way round."""
    code = ("import sys, planner.fitting.calibrate, planner.fitting.kernels, planner.fitting.output; "
            "print(sorted(m for m in sys.modules if m.startswith('planner.diagnosis')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
