"""Class a ("tongue") and class b ("inward boundedness") cells: oriented convolution kernels built from
the hand, applied to the whole retina at once (paper Fig. 3).

Paper: "The maximum opening width of the hand determines the width of the excitatory region of the
class a cells. The length of the class b cells corresponds to the length of the hand, and the width of
the inhibitory cell row in the class b cells corresponds to the widths of the fingers." and "Amount of
overlap with the object determines firing rate."

A cell of orientation ``theta_k`` at retina square ``(i, j)`` has its receptive field centred on the
square's centre ``q = (j + 0.5, i + 0.5)``: for class a, ``q`` is the centre of the slot of a hand at
``theta_k`` whose palm is at ``q - (l / 2) u_k``; for class b, ``q`` is the centre of a finger.

Class a (tongue), in the hand frame of its hand at full opening ``w``:
  excitatory  the slot                  0 <= s <= l, |t| <= w/2          ("not too wide for the hand")
  inhibitory  both finger flanks        0 <= s <= l, w/2 <= |t| <= w/2 + fw
              and the palm             -fw <= s <= 0, |t| <= w/2 + fw
The palm row is our choice, where the paper is silent: a tongue has a tip, and it is the first piece of
the "negative information" the paper asks for (darkness where the palm would land suppresses the cell).

Class b (inward boundedness), in the frame of its finger (``s'`` along ``theta_k`` from the finger's
middle, ``t`` to the left):
  inhibitory  the finger row           |s'| <= l/2, |t| <= fw/2
  excitatory  the inward side          |s'| <= l/2, -fw/2 - w/2 <= t <= -fw/2   (to the cell's right)
A left finger at ``theta_k`` is a class b cell at ``theta_k``; a right finger is a class b cell at
``theta_k + pi``, whose right side faces the slot too. So one map ``b[k]`` serves both fingers.

Firing is the excitatory overlap, normalised to [0, 1] by the excitatory area, under shunting
(divisive-exponential) inhibition:
  a = E_a / (w l) exp(-g I_a),   b = E_b / (w l / 2) exp(-g I_b),   g = ``config.inhibition``.
The kernels are rasterised by area once per hand and cached. ``dense_tongue_and_bound`` applies all
``4 n_orient`` of them as one stacked dense convolution: the plain reference, the oracle of the tests.
``tongue_and_bound`` computes the same maps as sparse shift-and-add programs: kernels that coincide
(the slot and the finger row of opposite orientations are the same field) are applied once, and each
is a sum over its nonzero taps only (a 45 degree field touches about 40 of its 121 squares, an axis one
5 to 25), each tap a shifted slice of the zero-padded retina. Taps of area below ``TAP_TOL`` are
dropped (at most ``121 * TAP_TOL`` of area per field, far below float32 resolution of the sums). The
code works on any trailing lane axes ``[H, W, *lanes]``: the reflex puts its batch there, so every tap
is a contiguous vector operation; the orientations are unrolled into separate arrays, fused by XLA
and stacked once behind an ``optimization_barrier`` (a concatenate fused with its producers is many
times slower on the CPU, and so is a pad fused into its slices: the padded sheet is materialised).
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from tectum.config import ReflexConfig
from tectum.hand import field_kernel

__all__ = ["kernels", "tongue_and_bound", "orient_maps", "dense_tongue_and_bound", "kernel_radius", "TAP_TOL"]

TAP_TOL = 1e-7  # area below which a kernel tap is dropped from the fast path


def kernel_radius(config: ReflexConfig) -> int:
    """Half-size (in squares) of the detector kernels: the farthest field corner must fit."""
    w, l, fw = config.max_opening, config.finger_length, config.finger_width
    far = math.hypot(l / 2 + fw, w / 2 + fw)
    return max(1, math.ceil(far - 0.5 - 1e-9))


@functools.lru_cache(maxsize=None)
def _kernels(n_orient: int, w: float, l: float, fw: float, radius: int) -> np.ndarray:
    h = w / 2
    slot = (0.0, l, -h, h)
    flanks = [(0.0, l, h, h + fw), (0.0, l, -h - fw, -h), (-fw, 0.0, -h - fw, h + fw)]
    finger = (0.0, l, -fw / 2, fw / 2)
    inward = (0.0, l, -fw / 2 - h, -fw / 2)
    out = []
    for k in range(n_orient):
        th = 2 * math.pi * k / n_orient
        f = functools.partial(field_kernel, th, radius=radius, anchor_s=l / 2)
        out.append(np.stack([
            f(slot),
            sum(f(r) for r in flanks),
            f(inward),
            f(finger),
        ]))
    return np.stack(out).astype(np.float32)  # [K, 4, S, S]


def kernels(config: ReflexConfig) -> np.ndarray:
    """Area-weighted kernels ``[n_orient, 4, S, S]``: a excitatory, a inhibitory, b excitatory,
    b inhibitory (``S = 2 * kernel_radius + 1``); entry ``[k, f, r + di, r + dj]`` weighs retina
    square ``(i + di, j + dj)`` for the cell at ``(i, j)`` (a cross-correlation)."""
    return _kernels(config.n_orient, float(config.max_opening), float(config.finger_length),
                    float(config.finger_width), kernel_radius(config))


def correlate(retina: jnp.ndarray, k: np.ndarray) -> jnp.ndarray:
    """Cross-correlate ``retina [H, W]`` with kernels ``[n, S, S]`` (zero outside): ``[n, H, W]``."""
    r = k.shape[-1] // 2
    out = jax.lax.conv_general_dilated(
        retina[None, None], jnp.asarray(k)[:, None], window_strides=(1, 1),
        padding=[(r, r), (r, r)], precision=jax.lax.Precision.HIGHEST)
    return out[0]


def dense_tongue_and_bound(retina: jnp.ndarray, config: ReflexConfig) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Class a and class b maps for one retina by one dense stacked convolution: the reference.

    Args:
      retina: ``[H, W]`` float32 darkness proportions in [0, 1].
    Returns:
      ``(a, b)``, each ``[n_orient, H, W]`` firing rates in [0, 1].
    """
    k = kernels(config)
    n, f, s, _ = k.shape
    maps = correlate(retina, k.reshape(n * f, s, s)).reshape(n, f, *retina.shape)
    return _fire(maps[:, 0], maps[:, 1], maps[:, 2], maps[:, 3], config)


