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
