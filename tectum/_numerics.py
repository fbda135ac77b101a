"""Small shared numerics of the reflex: a leaf module that imports nothing of ``tectum``.

Internal (as optax keeps ``_src/numerics.py`` and jax-md ``util.py``): the stage modules and their lane
forms (``tectum._lanes``) share these, so that no stage module imports another stage's module for a
helper. Every function takes maps with trailing lane axes ``[H, W, *lanes]`` (independent retinas).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["RANGE_TOL", "EPS", "safe_div", "openings", "padded", "shifted_sum", "box_sum"]

RANGE_TOL = 1e-6  # how far a retina's darkness may stray beyond [0, 1] (rounding of a resampled picture)
EPS = 1e-12  # weight sums at or below this divide to zero (and a command with no weight is not valid)


def safe_div(num: jax.Array, den: jax.Array) -> jax.Array:
    """``num / den`` where ``den > EPS``, else 0, with a zero (never NaN) gradient where it is 0."""
    ok = den > EPS
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def openings(config) -> np.ndarray:
    """Inner-face distances ``o_j = (max_opening / 2) (j + 1) / n_openings`` from the slot's centre line,
    ``[n_openings]`` float64, retina units: the finger positions each class d (e) cell reports
    (``tectum.concurrence``) and the motor stage averages (``tectum.motor``)."""
    m = config.n_openings
    return (config.max_opening / 2) * (np.arange(1, m + 1) / m)


def padded(x: jax.Array, r: int) -> jax.Array:
    """``x [H, W, *lanes]`` zero-padded by ``r`` on both sheet axes, materialised (a pad fused into the
    slices that read it is many times slower on the CPU)."""
    pad = [(r, r), (r, r)] + [(0, 0)] * (x.ndim - 2)
    return jax.lax.optimization_barrier(jnp.pad(x, pad))


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2))
def shifted_sum(xp: jax.Array, taps, shape) -> jax.Array:
    """``sum_t w_t xp[di_t : di_t + H, dj_t : dj_t + W]`` over ``taps = ((di, dj, w), ...)``: a sparse
    cross-correlation of a padded sheet ``xp [H + 2r, W + 2r, *lanes]``, returns ``[H, W, *lanes]``.

    Its gradient is its transpose written the same way (``_shifted_sum_bwd``): the correlation of the
    zero-padded cotangent with the mirrored taps. Left to autodiff, every tap's slice transposes into
    a pad of the whole sheet, and XLA took minutes to compile the reflex's gradient on two cores
    (docs/measurements.md)."""
    return _shifted_sum(xp, taps, shape)


def _shifted_sum(xp, taps, shape):
    h, w = shape
    out = None
    for di, dj, wt in taps:
        term = xp[di:di + h, dj:dj + w] * wt
        out = term if out is None else out + term
    return out if out is not None else jnp.zeros((h, w) + xp.shape[2:], xp.dtype)


def _shifted_sum_fwd(xp, taps, shape):
    return _shifted_sum(xp, taps, shape), xp.shape


def _shifted_sum_bwd(taps, shape, xp_shape, g):
    """``d xp [p, q] = sum_t w_t g[p - di_t, q - dj_t]`` (zero outside ``g``): ``g`` padded so that
    every read is a slice, then the mirrored taps."""
    (h, w), (hp, wp) = shape, xp_shape[:2]
    if not taps:
        return (jnp.zeros(xp_shape, g.dtype),)
    top, left = max(t[0] for t in taps), max(t[1] for t in taps)
    bottom = hp - h - min(t[0] for t in taps)
    right = wp - w - min(t[1] for t in taps)
    gp = jax.lax.optimization_barrier(jnp.pad(g, [(top, bottom), (left, right)] + [(0, 0)] * (g.ndim - 2)))
    mirrored = tuple((top - di, left - dj, wt) for di, dj, wt in taps)
    return (shifted_sum(gp, mirrored, (hp, wp)),)


shifted_sum.defvjp(_shifted_sum_fwd, _shifted_sum_bwd)


@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def box_sum(x: jax.Array, size: int) -> jax.Array:
    """Sum over a centred ``size x size`` window (odd ``size``) of ``x [H, W, *lanes]``, zero beyond
    the edge: two separable passes of shifted slices. The operator is its own transpose (a centred
    window, zero beyond the edge), and so is its gradient (``shifted_sum`` says why it is written out)."""
    return _box_sum(x, size)


def _box_sum(x, size):
    r = size // 2
    h, w = x.shape[:2]
    xp = padded(x, r)
    rows = sum(xp[s:s + h] for s in range(size))
    return sum(rows[:, s:s + w] for s in range(size))


box_sum.defvjp(lambda x, size: (_box_sum(x, size), None), lambda size, _, g: (box_sum(g, size),))