def _fire(ea, ia, eb, ib, config):
    g = config.inhibition
    w, l = config.max_opening, config.finger_length
    a = ea / (w * l) * jnp.exp(-g * ia)
    b = eb / (w * l / 2) * jnp.exp(-g * ib)
    return a, b


@functools.lru_cache(maxsize=None)
def _tap_program(n_orient: int, w: float, l: float, fw: float, radius: int):
    """Unique kernels as sparse taps: ``(taps, index)`` where ``taps[u]`` is a tuple of
    ``(di, dj, weight)`` (offsets into the retina padded by ``radius``) and ``index[k][f]`` names the
    unique kernel of field ``f`` of orientation ``k``."""
    k = _kernels(n_orient, w, l, fw, radius)
    uniq, index = [], []
    for kk in range(n_orient):
        row = []
        for f in range(4):
            ker = np.where(np.abs(k[kk, f]) > TAP_TOL, k[kk, f], 0.0)
            for u, other in enumerate(uniq):
                if np.array_equal(other, ker):
                    row.append(u)
                    break
            else:
                row.append(len(uniq))
                uniq.append(ker)
        index.append(tuple(row))
    taps = tuple(tuple((int(i), int(j), float(ker[i, j])) for i, j in np.argwhere(ker != 0)) for ker in uniq)
    return taps, tuple(index)


def shifted_sum(xp: jnp.ndarray, taps, shape) -> jnp.ndarray:
    """``sum_t w_t xp[di_t : di_t + H, dj_t : dj_t + W]`` over ``taps = ((di, dj, w), ...)``: a sparse
    cross-correlation of a padded sheet ``xp [H + 2r, W + 2r, *lanes]``, returns ``[H, W, *lanes]``."""
    h, w = shape
    out = None
    for di, dj, wt in taps:
        term = xp[di:di + h, dj:dj + w] * wt
        out = term if out is None else out + term
    return out if out is not None else jnp.zeros((h, w) + xp.shape[2:], xp.dtype)


_EXCITATORY = (0, 2)  # field order of ``kernels``: a excitatory, a inhibitory, b excitatory, b inhibitory


def orient_maps(retina: jnp.ndarray, config: ReflexConfig, inhibit: jnp.ndarray | None = None):
    """``tongue_and_bound`` as two tuples of ``n_orient`` maps ``[H, W, *lanes]`` (the reflex's
    internal form: XLA's CPU loops run several times faster on these than on one stacked array).

    ``inhibit``: a sheet like ``retina`` that the inhibitory fields read instead (the excitatory ones
    read ``retina``); ``tectum.height`` feeds "object to grip" and "obstacle" sheets this way. Each
    kernel is applied only to the sheets its fields read."""
    radius = kernel_radius(config)
    taps, index = _tap_program(config.n_orient, float(config.max_opening), float(config.finger_length),
                               float(config.finger_width), radius)
    h, w = retina.shape[:2]
    pad = [(radius, radius), (radius, radius)] + [(0, 0)] * (retina.ndim - 2)
    sheets = (retina,) if inhibit is None else (retina, inhibit)
    xp = jax.lax.optimization_barrier(tuple(jnp.pad(s, pad) for s in sheets))  # a pad fused into 500 slices is slow
    reads = [[(u, 0 if inhibit is None or f in _EXCITATORY else 1) for f, u in enumerate(row)] for row in index]
    maps = {}
    for u, s in (key for row in reads for key in row):
        if (u, s) not in maps:
            maps[u, s] = shifted_sum(xp[s], taps[u], (h, w))
    a, b = zip(*(_fire(*(maps[key] for key in row), config) for row in reads))
    return jax.lax.optimization_barrier((tuple(a), tuple(b)))


def tongue_and_bound(retina: jnp.ndarray, config: ReflexConfig) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Class a and class b maps (fast path; equal to ``dense_tongue_and_bound``).

    Args:
      retina: ``[H, W, *lanes]`` float32 darkness proportions in [0, 1]; trailing lane axes are
        independent retinas (the reflex's batch).
    Returns:
      ``(a, b)``, each ``[n_orient, H, W, *lanes]`` firing rates in [0, 1].
    """
    a, b = orient_maps(retina, config)
    return jnp.stack(a), jnp.stack(b)
