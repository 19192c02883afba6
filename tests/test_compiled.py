"""The compiled forward statics (solvers.compiled_newton behind CosseratModel(compiled=...)) agrees
with the Python Newton, is keyed by what the code bakes in, and never needs a compiler to work.

The agreement tests compile the residual and chord.c only (seconds, kept in the user's cache like
the real libraries) and take the Jacobian from CasADi's VM, which is the same graph the real
library compiles; a slow test builds a whole library (degree-1 Kirchhoff rod) in a fresh cache."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from robots.description import load_dict, load_robot, parse_toml, resolve
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.loads import Loads, PointLoad
from solvers import codegen
from solvers.compiled_newton import CompiledNewton, build, build_functions
from solvers.errors import SolverError

needs_compiler = pytest.mark.skipif(codegen.find_compiler() is None, reason="no C compiler ($CC, cc or gcc)")


def _attach_compiled(model, stations=()):
    """The compiled solver with a compiled residual and the VM's Jacobian."""
    prob = model.problem(stations)
    tag = f"test_residual_{codegen.cache_key(prob.code_key(), 'residual only')}"
    residual, jacobian = build_functions(prob.tr, prob.P.size, tag)
    path = codegen.library_path(tag)
    if not path.is_file():
        build([residual], tag, codegen.find_compiler())
    prob.compiled = CompiledNewton(prob.tr, codegen.load_library(path, [residual.name()])[residual.name()],
                                   jacobian, path)
    return prob


def _agree(model, reference, u, **options):
    _, sol = model.solve(u, **options)
    _, ref = reference.solve(u, **options)
    assert sol.path == "compiled" and ref.path == "fallback"
    a, b = model.forward(u, **options), reference.forward(u, **options)
    L = model.robot.length
    assert np.max(np.abs(a.positions - b.positions)) < 1e-8 * L
    assert np.linalg.norm(a.tip_position - b.tip_position) < 1e-9 * L


@pytest.fixture(scope="module")
def seed001_pair():
    robot = load_robot("seed001-tdcr")
    model, reference = get_model("cosserat", robot), get_model("cosserat", robot)
    _attach_compiled(model)
    return model, reference


@needs_compiler
def test_compiled_path_matches_fallback_seed001(seed001_pair):
    model, reference = seed001_pair
    for u in ([3.0, 0.2, 0.2, 0.2], [0.2, 2.0, 0.2, 1.0], [1.0, 1.0, 0.2, 0.2], [0.2, 0.2, 4.0, 0.5]):
        _agree(model, reference, np.array(u))
    # warm along a small path: the factor carries over, the result does not drift
    for t in np.linspace(0, 1, 6):
        _agree(model, reference, np.array([3.0 - t, 0.2 + t, 0.2, 0.2 + 0.5 * t]))


@needs_compiler
def test_compiled_path_matches_fallback_rao2021_tip_load():
    robot = load_robot("rao2021-tdcr")
    L = robot.length
    model = get_model("cosserat", robot, load_stations=(L,))
    reference = get_model("cosserat", robot, load_stations=(L,))
    _attach_compiled(model, (L,))
    loads = Loads(points=(PointLoad(L, force=(0.0, 0.3, -0.2)),))
    lo, hi = model.actuator_bounds()
    u0 = np.clip(np.array([2.0, 0.1, 0.1, 0.1, 1.5, 0.1]), lo, hi)
    model.solve(u0, loads=loads)   # cold: damped Newton's job where chord steps from the guess fail
    for du in ([0.1, 0.0, 0.0, 0.1, 0.0, 0.0], [0.0, 0.2, 0.0, 0.0, -0.2, 0.1]):
        _agree(model, reference, np.clip(u0 + np.array(du), lo, hi), loads=loads)


@needs_compiler
def test_unconverged_compiled_solve_falls_back(seed001_pair, monkeypatch):
    model, reference = seed001_pair
    compiled = model.problem().compiled
    one_step = compiled.solve
    monkeypatch.setattr(compiled, "solve", lambda w0, p, tol, factor=None: one_step(w0, p, tol, factor, max_iter=1))
    u = np.array([3.0, 0.2, 0.2, 0.2])
    model.forget_warm_start()
    _, sol = model.solve(u)   # cold: one chord step from the guess is not enough
    assert sol.path == "fallback" and sol.residual <= 1e-10
    assert np.linalg.norm(model.tip(u) - reference.tip(u)) < 1e-9 * model.robot.length


def test_cache_key_follows_the_description():
    robot = load_robot("seed001-tdcr")
    data = parse_toml(resolve("seed001-tdcr"))
    same = load_dict(copy.deepcopy(data))
    data["tendons"][0]["offset"] = 1.01 * data["tendons"][0]["offset"]
    changed = load_dict(data)
    small = {"degree": 1, "variant": "kirchhoff"}
    key = get_model("cosserat", robot, **small).problem().code_key()
    assert get_model("cosserat", same, **small).problem().code_key() == key
    assert get_model("cosserat", changed, **small).problem().code_key() != key
    assert get_model("cosserat", robot, degree=2, variant="kirchhoff").problem().code_key() != key
    assert codegen.cache_key("x") != codegen.cache_key("y")


