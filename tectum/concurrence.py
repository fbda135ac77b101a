"""Class d, e and c cells: concurrence of a tongue with room for each finger, then for both.

Paper: "Class d cells are excited by the concurrence of a class a cell at angle theta and a class b
cell at the same angle in a region 'to the left of' the class a cell ... Class e cells do the same but
for the right finger. Class c cells are excited by concurrent class d and class e excitation which is
centered on the same class a cell."

The region to the left is where the left finger of the a cell's hand would be: its middle lies at
``q + (o + fw/2) n_k`` for a finger whose inner face is ``o`` from the slot's centre line. Each d cell
listens to one opening ``o_j = max_opening * (j + 1) / (2 n_openings)``, so ``d[j, k]`` says "a tongue,
and room for the left finger at ``o_j``". The shifted b map is read by area: the b cells whose squares
overlap a unit square centred on the finger's middle contribute in proportion to the overlap (bilinear
weights), so diagonal offsets are as exact as axis ones. Right fingers read ``b`` at ``theta_k + pi``
(``tectum.detectors``). Then

  d[j, k] = a[k] * b[k](q + (o_j + fw/2) n_k),      e[j, k] = a[k] * b[k + K/2](q - (o_j + fw/2) n_k),
  c[k]    = sqrt(mean_j d[j, k] * mean_j e[j, k]).

The geometric mean is the AND of concurrence on d's and e's own scale (``both``); weighting the motor
command by it rather than by the bare product halves the angle error on bars at random angles
(docs/measurements.md).

Each bilinear read-out is a stencil of at most four taps, applied as shifted slices of the
zero-padded b map (``tectum._numerics.shifted_sum``), never as a depthwise convolution. The motor
command needs only each cell's firing-weighted mean opening (``finger_room``); the reflex's lane form
(``tectum._lanes.orient_finger_room``) sums the openings' stencils first (``stencil_taps``: one
stencil for ``sum_j shifted_j``, one for ``sum_j o_j shifted_j``, per finger), so it gets ``c`` and
the mean openings without the ``2 n_openings`` maps of d and e. All functions take maps with
trailing lane axes ``[K, H, W, *lanes]`` (independent retinas).
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from tectum._numerics import openings, padded, safe_div, shifted_sum
from tectum.config import ReflexConfig

__all__ = ["openings", "finger_offsets", "stencil_taps", "both", "concurrence", "finger_room"]


def finger_offsets(config: ReflexConfig) -> np.ndarray:
    """Offsets ``[2 (left, right), n_openings, n_orient, 2 (x, y)]`` from a cell to its fingers' middles."""
    th = np.asarray(config.orientations)
    normal = np.stack([-np.sin(th), np.cos(th)], -1)  # [K, 2]
    dist = openings(config) + config.finger_width / 2  # [m]
    left = dist[:, None, None] * normal[None]
    return np.stack([left, -left])


@functools.lru_cache(maxsize=None)
def _stencil_taps(config: ReflexConfig):
    off = finger_offsets(config).reshape(-1, 2)
    r = int(math.ceil(np.abs(off).max() + 1e-9))
    d = np.arange(-r, r + 1)
    wx = np.clip(1 - np.abs(off[:, 0:1] - d[None]), 0, None)  # [n, S]
    wy = np.clip(1 - np.abs(off[:, 1:2] - d[None]), 0, None)
    m, n = config.n_openings, config.n_orient
    st = (wy[:, :, None] * wx[:, None, :]).astype(np.float32).astype(np.float64).reshape(2, m, n, 2 * r + 1, 2 * r + 1)
    o = openings(config)

    def taps(ker):
        return tuple((int(i), int(j), float(ker[i, j])) for i, j in np.argwhere(ker != 0))

    per_opening = tuple(tuple(tuple(taps(st[side, j, k]) for k in range(n)) for j in range(m)) for side in range(2))
    summed = tuple(tuple((taps(st[side, :, k].sum(0)), taps(np.tensordot(o, st[side, :, k], 1)))
                         for k in range(n)) for side in range(2))
    return per_opening, summed, r


def stencil_taps(config: ReflexConfig):
    """Sparse taps of the bilinear read-out stencils: ``(per_opening, summed, r)``.

    ``per_opening[side][j][k]``: taps ``(di, dj, w)`` (offsets into the b map padded by ``r``) of
    opening ``j``'s stencil for orientation ``k`` (side 0 the left finger, 1 the right);
    ``summed[side][k] = (taps of sum_j st_j, taps of sum_j o_j st_j)``. Cached per hand and sizes (the
    config's static fields; its traced fields play no part)."""
    return _stencil_taps(ReflexConfig(hand=config.hand, n_orient=config.n_orient, n_openings=config.n_openings))


def both(d_mean: jax.Array, e_mean: jax.Array) -> jax.Array:
    """Class c firing from a cell's mean d and e firing: their geometric mean ``sqrt(D E)``, the AND
    of concurrence on the same scale as d and e (so c is a firing rate, and weighting by it is the
    paper's "weighted by the firing rate"). Zero where either is zero, with a zero gradient there."""
    x = d_mean * e_mean
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def concurrence(a: jax.Array, b: jax.Array, config: ReflexConfig):
    """Class d, e and c maps from class a and b maps.

    Args:
      a, b: ``[n_orient, H, W, *lanes]``.
    Returns:
      ``(d, e, c)``: d and e ``[n_openings, n_orient, H, W, *lanes]``, c ``[n_orient, H, W, *lanes]``.
    """
    n, h, w = a.shape[:3]
    m = config.n_openings
    per_opening, _, r = stencil_taps(config)
    bp = [padded(b[k], r) for k in range(n)]
    src = (list(range(n)), [(k + n // 2) % n for k in range(n)])
    d, e = ([[a[k] * shifted_sum(bp[src[side][k]], per_opening[side][j][k], (h, w)) for k in range(n)]
             for j in range(m)] for side in range(2))
    c = [both(sum(d[j][k] for j in range(m)) / m, sum(e[j][k] for j in range(m)) / m) for k in range(n)]
    d, e, c = jax.lax.optimization_barrier((d, e, c))
    return jnp.stack([jnp.stack(x) for x in d]), jnp.stack([jnp.stack(x) for x in e]), jnp.stack(c)


def finger_room(d: jax.Array, e: jax.Array, config: ReflexConfig):
    """Each cell's firing-weighted mean finger openings: ``o_left = sum_j o_j d[j] / sum_j d[j]`` and
    ``o_right = sum_j o_j e[j] / sum_j e[j]`` (0 where the sum vanishes), as ``tectum.motor`` reads them.

    Args:
      d, e: ``[n_openings, n_orient, H, W, *lanes]`` (``concurrence``).
    Returns:
      ``(o_left, o_right)``, each ``[n_orient, H, W, *lanes]``, retina units.
    """
    o = jnp.asarray(openings(config), jnp.float32).reshape((-1,) + (1,) * (d.ndim - 1))
    return safe_div(jnp.sum(d * o, 0), jnp.sum(d, 0)), safe_div(jnp.sum(e * o, 0), jnp.sum(e, 0))
