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
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from tectum.config import ReflexConfig

__all__ = ["awkwardness", "pool", "select"]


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


def pool(x: jnp.ndarray, config: ReflexConfig) -> jnp.ndarray:
    """Sum of ``x [n_orient, H, W]`` over each cell's region (zero beyond the retina, orientation
    wrapping around the circle): ``[n_orient, H, W]``."""
    n = x.shape[0]
    ro, rs = config.region_orients, config.region_size
    if ro == n:
        ko = jnp.broadcast_to(jnp.sum(x, 0, keepdims=True), x.shape)
    else:
        half = ro // 2
        ko = sum(jnp.roll(x, s, axis=0) for s in range(-half, half + 1))
    return jax.lax.reduce_window(ko, 0.0, jax.lax.add, (1, rs, rs), (1, 1, 1), "SAME")


def select(c: jnp.ndarray, config: ReflexConfig):
    """Soft winner-take-all over regions of biased class c firing.

    Args:
      c: ``[n_orient, H, W]`` class c firing.
    Returns:
      ``(regions, winner, membership, strength)``: the pooled biased firing of every region
      ``[n_orient, H, W]``; the softmax over regions ``[n_orient, H, W]`` (sums to one); each cell's
      membership of the chosen region ``[n_orient, H, W]`` in [0, 1]; and the chosen region's
      expected pooled firing, a scalar.
    """
    biased = c * awkwardness(c.shape[1:], config)
    regions = pool(biased, config)
    top = jnp.max(regions)
    scale = config.temperature * top + 1e-12
    winner = jax.nn.softmax((regions / scale).ravel()).reshape(regions.shape)
    membership = pool(winner, config)
    strength = jnp.sum(winner * regions)
    return regions, winner, membership, strength
