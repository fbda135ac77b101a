"""Scene families: determinism, validity, margins, graspable-size parts; convex pieces; meshes."""
import math

import numpy as np
import pytest
import trimesh

from tectum.sim import scenes
from tectum.raster import check_polygon, polygon_area

N = 12  # scenes per family: enough to hit every branch of the generators, fast
AREA_TOL = 1e-6


def _width_across(poly):
    """Least width of a convex polygon over its edge directions (rotating calipers)."""
    hull = poly
    best = math.inf
    for k in range(len(hull)):
        e = hull[(k + 1) % len(hull)] - hull[k]
        n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
        proj = hull @ n
        best = min(best, proj.max() - proj.min())
    return best


@pytest.mark.parametrize("family", sorted(scenes.FAMILIES))
def test_family_is_deterministic_valid_and_inside(family):
    a = scenes.generate(family, N, seed=3)
    b = scenes.generate(family, N, seed=3)
    c = scenes.generate(family, N, seed=4)
    assert all(np.array_equal(x.retina, y.retina) for x, y in zip(a, b))
    assert not all(np.array_equal(x.retina, y.retina) for x, y in zip(a, c))
    h, w = 50, 50
    for s in a:
        assert s.family == family and s.retina.shape == (h, w)
        for p in s.polygons:
            check_polygon(p)
            assert p.min() >= scenes.MARGIN - 1e-9
            assert p[:, 0].max() <= w - scenes.MARGIN + 1e-9 and p[:, 1].max() <= h - scenes.MARGIN + 1e-9
        area = sum(polygon_area(p) for p in s.polygons)
        assert abs(area - s.retina.sum()) < AREA_TOL * max(1.0, area)
        for i, p in enumerate(s.polygons):
            for q in s.polygons[i + 1:]:
                assert scenes.polygon_distance(p, q) >= scenes.CLEARANCE - 1e-9


@pytest.mark.parametrize("family", scenes.GRASPABLE)
def test_graspable_families_have_a_part_narrower_than_the_opening(family):
    for s in scenes.generate(family, N, seed=5):
        pieces = [q for p in s.polygons for q in scenes.convex_pieces(p)]
        assert min(_width_across(q) for q in pieces) <= 4.0 + 1e-9


def test_too_wide_has_no_part_narrower_than_seven():
    for s in scenes.generate("too_wide", N, seed=6):
        assert _width_across(s.polygons[0]) >= 7.0


def test_multi_object_counts():
    assert all(len(s.polygons) == 2 for s in scenes.generate("two", N))
    assert all(len(s.polygons) == 3 for s in scenes.generate("three", N))


@pytest.mark.parametrize("family", ["L", "T", "cross", "lobed_blob", "lumpy", "small_blob"])
def test_convex_pieces_tile_the_polygon(family):
    for s in scenes.generate(family, N, seed=7):
        for p in s.polygons:
            pieces = scenes.convex_pieces(p)
            assert abs(sum(polygon_area(q) for q in pieces) - polygon_area(p)) < 1e-9 * polygon_area(p) + 1e-12
            for q in pieces:
                check_polygon(q)
                d = np.roll(q, -1, 0) - q
                assert np.all(d[:, 0] * np.roll(d, -1, 0)[:, 1] - d[:, 1] * np.roll(d, -1, 0)[:, 0] >= -1e-9)


def test_unknown_family_and_misfit_raise():
    with pytest.raises(ValueError, match="unknown family"):
        scenes.make_scene("blob", np.random.default_rng(0))
    with pytest.raises(ValueError, match="does not fit"):
        scenes.make_scene("bar", np.random.default_rng(0), shape=(16, 16))


def test_from_mesh_box_rests_on_its_largest_face():
    s = scenes.from_mesh(trimesh.creation.box(extents=[8.0, 3.0, 2.0]))
    assert len(s.polygons) == 1
    assert abs(s.retina.sum() - 24.0) < 0.5  # 8 x 3 footprint, traced on a 1/8 grid
    c = s.polygons[0].mean(0)
    assert np.allclose(c, [25.0, 25.0], atol=0.2)


def test_from_mesh_cylinder_lying_or_standing_and_cell_size():
    cyl = trimesh.creation.cylinder(radius=0.02, height=0.01, sections=48)  # metres: a 4 cm puck
    s = scenes.from_mesh(cyl, cell_size=0.01)
    assert abs(s.retina.sum() - math.pi * 2.0 ** 2) < 0.4