def test_fallback_without_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("CRP_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "/nonexistent")
    assert codegen.find_compiler() is None
    robot = load_robot("seed001-tdcr")
    model = get_model("cosserat", robot, compiled="auto", degree=1, variant="kirchhoff")
    assert model.problem().compiled is None
    _, sol = model.solve(np.array([3.0, 0.2, 0.2, 0.2]))
    assert sol.path == "fallback"
    with pytest.raises(SolverError, match="C compiler"):
        get_model("cosserat", robot, compiled="on", degree=1, variant="kirchhoff")


@pytest.mark.slow  # compiles a small rod: about 20 s on a quiet 2-core machine
@needs_compiler
def test_compiled_library_is_built_once_and_agrees(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CRP_CACHE_DIR", str(tmp_path))
    robot = load_robot("seed001-tdcr")
    options = {"degree": 1, "variant": "kirchhoff"}
    model = get_model("cosserat", robot, compiled="on", **options)
    assert "compiling" in capsys.readouterr().err
    assert len(list(tmp_path.glob("newton_*.so"))) == 1
    again = get_model("cosserat", robot, compiled="auto", **options)
    assert "compiling" not in capsys.readouterr().err and again.problem().compiled is not None
    _agree(model, get_model("cosserat", robot, **options), np.array([3.0, 0.2, 0.2, 0.2]))


# -- inverse statics: the SQP iterations in C (solvers.compiled_sqp) --------------------------------

CIRCLE = [np.array([-0.04 + 0.03 * np.cos(a), 0.04 + 0.03 * np.sin(a), 0.0]) for a in np.linspace(0, 2 * np.pi, 12)]


def _inverse_along(model, targets, **options):
    model.forget_warm_start()
    guess, out = None, []
    for position in targets:
        result = model.inverse(TipTarget(position, free_axes=(2,)), guess=guess, **options)
        guess = result.actuation
        out.append(result)
    return out


@needs_compiler
def test_compiled_inverse_matches_fallback_small_rod():
    """A degree-1 Kirchhoff rod: the SQP library compiles in seconds (VM Jacobian for the factor)."""
    robot = load_robot("seed001-tdcr")
    options = {"degree": 1, "variant": "kirchhoff", "actuation": "tension"}
    model, reference = get_model("cosserat", robot, **options), get_model("cosserat", robot, **options)
    prob = model.problem()
    prob.compiled_sqp = prob.load_compiled_sqp(required=True)
    lo, hi = model.actuator_bounds()
    fast = _inverse_along(model, CIRCLE, bounds=(lo, 0.8 * hi))
    slow = _inverse_along(reference, CIRCLE, bounds=(lo, 0.8 * hi))
    L = robot.length
    assert all(r.stats["path"] == "compiled" for r in fast) and all(r.stats["path"] == "fallback" for r in slow)
    for a, b in zip(fast, slow):
        assert a.status == b.status == "ok"
        assert np.max(np.abs(a.actuation - b.actuation)) < 1e-8 * np.max(hi)
        assert np.linalg.norm(a.shape.tip_position - b.shape.tip_position) < 1e-9 * L
    # an unreachable target (the QP falls back to the closest tip) and a projection (a far jump)
    far = [np.array([0.0, 0.0, 0.0]), np.array([0.2, 0.0, 0.0]), CIRCLE[0]]
    for a, b in zip(_inverse_along(model, far), _inverse_along(reference, far)):
        assert a.status == b.status
        assert np.max(np.abs(a.actuation - b.actuation)) < 1e-7 * np.max(hi)


def test_compiled_inverse_without_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("CRP_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "/nonexistent")
    robot = load_robot("seed001-tdcr")
    model = get_model("cosserat", robot, degree=1, variant="kirchhoff", actuation="tension")
    assert model.problem().load_compiled_sqp(required=False) is None
    with pytest.raises(SolverError, match="C compiler"):
        model.problem().load_compiled_sqp(required=True)
    result = model.inverse(TipTarget(CIRCLE[0], free_axes=(2,)))
    assert result.status == "ok" and result.stats["path"] == "fallback"


@pytest.mark.slow  # plans the six presets twice; the first run compiles seed001-tdcr's libraries (minutes)
@needs_compiler
@pytest.mark.parametrize("preset", ["horizontal", "vertical", "diagonal", "circle", "square", "s-shape"])
def test_compiled_plan_matches_fallback_seed001_presets(preset):
    from planner.pipeline import plan
    from planner.request import PlanRequest

    request = {"robot": "seed001-tdcr", "path": preset}
    fallback = plan(PlanRequest.from_dict(request))
    compiled = plan(PlanRequest.from_dict({**request, "model_options": {"compiled": "on"}}))
    assert fallback.meta["inverse_statics_path"] == "fallback"
    assert compiled.meta["inverse_statics_path"] == "compiled"
    assert compiled.time.shape == fallback.time.shape
    assert compiled.duration == pytest.approx(fallback.duration, rel=1e-9)
    assert np.max(np.abs(compiled.efforts - fallback.efforts)) < 1e-7           # N
    assert np.max(np.abs(compiled.positions - fallback.positions)) < 1e-10      # m of tendon
    assert np.max(np.abs(compiled.tip_predicted - fallback.tip_predicted)) < 1e-9  # m
