"""Cosserat dynamics: each check against something the time stepping was not built from (the
statics, energy conservation, exact differentiation of polynomials, scipy shooting, SoRoSim)."""

import numpy as np
import pytest

from planner.validation.suites import cosserat_dynamics as checks
from robots.description import load_robot
from robots.errors import ModelInputError
from robots.models.cosserat_dynamics import CosseratDynamics, TimeScheme, warm_qp
from solvers.small_qp import equality_bounded_qp


@pytest.fixture(scope="module")
def tdcr():
    return CosseratDynamics(load_robot("seed001-tdcr"), dt=0.01)


@pytest.mark.parametrize("name, alpha, degree", [("backward-euler", 0.0, 1), ("bdf-alpha", 0.0, 2),
                                                 ("bdf-alpha", -0.5, 2), ("bdf-alpha", -0.2, 2)])
def test_scheme_differentiates_polynomials_of_its_order_exactly(name, alpha, degree):
    """y_t(i) = c0 y(i) + c1 y(i-1) + c2 y(i-2) + d1 y_t(i-1) is exact for y = t^degree."""
    c0, c1, c2, d1 = TimeScheme(name, alpha).coefficients(0.1)
    t = np.array([0.0, 0.1, 0.2]) + 0.3
    y, dy = t**degree, degree * t ** (degree - 1)
    assert c0 * y[2] + c1 * y[1] + c2 * y[0] + d1 * dy[1] == pytest.approx(dy[2], rel=1e-12, abs=1e-12)


def test_scheme_rejects_bad_choices():
    with pytest.raises(ModelInputError, match=r"alpha is 0.3, allowed range is \[-0.5, 0\]"):
        TimeScheme("bdf-alpha", 0.3)
    with pytest.raises(ModelInputError, match="time scheme 'rk4' unknown"):
        TimeScheme("rk4")


def test_held_equilibrium_stays_put():
    assert checks.hold_drift(steps=5) < 1e-9


def test_slow_ramp_ends_on_the_statics():
    result = checks.slow_ramp(ramp=2.0, hold=0.5)
    assert result["held_max_of_length"] < 1e-4


def test_undamped_energy_to_the_order_of_the_scheme():
    trap = checks._release_run("bdf-alpha", -0.5, (0.004, 0.002), 0.2, "energy")
    euler = checks._release_run("backward-euler", 0.0, (0.004, 0.002), 0.2, "energy")
    assert trap[-1] < 1e-5                      # trapezoidal: conserves to O(dt^2)
    assert trap[0] / trap[1] > 3.0
    assert euler[-1] > 1e-2                     # backward Euler: dissipates at first order
    assert 1.3 < euler[0] / euler[1] < 2.5


def test_release_converges_at_second_order():
    """A step in the loading from a rest history would cost BDF2 an O(dt) velocity error; the
    start from the released accelerations keeps it second order."""
    tips = np.array(checks._release_run("bdf-alpha", -0.2, (0.004, 0.002, 0.001), 0.05, "tip"))
    d = np.linalg.norm(np.diff(tips, axis=0), axis=1)
    assert d[0] / d[1] > 3.0


@pytest.mark.slow  # scipy shooting of one step takes 4-20 s here
def test_one_step_matches_scipy_shooting():
    assert checks.shooting_step_agreement()["tip_of_length"] < 1e-8


def test_simulate_rejects_bad_input(tdcr):
    with pytest.raises(ModelInputError, match=r"tensions: expected shape \(2, 4\)"):
        tdcr.simulate([0.0, 1.0], np.zeros((2, 3)))
    with pytest.raises(ModelInputError, match="strictly increasing"):
        tdcr.simulate([0.0, 0.0], np.full((2, 4), 0.5))
    with pytest.raises(ModelInputError, match=r"tendon_2 is 20 N, allowed range is \[0.2, 9\] N"):
        tdcr.simulate([0.0, 1.0], [[0.5, 0.5, 0.5, 0.5], [0.5, 20.0, 0.5, 0.5]])
    with pytest.raises(ModelInputError, match="not uniformly spaced"):
        tdcr.simulate([0.0, 0.1, 0.3], np.full((3, 4), 0.5))
    with pytest.raises(ModelInputError, match="dt is -1"):
        CosseratDynamics(load_robot("seed001-tdcr"), dt=-1.0)


def test_tension_step_moves_the_tip_the_right_way(tdcr):
    """Pulling tendon 2 (at +y) lifts the tip; the motion overshoots the static answer (inertia)."""
    tau0, tau1 = np.full(4, 0.2), np.array([0.2, 1.0, 0.2, 0.2])
    sim = tdcr.simulate([0.0, 0.01, 0.6], [tau0, tau1, tau1], dt=0.01)
    static = tdcr.statics.tip(tau1)
    assert sim.tips[-1, 1] > sim.tips[0, 1]
    assert np.max(sim.tips[:, 1]) > static[1]


def test_kirchhoff_variant_holds_and_moves():
    dyn = CosseratDynamics(load_robot("seed001-tdcr"), variant="kirchhoff", dt=0.01)
    tau = np.array([0.2, 1.0, 0.2, 0.2])
    sim = dyn.simulate([0.0, 0.2], [tau, tau])
    assert np.max(np.linalg.norm(sim.tips - sim.tips[0], axis=1)) < 1e-9
    assert abs(np.linalg.norm(sim.tips[0]) - 0.227) < 0.01


def test_warm_qp_matches_the_exact_qp():
    rng = np.random.default_rng(3)
    for _ in range(20):
        A = rng.normal(size=(2, 4))
        b = rng.normal(size=2) * 0.3
        h = rng.uniform(0.5, 2.0, 4)
        ref = rng.normal(size=4)
        lo, hi = -np.ones(4), np.ones(4)
        x_ref, ok_ref = equality_bounded_qp(h, ref, A, b, lo, hi)
        x, ok, fixed = warm_qp(h, ref, A, b, lo, hi, None, {})
        x2, ok2, _ = warm_qp(h, ref, A, b, lo, hi, fixed, {})       # the warm path
        assert ok == ok_ref
        if ok:
            assert np.allclose(x, x_ref, atol=1e-9) and np.allclose(x2, x_ref, atol=1e-9)


def test_sorosim_release_first_half_second(shared):
    from planner.validation.suites.sorosim_dynamics import release_errors
    for rod in ("steel", "tpu"):
        r = release_errors(rod, 1, duration=0.5)
        assert r["tip_max"] < 1.0 and r["mid_max"] < 1.0


@pytest.mark.slow
def test_release_matches_pyelastica_first_0_3_s(shared):
    """The quick suite's cross-check: the product against PyElastica (mesh-extrapolated) on a TPU
    release; ~1 min of explicit steps."""
    from planner.validation.suites.sorosim_dynamics import ELASTICA_TARGET, elastica_errors
    r = elastica_errors("tpu", 1, 0.3)
    assert r["tip_max"] <= ELASTICA_TARGET and r["mid_max"] <= ELASTICA_TARGET


@pytest.mark.slow
def test_sorosim_dynamics_full(shared):
    from planner.validation.suites.sorosim_dynamics import run
    assert run()["pass"]


@pytest.mark.slow
def test_cosserat_dynamics_suite():
    assert checks.run()["pass"]
