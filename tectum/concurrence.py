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
(median 6.0 to 2.7 degrees, 90th percentile 12.2 to 5.6, 200 bars 1.5 to 4 wide).

Fast path: each bilinear read-out is a stencil of at most four taps, applied as shifted slices of the
zero-padded b map (``tectum.detectors.shifted_sum``), never as a depthwise convolution. The motor
command needs only each cell's firing-weighted mean opening, so ``finger_room`` sums the openings'
stencils first (one stencil for ``sum_j shifted_j``, one for ``sum_j o_j shifted_j``, per finger):
``c`` and the mean openings without the ``2 n_openings`` maps of d and e. All functions take maps
with trailing lane axes ``[K, H, W, *lanes]`` (independent retinas).
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from tectum.config import ReflexConfig

__all__ = ["openings", "finger_offsets", "concurrence", "finger_room", "orient_finger_room"]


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


@functools.lru_cache(maxsize=None)
def _stencil_taps(n_orient, max_opening, finger_width, n_openings):
    """Sparse taps of the read-out stencils: ``(per_opening, summed)``.

    ``per_opening[side][j][k]``: taps ``(di, dj, w)`` (offsets into the b map padded by ``r``) of
    opening ``j``'s stencil; ``summed[side][k] = (taps of sum_j st_j, taps of sum_j o_j st_j)``."""
    st = _shift_stencils(n_orient, max_opening, finger_width, n_openings)
    m, n = n_openings, n_orient
    st = st.reshape(2, m, n, *st.shape[-2:]).astype(np.float64)
    cfg = ReflexConfig(max_opening=max_opening, finger_width=finger_width, n_orient=n_orient,
                       n_openings=n_openings)
    o = openings(cfg)

    def taps(ker):
        return tuple((int(i), int(j), float(ker[i, j])) for i, j in np.argwhere(ker != 0))

    per_opening = tuple(tuple(tuple(taps(st[side, j, k]) for k in range(n)) for j in range(m)) for side in range(2))
    summed = tuple(tuple((taps(st[side, :, k].sum(0)), taps(np.tensordot(o, st[side, :, k], 1)))
                         for k in range(n)) for side in range(2))
    return per_opening, summed, st.shape[-1] // 2


def _padded(b, r):
    pad = [(r, r), (r, r)] + [(0, 0)] * (b.ndim - 2)
    return jax.lax.optimization_barrier(jnp.pad(b, pad))  # a pad fused into its slices is slow on CPU


def both(d_mean, e_mean):
    """Class c firing from a cell's mean d and e firing: their geometric mean ``sqrt(D E)``, the AND
    of concurrence on the same scale as d and e (so c is a firing rate, and weighting by it is the
    paper's "weighted by the firing rate"). Zero where either is zero, with a zero gradient there."""
    x = d_mean * e_mean
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _programs(config):
    return _stencil_taps(config.n_orient, float(config.max_opening), float(config.finger_width),
                         config.n_openings)


def concurrence(a: jnp.ndarray, b: jnp.ndarray, config: ReflexConfig):
    """Class d, e and c maps from class a and b maps.

    Args:
      a, b: ``[n_orient, H, W, *lanes]``.
    Returns:
      ``(d, e, c)``: d and e ``[n_openings, n_orient, H, W, *lanes]``, c ``[n_orient, H, W, *lanes]``.
    """
    from tectum.detectors import shifted_sum

    n, h, w = a.shape[:3]
    m = config.n_openings
    per_opening, _, r = _programs(config)
    bp = [_padded(b[k], r) for k in range(n)]
    src = (list(range(n)), [(k + n // 2) % n for k in range(n)])
    d, e = ([[a[k] * shifted_sum(bp[src[side][k]], per_opening[side][j][k], (h, w)) for k in range(n)]
             for j in range(m)] for side in range(2))
    c = [both(sum(d[j][k] for j in range(m)) / m, sum(e[j][k] for j in range(m)) / m) for k in range(n)]
    d, e, c = jax.lax.optimization_barrier((d, e, c))
    return jnp.stack([jnp.stack(x) for x in d]), jnp.stack([jnp.stack(x) for x in e]), jnp.stack(c)


def orient_finger_room(a, b, config: ReflexConfig):
    """``finger_room`` on tuples of ``n_orient`` maps ``[H, W, *lanes]``; returns three such tuples."""
    from tectum.detectors import shifted_sum
    from tectum.motor import _safe_div as safe_div

    n = len(a)
    h, w = a[0].shape[:2]
    m = config.n_openings
    _, summed, r = _programs(config)
    bp = [_padded(bk, r) for bk in b]
    c, o_left, o_right = [], [], []
    for k in range(n):
        room = []
        for side, src in ((0, k), (1, (k + n // 2) % n)):
            total, moment = (a[k] * shifted_sum(bp[src], t, (h, w)) for t in summed[side][k])
            room.append((total, safe_div(moment, total)))
        (dl, ol), (dr, orr) = room
        c.append(both(dl / m, dr / m))
        o_left.append(ol)
        o_right.append(orr)
    return jax.lax.optimization_barrier((tuple(c), tuple(o_left), tuple(o_right)))


def finger_room(a: jnp.ndarray, b: jnp.ndarray, config: ReflexConfig):
    """Class c firing and each cell's mean finger openings, without the d and e maps.

    With ``D = sum_j d[j]``, ``E = sum_j e[j]``: ``c = sqrt((D / m) (E / m))``, and the d- and e-weighted
    mean openings ``o_left = sum_j o_j d[j] / D`` and ``o_right = sum_j o_j e[j] / E`` (0 where
    ``D`` or ``E`` vanishes), as ``tectum.motor`` defines them.

    Args:
      a, b: ``[n_orient, H, W, *lanes]``.
    Returns:
      ``(c, o_left, o_right)``, each ``[n_orient, H, W, *lanes]``.
    """
    return tuple(jnp.stack(x) for x in orient_finger_room(list(a), list(b), config))
