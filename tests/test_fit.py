"""The fit's sub-square picture (``tectum.fit.edge_ramps``) against the exact area of straight edges,
and the serial transcription against the parallel one. Never a timing."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from tectum import fit, serial
from tectum.raster import rasterise

EDGE_TOL = 1.0 / fit.SAMPLES  # the half-plane edge is placed within one sample of the true edge


def _half_plane_retina(phi, offset, size=12):
    """A big polygon bounded by the line ``n . p = offset`` (``n = (cos phi, sin phi)``), dark beyond it."""
    n = np.array([math.cos(phi), math.sin(phi)])
    u = np.array([-n[1], n[0]])
    c = n * offset + size / 2
    far = 4 * size
    poly = np.array([c - far * u, c - far * u + far * n, c + far * u + far * n, c + far * u])
    if (poly[1] - poly[0])[0] * (poly[2] - poly[0])[1] - (poly[1] - poly[0])[1] * (poly[2] - poly[0])[0] < 0:
        poly = poly[::-1]
    box = np.array([[0, 0], [size, 0], [size, size], [0, size]], float)
    from shapely.geometry import Polygon
    from shapely.geometry.polygon import orient
    clip = orient(Polygon(poly).intersection(Polygon(box)), 1.0)
    return rasterise([np.asarray(clip.exterior.coords)[:-1]], (size, size)), n, c


@pytest.mark.parametrize("phi", [0.1, 0.4, math.pi / 4, 1.0, 2.3, 3.9, 5.5])
def test_ramps_keep_each_squares_darkness_and_find_a_straight_edge(phi):
    pytest.importorskip("shapely")
    retina, n, c = _half_plane_retina(phi, 0.37)
    ramps = np.asarray(fit.edge_ramps(jnp.asarray(retina, jnp.float32)))
    k = 4 * fit.SAMPLES  # fine samples a side, to integrate the ramp
    u = (np.arange(k) + 0.5) / k - 0.5
    ux, uy = np.meshgrid(u, u)
    for i, j in np.argwhere((retina > 0.02) & (retina < 0.98)):
        if min(i, j) < 2 or max(i, j) > retina.shape[0] - 3:
            continue  # the edge must cross the neighbourhood as a straight line
        a, b, cc = ramps[i, j]
        picture = np.clip(a * ux + b * uy + cc, 0, 1)
        assert picture.mean() == pytest.approx(retina[i, j], abs=0.02)
        # where the ramp says the edge is, against where it is: centre of the dark-light transition
        px, py = j + 0.5 + ux, i + 0.5 + uy
        true_dark = (px - c[0]) * n[0] + (py - c[1]) * n[1] > 0
        assert np.mean((picture > 0.5) != true_dark) <= EDGE_TOL * 2


def test_serial_ramps_equal_parallel():
    rng = np.random.default_rng(3)
    retina = (rng.random((20, 20)) < 0.3) * rng.random((20, 20))
    dense = np.asarray(fit.edge_ramps(jnp.asarray(retina, jnp.float32)))
    keys, abc = serial.edge_ramps(retina)
    edge = np.zeros(retina.shape, bool)
    edge.flat[keys] = True
    np.testing.assert_allclose(dense.reshape(-1, 3)[keys], abc, rtol=1e-4, atol=1e-3)
    plain = ~edge
    np.testing.assert_allclose(dense[..., 2][plain], retina[plain], atol=1e-6)
    assert np.all(dense[..., :2][plain] == 0)


def _tight_bars():
    """Bars 10 long and 4.4-4.6 wide (0.2-0.3 spare a side in the 5-wide hand) at four angles."""
    from tectum.hand import rect_polygon
    from tectum.sim.scenes import Scene

    out = []
    for w, th in ((4.5, 0.3), (4.6, 1.1), (4.4, 2.0), (4.5, 0.0)):
        p = rect_polygon(th, (25.0, 25.0), (-5, 5, -w / 2, w / 2))
        out.append(Scene([p], rasterise([p]), "tight"))
    return out


def test_tight_fits_are_grasped_at_sub_square_precision():
    """Issue 8's tight fits: the footprint veto's square-level reading declines all four bars (a finger
    on a partly covered boundary square is charged its whole darkness); the fit grasps all four soundly
    on the true polygons, opened wide (the bar at 63 degrees, whose averaged angle is 18 degrees off
    its axis, since the side shifts reach 1.5 squares), and the serial organisation agrees. (The
    fallbacks on real objects: test_objects.)"""
    import tectum
    from conftest import sound_on_polygons
    from test_serial import agree

    sc = _tight_bars()
    rs = np.stack([s.retina for s in sc]).astype(np.float32)
    veto = tectum.reflex(rs, tectum.ReflexConfig(fit=False))
    assert not np.any(np.asarray(veto.valid))
    cfg = tectum.ReflexConfig(fit=True)
    fitted = tectum.reflex(rs, cfg)
    assert sound_on_polygons(sc, fitted).all()
    assert np.all(np.asarray(fitted.width) > 4.4)  # opened wide
    ok = [agree(tectum.GraspCommand(*(np.asarray(v)[k] for v in fitted)), serial.reflex(rs[k], cfg)) for k in range(len(rs))]
    assert all(ok), ok


def test_footprint_veto_serial_equals_parallel():
    """With ``fit=False`` (the square-level footprint veto of the bare command) the serial organisation
    still mirrors the sheets."""
    import tectum
    from tectum.sim import scenes
    from test_serial import agree

    cfg = tectum.ReflexConfig(fit=False)
    sc = [s for f in ("bar", "lumpy", "two", "too_wide") for s in scenes.generate(f, 3, seed=11)]
    rs = np.stack([s.retina for s in sc]).astype(np.float32)
    par = tectum.reflex(rs, cfg)
    ok = [agree(tectum.GraspCommand(*(np.asarray(v)[k] for v in par)), serial.reflex(rs[k], cfg)) for k in range(len(rs))]
    assert np.mean(ok) >= 11 / 12, ok
