"""The two-finger hand (paper Fig. 1): its one definition (``Hand``), its parts in the hand's frame,
the receptive-field kernels built from them, and the footprint test that says whether a command is
geometrically sound.

Hand frame (CONVENTIONS.md): ``s`` along ``theta`` (palm toward fingertips), ``t`` along the left
normal ``(-sin theta, cos theta)``, origin at the palm centre. For an opening ``width``:

  slot          0 <= s <= l,   |t| <= width / 2
  left finger   0 <= s <= l,   width / 2 <= t <= width / 2 + fw
  right finger  0 <= s <= l,   -width / 2 - fw <= t <= -width / 2
  palm        -fw <= s <= 0,   |t| <= width / 2 + fw

Kernels are rasterised by area (``tectum.raster``): a rotated field gives each retina square the exact
area of the square it covers, so the diagonal cells are as faithful as the axis-aligned ones.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from tectum.raster import rasterise

__all__ = ["Hand", "HAND", "as_hand", "clear", "clear_each", "HandDimensions", "parts", "rect_polygon", "field_kernel", "footprint", "sound", "Footprint",
           "FINGER_TOL", "PALM_TOL", "SLOT_MIN", "INNER_MIN", "UNSEEN_TOL"]

# Soundness tolerances, in retina squares of dark area. "Nearly empty": a finger or the palm may
# brush at most a quarter square (5% of a default finger); the slot must hold at least one square of
# object, at least half a square of it in the slot's inner half (0 <= s <= l/2, toward the palm).
FINGER_TOL = 0.25
PALM_TOL = 0.25
SLOT_MIN = 1.0
INNER_MIN = 0.5
# What the retina does not show is unknown, not empty (CONVENTIONS.md): the fingers and the palm
# together may reach at most a quarter square onto unseen squares (outside the retina, or where
# ``seen`` is False), a graze of the quadrature at the retina's edge, no more.
UNSEEN_TOL = 0.25


@dataclasses.dataclass(frozen=True)
class Hand:
    """The two-finger hand, defined once: the reflex (``ReflexConfig.hand``), the footprint test, the
    serial reflex and the simulated hand (``TrialConfig.hand``, ``sim.world``) all read it from here.

    Hashable and immutable: it is a static field of ``ReflexConfig`` (part of the jit cache key) and
    keys the kernel caches whole, never as loose floats. Lengths in retina units (1 unit = 1 cm).

    max_opening: ``w``, the widest gap between the fingers' inner faces (paper Fig. 1: 5 units); the
      width of the class a cells' excitatory region.
    finger_length: ``l`` (5): the length of the fingers, the slot and the class b cells.
    finger_width: ``fw`` (1): the fingers' thickness, the class b cells' inhibitory row, the palm's depth.
    finger_depth: how far below the palm the fingertips reach (4 cm, the simulated fingers' height):
      the vertical geometry a height retina needs (issue 12); the darkness reflex does not read it.
    """

    max_opening: float = 5.0
    finger_length: float = 5.0
    finger_width: float = 1.0
    finger_depth: float = 4.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise TypeError(f"Hand.{f.name} is a number (retina units), got {v!r}")
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Hand.{f.name} must be positive and finite, got {v!r}")
            object.__setattr__(self, f.name, float(v))  # Hand(5) and Hand(5.0): one cache key

    def replace(self, **changes) -> "Hand":
        return dataclasses.replace(self, **changes)



class HandDimensions:
    """Read-only views of ``self.hand``'s dimensions, for the configs that carry a ``Hand``
    (``ReflexConfig``, ``TrialConfig``)."""

    @property
    def max_opening(self) -> float:
        """``hand.max_opening``."""
        return self.hand.max_opening

    @property
    def finger_length(self) -> float:
        """``hand.finger_length``."""
        return self.hand.finger_length

    @property
    def finger_width(self) -> float:
        """``hand.finger_width``."""
        return self.hand.finger_width


HAND = Hand()  # the paper's hand


def as_hand(hand) -> Hand:
    """``hand`` itself, or the ``.hand`` of a config that carries one (``ReflexConfig``, ``TrialConfig``)."""
    hand = getattr(hand, "hand", hand)
    if not isinstance(hand, Hand):
        raise TypeError(f"expected a tectum.hand.Hand (or a config with a .hand), got {type(hand).__name__}")
    return hand


def parts(width: float, length: float, fw: float) -> dict[str, tuple[float, float, float, float]]:
    """The hand's parts as rectangles ``(s0, s1, t0, t1)`` in the hand frame, for an opening ``width``."""
    h = width / 2.0
    return {
        "slot": (0.0, length, -h, h),
        "inner": (0.0, length / 2.0, -h, h),
        "left": (0.0, length, h, h + fw),
        "right": (0.0, length, -h - fw, -h),
        "palm": (-fw, 0.0, -h - fw, h + fw),
    }


def rect_polygon(theta: float, origin, rect) -> np.ndarray:
    """Counter-clockwise ``[4, 2]`` (x, y) vertices of hand-frame rectangle ``rect`` at pose
    ``(origin, theta)``."""
    s0, s1, t0, t1 = rect
    u = np.array([math.cos(theta), math.sin(theta)])
    n = np.array([-math.sin(theta), math.cos(theta)])
    corners = [(s0, t0), (s1, t0), (s1, t1), (s0, t1)]  # CCW in (s, t), a proper rotation keeps it CCW
    return np.array([np.asarray(origin, float) + s * u + t * n for s, t in corners])


@functools.lru_cache(maxsize=None)
def field_kernel(theta: float, rect: tuple, radius: int, anchor_s: float = 0.0) -> np.ndarray:
    """Area-weighted kernel ``[2r+1, 2r+1]`` of a receptive field.

    ``rect`` is in the hand frame of a hand at orientation ``theta`` whose palm lies ``anchor_s``
    units behind the cell; the cell sits at the centre square of the kernel. Entry ``[r + di, r + dj]``
    is the area of retina square ``(i + di, j + dj)`` that the field covers for the cell at ``(i, j)``.
    """
    s0, s1, t0, t1 = rect
    poly = rect_polygon(theta, (0.0, 0.0), (s0 - anchor_s, s1 - anchor_s, t0, t1))
    size = 2 * radius + 1
    k = rasterise([poly], (size, size), origin=(-radius - 0.5, -radius - 0.5), check=False)
    covered = abs((s1 - s0) * (t1 - t0))
    if abs(k.sum() - covered) > 1e-6 * max(1.0, covered):
        raise ValueError(f"kernel radius {radius} too small for field {rect} at theta={theta:.3f}")
    return k


class Footprint(NamedTuple):
    """Dark area (retina squares) under each part of the hand at a command; leaves shaped like the
    command's batch."""
    slot: jax.Array
    inner: jax.Array
    left: jax.Array
    right: jax.Array
    palm: jax.Array
    unseen: jax.Array = 0.0


_SUB = 8  # quadrature points per unit length


def footprint(retina: jax.Array, command, hand: Hand = HAND, seen=None, slot_retina=None,
              points: int = _SUB) -> Footprint:
    """Dark area under the slot, its inner half, both fingers and the palm for one command (on seen
    squares), and ``unseen``: the area of both fingers and the palm on squares the retina did not see.

    Args:
      retina: ``[H, W]`` darkness proportions.
      command: anything with ``x, y, theta, width`` scalars (a ``GraspCommand``) in retina units.
      hand: the ``Hand`` (or a config carrying one).
      seen: ``[H, W]`` bool, the squares the retina saw (default: all); outside the retina is unseen.
      slot_retina: ``[H, W]``, what the slot and its inner half read (default: ``retina``; the height
        reflex's grip sheet, where the fingers and palm read its obstacle sheet), or a tuple of ``M``
        such maps read at the same points (``slot`` and ``inner`` are then ``[M]``).
      points: quadrature points per unit length (static; default ``_SUB``).
    Returns:
      ``Footprint`` of scalars, in retina squares. Quadrature: ``points`` points per unit along each
      side of every part (exact up to the parts' edges, error below 1/points of the perimeter).
    """
    hand = as_hand(hand)
    h_, w_ = retina.shape
    max_opening, l, fw = hand.max_opening, hand.finger_length, hand.finger_width
    width = jnp.clip(command.width, 0.0, max_opening)
    half = width / 2.0
    c, s = jnp.cos(command.theta), jnp.sin(command.theta)

    def overlap(s0, s1, t0, t1, ns, nt, retina=retina):
        # ns x nt midpoints of the rectangle; the rectangle's size may be traced (t depends on width).
        fs = (jnp.arange(ns) + 0.5) / ns
        ft = (jnp.arange(nt) + 0.5) / nt
        ss = s0 + (s1 - s0) * fs[:, None]
        tt = t0 + (t1 - t0) * ft[None, :]
        px = command.x + ss * c - tt * s
        py = command.y + ss * s + tt * c
        j = jnp.floor(px).astype(jnp.int32)
        i = jnp.floor(py).astype(jnp.int32)
        ic, jc = jnp.clip(i, 0, h_ - 1), jnp.clip(j, 0, w_ - 1)
        inside = (i >= 0) & (i < h_) & (j >= 0) & (j < w_)
        if seen is not None:
            inside = inside & seen[ic, jc]
        area = jnp.abs((s1 - s0) * (t1 - t0))
        read = jnp.stack([m[ic, jc] for m in retina]) if isinstance(retina, tuple) else retina[ic, jc]
        val = jnp.where(inside, read, 0.0)
        # (dark area on seen squares, area on unseen squares)
        return jnp.mean(val, (-2, -1)) * area, (1.0 - jnp.mean(inside.astype(jnp.float32))) * area

    n_l = int(math.ceil(points * l))
    n_f = int(math.ceil(points * fw))
    n_w = int(math.ceil(points * (max_opening + 2 * fw)))
    left, right, palm = (overlap(0.0, l, half, half + fw, n_l, n_f), overlap(0.0, l, -half - fw, -half, n_l, n_f),
                         overlap(-fw, 0.0, -half - fw, half + fw, n_f, n_w))
    return Footprint(
        slot=overlap(0.0, l, -half, half, n_l, n_w, retina if slot_retina is None else slot_retina)[0],
        inner=overlap(0.0, l / 2, -half, half, n_l // 2 + 1, n_w, retina if slot_retina is None else slot_retina)[0],
        left=left[0], right=right[0], palm=palm[0],
        unseen=left[1] + right[1] + palm[1],
    )


def clear(retina: jax.Array, command, config, seen=None) -> jax.Array:
    """The reflex's own veto: the hand of ``command`` would be sound on ``retina`` (``sound`` with
    the hand of ``config``, a ``ReflexConfig``, on the squares ``seen``)."""
    return sound(retina, command, config.hand, seen)


def clear_each(retina, commands, config, seen=None, test=clear) -> jax.Array:
    """``test`` (``clear``, or e.g. ``tectum.height.clear``) of every candidate command: leaves
    ``[n, *lanes]``, returns ``[n, *lanes]`` (one footprint program for all candidates, not one per
    candidate). ``retina`` is what ``test`` reads: an array, or a tuple of arrays, ``[H, W, *lanes]``."""
    shape = jax.tree_util.tree_leaves(retina)[0].shape
    if seen is None:
        seen = jnp.ones(shape, bool)
    each = jax.vmap(test, in_axes=(None, 0, None, None))
    if len(shape) == 2:
        return each(retina, commands, config, seen)
    if len(shape) != 3:
        raise ValueError(f"the motor stage takes [H, W] or [H, W, lanes] retinas, got {shape}")
    return jax.vmap(each, in_axes=(2, 1, None, 2), out_axes=1)(retina, commands, config, seen)


def sound(retina: jax.Array, command, hand: Hand = HAND, seen=None, slot_retina=None) -> jax.Array:
    """Whether a command is geometrically sound (CONVENTIONS.md): both fingers and the palm on
    (nearly) empty, seen retina (at most ``UNSEEN_TOL`` of them outside the retina or on squares not
    ``seen``: what the retina does not show is unknown, not empty), the slot holding a real part of an
    object that reaches its inner half, ``0 < width <= max_opening`` and every number finite. Works
    under ``jit`` and ``vmap``.

    Args:
      retina: ``[H, W]``.
      command: ``x, y, theta, width`` scalars.
      hand: the ``Hand`` (or a config carrying one).
      seen: ``[H, W]`` bool, the squares the retina saw (default: all of them).
      slot_retina: what the slot reads, if not ``retina`` (``footprint``).
    Returns:
      bool scalar.
    """
    hand = as_hand(hand)
    max_opening = hand.max_opening
    f = footprint(retina, command, hand, seen, slot_retina)
    finite = jnp.isfinite(command.x) & jnp.isfinite(command.y) & jnp.isfinite(command.theta) & jnp.isfinite(command.width)
    ok_width = (command.width > 0) & (command.width <= max_opening + 1e-4)
    return (finite & ok_width & (f.left <= FINGER_TOL) & (f.right <= FINGER_TOL) & (f.palm <= PALM_TOL)
            & (f.unseen <= UNSEEN_TOL) & (f.slot >= SLOT_MIN) & (f.inner >= INNER_MIN))
