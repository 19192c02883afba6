"""`crp validate diagnosis` in full: the issue-14 targets on the test seeds of both generators
(slow: 68 recordings, about an hour on two shared cores). A target the diagnosis is known to miss
is xfail(strict=True) with the reason, so it turns red when it starts to pass."""

from __future__ import annotations

import pytest

from planner.validation.suites import diagnosis as suite

MISSED = {   # (generator, row prefix) -> why it is expected to fail today
    ("independent", "single hidden effect"): "issue 14: 79 % on the withheld benchmark (tension dead band, "
                                             "undeclared tendon stiffness, creep taken for tracker lag)",
    ("independent", "two hidden effects"): "issue 14: compression + creep reported as compression alone",
    ("independent", "right effects named"): "issue 14: the constant-curvature kernel and the effect forms leave "
                                            "3-13 x the floor",
    ("independent", "ambiguity sets"): "issue 14: the report gives no ambiguous_with sets yet",
    ("disk", "ambiguity sets"): "issue 14: the report gives no ambiguous_with sets yet",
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
