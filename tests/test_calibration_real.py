"""Full calibrations on the real recordings (slow): the validation suites' tables."""

import json
import subprocess

import pytest

from tests.conftest import crp_command


@pytest.fixture(scope="module")
def opencr_full():
    """One full ``crp validate opencr --json`` run shared by the tests below."""
    proc = subprocess.run(crp_command() + ["validate", "opencr", "--json"], capture_output=True, text=True,
                          timeout=3600)
    return json.loads(proc.stdout)


@pytest.mark.slow
def test_validate_opencr(shared, opencr_full):
    data = opencr_full
    assert data["suite"] == "opencr" and len(data["cases"]) == 3
    v4 = data["cases"][0]
    assert v4["unit"] == "mm" and v4["target"] == 5.0
    assert set(v4["by_pattern_mean_mm"]) >= {"all3-same", "s-curve", "spiral"}
    assert set(data["selection"]) == {"v4", "v6"}          # effects chosen on train, in the run
    assert v4["pass"] and data["cases"][1]["pass"]


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="v6 val misses the authors' 4.1 %: a nearly uniform 8-10 mm offset between "
                   "train and val (docs/calibration.md), 4.41 % seen")
def test_validate_opencr_passes(shared, opencr_full):
    assert opencr_full["pass"], [c["name"] for c in opencr_full["cases"] if not c["pass"]]


@pytest.mark.slow
def test_validate_armlab_quick(shared):
    proc = subprocess.run(crp_command() + ["validate", "armlab", "--quick", "--json"], capture_output=True, text=True,
                          timeout=1800)
    data = json.loads(proc.stdout)
    assert data["suite"] == "armlab"
    held = data["cases"][0]
    assert held["value"] is not None and held["n"] > 1000


@pytest.mark.slow
def test_bench_calibrate_shape(shared):
    proc = subprocess.run(crp_command() + ["bench", "calibrate", "--json"], capture_output=True, text=True,
                          timeout=3600)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["bench"] == "calibrate" and len(data["figures"]) >= 6 and len(data["ratios"]) == 5
    assert data["cosserat"]["derivative_columns"] == data["cosserat"]["packed_parameters"] + 9
    assert data["baseline_agreement_max_mm"] < 1e-3
