"""`crp validate diagnosis` in full: the issue-14 targets on the test seeds of both generators
(slow: 72 recordings, hours on two shared cores under load; --jobs 2). A target the diagnosis is known to miss
is xfail(strict=True) with the reason, so it turns red when it starts to pass."""

from __future__ import annotations

import pytest

from planner.validation.suites import diagnosis as suite

MISSED = {   # (generator, row prefix) -> why it is expected to fail today (figures: the full test-seed run of
             # 2026-12-18, 72 recordings, code at 9bab501; docs/diagnosis.md)
    ("disk", "single hidden effect"): "full run: 13 / 14 (92.9 % < 95 %): creep-0 read as calibration_offset "
                                      "(3.3 x floor)",
    ("disk", "weak protocol"): "full run: 2 of 2 disagree (weak-backlash-0 named tendon_friction, 3.1 x "
                               "floor; weak-creep-0 nothing named with coverage adequate)",
    ("independent", "single hidden effect"): "full run: 19 / 30 (63 %): creep and friction (displacement), calibration "
                                             "offset (both) and compression (tension) not named; the tension dead "
                                             "band read as backlash + creep",
    ("independent", "two hidden effects"): "full run: 4 / 8 (creep missed beside every displacement effect: "
                                           "elasticity + creep read as elasticity alone, compression + creep as "
                                           "compression or nothing)",
    ("independent", "right effects named"): "full run: 2 / 23 within 1.3 x (median 2.87 x): the constant-curvature "
                                            "kernel under a Cosserat rod",
    ("independent", "ambiguity sets"): "full run: no ambiguity set given in 46 recordings (a row without sets fails)",
}


@pytest.fixture(scope="module")
def result():
    return suite.run(jobs=2)


def _rows():
    out = []
    for g in suite.GENERATORS:
        for prefix in ("single hidden effect", "two hidden effects", "no hidden effect", "effect outside the library",
                       "right effects named", "ambiguity sets", "weak protocol"):
            if prefix == "weak protocol" and g != "disk":      # only the disk generator has weak-protocol cases
                continue
            why = MISSED.get((g, prefix))
            marks = [pytest.mark.xfail(strict=True, reason=why)] if why else []
            out.append(pytest.param(g, prefix, marks=marks, id=f"{g}-{prefix.replace(' ', '_')}"))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("generator,prefix", _rows())
def test_target(result, generator, prefix):
    rows = [c for c in result["cases"] if c["name"].startswith(f"[{generator}] {prefix}")]
    table = "\n".join(f"{r['case']:44s} truth {r['truth']} found {r['found']} after/floor "
                      f"{r['after_over_floor'] if r['after_over_floor'] is None else round(r['after_over_floor'], 2)}"
                      for r in result["runs"] if r["generator"] == generator)
    assert rows and all(r["pass"] for r in rows), table
