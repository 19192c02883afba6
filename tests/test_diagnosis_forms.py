"""The effect forms of issue 14 (part D): creep through a spectrum of time constants, a viscous
drive, the stacked sequence operators they run on, and the command-speed spread that rates a
protocol for rate-dependent effects. Fast: no diagnosis runs here."""

from __future__ import annotations

import numpy as np
import pytest

from planner.validation.independent_generator import DT, viscous_drive
from robots.effects import get_effect, low_pass, play
from robots.effects.base import ModelState, SampleContext
from robots.effects.creep import spectrum


def _ctx(u: np.ndarray, t: np.ndarray, starts=(0,)) -> SampleContext:
    N, n = u.shape
    return SampleContext("displacement", u, t, np.array(starts), np.zeros(n), np.full(n, 0.005), 0.2)


def _ramp_hold(speed: float, n_ramp: int, n_hold: int) -> tuple[np.ndarray, np.ndarray]:
    t = DT * np.arange(n_ramp + n_hold)
    u = np.minimum(t, DT * (n_ramp - 1)) * speed
    return u[:, None], t


def test_stacked_operators_equal_one_call_each():
    rng = np.random.default_rng(3)
    u = np.cumsum(rng.normal(size=(120, 2)), axis=0)
    t = np.arange(120, dtype=float)
    starts = np.array([0, 37, 80])
    taus = np.array([0.5, 4.0, 20.0])
    stacked = low_pass(u[:, None], t, taus[:, None], starts, 0.0)
    for k, tau in enumerate(taus):
        assert np.allclose(stacked[:, k], low_pass(u, t, tau, starts, np.zeros(2)), atol=1e-12)
    w = np.array([0.3, 1.0])[:, None]
    bands = play(u[:, None] - w, u[:, None] + w, starts, np.zeros(2))
    for k in range(2):
        assert np.array_equal(bands[:, k], play(u - w[k], u + w[k], starts, np.zeros(2)))


def test_creep_spectrum_is_the_mean_of_its_exponentials_and_reduces_to_one():
    u, t = _ramp_hold(0.001, 5, 60)
    ctx, st = _ctx(u, t), ModelState.zeros(len(u), 1)
    e = get_effect("creep")
    single = e.input(u, ctx, {"amplitude": 0.2, "tau": 2.0, "breadth": 0.0}, st)
    assert np.allclose(single, e.input(u, ctx, {"amplitude": 0.2, "tau": 2.0}, st))
    broad = e.input(u, ctx, {"amplitude": 0.2, "tau": 2.0, "breadth": 1.0}, st)
    lags = [low_pass(u, t, tau, ctx.starts, np.zeros(1)) for tau in spectrum(2.0, 1.0)]
    assert np.allclose(broad, u + 0.2 * np.mean(lags, axis=0))
    # a broad spectrum starts faster and ends slower than the single exponential of its centre
    hold = slice(5, None)
    assert broad[6, 0] > single[6, 0] and broad[-1, 0] < single[-1, 0]
    assert np.all(np.diff(broad[hold, 0]) > 0)


def test_drive_damping_trails_while_moving_and_catches_up_from_behind():
    speed, tau = 0.001, 1.0
    u, t = _ramp_hold(speed, 20, 40)
    e = get_effect("drive_damping")
    ctx, st = _ctx(u, t), ModelState.zeros(len(u), 1)
    assert np.array_equal(e.input(u, ctx, {"tau": 0.0}, st), u)
    y = e.input(u, ctx, {"tau": tau}, st)[:, 0]
    assert u[19, 0] - y[19] == pytest.approx(tau * speed, rel=0.02)      # steady lag: tau x speed
    assert np.all(y <= u[:, 0] + 1e-15) and np.all(np.diff(y[19:]) >= 0)   # from behind, never beyond
    assert y[-1] == pytest.approx(u[-1, 0], abs=1e-3 * tau * speed)
    # the generator's own form (implicit Euler on sub-steps) agrees with the library's exact ramp
    assert np.max(np.abs(viscous_drive(u, tau)[:, 0] - y)) < 0.1 * tau * speed


def test_speed_spread_tells_one_speed_from_several():
    from planner.diagnosis.context import speed_spread

    one, t1 = _ramp_hold(0.001, 30, 0)
    fast, t2 = _ramp_hold(0.003, 30, 0)
    both, t = np.vstack([one, fast]), np.r_[t1, t2 + t1[-1] + 5.0]
    single = speed_spread(_ctx(one, t1))
    spread = speed_spread(_ctx(both, t, starts=(0, 30)))
    assert single == pytest.approx(1.0, rel=1e-6) and spread == pytest.approx(3.0, rel=1e-6)
    e = get_effect("drive_damping")
    assert e.excitation(None, {"speed_spread": spread})[0] == 1.0
    assert e.excitation(None, {"speed_spread": single})[0] == 0.5
