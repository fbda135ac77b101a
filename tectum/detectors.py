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
The kernels are rasterised by area once per ``Hand`` and cached. ``dense_tongue_and_bound`` applies all
``4 n_orient`` of them as one stacked dense convolution: the plain reference, the oracle of the tests.
``tongue_and_bound`` computes the same maps as sparse shift-and-add programs (``field_sums``): kernels that coincide
(the slot and the finger row of opposite orientations are the same field) are applied once, and each
is a sum over its nonzero taps only (a 45 degree field touches about 40 of its 121 squares, an axis one
5 to 25), each tap a shifted slice of the zero-padded retina. Taps of area below ``TAP_TOL`` are
dropped (at most ``121 * TAP_TOL`` of area per field, far below float32 resolution of the sums). The
code works on any trailing lane axes ``[H, W, *lanes]``: the reflex puts its batch there, so every tap
is a contiguous vector operation. The reflex's own lane form (``tectum._lanes.orient_maps``) keeps the
orientations as separate arrays, never stacked (a concatenate fused with its producers is many times
slower on the CPU, and so is a pad fused into its slices: the padded sheet is materialised).
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from tectum._numerics import padded, shifted_sum
from tectum.config import ReflexConfig
from tectum.hand import Hand, field_kernel

__all__ = ["kernels", "kernel_radius", "tap_program", "field_sums", "fire", "tongue_and_bound",
           "dense_tongue_and_bound", "TAP_TOL"]

TAP_TOL = 1e-7  # area below which a kernel tap is dropped from the fast path


def kernel_radius(config: ReflexConfig) -> int:
    """Half-size (in squares) of the detector kernels: the farthest field corner must fit."""
    return _radius(config.hand)


def _radius(hand: Hand) -> int:
    w, l, fw = hand.max_opening, hand.finger_length, hand.finger_width
    far = math.hypot(l / 2 + fw, w / 2 + fw)
    return max(1, math.ceil(far - 0.5 - 1e-9))


@functools.lru_cache(maxsize=None)
def _kernels(hand: Hand, n_orient: int) -> np.ndarray:
    w, l, fw = hand.max_opening, hand.finger_length, hand.finger_width
    h = w / 2
    slot = (0.0, l, -h, h)
    flanks = [(0.0, l, h, h + fw), (0.0, l, -h - fw, -h), (-fw, 0.0, -h - fw, h + fw)]
    finger = (0.0, l, -fw / 2, fw / 2)
    inward = (0.0, l, -fw / 2 - h, -fw / 2)
    out = []
    for k in range(n_orient):
        th = 2 * math.pi * k / n_orient
        f = functools.partial(field_kernel, th, radius=_radius(hand), anchor_s=l / 2)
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
    return _kernels(config.hand, config.n_orient)


def correlate(retina: jax.Array, k: np.ndarray) -> jax.Array:
    """Cross-correlate ``retina [H, W]`` with kernels ``[n, S, S]`` (zero outside): ``[n, H, W]``."""
    r = k.shape[-1] // 2
    out = jax.lax.conv_general_dilated(
        retina[None, None], jnp.asarray(k)[:, None], window_strides=(1, 1),
        padding=[(r, r), (r, r)], precision=jax.lax.Precision.HIGHEST)
    return out[0]


def dense_tongue_and_bound(retina: jax.Array, config: ReflexConfig) -> tuple[jax.Array, jax.Array]:
    """Class a and class b maps for one retina by one dense stacked convolution: the reference.

    Args:
      retina: ``[H, W]`` float32 darkness proportions in [0, 1].
    Returns:
      ``(a, b)``, each ``[n_orient, H, W]`` firing rates in [0, 1].
    """
    k = kernels(config)
    n, f, s, _ = k.shape
    maps = correlate(retina, k.reshape(n * f, s, s)).reshape(n, f, *retina.shape)
    return fire(maps[:, 0], maps[:, 1], maps[:, 2], maps[:, 3], config)


def fire(ea: jax.Array, ia: jax.Array, eb: jax.Array, ib: jax.Array, config: ReflexConfig):
    """Class a and b firing from their fields' overlaps (excitatory ``ea``, ``eb``; inhibitory ``ia``,
    ``ib``; any shape): ``a = ea / (w l) exp(-g ia)``, ``b = eb / (w l / 2) exp(-g ib)``."""
    g = config.inhibition
    w, l = config.max_opening, config.finger_length
    a = ea / (w * l) * jnp.exp(-g * ia)
    b = eb / (w * l / 2) * jnp.exp(-g * ib)
    return a, b


@functools.lru_cache(maxsize=None)
def _tap_program(hand: Hand, n_orient: int):
    k = _kernels(hand, n_orient)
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


def tap_program(config: ReflexConfig):
    """The unique kernels as sparse taps: ``(taps, index)`` where ``taps[u]`` is a tuple of
    ``(di, dj, weight)`` (offsets into the retina padded by ``kernel_radius``) and ``index[k][f]``
    names the unique kernel of field ``f`` (a exc., a inh., b exc., b inh.) of orientation ``k``."""
    return _tap_program(config.hand, config.n_orient)


def field_sums(retina: jax.Array, config: ReflexConfig):
    """Every unique field's overlap with ``retina [H, W, *lanes]`` by its sparse taps: ``(sums, index)``,
    ``sums[u]`` of shape ``[H, W, *lanes]`` and ``index`` as ``tap_program``'s."""
    taps, index = tap_program(config)
    xp = padded(retina, kernel_radius(config))
    return [shifted_sum(xp, t, retina.shape[:2]) for t in taps], index


def tongue_and_bound(retina: jax.Array, config: ReflexConfig) -> tuple[jax.Array, jax.Array]:
    """Class a and class b maps by sparse taps (equal to ``dense_tongue_and_bound``).

    Args:
      retina: ``[H, W, *lanes]`` float32 darkness proportions in [0, 1]; trailing lane axes are
        independent retinas.
    Returns:
      ``(a, b)``, each ``[n_orient, H, W, *lanes]`` firing rates in [0, 1].
    """
    sums, index = field_sums(retina, config)
    fields = jnp.stack([jnp.stack([sums[u] for u in row]) for row in index])  # [K, 4, H, W, *lanes]
    return fire(fields[:, 0], fields[:, 1], fields[:, 2], fields[:, 3], config)
