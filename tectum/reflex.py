"""The reflex, composed: retina -> detectors (a, b) -> concurrence (d, e, c) -> selection -> motor.

Every stage is a pure function of one retina ``[H, W]``; ``sheets`` lifts them over any leading batch
dimensions with one ``vmap``. ``reflex``, the hot path, instead moves the batch to a trailing lane axis
``[H, W, N]`` (every stage accepts trailing lanes), so that each shifted-slice tap of the detectors, the
read-outs and the pooling is one contiguous vector operation, and it skips the d and e maps that only
plots need (``tectum.concurrence.finger_room``). Both are jit-compiled (the config's static fields are
part of the cache key, its traced fields are arguments).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from tectum.concurrence import concurrence, orient_finger_room
from tectum.config import ReflexConfig
from tectum.detectors import orient_maps, tongue_and_bound
from tectum.motor import GraspCommand, command_from_openings, motor_command
from tectum.select import orient_select, select

__all__ = ["Sheets", "reflex", "sheets", "validate"]


class Sheets(NamedTuple):
    """Every intermediate map of one reflex (leading batch dimensions as the retina's).

    a, b: ``[K, H, W]`` class a (tongue) and class b (inward boundedness) firing.
    d, e: ``[n_openings, K, H, W]`` left- and right-finger concurrence, one per finger opening.
    c: ``[K, H, W]`` palm cells (concurrent d and e).
    regions: ``[K, H, W]`` pooled, biased c firing of the region centred on each cell.
    winner: ``[K, H, W]`` the soft winner-take-all over regions (sums to one).
    membership: ``[K, H, W]`` each cell's share of the chosen region.
    command: the ``GraspCommand``.
    """
    a: jnp.ndarray
    b: jnp.ndarray
    d: jnp.ndarray
    e: jnp.ndarray
    c: jnp.ndarray
    regions: jnp.ndarray
    winner: jnp.ndarray
    membership: jnp.ndarray
    command: GraspCommand


def _sheets_one(retina: jnp.ndarray, config: ReflexConfig) -> Sheets:
    finite = jnp.all(jnp.isfinite(retina))
    clean = jnp.where(finite, retina, 0.0)
    with jax.named_scope("detectors"):
        a, b = tongue_and_bound(clean, config)
    with jax.named_scope("concurrence"):
        d, e, c = concurrence(a, b, config)
    with jax.named_scope("select"):
        regions, winner, membership, strength = select(c, config)
    with jax.named_scope("motor_command"):
        cmd = motor_command(clean, c, d, e, membership, strength, config)
    return Sheets(a, b, d, e, c, regions, winner, membership, _vouched(cmd, finite, strength, config))


def _vouched(cmd, finite, strength, config) -> GraspCommand:
    """``cmd`` valid only where the retina was finite, the motor stage's footprint check passed and
    the chosen region fired above ``config.min_strength``."""
    return cmd._replace(valid=finite & cmd.valid & (strength > config.min_strength))


def _check(retina) -> jnp.ndarray:
    if not hasattr(retina, "shape") or not hasattr(retina, "dtype"):
        retina = jnp.asarray(retina)
    if retina.ndim < 2:
        raise ValueError(f"a retina is an array (..., H, W); got shape {tuple(retina.shape)}")
    if not jnp.issubdtype(retina.dtype, jnp.floating) and not jnp.issubdtype(retina.dtype, jnp.integer) \
            and retina.dtype != jnp.bool_:
        raise TypeError(f"a retina holds darkness proportions (floats); got dtype {retina.dtype}")
    if retina.shape[-1] < 1 or retina.shape[-2] < 1:
        raise ValueError(f"a retina needs H, W >= 1; got shape {tuple(retina.shape)}")
    return jnp.asarray(retina, jnp.float32)


def _lift(fn, retina, config):
    batch = retina.shape[:-2]
    flat = retina.reshape((-1,) + retina.shape[-2:])
    out = jax.vmap(fn, in_axes=(0, None))(flat, config)
    return jax.tree_util.tree_map(lambda v: v.reshape(batch + v.shape[1:]), out)


def _command_lanes(retina: jnp.ndarray, config: ReflexConfig) -> GraspCommand:
    """The reflex on ``retina [H, W, L]`` (L independent retinas on the lane axis): commands ``[L]``.
    Maps travel between stages as tuples of per-orientation ``[H, W, L]`` arrays."""
    finite = jnp.all(jnp.isfinite(retina), axis=(0, 1))
    clean = jnp.where(finite, retina, 0.0)
    with jax.named_scope("detectors"):
        a, b = orient_maps(clean, config)
    with jax.named_scope("concurrence"):
        c, o_left, o_right = orient_finger_room(a, b, config)
    with jax.named_scope("select"):
        _, _, membership, strength = orient_select(c, config)
    with jax.named_scope("motor_command"):
        cmd = command_from_openings(clean, c, o_left, o_right, membership, strength, config)
    return _vouched(cmd, finite, strength, config)


LANE_CHUNK = {"cpu": 32}  # retinas per pass of the lane program, by backend (others: the whole batch)


def over_lanes(program, retina, config, lanes_per_sheet: int = 1):
    """``program(sheets [H, W, N], config)`` (leaves ``[N]``) on ``retina (..., H, W)``, leaves shaped
    like its batch. Batches above ``LANE_CHUNK / lanes_per_sheet`` sheets run chunk by chunk
    (``lax.map``, one compiled chunk program): a chunk's maps stay in cache, where a whole batch's
    [H, W, N] maps are streamed from memory by every stage (on this 2-core CPU, throughput at batch
    1024 was half that at batch 32-64). A GPU wants the whole batch at once, so there is no chunking
    off the CPU. ``lanes_per_sheet``: lanes the program makes of each sheet (``tectum.height``: one a
    height slice), so a chunk holds as many lanes as the darkness reflex's."""
    chunk = LANE_CHUNK.get(jax.default_backend())
    chunk = None if chunk is None else max(1, chunk // lanes_per_sheet)
    batch = retina.shape[:-2]
    flat = retina.reshape((-1,) + retina.shape[-2:])
    n, (h, w) = flat.shape[0], flat.shape[1:]
    if chunk is None or n <= chunk:
        out = program(jnp.moveaxis(flat, 0, -1), config)
    else:
        m = -(-n // chunk)
        flat = jnp.pad(flat, [(0, m * chunk - n), (0, 0), (0, 0)])  # empty retinas: not valid
        chunks = jnp.moveaxis(flat.reshape(m, chunk, h, w), 1, -1)
        out = jax.lax.map(lambda x: program(x, config), chunks)
        out = jax.tree_util.tree_map(lambda v: v.reshape(-1)[:n], out)
    return jax.tree_util.tree_map(lambda v: v.reshape(batch), out)


@jax.jit
def _reflex(retina, config):
    return over_lanes(_command_lanes, retina, config)


@jax.jit
def _sheets(retina, config):
    return _lift(_sheets_one, retina, config)


def reflex(retina, config: ReflexConfig = ReflexConfig()) -> GraspCommand:
    """The grasp reflex: one motor command per retina.

    Args:
      retina: ``(..., H, W)`` darkness proportions in [0, 1] (float; cast to float32).
      config: ``ReflexConfig``.
    Returns:
      ``GraspCommand`` whose leaves have the retina's leading shape: palm ``x, y`` (retina units),
      ``theta`` (radians), ``width`` (retina units), ``strength`` and ``valid``. ``valid`` is False
      where nothing graspable is excited or the retina holds a non-finite value (then the other
      fields are meaningless). Differentiable in the retina; ``jax.jit``-compiled.
    Raises:
      ValueError, TypeError: at trace time, for a retina of the wrong rank or dtype.
    """
    return _reflex(_check(retina), config)


def sheets(retina, config: ReflexConfig = ReflexConfig()) -> Sheets:
    """Every intermediate map of the reflex, for plots and analysis (see ``Sheets``)."""
    return _sheets(_check(retina), config)


def validate(retina) -> np.ndarray:
    """Eager check of a retina; returns it as float32 numpy or raises ``ValueError``.

    Raises:
      ValueError: naming the bad cells: a shape that is not ``(..., H, W)``, non-finite values, or
        values outside [0, 1].
    """
    r = np.asarray(retina)
    if r.ndim < 2 or r.shape[-1] < 1 or r.shape[-2] < 1:
        raise ValueError(f"a retina is an array (..., H, W) with H, W >= 1; got shape {r.shape}")
    if not (np.issubdtype(r.dtype, np.floating) or np.issubdtype(r.dtype, np.integer) or r.dtype == bool):
        raise ValueError(f"a retina holds darkness proportions (numbers); got dtype {r.dtype}")
    r = r.astype(np.float64)
    for what, bad in (("non-finite", ~np.isfinite(r)),
                      ("outside [0, 1]", np.isfinite(r) & ((r < 0) | (r > 1)))):
        if bad.any():
            idx = np.argwhere(bad)
            shown = ", ".join(str(tuple(int(v) for v in i)) for i in idx[:8])
            more = f" and {len(idx) - 8} more" if len(idx) > 8 else ""
            raise ValueError(f"retina has {len(idx)} {what} cell(s) at {shown}{more}")
    return r.astype(np.float32)
