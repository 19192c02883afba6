import math

import numpy as np
import pytest

from planner.errors import RequestError
from planner.paths import PRESETS, build_path, preset


def test_circle_geometry():
    path = build_path({"type": "circle", "center": [-0.04, 0.04], "radius": 0.04})
    u, pts = path.sample(50)
    d = np.hypot(pts[:, 0] + 0.04, pts[:, 1] - 0.04)
    np.testing.assert_allclose(d, 0.04, rtol=1e-4)
    assert path.free_axes == (2,) and np.all(np.isnan(pts[:, 2]))
    assert path.length == pytest.approx(2 * math.pi * 0.04, rel=1e-4)


def test_equal_arc_length_sampling():
    path = build_path({"type": "square", "corner": [0, 0], "side": 0.08})
    _, pts = path.sample(401)
    steps = np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1)
    np.testing.assert_allclose(steps, 0.32 / 400, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("name", list(PRESETS))
def test_presets_stay_in_top_left_quadrant(name):
    _, pts = preset(name).sample(200)
    assert np.all(pts[:, 0] <= 1e-12) and np.all(pts[:, 1] >= -1e-12)
    assert np.max(np.abs(pts[:, :2])) <= 0.08 + 1e-12


def test_seed001_path_lengths():
    assert preset("diagonal").length == pytest.approx(0.113, abs=5e-4)
    assert preset("horizontal").length == pytest.approx(0.08)
    assert preset("square").length == pytest.approx(0.32)


def test_3d_spline_through_waypoints():
    way = [[0, 0, 0.2], [0.01, 0.02, 0.21], [0.03, 0.01, 0.2]]
    path = build_path({"type": "spline", "points": way})
    assert path.free_axes == ()
    np.testing.assert_allclose(path.points[0], way[0])
    np.testing.assert_allclose(path.points[-1], way[-1], atol=1e-12)


@pytest.mark.parametrize("spec, field", [
    ({"type": "circle", "center": [0, 0], "radius": -1}, "path.radius"),
    ({"type": "circle", "radius": 1}, "path.center"),
    ({"type": "line", "start": [0, "a"], "end": [1, 1]}, "path.start"),
    ({"type": "zigzag"}, "path.type"),
    ({"type": "polyline", "points": [[0, 0]]}, "path.points"),
    ({"preset": "nope"}, "preset"),
])
def test_bad_paths_name_the_field(spec, field):
    with pytest.raises(RequestError, match=field.replace(".", r"\.")):
        build_path(spec)


def test_polylines_know_their_corners_and_sample_them():
    path = preset("square")
    assert path.breaks == pytest.approx((0.25, 0.5, 0.75))
    u, pts = path.sample(10)                     # 10 equally spaced + the three corners
    assert len(u) == 13 and all(np.any(np.isclose(u, b)) for b in path.breaks)
    assert preset("circle").breaks == ()
    straight = build_path({"type": "polyline", "points": [[0, 0], [0.01, 0], [0.02, 0], [0.02, 0.01]]})
    assert straight.breaks == pytest.approx((2 / 3,))   # the collinear vertex is no corner
