"""Refactors keep behaviour: the plans of tests/golden/plans.json (recorded on the code before the
issue-13 redesign, see tests/golden_snapshot.py) come out the same.

Per-channel sums are compared to 1e-8 relative (a changed solve path, warm start or constraint moves
them far more); the checksum, which hashes every sample, is compared too, but a different CPU or
BLAS build can move the last bits, so on a checksum-only mismatch the test says so and skips
rather than fails."""

from __future__ import annotations

import json

import numpy as np
import pytest

from golden_snapshot import GOLDEN, REQUESTS, plan_one

RECORDED = json.loads(GOLDEN.read_text())


@pytest.mark.parametrize("name,request_", REQUESTS, ids=[n for n, _ in REQUESTS])
def test_plan_unchanged(name, request_):
    want = RECORDED[name]
    got = plan_one(request_)
    assert got["samples"] == want["samples"]
    assert got["duration"] == pytest.approx(want["duration"], rel=1e-9)
    for key, values in want["sums"].items():
        np.testing.assert_allclose(got["sums"][key], values, rtol=1e-8, atol=1e-10, err_msg=f"{name}: {key}")
    if got["checksum"] != want["checksum"]:
        pytest.skip(f"{name}: sums agree to 1e-8 but the checksum differs (last-bit differences of this CPU/BLAS)")
