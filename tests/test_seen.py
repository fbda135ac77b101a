"""The hand stays inside what the retina saw (CONVENTIONS.md: what the retina does not show is unknown,
not empty): with a ``seen`` mask, and at the retina's own edge, every valid command's fingers and palm
lie on seen squares, judged on the exact hand polygons (an oracle apart from the footprint's
quadrature); the serial organisation agrees with the parallel one under the same masks; and a picture
whose object is cut by its edge is not grasped outside the picture."""
import math

import numpy as np
import pytest

import tectum
from tectum import serial
from tectum.hand import UNSEEN_TOL, parts, rect_polygon
from tectum.raster import polygon_area
from tectum.sim import scenes

from conftest import reflex_in_passes, sheets_one_by_one

CONFIG = tectum.ReflexConfig()
FAMILIES = (*scenes.GRASPABLE, "two", "three", "too_wide")
QUAD_TOL = 0.1  # squares: the footprint's midpoint quadrature against the exact polygons
MIN_AGREEMENT = 0.98


def _half_plane_masks(n, shape, seed):
    """``[n, H, W]`` bool: each retina seen on one side of a random line through its middle part."""
    rng = np.random.default_rng(seed)
    h, w = shape
    yy, xx = np.mgrid[:h, :w] + 0.5
    out = []
    for _ in range(n):
        a = rng.uniform(0, 2 * math.pi)
        c = rng.uniform(0.3, 0.7, 2) * (w, h)
        out.append((xx - c[0]) * math.cos(a) + (yy - c[1]) * math.sin(a) < rng.uniform(-4, 8))
    return np.stack(out)


def _unseen_area(cmd, seen):
    """Exact area of both fingers and the palm of ``cmd`` outside the retina or on unseen squares."""
    ps = parts(float(cmd.width), CONFIG.finger_length, CONFIG.finger_width)
    total = 0.0
    for name in ("left", "right", "palm"):
        poly = rect_polygon(float(cmd.theta), (float(cmd.x), float(cmd.y)), ps[name])
        inside = tectum.rasterise([poly], seen.shape, check=False)
        total += polygon_area(poly) - inside.sum() + inside[~seen].sum()
    return total


@pytest.fixture(scope="module")
def masked():
    sc = [s for i, f in enumerate(FAMILIES) for s in scenes.generate(f, 5, seed=70 + i)]
    retinas = np.stack([s.retina for s in sc]).astype(np.float32)
    seen = _half_plane_masks(len(sc), retinas.shape[1:], seed=5)
    return retinas, seen, reflex_in_passes(retinas, CONFIG, seen=seen)  # 60 retinas, 32 a call


def test_valid_commands_keep_the_hand_on_seen_squares(masked):
    retinas, seen, cmd = masked
    valid = np.asarray(cmd.valid)
    assert 0.3 < valid.mean() < 1.0  # the masks take some grasps away, not all
    for k in np.flatnonzero(valid):
        one = tectum.GraspCommand(*(np.asarray(v)[k] for v in cmd))
        assert _unseen_area(one, seen[k]) <= UNSEEN_TOL + QUAD_TOL, k


def test_the_retina_edge_is_unseen():
    """A bar running off the retina's left edge: the hand may not reach past the edge (it was free)."""
    cut = tectum.rasterise([rect_polygon(0.0, (0.0, 25.0), (0.0, 9.0, -1.0, 1.0))])  # x in [0, 9]
    cmd = tectum.reflex(cut, CONFIG)
    assert bool(cmd.valid)  # taken at its far end, x = 9, from the right
    assert _unseen_area(cmd, np.ones((50, 50), bool)) <= UNSEEN_TOL + QUAD_TOL
    assert float(cmd.x) > 9 and abs(math.remainder(float(cmd.theta) - math.pi, 2 * math.pi)) < 0.3


def test_sheets_and_serial_follow_the_mask(masked):
    retinas, seen, cmd = masked
    sh = sheets_one_by_one(retinas[:12], CONFIG, seen=seen[:12]).command  # the one-retina sheets program
    assert np.array_equal(np.asarray(sh.valid), np.asarray(cmd.valid)[:12])
    from test_serial import agree

    ok = [agree(tectum.GraspCommand(*(np.asarray(v)[k] for v in cmd)), serial.reflex(retinas[k], CONFIG, seen[k]))
          for k in range(len(retinas))]
    assert np.mean(ok) >= MIN_AGREEMENT, f"serial and parallel agree on {np.mean(ok):.1%} of {len(ok)}"


def test_all_seen_is_the_default(masked):
    retinas = masked[0][:8]
    a = tectum.reflex(retinas, CONFIG)
    b = tectum.reflex(retinas, CONFIG, seen=np.ones(retinas.shape[-2:], bool))
    for u, v in zip(a, b):
        assert np.array_equal(np.asarray(u), np.asarray(v))
    with pytest.raises(ValueError, match="seen"):
        tectum.reflex(retinas, CONFIG, seen=np.ones((3, 3), bool))
