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
which sums to one and tends to the hard argmax as the temperature goes to zero; at ``temperature = 0``
it is that limit, the hard winner-take-all (equal shares among tied maxima). A cell's membership of
the chosen region is the pi-weighted count of regions holding it (the pooling's adjoint, the same box).

Every function takes maps with trailing lane axes ``[K, H, W, *lanes]`` (independent retinas); the
box sum is two separable passes of shifted slices (``tectum._numerics.box_sum``). The reflex's lane
form is ``tectum._lanes.orient_select``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from tectum._numerics import EPS, box_sum
from tectum.config import ReflexConfig

__all__ = ["awkwardness", "pool", "winner_take_all", "select"]


def awkwardness(shape, config: ReflexConfig) -> jax.Array:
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


def pool(x: jax.Array, config: ReflexConfig) -> jax.Array:
    """Sum of ``x [n_orient, H, W, *lanes]`` over each cell's region (zero beyond the retina,
    orientation wrapping around the circle): ``[n_orient, H, W, *lanes]``."""
    n = x.shape[0]
    if config.region_orients == n:
        across = jnp.broadcast_to(jnp.sum(x, 0), x.shape)
    else:
        half = config.region_orients // 2
        across = sum(jnp.roll(x, -s, 0) for s in range(-half, half + 1))  # [k] sums x[k - half .. k + half]
    return jnp.stack([box_sum(v, config.region_size) for v in across])


def winner_take_all(regions: jax.Array, top: jax.Array, temperature) -> list:
    """The tempered softmax over a sequence of region maps ``[H, W, *lanes]`` whose maximum over
    everything is ``top [*lanes]``: ``exp(P / s) / sum exp(P / s)`` with ``s = temperature * top``; at
    ``temperature = 0`` the hard choice, equal shares among the maps' cells equal to ``top``. Returns
    the maps' shares (summing to one over all of them)."""
    sheet = (0, 1)
    soft = temperature > 0
    scale = jnp.where(soft, temperature, 1.0) * top + EPS
    zmax = jax.lax.stop_gradient(top / scale)  # = max(P / s): a division by s > 0 rounds monotonically
    ex = [jnp.where(soft, jnp.exp(r / scale - zmax), (r == top).astype(r.dtype)) for r in regions]
    total = sum(jnp.sum(v, axis=sheet) for v in ex)
    return [v / total for v in ex]


def select(c: jax.Array, config: ReflexConfig):
    """Soft winner-take-all over regions of biased class c firing.

    Args:
      c: ``[n_orient, H, W, *lanes]`` class c firing.
    Returns:
      ``(regions, winner, membership, strength)``: the pooled biased firing of every region
      ``[n_orient, H, W, *lanes]``; the softmax over regions (sums to one over the first three
      axes); each cell's membership of the chosen region in [0, 1]; and the chosen region's
      expected pooled firing ``[*lanes]``.
    """
    lanes = (1,) * (c.ndim - 3)
    awk = awkwardness(c.shape[1:3], config)
    regions = pool(c * awk.reshape(awk.shape + lanes), config)
    top = jnp.max(regions, axis=(0, 1, 2))
    winner = jnp.stack(winner_take_all(list(regions), top, config.temperature))
    membership = pool(winner, config)
    strength = jnp.sum(winner * regions, axis=(0, 1, 2))
    return regions, winner, membership, strength
