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

Firing is a rectified weighted overlap, normalised to [0, 1] by the excitatory area:
  a = relu(E_a - g I_a) / (w l),   b = relu(E_b - g I_b) / (w l / 2),   g = ``config.inhibition``.
All 4 n_orient kernels are one stacked convolution (no per-orientation loop); they are rasterised by
area once per hand and cached.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from tectum.config import ReflexConfig
from tectum.hand import field_kernel

__all__ = ["kernels", "tongue_and_bound", "kernel_radius"]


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


def tongue_and_bound(retina: jnp.ndarray, config: ReflexConfig) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Class a and class b maps for one retina.

    Args:
      retina: ``[H, W]`` float32 darkness proportions in [0, 1].
    Returns:
      ``(a, b)``, each ``[n_orient, H, W]`` firing rates in [0, 1].
    """
    k = kernels(config)
    n, f, s, _ = k.shape
    maps = correlate(retina, k.reshape(n * f, s, s)).reshape(n, f, *retina.shape)
    g = config.inhibition
    w, l = config.max_opening, config.finger_length
    a = maps[:, 0] / (w * l) * jnp.exp(-g * maps[:, 1])
    b = maps[:, 2] / (w * l / 2) * jnp.exp(-g * maps[:, 3])
    return a, b
