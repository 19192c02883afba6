"""The batched Cosserat kernel (robots/models/cosserat_batch.py) against the per-sample model:
positions and frames agree with ``CosseratModel.forward`` (its collocation solve), and the
implicit-function derivatives agree with central differences of ``forward``; the diagnosis kernel
maps its roles onto them. A small two-section robot, few samples, the CasADi VM (no compiling)."""

import copy

import numpy as np
import pytest

from planner.fitting.kernels import MarkerKernel, make_kernel
from robots.description import load_dict, parse_toml, resolve
from robots.models import get_model


def _robot():
    """seed001-tdcr with three of its tendons, the middle one ending half way (two sections), and
    five disks."""
    data = copy.deepcopy(parse_toml(resolve("seed001-tdcr")))
    data["name"] = "batch-test"
    data["tendons"] = data["tendons"][:3]
    data["tendons"][1]["end"] = 0.12
    keep = {0.04, 0.08, 0.12, 0.18, 0.227}
    data["disks"] = [d for d in data["disks"] if any(abs(d["s"] - s) < 1e-9 for s in keep)]
    for t in data["tendons"]:
        t["stiffness"] = 4000.0
    return load_dict(data)


@pytest.fixture(scope="module")
def robot():
    return _robot()


@pytest.fixture(scope="module")
def models(robot):
    """One model per actuation; their batched functions run in the CasADi VM (no compiler)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CC", "/nonexistent")
        out = {a: get_model("cosserat", robot, actuation=a) for a in ("tension", "displacement")}
        for model in out.values():
            assert not model.batch(STATIONS).compiled
        yield out


STATIONS = (0.12, 0.227)


@pytest.fixture(scope="module", params=["tension", "displacement"])
def case(request, models):
    model = models[request.param]
    rod = model.batch(STATIONS)
    lo, hi = model.actuator_bounds()
    rng = np.random.default_rng(3)
    if request.param == "tension":
        U = lo + rng.uniform(0, 1, (3, model.n_actuators)) * (np.minimum(hi, 2.5) - lo)
    else:
        U = rng.uniform(0.0, 0.0015, (3, model.n_actuators))
        U[0, 0] = -0.002                                  # a slack tendon
    return model, rod, U


def test_agrees_with_forward(case):
    model, rod, U = case
    L = model.robot.length
    P, R, _, _, state = rod.frames(U, rod.pack({}), None, False)
    for i, u in enumerate(U):
        shape = model.forward(u, warm=False)
        for j, s in enumerate(rod.stations):
            k = int(np.argmin(np.abs(shape.s - s)))
            assert abs(shape.s[k] - s) < 1e-12
            assert np.linalg.norm(P[i, j] - shape.positions[k]) < 1e-6 * L
            assert np.max(np.abs(R[i, j] - shape.rotations[k])) < 1e-5
        assert np.allclose(state.tensions[i], shape.info["tensions"], atol=1e-6 * max(1.0, np.max(U[i])))
    # warm from its own state: the same answer
    P2, _, _, _, _ = rod.frames(U, rod.pack({}), state, False)
    assert np.max(np.abs(P2 - P)) < 1e-9 * L


def _fd(model, u, name, j, h, station_index):
    spec = model.parameters()[name]
    base = np.broadcast_to(np.asarray(spec.nominal, float), (spec.size,)).copy()
    up, dn = base.copy(), base.copy()
    up[j] += h
    dn[j] -= h
    tip = [model.forward(u, params={name: v}, warm=False).positions[station_index] for v in (up, dn)]
    return (tip[0] - tip[1]) / (2 * h)


def test_exact_derivatives_match_central_differences(case):
    model, rod, U = case
    i = 1
    _, _, dP, _, _ = rod.frames(U, rod.pack({}), None, True)
    columns = [("bending_scale", 1, 1e-5), ("gravity", 1, 1e-4)]
    columns += [("tendon_stiffness", 0, 1e-2), ("tendon_zero", 2, 1e-8)] if model.actuation == "displacement" \
        else [("tendon_angle_offset", 2, 1e-6)]
    for name, j, h in columns:
        exact = dP[i, 1, :, rod.slices[name].start + j]
        fd = _fd(model, U[i], name, j, h, -1)
        assert np.linalg.norm(exact - fd) <= 1e-5 * np.linalg.norm(fd) + 1e-9, name
    # the actuator block (after the packed parameters)
    h = 1e-6 if model.actuation == "tension" else 1e-8
    up, dn = U[i].copy(), U[i].copy()
    up[1] += h
    dn[1] -= h
    fd = (model.forward(up, warm=False).tip_position - model.forward(dn, warm=False).tip_position) / (2 * h)
    exact = dP[i, 1, :, rod.n_theta + 1]
    assert np.linalg.norm(exact - fd) <= 1e-5 * np.linalg.norm(fd) + 1e-9


def test_capability_and_diagnosis_kernel(robot, models):
    model = models["displacement"]
    assert model.capabilities.marker_frames
    assert set(model.calibration_defaults) <= set(model.parameters())
    assert isinstance(make_kernel(robot, "displacement", [robot.length], "cosserat"), MarkerKernel)
    kernel = MarkerKernel(robot, model, list(STATIONS))
    assert set(kernel.role_sizes()) == {"stiffness_scale", "tendon_angle", "gravity", "tendon_compliance"}
    U = np.array([[0.001, 0.0, 0.0005], [0.0012, 0.0, 0.0006]])
    g = np.tile([0.0, -9.81, 0.0], (2, 1))
    values = {"stiffness_scale": np.array([1.1, 0.9]), "tendon_compliance": 1e-5}
    out = kernel.evaluate(U, g, values, jacobian=True)
    for role, h in (("stiffness_scale", 1e-5), ("tendon_compliance", 1e-9)):
        base = np.atleast_1d(np.asarray(values[role], float))
        up, dn = dict(values), dict(values)
        up[role] = base + np.eye(base.size)[0] * h
        dn[role] = base - np.eye(base.size)[0] * h
        if base.size == 1:
            up[role], dn[role] = float(up[role][0]), float(dn[role][0])
        fd = (kernel.evaluate(U, g, up).P - kernel.evaluate(U, g, dn).P) / (2 * h)
        assert np.max(np.abs(out.dP[role][..., 0] - fd)) <= 1e-5 * np.max(np.abs(fd)) + 1e-10, role
    assert out.dPu.shape == (2, 2, 3, 3) and np.all(out.tension >= 0)
