"""crp-dataset/1: round trip, validation errors, and the OpenCR / ARM-Lab readers on the real data."""

import json
import subprocess

import numpy as np
import pytest

from planner.datasets import Dataset, DatasetError, Marker, Meta, Mount, Trial, read_dataset, write_dataset
from planner.datasets.format import samples_to_csv
from planner.datasets.quality import data_quality
from tests.conftest import crp_command


def small_dataset(n=12, with_mount=True, with_loads=False) -> Dataset:
    rng = np.random.default_rng(1)
    trial = np.array(["a"] * (n // 2) + ["b"] * (n - n // 2), dtype=object)
    t = np.concatenate([np.arange(n // 2), np.arange(n - n // 2)]) * 0.5
    act = rng.uniform(-1e-3, 5e-3, (n, 3))
    tip = rng.normal(0, 0.01, (n, 3))
    tip[3] = np.nan                                 # an occluded sample
    meta = Meta(robot="seed001-tdcr", actuation="displacement",
                markers=(Marker("tip", 0.2, (0.0, 0.0, 0.005)), Marker("mid", 0.1)),
                mounts=(Mount("up", (0.0, 0.0, -9.81)), Mount("side", (9.81, 0.0, 0.0))) if with_mount else (),
                trials=(Trial("a", split="train", pattern="ramp"), Trial("b", split="val", pattern="circle")),
                name="small", actuators=("t1", "t2", "t3"), provenance={"note": "synthetic", "k": [1, 2]})
    ds = Dataset(meta, np.arange(n), trial, t, act, {"tip": tip, "mid": tip * 0.5},
                 mount=np.array(["up", "side"] * (n // 2), dtype=object) if with_mount else None,
                 loads=np.tile([0.0, 0.1, 0.0, 0.2], (n, 1)) if with_loads else None,
                 label=np.array(["", "hold"] * (n // 2), dtype=object))
    return ds


def test_round_trip(tmp_path):
    ds = small_dataset(with_loads=True)
    write_dataset(ds, tmp_path / "d")
    back = read_dataset(tmp_path / "d")
    assert back.meta.markers == ds.meta.markers and back.meta.mounts == ds.meta.mounts
    assert back.meta.trials == ds.meta.trials and back.meta.provenance == ds.meta.provenance
    np.testing.assert_array_equal(back.act, ds.act)
    np.testing.assert_array_equal(back.markers["tip"], ds.markers["tip"])   # NaN where occluded
    np.testing.assert_array_equal(back.loads, ds.loads)
    assert list(back.mount) == list(ds.mount)
    assert back.split_mask("train").sum() == 6 and back.split_mask("val").sum() == 6
    assert list(back.patterns()[:2]) == ["ramp", "hold"]
    assert back.gravity_per_sample()[1].tolist() == [9.81, 0.0, 0.0]
    assert back.summary()["trials_by_split"] == {"train": 1, "val": 1}


def _write(tmp_path, meta_text, csv_text):
    d = tmp_path / "bad"
    d.mkdir(exist_ok=True)
    (d / "meta.toml").write_text(meta_text)
    (d / "samples.csv").write_text(csv_text)
    return d


META = ('format = "crp-dataset/1"\nrobot = "seed001-tdcr"\nactuation = "displacement"\n'
        '[[markers]]\nname = "tip"\ns = 0.2\n')
CSV = "sample,trial,t,act_1,act_2,tip_x,tip_y,tip_z\n0,r1,0.0,0.001,0.0,0,0,0.2\n1,r1,0.1,0.002,0.0,0,0,0.2\n"


@pytest.mark.parametrize("meta,csv_text,message", [
    (META.replace("crp-dataset/1", "crp-dataset/2"), CSV, "key 'format': got 'crp-dataset/2'"),
    (META.replace('"displacement"', '"torque"'), CSV, "key 'actuation': got 'torque', expected one of tension"),
    (META + "colour = 1\n", CSV, "unknown key 'colour'"),
    (META.replace("s = 0.2", "s = -1"), CSV, "key 's': got -1"),
    (META, CSV.replace("act_2", "act_3"), "missing act_2"),
    (META, CSV.replace("tip_z", "tap_z"), "missing column 'tip_z'"),
    (META, CSV.replace(",0.1,", ",-0.1,"), "time must not run backwards"),
    (META, CSV.replace("0.002", "abc"), "line 3: column 'act_1': got 'abc', expected a number"),
    (META, CSV.replace("1,r1", "0,r1"), "value 0 appears more than once"),
    (META, CSV.replace("0,0,0.2\n1", ",0,0.2\n1"), "marker 'tip' is partly missing"),
    (META, CSV + "2,r1,0.2,0.0\n", "line 4: 4 fields, expected 8"),
    (META, CSV.replace("tip_z", "tip_z,extra").replace("0.2\n", "0.2,1\n"), "unknown column 'extra'"),
    (META + '[[trials]]\nid = "other"\nsplit = "train"\n', CSV, "trial 'r1' is not listed"),
    (META + '[[trials]]\nid = "r1"\nsplit = "holdout"\n', CSV, "key 'split': got 'holdout'"),
    (META, CSV.replace("sample,trial", "sample,trial,mount").replace("\n0,r1", "\n0,up,r1"), "mount"),
])
def test_validation_errors_are_one_clear_line(tmp_path, meta, csv_text, message):
    d = _write(tmp_path, meta, csv_text)
    with pytest.raises(DatasetError) as err:
        read_dataset(d)
    text = str(err.value)
    assert message in text and "\n" not in text


def test_missing_files(tmp_path):
    with pytest.raises(DatasetError, match="no such dataset directory"):
        read_dataset(tmp_path / "nope")
    (tmp_path / "d").mkdir()
    with pytest.raises(DatasetError, match="meta.toml: missing"):
        read_dataset(tmp_path / "d")


def test_quality_finds_replicates_and_loading_gap():
    n = 21
    q = np.concatenate([np.linspace(0, 1e-2, 11), np.linspace(1e-2, 0, 11)[1:]])
    act = np.stack([q, np.zeros(n)], axis=1)
    gap = np.where(np.gradient(q) < 0, 0.002, 0.0)               # unloading branch 2 mm off
    tip = np.stack([q * 5 + gap, np.zeros(n), np.full(n, 0.2)], axis=1)
    act[10:12] = act[10]                                         # one repeated command
    tip[11] = tip[10] + [0.0, 3e-4, 0.0]
    meta = Meta("seed001-tdcr", "displacement", (Marker("tip", 0.2),), trials=(Trial("r", split="train"),))
    ds = Dataset(meta, np.arange(n), np.array(["r"] * n, dtype=object), np.arange(n) * 1.0, act, {"tip": tip})
    qual = data_quality(ds)
    assert qual["replicates"]["pairs"] == 1
    assert qual["replicates"]["noise_mm"] == pytest.approx(0.3 / np.sqrt(2), rel=1e-6)
    assert qual["matched_commands"]["median_gap_mm"] == pytest.approx(2.0, abs=0.5)


def test_csv_writer_leaves_missing_markers_empty():
    text = samples_to_csv(small_dataset())
    row = text.splitlines()[4]             # sample 3: occluded tip
    assert ",,," in row


# -- the real recordings (need ../shared) ------------------------------------------------------


@pytest.fixture(scope="module")
def opencr_v4():
    from planner.shared import shared_path

    if not shared_path("data", "opencr-ftdcr").is_dir():
        pytest.skip("OpenCR data not found in ../shared/data")
    from planner.datasets import converted

    return read_dataset(converted("opencr-v4"))


def test_opencr_v4_conversion(shared, opencr_v4):
    ds = opencr_v4
    prov = ds.meta.provenance
    # servo map identified from the pull phase (and the segN_* patterns): as labelled by the authors
    assert prov["servo_of_actuator"] == {"seg1_t1": "servo_4", "seg1_t2": "servo_3", "seg1_t3": "servo_9",
                                         "seg2_t1": "servo_5", "seg2_t2": "servo_2", "seg2_t3": "servo_8",
                                         "seg3_t1": "servo_6", "seg3_t2": "servo_1", "seg3_t3": "servo_7"}
    assert prov["sign"].startswith("positive = pull")
    assert prov["pull_direction_fit_rms_deg"] < 10
    assert len(ds) == 2063 and ds.split_mask("train").sum() == 1620 and ds.split_mask("val").sum() == 443
    assert ds.meta.markers[0].s == pytest.approx(0.1865) and ds.meta.markers[0].offset == (0.0, 0.0, 0.008)
    # mm -> m: servo values reach 12.4 mm, the tip sits ~0.19 m from the tracker origin at rest
    assert 0.012 < ds.act.max() < 0.013 and -0.0101 < ds.act.min() < -0.0099
    assert 0.18 < ds.markers["tip"][0, 2] < 0.2
    # whole pattern runs are trials; no trial in two splits; holds labelled
    fam = {tr.pattern for tr in ds.meta.trials if tr.split == "val"}
    assert fam == {"all3-same", "s-curve", "spiral"}
    assert {tr.pattern for tr in ds.meta.trials if tr.split == "train"} >= {"single-pull", "pair-same", "circle"}
    assert (ds.label == "hold").sum() == 76


def test_opencr_sign_is_found_from_the_data(shared, tmp_path):
    """Negate every servo column of a copy: the reader must flip the sign back."""
    import shutil

    from planner.datasets.opencr import convert

    root = tmp_path / "opencr"
    src = shared / "data" / "opencr-ftdcr"
    (root / "configs").mkdir(parents=True)
    shutil.copy(src / "configs" / "ftdcr_v4_pipeline.json", root / "configs")
    (root / "ftdcr_v4").mkdir()
    for f in (src / "ftdcr_v4").glob("*.csv"):
        lines = f.read_text().splitlines()
        out = [lines[0]]
        for line in lines[1:]:
            cells = line.split(",")
            cells[2:11] = [repr(-float(c)) for c in cells[2:11]]
            out.append(",".join(cells))
        (root / "ftdcr_v4" / f.name).write_text("\n".join(out) + "\n")
    flipped = convert("v4", root)
    assert flipped.meta.provenance["sign"].startswith("servo value negated")
    assert 0.012 < flipped.act.max() < 0.013


def test_armlab_conversion(shared):
    from planner.datasets import converted

    ds = read_dataset(converted("armlab"))
    assert len(ds) == 30000 and ds.n_actuators == 3
    assert ds.act.min() == 0.0 and ds.act.max() == pytest.approx(0.01)
    test_share = ds.split_mask("test").mean()
    assert 0.25 < test_share < 0.35
    # held-out = whole sweep lines, in interleaved blocks of the outer value
    for tid in ds.trial_ids():
        rows = ds.trial == tid
        assert len({ds.trial_info(tid).split}) == 1
        assert np.all(np.diff(ds.act[rows].sum(axis=1)) > 0)      # one monotone sweep
    assert ds.meta.provenance["cable_step_deg"][0] == pytest.approx(-120, abs=10)
    robot_text = (ds.path / "robot.toml").read_text()
    assert "# m; assumed:" in robot_text
    from robots.description import load_robot

    robot = load_robot(ds.resolve_robot())
    assert robot.n_tendons == 3 and robot.actuation == "displacement"


def test_cli_convert_and_check(shared, tmp_path):
    out = tmp_path / "v6"
    proc = subprocess.run(crp_command() + ["dataset", "convert", "opencr-v6", str(out), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["samples"] == 1293 and data["trials_by_split"] == {"train": 46, "val": 12}
    proc = subprocess.run(crp_command() + ["dataset", "check", str(out), "--json"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    check = json.loads(proc.stdout)
    assert check["valid"] and check["quality"]["near_zero"]["samples"] > 50
    proc = subprocess.run(crp_command() + ["dataset", "check", str(tmp_path / "nope")], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
