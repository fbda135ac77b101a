"""``ReflexConfig``: the hand, the sheets' sizes, and the reflex's gains, as one frozen pytree."""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from tectum.hand import HAND, Hand, HandDimensions

__all__ = ["ReflexConfig"]


_HAND_FIELDS = tuple(f.name for f in dataclasses.fields(Hand))
# The traced gains' domains: each is a rate, a cost or a threshold, never negative. temperature = 0 is
# the hard winner-take-all (tectum.select).
_DOMAINS = {"inhibition": 0.0, "temperature": 0.0, "bias_turn": 0.0, "bias_reach": 0.0, "clearance": 0.0,
            "min_strength": 0.0}


def _concrete(value):
    """``value`` as a float64 numpy array when it is a concrete number or array; ``None`` for a tracer
    (a config rebuilt inside ``jit`` or ``vmap``, checked where it was made) or anything else JAX may
    put in a leaf's place."""
    if value is None or isinstance(value, jax.core.Tracer):
        return None
    try:
        return np.asarray(value, np.float64)
    except (TypeError, ValueError):
        return None


@dataclasses.dataclass(frozen=True, kw_only=True)
class ReflexConfig(HandDimensions):
    """Parameters of the grasp reflex; defaults are the paper's.

    Static fields fix array shapes (kernel sizes, map counts) and are part of the jit cache key; the
    traced fields are array leaves, so a sweep over them is a ``jax.vmap`` over configs.

    Keyword arguments only. The hand is one field, ``hand`` (a ``tectum.hand.Hand``); its sizes read
    as ``config.max_opening``, ``config.finger_length``, ``config.finger_width`` (read-only). Build a
    config for another hand with ``ReflexConfig(hand=Hand(max_opening=7.0))`` or
    ``config.replace(max_opening=7.0)`` (``replace`` routes the hand's field names into ``hand``);
    ``ReflexConfig(max_opening=7.0)`` raises a ``TypeError`` that says so.

    Static:
      hand: the ``Hand`` (paper Fig. 1): ``max_opening`` is the width of the class a cells' excitatory
        region, ``finger_length`` the length of the class b cells and of the slot, ``finger_width`` the
        width of the class b cells' inhibitory row and the palm's depth.
      n_orient: cell orientations ``k * 2 pi / n_orient`` (paper: eight, every 45 degrees).
      n_openings: finger positions each class d (e) cell can report; the width command is their
        firing-weighted mean (openings ``max_opening * (j + 1) / n_openings``).
      region_size: side, in cells, of a selection region.
      region_orients: orientations a selection region spans (3: its own and both neighbours;
        ``n_orient`` gives the paper's purely spatial regions).
      veto: check the hand's footprint at the command against the retina and fall back or withhold
        it (the negative information the paper asks for; ``False`` gives the paper's bare average).
      fit: with ``veto``, fit the hand of the command to the object by negative information
        (``tectum.fit``: palm stand-off for fingertip grasps of short parts, centring, the widest sound
        opening, judged on a sub-square picture of the partly dark squares; unseen squares never
        empty); ``False`` gives the square-level footprint veto (``tectum.hand.clear``) of the bare
        command.
      adapt: run the retina's adaptation stage (``tectum.adapt``: table level removed, Weber contrast,
        contrast gain control) before the detectors; ``False`` gives the paper's raw retina. The
        identity on an exact retina.
      surround: half-size, in squares, of the adaptation's surround window (the table level is read
        over ``2 surround + 1`` squares: wider than any object the hand can hold).
    Traced:
      inhibition: gain of every inhibitory field relative to the excitatory ones (per unit area).
      temperature: the soft winner-take-all's temperature, relative to the strongest region; 0 gives
        the hard winner-take-all (equal shares among tied regions).
      bias_turn: awkwardness cost of turning the hand half a circle from the start pose.
      bias_reach: awkwardness cost of moving the palm across the whole retina.
      clearance: how far the fingers open beyond the object's estimated width, on each side.
      min_strength: class c excitation below which nothing counts as graspable (``valid=False``).
      noise_gain: the adaptation's soft threshold in units of the estimated sensor noise.
      grey_threshold: the adaptation's soft threshold where grey spreads beyond the edges (defocus,
        shadows).
      start_pose: the hand's resting ``(x, y, theta)`` in retina units and radians; ``None`` means
        CONVENTIONS.md's default for whatever retina it meets, ``(W, H / 2, pi)``.

    Concrete traced values are checked at construction (``ValueError``): the gains finite and
    non-negative, ``start_pose`` one finite pose of shape ``(3,)``. Values that are tracers (a config
    built inside ``jit`` or ``vmap``) pass unchecked.
    """

    hand: Hand = dataclasses.field(default=HAND, metadata=dict(static=True))
    n_orient: int = dataclasses.field(default=8, metadata=dict(static=True))
    n_openings: int = dataclasses.field(default=5, metadata=dict(static=True))
    region_size: int = dataclasses.field(default=5, metadata=dict(static=True))
    region_orients: int = dataclasses.field(default=3, metadata=dict(static=True))
    veto: bool = dataclasses.field(default=True, metadata=dict(static=True))
    adapt: bool = dataclasses.field(default=True, metadata=dict(static=True))
    fit: bool = dataclasses.field(default=True, metadata=dict(static=True))
    surround: int = dataclasses.field(default=12, metadata=dict(static=True))
    inhibition: Any = 2.0
    temperature: Any = 0.002
    bias_turn: Any = 1.0
    bias_reach: Any = 1.0
    clearance: Any = 1.0
    min_strength: Any = 1e-9
    noise_gain: Any = 2.5
    grey_threshold: Any = 0.2
    start_pose: Optional[Any] = None

    def __post_init__(self):
        if not isinstance(self.hand, Hand):
            raise TypeError(f"ReflexConfig.hand is a tectum.hand.Hand, got {type(self.hand).__name__}")
        if self.n_orient < 1 or self.n_orient % 2:
            raise ValueError(f"n_orient must be a positive even number (fingers face each other), got {self.n_orient}")
        if self.surround < 1:
            raise ValueError(f"surround must be a positive number of squares, got {self.surround}")
        if self.n_openings < 1 or self.region_size < 1 or self.region_size % 2 == 0:
            raise ValueError("n_openings must be >= 1 and region_size a positive odd number")
        if not 1 <= self.region_orients <= self.n_orient or self.region_orients % 2 == 0 and self.region_orients != self.n_orient:
            raise ValueError("region_orients must be odd and at most n_orient (or equal to n_orient)")
        for name, lowest in _DOMAINS.items():
            v = _concrete(getattr(self, name))
            if v is not None and not (np.all(np.isfinite(v)) and np.all(v >= lowest)):
                raise ValueError(f"ReflexConfig.{name} must be finite and >= {lowest}, got {getattr(self, name)!r}")
        sp = _concrete(self.start_pose)
        if sp is not None and (sp.shape != (3,) or not np.all(np.isfinite(sp))):
            raise ValueError(f"start_pose is one finite (x, y, theta), shape (3,), got shape {sp.shape}: a sweep "
                             "over start poses replaces it inside the vmap (config.replace(start_pose=p))")

    @property
    def orientations(self):
        """Cell orientations in radians, ``[n_orient]``."""
        return [2 * math.pi * k / self.n_orient for k in range(self.n_orient)]

    def resolved_start_pose(self, shape) -> jax.Array:
        """The start pose ``[3]`` for a retina of ``shape = (H, W)``."""
        if self.start_pose is None:
            h, w = shape
            return jnp.array([float(w), h / 2.0, math.pi], jnp.float32)
        return jnp.asarray(self.start_pose, jnp.float32)

    def replace(self, **changes) -> "ReflexConfig":
        """A copy with ``changes``; the hand's field names (``max_opening=...``) change ``hand``."""
        moved = {k: changes.pop(k) for k in _HAND_FIELDS if k in changes}
        if moved:
            changes["hand"] = changes.get("hand", self.hand).replace(**moved)
        return dataclasses.replace(self, **changes)


def _refuse_hand_fields(init):
    @functools.wraps(init)
    def __init__(self, *args, **kwargs):
        moved = [k for k in _HAND_FIELDS if k in kwargs]
        if moved:
            raise TypeError(f"ReflexConfig({moved[0]}=...): the hand is one field now; write "
                            f"ReflexConfig(hand=Hand({moved[0]}=...)) or config.replace({moved[0]}=...)")
        init(self, *args, **kwargs)
    return __init__


ReflexConfig.__init__ = _refuse_hand_fields(ReflexConfig.__init__)


jax.tree_util.register_dataclass(
    ReflexConfig,
    data_fields=[f.name for f in dataclasses.fields(ReflexConfig) if not f.metadata.get("static")],
    meta_fields=[f.name for f in dataclasses.fields(ReflexConfig) if f.metadata.get("static")],
)
