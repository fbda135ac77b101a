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
  c[k]    = mean_j d[j, k] * mean_j e[j, k].

The product is the AND of concurrence; it keeps gradients finite everywhere.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from tectum.config import ReflexConfig

__all__ = ["openings", "finger_offsets", "concurrence"]


def openings(config: ReflexConfig) -> np.ndarray:
    """Inner-face distances ``o_j`` from the slot's centre line, ``[n_openings]``, retina units."""
    m = config.n_openings
    return (config.max_opening / 2) * (np.arange(1, m + 1) / m)


def finger_offsets(config: ReflexConfig) -> np.ndarray:
    """Offsets ``[2 (left, right), n_openings, n_orient, 2 (x, y)]`` from a cell to its fingers' middles."""
    th = np.asarray(config.orientations)
    normal = np.stack([-np.sin(th), np.cos(th)], -1)  # [K, 2]
    dist = openings(config) + config.finger_width / 2  # [m]
    left = dist[:, None, None] * normal[None]
    return np.stack([left, -left])


@functools.lru_cache(maxsize=None)
def _shift_stencils(n_orient, max_opening, finger_width, n_openings):
    cfg = ReflexConfig(max_opening=max_opening, finger_width=finger_width, n_orient=n_orient,
                       n_openings=n_openings)
    off = finger_offsets(cfg).reshape(-1, 2)
    r = int(math.ceil(np.abs(off).max() + 1e-9))
    d = np.arange(-r, r + 1)
    wx = np.clip(1 - np.abs(off[:, 0:1] - d[None]), 0, None)  # [n, S]
    wy = np.clip(1 - np.abs(off[:, 1:2] - d[None]), 0, None)
    return (wy[:, :, None] * wx[:, None, :]).astype(np.float32)  # [n, S(y), S(x)]


def shift_stencils(config: ReflexConfig) -> np.ndarray:
    """Bilinear read-out stencils ``[2 * n_openings * n_orient, S, S]`` of the shifted b maps."""
    return _shift_stencils(config.n_orient, float(config.max_opening), float(config.finger_width),
                           config.n_openings)


def concurrence(a: jnp.ndarray, b: jnp.ndarray, config: ReflexConfig):
    """Class d, e and c maps from class a and b maps.

    Args:
      a, b: ``[n_orient, H, W]``.
    Returns:
      ``(d, e, c)``: d and e ``[n_openings, n_orient, H, W]``, c ``[n_orient, H, W]``.
    """
    n, h, w = a.shape
    m = config.n_openings
    src = np.concatenate([np.tile(np.arange(n), m), np.tile((np.arange(n) + n // 2) % n, m)])
    st = shift_stencils(config)
    r = st.shape[-1] // 2
    shifted = jax.lax.conv_general_dilated(
        b[src][None], jnp.asarray(st)[:, None], (1, 1), [(r, r), (r, r)],
        feature_group_count=len(src), precision=jax.lax.Precision.HIGHEST)[0]
    shifted = shifted.reshape(2, m, n, h, w)
    d = a[None] * shifted[0]
    e = a[None] * shifted[1]
    c = jnp.mean(d, 0) * jnp.mean(e, 0)
    return d, e, c
