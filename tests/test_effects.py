"""The effect library (robots/effects): names, parameters, switched-off = identity, and the
physics of each port checked against independent calculations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robots.effects import EFFECTS, effect_names, get_effect, low_pass, motion_direction, play
from robots.effects.base import ModelState, SampleContext
from robots.errors import ModelInputError

NAMES = ["gravity", "tendon_friction", "tendon_elasticity", "axial_compression", "backlash", "creep", "drive_damping",
         "calibration_offset", "hyperelastic"]


def ctx_for(u: np.ndarray, actuation: str = "displacement", t: np.ndarray | None = None, starts=(0,),
            gravity: np.ndarray | None = None) -> SampleContext:
    N, n = u.shape
    return SampleContext(actuation, u, np.arange(N, dtype=float) if t is None else t, np.array(starts), np.zeros(n),
                         np.full(n, max(float(np.abs(u).max()), 1e-3)), 0.2,
                         section_of=np.array([0] * (n // 2) + [1] * (n - n // 2)), n_sections=2,
                         tendon_end=np.array([0.1] * (n // 2) + [0.2] * (n - n // 2)),
                         section_ends=np.array([0.1, 0.2]),
                         gravity=gravity, gravity_known=gravity is not None)


def test_library_names_and_parameter_counts():
    assert effect_names() == NAMES
    u = np.linspace(0, 0.005, 20)[:, None] * np.ones((1, 4))
    for name in NAMES:
        e = get_effect(name)
        for actuation in e.actuations:
            specs = e.parameters(ctx_for(u, actuation, gravity=np.tile([0, -9.81, 0], (20, 1))))
            assert 1 <= len(specs) <= 3, name
            for spec in specs.values():
                assert spec.lower <= spec.nominal <= spec.upper, (name, spec)
    with pytest.raises(ModelInputError, match="unknown effect 'nope'"):
        get_effect("nope")


def test_switched_off_effects_change_nothing():
    rng = np.random.default_rng(0)
    u = np.cumsum(rng.normal(0, 5e-4, (50, 4)), axis=0)
    state = ModelState(np.abs(rng.normal(5, 1, (50, 4))), np.abs(rng.normal(1e-3, 1e-4, (50, 4))),
                       np.abs(rng.normal(0.3, 0.1, (50, 4))))
    for name in NAMES:
        e = get_effect(name)
        for actuation in e.actuations:
            ctx = ctx_for(u, actuation)
            p = e.nominal(ctx)
            assert np.allclose(e.input(u, ctx, p, state), u), name
            C = e.output(ctx, p, state, [0.1, 0.2])
            assert np.allclose(C, np.eye(2)), name


def test_play_operator_is_a_dead_band():
    x = np.r_[np.linspace(0, 1, 11), np.linspace(1, 0, 11)[1:]][:, None]
    w = 0.1
    y = play(x - w, x + w, np.array([0]), np.zeros(1))[:, 0]
    assert np.allclose(y[:11], np.maximum(x[:11, 0] - w, 0.0))        # lags by w while rising
    assert np.allclose(y[11:13], 0.9)                                  # sticks for 2 w after the reversal
    assert np.allclose(y[13:], x[13:, 0] + w)                           # then lags the other way


def test_low_pass_matches_the_exact_solution_of_a_ramp():
    tau = 2.0
    t = np.linspace(0, 10, 41)
    u = 0.3 * t
    y = low_pass(u[:, None], t, tau, np.array([0]), np.zeros(1))[:, 0]
    exact = 0.3 * (t - tau * (1 - np.exp(-t / tau)))
    assert np.max(np.abs(y - exact)) < 1e-12


def test_motion_direction_keeps_memory_through_holds():
    u = np.array([0, 1, 2, 2, 2, 1, 1, 2], dtype=float)[:, None]
    d = motion_direction(u, np.array([0]), np.zeros(1), np.array([1e-9]))[:, 0]
    assert d.tolist() == [0, 1, 1, 1, 1, -1, -1, 1]


def test_backlash_width_and_spread():
    x = np.r_[np.linspace(0, 0.004, 21), np.linspace(0.004, 0, 21)[1:]][:, None]
    e = get_effect("backlash")
    ctx = ctx_for(x)
    z = ModelState.zeros(len(x), 1)
    sharp = e.input(x, ctx, {"width": 5e-4, "spread": 0.0}, z)
    assert sharp[20, 0] == pytest.approx(0.004 - 5e-4)
    soft = e.input(x, ctx, {"width": 5e-4, "spread": 0.8}, z)
    # same mean lag far from the reversal, rounded corner right after it
    assert soft[20, 0] == pytest.approx(sharp[20, 0], abs=1e-12)
    assert soft[22, 0] < sharp[22, 0]


def test_friction_lowers_the_command_while_pulling_and_raises_it_while_releasing():
    x = np.r_[np.linspace(0, 0.006, 13), np.linspace(0.006, 0, 13)[1:]][:, None]
    e = get_effect("tendon_friction")
    stretch = 0.5 * x
    state = ModelState(stretch * 3000, stretch, np.full_like(x, 0.5))
    y = e.input(x, ctx_for(x), {"mu": 0.2, "mu_base": 0.1, "spread": 0.0}, state)
    m = 0.1 + 0.2 * 0.5
    assert y[12, 0] == pytest.approx(0.006 - (math.exp(m) - 1) * 0.003)      # pulled: drive also stretches
    assert y[20, 0] == pytest.approx(x[20, 0] + (1 - math.exp(-m)) * stretch[20, 0])
    # under tension control the band is on the tension itself: T e^-m while pulling
    T = np.linspace(0.2, 5.0, 10)[:, None]
    yt = e.input(T, ctx_for(T, "tension"), {"mu": 0.0, "mu_base": 0.3, "spread": 0.0}, ModelState.zeros(10, 1))
    assert np.allclose(yt[1:, 0], T[1:, 0] * math.exp(-0.3))


def test_creep_drifts_toward_a_larger_response_during_a_hold():
    t = np.arange(30, dtype=float)
    u = np.where(t >= 2, 0.004, 0.0)[:, None]
    e = get_effect("creep")
    y = e.input(u, ctx_for(u, t=t), {"amplitude": 0.2, "tau": 3.0}, ModelState.zeros(30, 1))[:, 0]
    held = y[3:]
    assert np.all(np.diff(held) > 0) and held[-1] == pytest.approx(0.004 * 1.2, rel=1e-3)


def test_calibration_offset_groups_by_section():
    u = np.zeros((3, 4))
    e = get_effect("calibration_offset")
    ctx = ctx_for(u)
    assert list(e.parameters(ctx)) == ["offset_1", "offset_2"]
    y = e.input(u, ctx, {"offset_1": -1e-3, "offset_2": 2e-3}, ModelState.zeros(3, 4))
    assert np.allclose(y[0], [-1e-3, -1e-3, 2e-3, 2e-3])


def test_gravity_scale_uses_the_mount_direction():
    g = np.tile([0.0, -9.81, 0.0], (4, 1))
    e = get_effect("gravity")
    ctx = ctx_for(np.zeros((4, 2)), gravity=g)
    value, d = e.model(ctx, {"weight_scale": 0.5})["gravity"]
    assert np.allclose(value, 0.5 * g) and np.allclose(d[..., 0], g)
    free = ctx_for(np.zeros((4, 2)))
    assert list(e.parameters(free)) == ["gx", "gy", "gz"]


def test_compression_map_is_the_exact_scaled_arcs():
    """With the bend angles unchanged, shortening section k by strain e_k maps the stations of a
    two-arc backbone exactly: compare with the arcs drawn at the shortened lengths."""
    from robots.models.constant_curvature import Arc, backbone_from_arcs

    arcs = [(0.4, 0.1), (-0.2, 0.5)]
    lengths = np.array([0.1, 0.1])
    stations = [0.05, 0.1, 0.2]
    eps = np.array([0.03, 0.01])

    def positions(scale):
        shape = backbone_from_arcs([Arc(bx, by, L * s) for (bx, by), L, s in zip(arcs, lengths, scale)], 200)
        ends = np.cumsum(lengths * scale)
        # station s in section k sits at the same fraction of the shortened section
        out = []
        for s in stations:
            k = 0 if s <= 0.1 + 1e-12 else 1
            start = 0.0 if k == 0 else ends[0]
            frac = (s - (0.0 if k == 0 else 0.1)) / 0.1
            out.append(shape.position_at(start + frac * lengths[k] * scale[k])[0])
        return np.array(out)

    P = positions(np.ones(2))
    e = get_effect("axial_compression")
    u = np.zeros((1, 2))
    ctx = ctx_for(u)
    ctx.section_of = np.array([0, 1])
    # tension crossing section 1 is T0 + T1, section 2 only T1
    T = np.array([[eps[0] / 1e-3 - eps[1] / 1e-3, eps[1] / 1e-3]])
    state = ModelState(T, T / 3000, np.zeros_like(T))
    C = e.output(ctx, {"strain_per_newton": 1e-3}, state, stations)[0]
    assert np.max(np.abs(C @ P - positions(1 - eps))) < 2e-6
    # under displacement control the tendons lose the shortening of the sections they cross
    y = e.input(u, ctx, {"strain_per_newton": 1e-3}, state)
    assert np.allclose(y[0], [-eps[0] * 0.1, -(eps[0] + eps[1]) * 0.1])


def test_applicability_by_actuation():
    u = np.zeros((3, 2))
    assert get_effect("backlash").applicable(ctx_for(u, "tension")) is None      # a drive's dead band in N
    assert get_effect("backlash").parameters(ctx_for(u, "tension"))["width"].unit == "N"
    assert get_effect("tendon_elasticity").applicable(ctx_for(u, "tension"))
    assert get_effect("hyperelastic").applicable(ctx_for(u, "displacement"))
    assert get_effect("hyperelastic").applicable(ctx_for(u, "pressure")) is None
    assert set(EFFECTS) == set(NAMES)
