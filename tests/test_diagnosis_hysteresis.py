"""The band-versus-load feature that tells an additive dead band (backlash, a drive's) from a
capstan band (tendon_friction), and backlash declared for both actuation modes."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from planner.diagnosis.localise import band_vs_load


def test_band_vs_load_is_flat_for_a_dead_band_and_grows_for_a_capstan():
    load = np.linspace(0.05, 1.0, 40)
    prep = SimpleNamespace(magnitude=load)
    rows = np.arange(40)
    dead = band_vs_load(prep, rows, np.full(40, 1e-3))
    capstan = band_vs_load(prep, rows, 2e-3 * load)
    assert abs(dead["ratio"] - 1.0) < 1e-9
    assert capstan["ratio"] > 2.0 and capstan["high_load_m"] > capstan["low_load_m"]
    assert band_vs_load(prep, rows[:3], np.ones(3)) == {}
