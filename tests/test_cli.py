"""The crp command line as a user runs it: one JSON object on stdout, one-line errors."""

import json
import subprocess

import pytest

from tests.conftest import crp_command

REQUIRED = {"seed000-hose", "seed001-tdcr", "seed002-sshape-i", "seed002-sshape-ii", "seed002-sshape-iii",
            "seed003-stiff-flop", "seed004-tdqcr", "opencr-ftdcr-v4", "opencr-ftdcr-v6",
            "sorosim-steel-rod", "sorosim-tpu-rod"}


def crp(*args, check=True):
    proc = subprocess.run(crp_command() + list(args), capture_output=True, text=True, timeout=300)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_robots_list_json():
    data = json.loads(crp("robots", "list", "--json").stdout)
    assert REQUIRED <= {r["name"] for r in data["robots"]}


def test_robots_show_json():
    data = json.loads(crp("robots", "show", "seed001-tdcr", "--json").stdout)
    assert data["robot"]["name"] == "seed001-tdcr"
    assert len(data["robot"]["tendons"]) == 4
    assert data["derived"]["bending_stiffness_Nm2"] == pytest.approx(168e9 * 3.14159265 / 4 * 0.0005**4, rel=1e-6)


def test_unknown_robot_is_one_line_error():
    proc = crp("robots", "show", "nope", check=False)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "unknown robot 'nope'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_error_json_shape():
    proc = crp("plan", "--robot", "nope", "--json", check=False)
    assert proc.returncode == 2
    err = json.loads(proc.stdout)["error"]
    assert err["code"] == "invalid_request" and "nope" in err["message"]


def test_plan_compiled_flag_is_a_model_option_refused_by_models_without_it():
    proc = crp("plan", "--model", "prbm", "--compiled", "auto", "--json", check=False)
    assert proc.returncode == 2
    message = json.loads(proc.stdout)["error"]["message"]
    assert "compiled is not an option of this model" in message and "allowed:" in message


def test_plan_writes_files(tmp_path):
    data = json.loads(crp("plan", "--path", "diagonal", "--out", str(tmp_path), "--json").stdout)
    for key in ("json", "csv", "plot"):
        assert (tmp_path / data["files"][key].split("/")[-1]).stat().st_size > 0
    assert data["duration_s"] == pytest.approx(20.0)


def test_plan_warns_when_the_tip_strays_beyond_the_path_tolerance(tmp_path):
    coarse = crp("plan", "--path", "circle", "--model", "cc", "--waypoints", "3", "--out", str(tmp_path / "a"))
    assert "warning: above the 2 um path tolerance" in coarse.stdout
    data = json.loads(crp("plan", "--path", "circle", "--model", "cc", "--out", str(tmp_path / "b"), "--json").stdout)
    assert data["tracking_error_max_m"] < 2e-6 and "warnings" not in data


def test_validate_list_and_suite():
    names = {s["name"] for s in json.loads(crp("validate", "--list", "--json").stdout)["suites"]}
    assert "ec-model" in names
    result = json.loads(crp("validate", "ec-model", "--json").stdout)
    assert result["suite"] == "ec-model" and result["pass"] is True
    assert all({"name", "value", "unit", "target", "better", "pass"} <= set(c) for c in result["cases"])


def test_validate_all_reports_every_suite_and_a_crash(monkeypatch):
    """`crp validate --all`: every suite's result in one object, quick flagged, a crashing suite
    recorded (exit 2) without hiding the others."""
    import argparse

    import planner.validation as validation
    from planner.cli.commands import validate

    def fake(name, quick=False, progress_factory=None):
        if name == "boom":
            raise RuntimeError("suite exploded")
        return {**validation.suite_result(name, [validation.case("x", 0.0, "", 1.0, "lower")]), "quick": quick}

    monkeypatch.setattr(validation, "run_suite", fake)
    args = argparse.Namespace(quick=True, jobs=1)
    out = validate._run_all(args, names=["ec-model", "boom"], factory=None)
    assert out.exit_code == 2
    assert [r["suite"] for r in out.data["suites"]] == ["ec-model", "boom"]
    assert out.data["suites"][0]["quick"] is True and out.data["suites"][0]["pass"]
    assert out.data["crashed"] == ["boom"] and "suite exploded" in out.data["suites"][1]["error"]


def test_every_suite_names_its_independent_reference():
    import re

    from planner.validation import _suite_modules

    for name, module in _suite_modules().items():
        assert re.search(r"independent reference", module.__doc__ or "", re.I), name
