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
    return padded_by(x, r, r)


def padded_by(x: jax.Array, rh: int, rw: int) -> jax.Array:
    """``padded`` by ``rh`` rows and ``rw`` columns on each side."""
    pad = [(rh, rh), (rw, rw)] + [(0, 0)] * (x.ndim - 2)
    return jax.lax.optimization_barrier(jnp.pad(x, pad))


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2))
def shifted_sum(xp: jax.Array, taps, shape) -> jax.Array:
    """``sum_t w_t xp[di_t : di_t + H, dj_t : dj_t + W]`` over ``taps = ((di, dj, w), ...)``: a sparse
    cross-correlation of a padded sheet ``xp [H + 2r, W + 2r, *lanes]``, returns ``[H, W, *lanes]``.

    Its gradient is written as its adjoint: the correlation of the cotangent, zero-padded by ``2r``,
    with the mirrored taps ``(2r - di, 2r - dj, w)``, so the backward pass is the same shifted-slice
    program as the forward one. (JAX's own transpose makes a ``pad`` of each tap, all summed in one
    fusion, which XLA's CPU compiler takes steeply longer over as the taps grow once the maps carry a
    lane axis wider than one: the gradient of the detectors' ~1000 taps on ``[50, 50, 3]`` maps took
    156 s to compile cold on 2 loaded cores, 27 s on one lane, 8 s as the adjoint; the gradient is
    the same to float32 rounding.)"""
    h, w = shape
    out = None
    for di, dj, wt in taps:
        term = xp[di:di + h, dj:dj + w] * wt
        out = term if out is None else out + term
    return out if out is not None else jnp.zeros((h, w) + xp.shape[2:], xp.dtype)


def _shifted_sum_fwd(xp, taps, shape):
    # The residual carries only ``xp``'s shape (zero-size): the correlation is linear.
    return shifted_sum(xp, taps, shape), jnp.zeros(xp.shape[:2] + (0,), xp.dtype)


def _shifted_sum_bwd(taps, shape, like, ct):
    (ph, pw), (h, w) = like.shape[:2], shape
    rh, rw = ph - h, pw - w  # 2r on each axis
    ctp = padded_by(ct, rh, rw)
    return (shifted_sum(ctp, tuple((rh - di, rw - dj, wt) for di, dj, wt in taps), (ph, pw)),)


shifted_sum.defvjp(_shifted_sum_fwd, _shifted_sum_bwd)


def box_sum(x: jax.Array, size: int) -> jax.Array:
    """Sum over a centred ``size x size`` window (odd ``size``) of ``x [H, W, *lanes]``, zero beyond
    the edge: two separable passes of shifted slices."""
    r = size // 2
    h, w = x.shape[:2]
    xp = padded(x, r)
    rows = sum(xp[s:s + h] for s in range(size))
    return sum(rows[:, s:s + w] for s in range(size))
