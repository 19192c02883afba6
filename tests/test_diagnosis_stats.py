"""The withheld-effect statistics of issue 10 over many generated cases (slow: ~20-30 min on two
shared cores). Same numbers as `crp validate diagnosis --json`."""

from __future__ import annotations

import pytest

from planner.validation import diagnosis_generator as G


@pytest.mark.slow
def test_withheld_effect_statistics(tmp_path):
    s = G.run_statistics(tmp_path)
    table = "\n".join(f"{r['case']:40s} truth {r['truth']} found {r['found']} {r['verdict']} "
                      f"after/floor {r['after_over_floor']:.2f}" for r in s["cases"])
    assert s["single_right_pct"] >= 90, table
    assert s["pair_exact_pct"] >= 75, table
    assert s["none_claims"] == 0, table
    assert s["outside_confident_wrong"] == 0, table
    assert s["worst_after_over_floor"] <= 1.5, table
    assert s["poor_reported_no_gap"] == 0, table
