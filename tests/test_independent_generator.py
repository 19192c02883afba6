"""The independent withheld-effect generator (planner/validation/independent_generator.py) and the
statistics of `crp validate diagnosis`: effect forms, rig nuisance, seeds and roles (fast: the
diagnosis itself runs in tests/test_diagnosis_stats.py, slow)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from planner.datasets import read_dataset
from planner.validation import diagnosis_generator as disk
from planner.validation import independent_generator as I
from planner.validation.suites import diagnosis as suite


def test_soft_play_has_a_rounded_engagement_not_a_sharp_corner():
    x = np.concatenate([np.linspace(0, 2e-3, 41), np.linspace(2e-3, 0, 41)[1:]])[:, None]
    y = I.soft_play(x, np.array([5e-4]))[:, 0]
    assert 2.5e-4 < 2e-3 - y[40] < 5e-4                      # the input leads by over half the width when loading
    slope = np.diff(y) / np.diff(x[:, 0])
    after_reversal = slope[40:52]
    assert 0.05 < np.max(after_reversal[after_reversal < 0.95]) < 0.95   # partial gain: a soft mesh


def test_dahl_band_grows_with_load():
    def band(top: float) -> float:
        v = np.concatenate([np.linspace(0, top, 60), np.linspace(top, 0, 60)[1:]])[:, None]
        F = I.dahl(v, mu=0.15, floor=0.05)[:, 0]
        return F[59] - F[-1]

    assert band(6.0) > 2.5 * band(1.5)


def test_hardening_stretch_inverts_its_law():
    T = np.array([0.0, 1.0, 10.0])
    x = I.hardening_stretch(T, np.full(3, 2000.0), 2e-3)
    assert np.allclose(2000.0 * x * (1 + x / 2e-3), T)
    assert np.allclose(I.hardening_stretch(T, np.full(3, 2000.0), None), T / 2000.0)


def test_ar1_noise_is_coloured_with_the_marginal_sigma():
    e = I.ar1(np.random.default_rng(0), (20000, 3), 1e-4, 0.8)
    assert np.std(e) == pytest.approx(1e-4, rel=0.05)
    assert np.corrcoef(e[1:, 0], e[:-1, 0])[0, 1] == pytest.approx(0.8, abs=0.03)


def test_seeds_and_roles():
    for mod in (disk, I):
        test, tuning = mod.case_set("test"), mod.case_set("tuning")
        assert {c.role for c in test} == {"test"} and {c.role for c in tuning} == {"tuning"}
        assert not {c.seed for c in test} & {c.seed for c in tuning}
        assert len({c.seed for c in test}) == len(test)
    assert len(suite.recordings()) >= 60
    quick = suite.recordings(quick=True)
    assert {g for g, _ in quick} == set(suite.GENERATORS) and len(quick) <= 8


def test_every_effect_of_both_modes_appears_in_both():
    cases = I.case_set("test")
    for e in I.EFFECTS:
        modes = {c.actuation for c in cases if c.effects == (e,)}
        assert modes == ({"displacement"} if e == "tendon_elasticity" else {"tension", "displacement"}), e


@pytest.mark.parametrize("actuation", ["tension", "displacement"])
def test_recording_has_the_rig_nuisance(tmp_path, monkeypatch, actuation):
    trials = I.protocol()
    monkeypatch.setattr(I, "protocol", lambda: [trials[0], trials[-1]])     # two trials: seconds
    c = I.Case("t", ("backlash",), actuation, seed=5, role="test")
    ds = read_dataset(I.simulate(c, tmp_path / "rec"))
    assert ds.meta.actuation == actuation and "seed 5 (test)" in ds.meta.source
    tip = ds.markers["tip"]
    assert 0 < np.isnan(tip[:, 0]).mean() < 0.15                           # dropped markers are empty cells
    assert 0.1 <= c.info["lag_samples"] <= 0.5
    assert np.nanmax(np.ptp(np.nan_to_num(tip, nan=np.nanmean(tip)), axis=0)) > 5e-3    # it bends
    assert c.noise_floor_m == pytest.approx(I.NOISE * math.sqrt(3))


def _row(truth, found, confident=(), generator="independent", role="test", after=1.0, **extra):
    row = {"generator": generator, "role": role, "truth": sorted(truth), "found": sorted(found),
           "confident": sorted(confident), "ambiguity_sets": [], "protocol": "rich", "coverage": "good",
           "not_excited": [], "after_over_floor": after, "floor_m": 1e-4}
    row.update(extra)
    return row


def test_statistics_count_tentative_wrong_names_and_test_rows_only():
    rows = [_row(["tether"], ["creep"]), _row(["drift"], []), _row(["backlash"], ["backlash"], after=1.2),
            _row(["creep"], ["creep", "gravity"]), _row(["creep"], [], role="tuning"),
            _row([], ["gravity"]), _row(["gravity"], ["gravity"], ambiguity_sets=[["gravity", "creep"]], after=3.0)]
    s = suite.statistics(rows)
    assert s["outside_clean_pct"] == 50.0                   # the tentative 'creep' on the tether counts
    assert s["counts"]["single"] == 3                       # the tuning row is left out
    assert s["single_exact_pct"] == pytest.approx(200 / 3)
    assert s["none_claims"] == 1
    assert s["right_within_pct"] == 50.0
    assert s["ambiguity_truth_in_set_pct"] == 100.0
    empty = suite.statistics([_row(["creep"], ["creep"])])
    assert empty["ambiguity_truth_in_set_pct"] is None                    # none given: null, and the row fails
    rows = suite.target_rows("independent", empty)
    json.dumps(rows, allow_nan=False)
    assert not [r for r in rows if r["name"].startswith("[independent] ambiguity")][0]["pass"]


def test_weak_protocol_is_judged_from_the_signature():
    shown = _row(["backlash"], [], protocol="weak", signature_m=1e-3, coverage="poor")
    hidden = _row(["creep"], [], protocol="weak", signature_m=1e-5, coverage="poor")
    hidden_unsaid = _row(["creep"], [], protocol="weak", signature_m=1e-5, coverage="good")
    assert suite.statistics([shown, hidden, hidden_unsaid])["weak_disagreements"] == 2


def test_a_held_command_gives_a_still_robot(tmp_path, monkeypatch):
    """The rod is solved at every bend of the drive output: no interpolation error at the knots."""
    hold = [t for t in I.protocol() if t[1] == "hold"][0]
    monkeypatch.setattr(I, "protocol", lambda: [hold])
    ds = read_dataset(I.simulate(I.Case("h", (), "displacement", seed=3, noise=0.0), tmp_path / "rec"))
    held = np.all(ds.act == ds.act[len(ds.act) // 2], axis=1)
    held[1:] &= held[:-1]                          # the first held sample still sees the ramp (tracker lag)
    assert held.sum() > 20
    assert np.nanmax(np.nanstd(ds.markers["tip"][held], axis=0)) < 2e-5
