"""Declared model capabilities match what each model implements, callers can rely on them, and
the kind members answer what callers used to learn by testing ``robot.kind``."""

import json
import subprocess

import numpy as np
import pytest

from planner.errors import RequestError
from planner.pipeline import load_for_request, planning_models
from planner.request import PlanRequest
from planner.service.pool import plan_job
from robots.description import load_dict, load_robot, parse_toml, resolve
from robots.errors import DescriptionError, ModelInputError
from robots.models import get_model, model_class, model_names
from robots.models.base import Model
from robots.models.loads import Loads
from tests.conftest import crp_command

ROBOT_OF_KIND = {"tendon-rod": "seed001-tdcr", "sshape-prbm": "seed002-sshape-i", "pneumatic": "seed003-stiff-flop",
                 "subsegment": "seed004-tdqcr"}
OPTIONS = {"pcc-statics": {"jit": False}}     # no C compilation in a unit test


def crp(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(crp_command() + list(args), capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def built():
    """Every registered model, built on a built-in robot of its first kind."""
    out = {}
    for name in model_names():
        robot = load_robot(ROBOT_OF_KIND[model_class(name).kinds[0]])
        out[name] = get_model(name, robot, **OPTIONS.get(name, {}))
    return out


def _overrides(cls, method: str) -> bool:
    return getattr(cls, method) is not getattr(Model, method)


@pytest.mark.parametrize("name", model_names())
def test_declared_methods_are_implemented(name):
    cls = model_class(name)
    caps = cls.capabilities
    assert caps.inverse == _overrides(cls, "inverse")
    assert caps.tendon_displacements == _overrides(cls, "tendon_displacements")
    assert caps.marker_frames == _overrides(cls, "marker_frames")
    assert cls.kinds and set(cls.kinds) <= set(ROBOT_OF_KIND)


@pytest.mark.parametrize("name", model_names())
def test_declared_parameters_exist(name, built):
    model = built[name]
    specs = model.parameters()
    assert model.stiffness_parameter is None or model.stiffness_parameter in specs
    assert set(model.calibration_defaults) <= set(specs)


@pytest.mark.parametrize("name", model_names())
def test_gravity_and_loads_are_honoured_exactly_where_declared(name, built):
    model = built[name]
    caps = model.capabilities
    u = model.rest_actuation()
    L = model.robot.length
    rest = model.forward(u, warm=False).positions
    if caps.gravity:
        heavy = model.forward(u, gravity=(0.0, -30.0, 0.0), warm=False).positions
        assert np.max(np.abs(heavy - model.forward(u, gravity=(0.0, 0.0, 0.0), warm=False).positions)) > 1e-6 * L
    else:
        with pytest.raises(ModelInputError, match="gravity"):
            model.forward(u, gravity=(0.0, -9.81, 0.0))
    tip_load = Loads.tip(L, force=(0.05, 0.0, 0.0))
    if caps.loads:
        assert np.max(np.abs(model.forward(u, loads=tip_load, warm=False).positions - rest)) > 1e-6 * L
    else:
        with pytest.raises(ModelInputError, match="loads"):
            model.forward(u, loads=tip_load)
    assert model.forward(u, loads=Loads(), gravity=None, warm=False).positions.shape == rest.shape


def test_missing_capability_names_model_and_capability(built):
    with pytest.raises(NotImplementedError, match="'cc' does not have the 'tendon_displacements' capability"):
        built["cc"].tendon_displacements(built["cc"].rest_actuation())
    with pytest.raises(NotImplementedError, match="'pcc-statics' does not have the 'inverse' capability"):
        built["pcc-statics"].inverse(None)


def test_model_without_inverse_is_refused_before_planning():
    request = PlanRequest.from_dict({"robot": "seed001-tdcr", "path": {"preset": "circle"}, "model": "pcc-statics"})
    with pytest.raises(RequestError, match=r"'pcc-statics' cannot plan \(it has no inverse\); models that can plan "
                                           r"for robot 'seed001-tdcr' \(kind tendon-rod\): cc, cosserat, ec, prbm$"):
        load_for_request(request)
    assert planning_models(load_robot("seed004-tdqcr")) == ["subsegment"]


def test_plan_refusal_is_one_line_invalid_request():
    proc = crp("plan", "--model", "pcc-statics", "--json")
    assert proc.returncode == 2
    error = json.loads(proc.stdout)["error"]
    assert error["code"] == "invalid_request" and "cannot plan" in error["message"]
    served = plan_job({"robot": "seed001-tdcr", "path": {"preset": "circle"}, "model": "pcc-statics"})
    assert served["error"] == {**error, "details": {}}


def test_crp_models_lists_capabilities():
    rows = {r["name"]: r for r in json.loads(crp("models", "--json").stdout)["models"]}
    assert set(rows) == set(model_names())
    assert rows["cosserat"]["actuation"] == ["tension", "displacement"]
    assert rows["pcc-statics"]["capabilities"] == {"inverse": False, "gravity": False, "loads": False,
                                                   "tendon_displacements": False, "marker_frames": True}
    assert rows["pneumatic"]["kinds"] == ["pneumatic"]


def test_kind_members():
    tdcr, hose, flop = load_robot("rao2021-tdcr"), load_robot("seed000-hose"), load_robot("seed003-stiff-flop")
    assert tdcr.stations == (0.2, 0.4) and flop.stations == (flop.length,)
    assert tdcr.has_mass and not flop.has_mass
    assert tdcr.drives_tendons and not flop.drives_tendons and not load_robot("sorosim-steel-rod").drives_tendons
    assert flop.actuator_names() is None and load_robot("seed004-tdqcr").actuator_names()[:2] == ["t11", "t12"]
    assert set(hose.summary()) == {"name", "kind", "description", "length_m", "tendons", "sections", "actuation"}
    assert set(flop.summary()) == {"name", "kind", "description", "length_m"} and flop.derived() == {}
    assert tdcr.kinematic_model == "cc" and flop.kinematic_model is None


def test_effects_friction_coefficient_is_an_unknown_key():
    data = parse_toml(resolve("seed001-tdcr"))
    data.setdefault("effects", {})["friction_coefficient"] = 0.1
    with pytest.raises(DescriptionError, match="effects.friction_coefficient': unknown key"):
        load_dict(data)
