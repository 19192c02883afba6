"""Peer parity with the C++ models of Rao et al. 2021 (``crp validate tdcr-modeling``): every
case asserts the suite's own target; the one knowingly missed case is a strict xfail."""

import numpy as np
import pytest

from planner.validation.suites import tdcr_modeling as suite
from robots.description import load_robot


def _params():
    out = []
    for name in suite.CASES:
        for model in ("cosserat", "prbm", "cc"):
            if model == "cc" and name.startswith(("f1", "l1")):
                continue            # CC is compared only where it is exact: no external load
            marks = ()
            if (model, name) in suite.KNOWN_MISSES:
                marks = (pytest.mark.xfail(strict=True, reason=suite.KNOWN_MISSES[(model, name)]),)
            out.append(pytest.param(name, model, marks=marks, id=f"{model}-{name}"))
    return out


@pytest.fixture(scope="module")
def results():
    if not suite.data_dir().is_dir():
        pytest.skip(f"reference data not found at {suite.data_dir()}")
    return suite.evaluate()


@pytest.mark.parametrize("name, model", _params())
def test_peer_case_within_target(results, name, model):
    r = results[name][model]
    assert r["tip_pct"] <= suite.TARGET[model], r
    assert r.get("backbone_max_pct", 0.0) <= suite.TARGET[model], r


def test_description_matches_the_peer_robot():
    robot = load_robot("rao2021-tdcr")
    assert robot.length == pytest.approx(0.4)
    assert robot.section_ends == pytest.approx([0.2, 0.4]) or list(robot.section_ends) == pytest.approx([0.2, 0.4])
    assert robot.backbone.shear_modulus == pytest.approx(54e9 / 2.6)
    angles = np.degrees([t.angle for t in robot.tendons])
    assert np.allclose(np.mod(angles, 360), [90, 330, 210, 90, 330, 210])
    assert all(t.offset == pytest.approx(0.01) for t in robot.tendons)


def test_reader_reads_every_peer_file(shared):
    for fc, fp in suite.CASES.values():
        for f in (fc, fp):
            ref = suite.read_peer(suite.data_dir() / f)
            assert ref["tensions"].shape == (6,)
            assert ref["frames"].shape[0] in (1, 21)
            assert np.allclose(ref["frames"][0][:3, :3] if ref["frames"].shape[0] == 21 else np.eye(3), np.eye(3))
