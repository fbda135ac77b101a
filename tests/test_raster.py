"""The rasteriser: exact areas against polygon areas and fine supersampling; bad polygons raise."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from matplotlib.path import Path

from tectum.raster import check_polygon, polygon_area, rasterise

L_SHAPE = np.array([[0, 0], [6, 0], [6, 2], [2, 2], [2, 8], [0, 8]], float)


def _rotated(poly, angle, centre):
    c, s = math.cos(angle), math.sin(angle)
    return poly @ np.array([[c, s], [-s, c]]) + np.asarray(centre)


def _supersampled(poly, shape, n=16):
    h, w = shape
    xs = (np.arange(w * n) + 0.5) / n
    ys = (np.arange(h * n) + 0.5) / n
    x, y = np.meshgrid(xs, ys)
    inside = Path(poly).contains_points(np.c_[x.ravel(), y.ravel()]).reshape(h * n, w * n)
    return inside.reshape(h, n, w, n).mean((1, 3))


@settings(max_examples=25, deadline=None)
@given(angle=st.floats(0, 2 * math.pi), cx=st.floats(15, 35), cy=st.floats(15, 35))
def test_area_is_exact_and_matches_supersampling(angle, cx, cy):
    poly = _rotated(L_SHAPE - [2, 3], angle, (cx, cy))
    r = rasterise([poly])
    assert r.sum() == pytest.approx(24.0, abs=1e-9)
    assert r.min() >= 0 and r.max() <= 1
    # A 16x16 supersample is within a boundary band of the exact area: at most ~1/16 per square.
    assert np.abs(r - _supersampled(poly, (50, 50))).max() < 0.07


def test_axis_aligned_square_hand_computed():
    r = rasterise([np.array([[10.5, 20.25], [12.0, 20.25], [12.0, 21.0], [10.5, 21.0]])])
    assert r[20, 10] == pytest.approx(0.5 * 0.75)
    assert r[20, 11] == pytest.approx(0.75)
    assert r.sum() == pytest.approx(1.5 * 0.75)


def test_clipped_at_the_retina_edge():
    r = rasterise([np.array([[-5.0, -5.0], [2.0, -5.0], [2.0, 2.0], [-5.0, 2.0]])], (10, 10))
    assert r.sum() == pytest.approx(4.0)


def test_several_polygons_add():
    a = np.array([[1.0, 1], [4, 1], [4, 3], [1, 3]])
    b = a + [10, 10]
    assert rasterise([a, b], (20, 20)).sum() == pytest.approx(12.0)


@pytest.mark.parametrize("bad, match", [
    (np.array([[0, 0], [1, 1]], float), "n >= 3"),
    (np.array([[0, 0], [0, 1], [1, 1], [1, 0]], float), "counter-clockwise"),
    (np.array([[0, 0], [2, 2], [2, 0], [0, 2]], float), "counter-clockwise|not simple"),
    (np.array([[0, 0], [4, 0], [4, 4], [1, -1], [0, 4]], float), "not simple"),
    (np.array([[0, 0], [np.nan, 0], [1, 1]], float), "non-finite"),
])
def test_bad_polygons_raise(bad, match):
    with pytest.raises(ValueError, match=match):
        rasterise([bad])


def test_overlap_raises():
    a = np.array([[1.0, 1], [4, 1], [4, 3], [1, 3]])
    with pytest.raises(ValueError, match="overlap"):
        rasterise([a, a])


def test_rotated_collinear_edges_are_simple():
    # A cross has opposite edges on one line; after rotation they must not be taken for a crossing.
    h, a = 1.0, 5.0
    cross = np.array([[h, -h], [a, -h], [a, h], [h, h], [h, a], [-h, a], [-h, h], [-a, h], [-a, -h],
                      [-h, -h], [-h, -a], [h, -a]])
    for angle in np.linspace(0, 2 * math.pi, 17):
        v = check_polygon(_rotated(cross, angle, (25, 25)))
        assert polygon_area(v) == pytest.approx(4 * (a - h) * 2 * h + 4 * h * h)
