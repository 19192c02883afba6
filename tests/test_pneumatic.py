"""Seed 003 pneumatic segment: chamber laws against the paper's closed forms, the backbone against
beam theory and its own equilibrium, the kernel against the numpy loop, and the model interface."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.description import load_dict, load_robot, parse_toml, resolve
from robots.errors import DescriptionError, ModelInputError
from robots.models import get_model
from robots.models.base import TipTarget
from robots.models.loads import DistributedLoad, Loads, PointLoad
from robots.models.pneumatic.kernel import Kernel
from robots.models.pneumatic.laws import LAWS, ChamberLaw, LawRangeError, gent_jm, gent_nr_fit, gent_uni_fit, make_law
from robots.models.pneumatic.loop import LoopModel
from robots.models.pneumatic.model import PneumaticModel
from robots.models.so3 import matrix_to_rotvec

E = 130e3
G = E / 3


@pytest.fixture(scope="module")
def robot():
    return load_robot("seed003-stiff-flop")


@pytest.fixture(scope="module")
def model(robot):
    return PneumaticModel(robot)


# ---- chamber laws ---------------------------------------------------------------------------

def test_gent_jm_from_lambda_m_matches_paper():
    assert gent_jm(9.8) == pytest.approx(93.2, abs=0.05)


@pytest.mark.parametrize("name", LAWS)
def test_stretch_inverts_stress_on_both_sides(name):
    law = make_law(name, braid_angle=math.radians(80))
    phi_max, lam_max = law.threshold
    top = min(lam_max, 2.5) if math.isfinite(lam_max) else 2.5
    lam = np.concatenate([np.linspace(0.6, 0.999, 20), np.linspace(1.001, 1.0 + 0.98 * (top - 1.0), 40)])
    back = law.stretch(law.stress(lam, E), E)
    np.testing.assert_allclose(back, lam, rtol=1e-9)


def test_hooke_is_eq4():
    law = make_law("hooke")
    assert law.stretch(0.3 * E, E)[0] == pytest.approx(1.3, rel=1e-14)


def test_neo_hookean_uni_solves_the_papers_cubic():
    law = make_law("neo-hookean-uni")
    for x in (0.05, 0.5, 1.7, 4.0):          # sigma / G
        roots = np.roots([1.0, -x, 0.0, -1.0])  # lambda^3 - (sigma/G) lambda^2 - 1 = 0
        real = max(r.real for r in roots if abs(r.imag) < 1e-9)
        assert law.stretch(x * G, E)[0] == pytest.approx(real, rel=1e-10)


def test_neo_hookean_nr_solves_the_papers_biquadratic():
    law = make_law("neo-hookean-nr")
    for x in (0.05, 0.2, 0.4):                # sigma / G < 1/2: eq. (9)
        lam2 = (1.0 - math.sqrt(4.0 - 6.0 * x)) / (2.0 * x - 1.0)
        assert law.stretch(x * G, E)[0] == pytest.approx(math.sqrt(lam2), rel=1e-10)


def _appendix1(lam, g, Jm):
    """Seed 003 Appendix 1 (Gent, inextensible fibres) as printed, term by term."""
    C, S = math.cos(g), math.sin(g)
    a = ((lam**2 * C**2 - 1) / S**2 - lam**2 + S**2 / (lam**2 * (lam**2 * C**2 - 1)) + 3) / Jm + 1
    t1 = Jm * math.log(a) * C**2 * S**2 / (1 - lam**2 * C**2) ** 2
    br = 2 * lam - 2 * lam * C**2 / S**2 + 2 * S**2 / (lam**3 * (lam**2 * C**2 - 1)) \
        + 2 * C**2 * S**2 / (lam * (lam**2 * C**2 - 1) ** 2)
    t2 = S**2 * br / (2 * lam * a * (1 - lam**2 * C**2))
    t3 = Jm * math.log(a) * S**2 / (2 * lam**2 * (1 - lam**2 * C**2))
    return t1 + t2 + t3


@pytest.mark.parametrize("deg", [65.0, 75.0, 85.0])
def test_gent_inf_is_appendix_1(deg):
    law = make_law("gent-inf", braid_angle=math.radians(deg))
    for lam in (1.01, 1.2, 1.5, 1.9):
        assert law.phi(lam) == pytest.approx(_appendix1(lam, math.radians(deg), law.jm), rel=1e-9)


def test_inf_at_90_degrees_is_nr():
    lam = np.linspace(1.01, 1.7, 30)
    for energy in ("neo-hookean", "gent"):
        inf, nr = make_law(f"{energy}-inf"), make_law(f"{energy}-nr")
        np.testing.assert_allclose(inf.phi(lam), nr.phi(lam), rtol=1e-9)


def test_small_strain_agreement_and_plane_strain_factor():
    s = 1e-4 * E
    strain = {n: make_law(n).stretch(s, E)[0] - 1.0
              for n in ("hooke", "neo-hookean-uni", "gent-uni", "neo-hookean-nr", "gent-nr")}
    assert strain["neo-hookean-uni"] == pytest.approx(strain["hooke"], rel=1e-3)
    assert strain["gent-uni"] == pytest.approx(strain["hooke"], rel=1e-3)
    assert strain["hooke"] / strain["neo-hookean-nr"] == pytest.approx(4.0 / 3.0, rel=1e-3)
    assert strain["gent-nr"] == pytest.approx(strain["neo-hookean-nr"], rel=1e-6)


def test_nr_threshold_is_two_thirds_g_and_refused_above():
    law = make_law("neo-hookean-nr")
    phi_max, lam_star = law.threshold
    assert phi_max == pytest.approx(2.0 / 3.0, rel=1e-9)
    assert lam_star == pytest.approx(math.sqrt(3.0), rel=1e-6)
    with pytest.raises(LawRangeError, match="threshold"):
        law.stretch(0.7 * G, E)
    gent = make_law("gent-nr")
    assert gent.threshold[0] > phi_max          # Gent stiffens: a higher threshold


def test_paper_fits_are_close_to_the_numerical_solutions():
    lam = np.linspace(1.01, 2.0, 50)
    gu = make_law("gent-uni")
    assert np.max(np.abs(gent_uni_fit(gu.phi(lam)) - lam)) < 0.02
    lam = np.linspace(1.01, 1.8, 50)
    gn = make_law("gent-nr")
    assert np.max(np.abs(gent_nr_fit(gn.phi(lam)) - lam)) < 0.1


def test_law_errors_name_the_value():
    with pytest.raises(ModelInputError, match="unknown"):
        ChamberLaw("mooney")
    with pytest.raises(ModelInputError, match="braid angle"):
        ChamberLaw("gent-inf", gamma=math.radians(120))


# ---- backbone mechanics ---------------------------------------------------------------------

def test_kernel_matches_numpy_loop_with_every_load_kind(model):
    L = model.length
    p = np.array([0.9e5, 0.3e5, 0.0])
    PB = [[0.8 * L, 0.3, -0.2, 0.4, 1e-3, 0.0, 2e-3], [L, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0]]
    PL = [[0.33 * L, 0.1, 0.2, -0.3, 0.0, 1e-3, 0.0]]
    DB = [[0.1 * L, 0.6 * L, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0]]
    for name in ("hooke", "gent-uni"):
        law = make_law(name)
        lam0 = law.stretch(model.sc.stress_factor * p, E)
        k = Kernel(model.sc, law, 40, compile=False)
        k.set_inputs(p, lam0, (E, 0.499), PB, PL, DB)
        out = k.unpack(k.solve(warm_start=False))
        ref = LoopModel(model.sc, law, 40).forward(p, E, 0.499, PB, PL, DB)
        for key in ("positions", "rotations", "forces", "moments", "curvature", "ds", "stretch"):
            np.testing.assert_allclose(out[key], ref[key], atol=1e-12, rtol=1e-10, err_msg=key)


def test_compiled_and_virtual_machine_agree(model):
    p = [1.2e5, 0.0, 0.4e5]
    loads = Loads.tip(model.length, (0.3, -0.4, 0.2))
    a = PneumaticModel(model.robot, compile=True).forward(p, loads=loads)
    b = PneumaticModel(model.robot, compile=False).forward(p, loads=loads)
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-13)


def test_pressure_only_is_an_exact_arc(model):
    """No external load: constant curvature kappa = (EI)^-1 d x F, length from eq. (14): the tip
    is on the circular arc for any number of sections."""
    sc = model.sc
    p = np.array([1.0e5, 0.2e5, 0.0])
    lam = 1.0 + sc.stress_factor * p / E
    ell = sc.length * float(sc.weights @ lam)
    kxy = np.linalg.solve(E * sc.bending, sc.actuation_moment(p)[:2])
    theta = float(np.linalg.norm(kxy)) * ell
    direction = np.array([kxy[1], -kxy[0]]) / np.linalg.norm(kxy)
    expected = np.r_[ell * (1 - math.cos(theta)) / theta * direction, ell * math.sin(theta) / theta]
    for n in (7, 100):
        tip = PneumaticModel(model.robot, sections=n, compile=False).forward(p).tip_position
        np.testing.assert_allclose(tip, expected, atol=1e-12)


def test_bends_away_from_the_pressurised_chamber(model):
    for j, angle in enumerate(model.sc.angles):
        p = np.zeros(3)
        p[j] = 0.8e5
        tip = model.forward(p).tip_position
        assert tip[:2] @ np.array([math.cos(angle), math.sin(angle)]) < -0.01


def test_equal_pressures_elongate_straight(model):
    p = np.full(3, 0.7e5)
    shape = model.forward(p)
    lam = 1.0 + model.sc.stress_factor[0] * p[0] / E
    np.testing.assert_allclose(shape.tip_position, [0, 0, model.length * lam], atol=1e-12)


def test_small_tip_force_matches_timoshenko_beam(robot):
    m = PneumaticModel(robot, sections=400, compile=False)
    F = 0.005
    tip = m.forward(np.zeros(3), loads=Loads.tip(m.length, (F, 0.0, 0.0))).tip_position
    sc, L = m.sc, m.length
    Gb = E / (2 * (1 + sc.poisson_ratio))
    expected = F * L**3 / (3 * E * sc.bending[0, 0]) + sc.shear_form_factor * F * L / (sc.area * Gb)
    assert tip[0] == pytest.approx(expected, rel=5e-3)


def test_axial_force_and_twist_are_exact(model):
    sc, L = model.sc, model.length
    Fz, Mz = 0.4, 2e-4
    shape = model.forward(np.zeros(3), loads=Loads.tip(L, (0.0, 0.0, Fz), (0.0, 0.0, Mz)))
    assert shape.tip_position[2] == pytest.approx(L * (1 + Fz / (E * sc.area)), rel=1e-12)
    Gb = E / (2 * (1 + sc.poisson_ratio))
    twist = math.atan2(shape.tip_rotation[1, 0], shape.tip_rotation[0, 0])
    assert twist == pytest.approx(Mz * L / (Gb * sc.polar), rel=1e-9)


def test_base_reaction_balances_the_loads_in_the_deformed_shape(model):
    L = model.length
    loads = Loads(points=(PointLoad(0.7 * L, (0.4, -0.3, 0.1), (1e-3, 0, 0)), PointLoad(L, (0.0, 0.6, -0.2))),
                  distributed=(DistributedLoad((0.0, 0.0, -1.0), (0.0, 0.0, 0.0), 0.2 * L, 0.5 * L),))
    shape = model.forward([1.1e5, 0.0, 0.3e5], loads=loads)
    force = sum(np.array(p.force) for p in loads.points) + np.array([0, 0, -1.0]) * 0.3 * L
    np.testing.assert_allclose(shape.info["base_force"], force, atol=1e-12)
    moment = sum(np.cross(shape.position_at(p.s)[0], p.force) + np.array(p.moment) for p in loads.points)
    # the distributed load acts on the deformed positions of its nodes (trapezoidal lumping)
    s = shape.s
    w = np.clip(np.minimum(s - 0.2 * L, 0.5 * L - s) / (s[1] - s[0]) + 0.5, 0, 1) * (s[1] - s[0])
    moment = moment + sum(wi * np.cross(x, [0, 0, -1.0]) for wi, x in zip(w, shape.positions))
    np.testing.assert_allclose(shape.info["base_moment"], moment, atol=2e-6)


def test_base_frame_load_equals_its_body_frame_twin(model):
    """One static equilibrium, two parametrisations: the force found through the tip-orientation
    Newton solve, re-expressed in the body frames, reproduces the same shape without it."""
    L, n = model.length, model.sections
    s = 0.63 * L
    F = np.array([0.5, -0.7, 0.3])
    a = model.forward([1.3e5, 0.2e5, 0.0], loads=Loads(points=(PointLoad(s, tuple(F)),)))
    x = s / L * n
    i, w = int(x), x - int(x)
    local = [(i / n * L, (1 - w) * a.rotations[i].T @ F), ((i + 1) / n * L, w * a.rotations[i + 1].T @ F)]
    b = model.forward([1.3e5, 0.2e5, 0.0], local_loads=local)
    np.testing.assert_allclose(b.positions, a.positions, atol=1e-10)


def test_large_loads_converge_or_fail_in_one_line(model):
    shape = model.forward([1.5e5, 0.0, 0.0], loads=Loads.tip(model.length, (1.8, 1.8, 0.0)), warm=False)
    assert np.all(np.isfinite(shape.positions))
    assert np.linalg.norm(matrix_to_rotvec(shape.tip_rotation)) < math.pi


def test_discretisation_converges(robot):
    p = [1.33e5, 0.0, 0.0]
    loads = Loads.tip(robot.length, (0.0, 0.8, -0.5))
    tips = {n: PneumaticModel(robot, sections=n, compile=False).forward(p, loads=loads).tip_position
            for n in (10, 30, 100, 300)}
    err = {n: np.linalg.norm(tips[n] - tips[300]) for n in (10, 30, 100)}
    assert err[10] > err[30] > err[100]
    assert err[30] < 0.01 * robot.length


def test_gravity_is_opt_in(robot):
    p = [1.3e5, 0.0, 0.0]
    plain = PneumaticModel(robot).forward(p)
    heavy = PneumaticModel(robot, gravity=True).forward(p)
    assert np.linalg.norm(heavy.tip_position - plain.tip_position) > 1e-4
    assert heavy.info["base_force"] == pytest.approx(np.array(robot.gravity) * PneumaticModel(robot).sc.mass_per_length
                                                     * robot.length)


def test_hyperelastic_law_rejects_pressure_past_threshold(robot):
    m = PneumaticModel(robot, law="gent-nr")
    m.forward([0.3e5, 0.0, 0.0])
    with pytest.raises(LawRangeError, match="threshold"):
        m.forward([1.0e5, 0.0, 0.0])


# ---- model interface --------------------------------------------------------------------------

def test_registry_and_interface(robot):
    m = get_model("pneumatic", robot)
    assert m.actuation == "pressure" and m.unit == "Pa"
    lo, hi = m.actuator_bounds()
    assert np.all(lo == 0) and np.all(hi == 1.5e5)
    assert set(m.parameters()) == {"youngs_modulus", "poisson_ratio"}
    shape = m.forward([0.5e5, 0, 0])
    assert shape.positions.shape == (101, 3) and shape.forces.shape == (101, 3) and shape.moments.shape == (101, 3)
    with pytest.raises(ModelInputError, match="applies to robots of kind"):
        get_model("pneumatic", load_robot("seed001-tdcr"))


def test_params_change_stiffness_without_rebuilding(model):
    p = [1.0e5, 0, 0]
    soft = model.forward(p, params={"youngs_modulus": 100e3}).tip_position
    stiff = model.forward(p, params={"youngs_modulus": 160e3}).tip_position
    assert abs(soft[0]) > abs(stiff[0])
    with pytest.raises(ModelInputError, match="youngs_modulus.*allowed range"):
        model.forward(p, params={"youngs_modulus": -1.0})
    with pytest.raises(ModelInputError, match="unknown parameter"):
        model.forward(p, params={"density": 1.0})


def test_input_errors_are_one_line(model):
    with pytest.raises(ModelInputError, match=r"chamber1 is 200000 Pa, allowed range is \[0, 150000\] Pa"):
        model.forward([2e5, 0, 0])
    with pytest.raises(ModelInputError, match="expected 3 pressure values"):
        model.forward([1e5, 0])
    with pytest.raises(ModelInputError, match="outside the body"):
        model.forward([0, 0, 0], loads=Loads.tip(0.1, (1.0, 0, 0)))


@settings(max_examples=12, deadline=None)
@given(st.lists(st.floats(0.0, 1.5e5), min_size=3, max_size=3))
def test_inverse_round_trip(pressures):
    m = PneumaticModel(load_robot("seed003-stiff-flop"))
    target = m.forward(pressures).tip_position
    res = m.inverse(TipTarget(target))
    assert res.status == "ok", res.message
    assert res.tip_error < 1e-6
    lo, hi = m.actuator_bounds()
    assert np.all(res.actuation >= lo) and np.all(res.actuation <= hi)


def test_inverse_reports_unreachable(model):
    res = model.inverse(TipTarget([0.05, 0.0, 0.0]))
    assert res.status == "unreachable"
    assert res.tip_error > 0.01 and "mm and" in res.message and "from the closest tip" in res.message
    lo, hi = model.actuator_bounds()
    assert np.all(res.actuation >= lo) and np.all(res.actuation <= hi)


def test_inverse_with_a_load_and_free_axis(model):
    loads = Loads.tip(model.length, (0.2, 0.0, 0.0))
    u = np.array([0.0, 0.9e5, 0.5e5])
    target = model.forward(u, loads=loads).tip_position
    res = model.inverse(TipTarget(target, free_axes=(2,)), loads=loads)
    assert res.status == "ok"
    np.testing.assert_allclose(res.shape.tip_position[:2], target[:2], atol=1e-6)


# ---- description ---------------------------------------------------------------------------------

def test_description_rejects_chamber_inside_the_lumen():
    data = parse_toml(resolve("seed003-stiff-flop"))
    data["chambers"][0]["radial_position"] = 0.007
    with pytest.raises(DescriptionError, match=r"chambers\[0\].*central lumen"):
        load_dict(data)


def test_description_rejects_unknown_law():
    data = parse_toml(resolve("seed003-stiff-flop"))
    data["material"]["law"] = "mooney"
    with pytest.raises(DescriptionError, match="material.law"):
        load_dict(data)


def test_inverse_tip_direction_only(model):
    u = np.array([1.0e5, 0.0, 0.2e5])
    tangent = model.forward(u).tip_tangent
    res = model.inverse(TipTarget(np.zeros(3), free_axes=(0, 1, 2), direction=tangent))
    assert res.status == "ok", res.message
    assert np.degrees(np.arccos(np.clip(res.shape.tip_tangent @ tangent, -1, 1))) < 1e-3


def test_threads_sharing_a_kernel_get_their_own_answers(robot):
    from concurrent.futures import ThreadPoolExecutor
    m = PneumaticModel(robot)
    inputs = [np.array([k * 1.0e4, 0.0, (14 - k) * 1.0e4]) for k in range(15)]
    serial = [m.forward(u, loads=Loads.tip(m.length, (0.1, 0.0, 0.0))).tip_position for u in inputs]
    with ThreadPoolExecutor(4) as pool:
        threaded = list(pool.map(lambda u: PneumaticModel(robot).forward(
            u, loads=Loads.tip(m.length, (0.1, 0.0, 0.0))).tip_position, inputs))
    np.testing.assert_allclose(np.array(threaded), np.array(serial), atol=1e-12)
