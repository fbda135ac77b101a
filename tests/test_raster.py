"""The rasteriser: exact areas against polygon areas and fine supersampling; bad polygons raise."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from matplotlib.path import Path

from tectum import raster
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


def _simple_by_loop(v):
    """Oracle: every pair of non-adjacent edges, one at a time, by the textbook orientation test."""
    def orient(a, b, c):
        cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        scale = max(abs(b[0] - a[0]) + abs(b[1] - a[1]), abs(c[0] - a[0]) + abs(c[1] - a[1]), 1e-300)
        return 0.0 if abs(cross) <= 1e-9 * scale * scale else math.copysign(1.0, cross)

    def on_seg(a, b, c):
        return all(min(a[k], b[k]) - 1e-9 <= c[k] <= max(a[k], b[k]) + 1e-9 for k in (0, 1))

    n = len(v)
    for a in range(n):
        for b in range(a + 2, n):
            if a == 0 and b == n - 1:
                continue
            p1, p2, q1, q2 = v[a], v[(a + 1) % n], v[b], v[(b + 1) % n]
            o1, o2, o3, o4 = orient(p1, p2, q1), orient(p1, p2, q2), orient(q1, q2, p1), orient(q1, q2, p2)
            if (o1 != o2 and o3 != o4) or (o1 == 0 and on_seg(p1, p2, q1)) or (o2 == 0 and on_seg(p1, p2, q2)) \
                    or (o3 == 0 and on_seg(q1, q2, p1)) or (o4 == 0 and on_seg(q1, q2, p2)):
                return (a, b)
    return None


def test_simplicity_check_matches_the_pairwise_loop():
    # Star polygons (simple), the same with vertices jittered or snapped to a coarse grid (many touch,
    # cross or run collinear): check_polygon accepts exactly what the loop accepts and names its pair.
    rng = np.random.default_rng(0)
    seen = {"simple": 0, "not simple": 0}
    for trial in range(300):
        n = int(rng.integers(3, 24))
        ang = np.sort(rng.uniform(0, 2 * math.pi, n))
        r = rng.uniform(1, 5, n)
        v = np.stack([10 + r * np.cos(ang), 10 + r * np.sin(ang)], 1)
        if trial % 3 == 1:
            v = v + rng.normal(0, 2.0, v.shape)
        elif trial % 3 == 2:
            v = np.round(v / 2) * 2
        if polygon_area(v) <= 0:
            continue
        want = _simple_by_loop(v)
        if want is None:
            np.testing.assert_array_equal(check_polygon(v), v)
            seen["simple"] += 1
        else:
            with pytest.raises(ValueError, match=f"edges {want[0]} and {want[1]} intersect"):
                check_polygon(v)
            seen["not simple"] += 1
    assert min(seen.values()) >= 30, seen


def test_simplicity_check_of_a_large_polygon_reads_every_block():
    # 800 vertices: more edge pairs than one block (raster._PAIRS); a crossing in the last block is found
    n = 800
    ang = 2 * math.pi * np.arange(n) / n
    v = np.stack([20 + 10 * np.cos(ang), 20 + 10 * np.sin(ang)], 1)
    assert n * (n - 3) // 2 > raster._PAIRS
    np.testing.assert_array_equal(check_polygon(v), v)
    bad = v.copy()
    bad[[n - 3, n - 2]] = bad[[n - 2, n - 3]]  # two late vertices swapped: edges n-4 and n-2 cross
    want = _simple_by_loop(bad)
    assert want is not None and want[0] > n // 2
    with pytest.raises(ValueError, match=f"edges {want[0]} and {want[1]} intersect"):
        check_polygon(bad)
