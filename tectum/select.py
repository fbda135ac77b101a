"""Selection: overlapping regions compete in a soft winner-take-all over pooled, biased class c firing.

Paper: "The selection mechanism operates on the totality of class c excitation, and selects that
spatial region which has maximal class c excitation ... a bias is applied to those class c firing
levels which result in arm positions which are less 'awkward' being favored. That is, hand orientations
that call for the least deviation from the hand/arm starting position are preferred."

Bias: each c cell's firing is multiplied by

  exp(-bias_turn * (1 - cos(theta_k - theta_0)) / 2  -  bias_reach * |p_kij - p_0| / max(H, W)),

where ``p_kij`` is the palm of that cell's hand and ``(p_0, theta_0)`` the start pose: turning the hand
around costs ``bias_turn``, reaching across the retina ``bias_reach``. It moves with the start pose, so
rotating or shifting retina and start pose together moves the choice with them.

Regions: one per cell, ``region_size`` squares on a side and ``region_orients`` neighbouring
orientations deep. Regions span orientation as well as space, our fix for the paper's small-object
weakness: opposite approaches to one small object never share a region, so their average can't land
the hand on it. ``region_orients = n_orient`` gives the paper's purely spatial regions.

Dynamics: a tempered softmax over the regions' pooled firing ``P``,
  pi = softmax(P / (temperature * max P)),
which sums to one and tends to the hard argmax as the temperature goes to zero. A cell's membership of
the chosen region is the pi-weighted count of regions holding it (the pooling's adjoint, the same box).

Every function takes maps with trailing lane axes ``[K, H, W, *lanes]`` (independent retinas); the
box sum is two separable passes of shifted slices.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from tectum.config import ReflexConfig

__all__ = ["awkwardness", "pool", "select", "orient_pool", "orient_select"]


def awkwardness(shape, config: ReflexConfig) -> jnp.ndarray:
    """Multiplicative bias ``[n_orient, H, W]`` in (0, 1] on class c firing."""
    h, w = shape
    n, l = config.n_orient, config.finger_length
    th = jnp.arange(n) * (2 * jnp.pi / n)
    x0, y0, t0 = config.resolved_start_pose(shape)
    qx = jnp.arange(w) + 0.5
    qy = jnp.arange(h) + 0.5
    px = qx[None, None, :] - (l / 2) * jnp.cos(th)[:, None, None]
    py = qy[None, :, None] - (l / 2) * jnp.sin(th)[:, None, None]
    reach = jnp.hypot(px - x0, py - y0) / max(h, w)
    turn = (1 - jnp.cos(th - t0)) / 2
    return jnp.exp(-config.bias_turn * turn[:, None, None] - config.bias_reach * reach)


def _box(x, size):
    """Sum over a centred ``size x size`` window (odd ``size``) of ``x [H, W, *lanes]``, zero beyond
    the edge: two separable passes of shifted slices."""
    r = size // 2
    h, w = x.shape[:2]
    xp = jax.lax.optimization_barrier(jnp.pad(x, [(r, r), (r, r)] + [(0, 0)] * (x.ndim - 2)))
    rows = sum(xp[s:s + h] for s in range(size))
    return sum(rows[:, s:s + w] for s in range(size))


def orient_pool(x, config: ReflexConfig):
    """``pool`` on a tuple of ``n_orient`` maps ``[H, W, *lanes]``."""
    n = len(x)
    ro, rs = config.region_orients, config.region_size
    if ro == n:
        total = sum(x)
        ko = [total] * n
    else:
        half = ro // 2
        ko = [sum(x[(k + s) % n] for s in range(-half, half + 1)) for k in range(n)]
    return jax.lax.optimization_barrier(tuple(_box(v, rs) for v in ko))


def pool(x: jnp.ndarray, config: ReflexConfig) -> jnp.ndarray:
    """Sum of ``x [n_orient, H, W, *lanes]`` over each cell's region (zero beyond the retina,
    orientation wrapping around the circle): ``[n_orient, H, W, *lanes]``."""
    return jnp.stack(orient_pool(list(x), config))


def orient_select(c, config: ReflexConfig):
    """``select`` on a tuple of ``n_orient`` maps ``[H, W, *lanes]``; maps come back as tuples."""
    sheet = (0, 1)
    awk = awkwardness(c[0].shape[:2], config)
    lanes = (1,) * (c[0].ndim - 2)
    biased = jax.lax.optimization_barrier(tuple(ck * awk[k].reshape(awk.shape[1:] + lanes) for k, ck in enumerate(c)))
    regions = orient_pool(biased, config)
    top = jnp.max(functools.reduce(jnp.maximum, regions), axis=sheet)  # over orientations first
    scale = config.temperature * top + 1e-12
    # jax.nn.softmax over all cells of all orientations, written out across the tuple.
    z = [r / scale for r in regions]
    zmax = jax.lax.stop_gradient(top / scale)  # = max(z): rounding a division by scale > 0 is monotone
    ex = [jnp.exp(v - zmax) for v in z]
    total = sum(jnp.sum(v, axis=sheet) for v in ex)
    winner = jax.lax.optimization_barrier(tuple(v / total for v in ex))
    membership = orient_pool(winner, config)
    strength = sum(jnp.sum(wk * rk, axis=sheet) for wk, rk in zip(winner, regions))
    return regions, winner, membership, strength


def select(c: jnp.ndarray, config: ReflexConfig):
    """Soft winner-take-all over regions of biased class c firing.

    Args:
      c: ``[n_orient, H, W, *lanes]`` class c firing.
    Returns:
      ``(regions, winner, membership, strength)``: the pooled biased firing of every region
      ``[n_orient, H, W, *lanes]``; the softmax over regions (sums to one over the first three
      axes); each cell's membership of the chosen region in [0, 1]; and the chosen region's
      expected pooled firing ``[*lanes]``.
    """
    regions, winner, membership, strength = orient_select(list(c), config)
    return jnp.stack(regions), jnp.stack(winner), jnp.stack(membership), strength
