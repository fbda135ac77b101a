"""The reflex, composed: retina -> adaptation -> detectors (a, b) -> concurrence (d, e, c) -> selection -> motor.

Every stage is a pure function of one retina ``[H, W]`` (the first, ``tectum.adapt``, is the retina's
own adaptation, the same in both layouts); ``stages`` is the one sequence of them (with a
``jax.named_scope`` per stage, so a profile reads like the paper's Fig. 2), run in either of two
layouts (``Stages``):

* ``SHEETS``: the stage modules' readable forms on stacked maps ``[K, H, W]``, keeping every map;
  ``sheets`` lifts it over any leading batch dimensions with one ``vmap``.
* ``LANES``: the fast lane forms of ``tectum._lanes`` (internal), the batch on a trailing lane axis
  ``[H, W, N]``, only the command kept. ``reflex`` runs it through ``batched_reflex``, the jitted batch
  program (``tectum.shard`` calls it on each device's shard).

Both are jit-compiled (the config's static fields, the ``Hand`` among them, are part of the cache key;
its traced fields are arguments). Measurements: docs/measurements.md.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from tectum import _lanes
from tectum.adapt import adapt
from tectum._numerics import RANGE_TOL
from tectum.concurrence import concurrence, finger_room
from tectum.config import ReflexConfig
from tectum.detectors import tongue_and_bound
from tectum.motor import GraspCommand, motor_command
from tectum.select import select

__all__ = ["Sheets", "Stages", "SHEETS", "LANES", "stages", "reflex", "sheets", "batched_reflex",
           "check_retina", "check_seen", "validate", "LANE_CHUNK", "RANGE_TOL", "over_lanes"]


class Sheets(NamedTuple):
    """Every intermediate map of one reflex (leading batch dimensions as the retina's).

    retina: ``[H, W]`` the adapted retina the detectors read (``tectum.adapt``; the input itself with
      ``config.adapt = False``); a retina that is not one (non-finite, outside [0, 1]) as zeros.
    a, b: ``[K, H, W]`` class a (tongue) and class b (inward boundedness) firing.
    d, e: ``[n_openings, K, H, W]`` left- and right-finger concurrence, one per finger opening.
    c: ``[K, H, W]`` palm cells (concurrent d and e).
    regions: ``[K, H, W]`` pooled, biased c firing of the region centred on each cell.
    winner: ``[K, H, W]`` the soft winner-take-all over regions (sums to one).
    membership: ``[K, H, W]`` each cell's share of the chosen region.
    command: the ``GraspCommand``.
    """
    retina: jax.Array
    a: jax.Array
    b: jax.Array
    d: jax.Array
    e: jax.Array
    c: jax.Array
    regions: jax.Array
    winner: jax.Array
    membership: jax.Array
    command: GraspCommand


class Stages(NamedTuple):
    """One layout of the reflex's four stages, each ``f(..., config)``:

    detectors: ``retina -> (a, b)``; concurrence: ``(a, b) -> (c, left, right)`` (the fingers'
    evidence: d and e, or each cell's mean openings); select: ``c -> (regions, winner, membership,
    strength)``; motor: ``(retina, c, left, right, membership, strength, config, seen) -> GraspCommand``.
    """
    detectors: Callable
    concurrence: Callable
    select: Callable
    motor: Callable


def _c_first(a, b, config):
    d, e, c = concurrence(a, b, config)
    return c, d, e


SHEETS = Stages(tongue_and_bound, _c_first, select, motor_command)
LANES = Stages(_lanes.orient_maps, _lanes.orient_finger_room, _lanes.orient_select, _lanes.command_from_openings)


def stages(retina: jax.Array, config: ReflexConfig, layout: Stages = SHEETS, seen=None):
    """The reflex's stage sequence, once for both layouts.

    Args:
      retina: ``[H, W, *lanes]`` (``SHEETS``: one retina ``[H, W]``; ``LANES``: ``[H, W, L]``).
      layout: ``SHEETS`` or ``LANES``.
      seen: bool like ``retina``, the squares it saw (default: all; see ``reflex``).
    Returns:
      ``(maps, command)``: ``maps = (adapted, a, b, c, left, right, regions, winner, membership)`` in the
      layout's form, and the ``GraspCommand`` (leaves ``[*lanes]``), valid only where the retina was
      a retina (every value finite and in [0, 1], up to ``RANGE_TOL``), the motor stage's footprint
      check passed and the chosen region fired above ``config.min_strength``. A retina that is not
      is read as empty.
    """
    readable = jnp.all(jnp.isfinite(retina) & (retina >= -RANGE_TOL) & (retina <= 1.0 + RANGE_TOL), axis=(0, 1))
    with jax.named_scope("adapt"):
        clean, edges = adapt(jnp.where(readable, retina, 0.0), config, with_outline=True)
    with jax.named_scope("detectors"):
        a, b = layout.detectors(clean, config)
    with jax.named_scope("concurrence"):
        c, left, right = layout.concurrence(a, b, config)
    with jax.named_scope("select"):
        regions, winner, membership, strength = layout.select(c, config)
    with jax.named_scope("motor_command"):
        cmd = layout.motor(edges, c, left, right, membership, strength, config, seen)
    cmd = cmd._replace(valid=readable & cmd.valid & (strength > config.min_strength))
    return (clean, a, b, c, left, right, regions, winner, membership), cmd


def _sheets_one(retina: jax.Array, seen: jax.Array, config: ReflexConfig) -> Sheets:
    (adapted, a, b, c, d, e, regions, winner, membership), cmd = stages(retina, config, SHEETS, seen)
    return Sheets(adapted, a, b, d, e, c, regions, winner, membership, cmd)


def check_retina(retina) -> jax.Array:
    """``retina`` as a float32 array ``(..., H, W)``, or ``ValueError`` / ``TypeError`` for a wrong rank
    or dtype (at trace time; values are judged inside the reflex, see ``reflex``)."""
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


def check_seen(seen, retina) -> jax.Array:
    """``seen`` as bool of ``retina``'s shape (all True where None; a ``[H, W]`` mask serves a whole
    batch), or ``ValueError`` for a shape that does not fit."""
    if seen is None:
        return jnp.ones(retina.shape, bool)
    seen = jnp.asarray(seen)
    if seen.shape[-2:] != retina.shape[-2:] or seen.ndim > retina.ndim:
        raise ValueError(f"seen must be (..., H, W) like the retina {tuple(retina.shape)}, got {tuple(seen.shape)}")
    return jnp.broadcast_to(seen.astype(bool), retina.shape)


def _lift(fn, retina, seen, config):
    batch = retina.shape[:-2]
    flat = retina.reshape((-1,) + retina.shape[-2:])
    out = jax.vmap(fn, in_axes=(0, 0, None))(flat, seen.reshape(flat.shape), config)
    return jax.tree_util.tree_map(lambda v: v.reshape(batch + v.shape[1:]), out)


BUCKET = 32  # batches run padded to a power of two up to BUCKET scenes, above it to a multiple of it


def bucket(n: int) -> int:
    """The batch size that the compiled program for a batch of ``n`` scenes has: the next power of two
    up to ``BUCKET`` (1, 2, 4, 8, 16, 32), above it the next multiple of ``BUCKET``. Batches of 12, 13
    and 16 scenes share one program instead of compiling three (20-30 s each on 2 CPU cores); the
    padding costs at most 2x at a batch of a few scenes, and nothing above ``BUCKET`` on the CPU, whose
    passes are ``LANE_CHUNK`` = ``BUCKET`` retinas anyway."""
    if n <= 1:
        return max(n, 0)
    return 1 << (n - 1).bit_length() if n <= BUCKET else -(-n // BUCKET) * BUCKET


def run_bucketed(program, arrays, rank: int, *static):
    """``program(*flat, *static)`` on ``arrays`` (each ``[..., *core]``, ``core`` their last ``rank``
    axes, one leading shape): flattened to ``[n, *core]`` and padded with zeros to ``bucket(n)`` (an
    empty, unseen scene: not valid) outside the jitted program, so that batch shapes of one bucket
    share one compiled program. Leaves ``[m, ...]`` come back ``[..., ...]``, padding dropped. Inside a
    trace (a caller's ``jit``, ``grad`` or ``vmap``) nothing is padded: the caller compiles once."""
    batch = arrays[0].shape[:arrays[0].ndim - rank]
    flat = [a.reshape((-1,) + a.shape[a.ndim - rank:]) for a in arrays]
    n = flat[0].shape[0]
    m = n if any(isinstance(a, jax.core.Tracer) for a in flat) else bucket(n)
    if m != n:
        flat = [jnp.pad(a, [(0, m - n)] + [(0, 0)] * rank) for a in flat]
    out = program(*flat, *static)
    return jax.tree_util.tree_map(lambda v: v[:n].reshape(batch + v.shape[1:]), out)


def _command_lanes(retina: jax.Array, seen: jax.Array, config: ReflexConfig) -> GraspCommand:
    return stages(retina, config, LANES, seen)[1]


LANE_CHUNK = {"cpu": 32}  # retinas per pass of the lane program, by backend (others: LANE_CELLS)
LANE_CELLS = 2 ** 25  # off the CPU: retina cells per pass
SHEET_CELLS = {"cpu": 100 * 100}  # larger retinas run one at a time with no lane axis, by backend


def sheet_major(shape, backend: str) -> bool:
    """Whether retinas of ``shape = (H, W)`` run one at a time with no lane axis, so that their own
    W axis carries the vector operations (on the CPU above ``SHEET_CELLS``: a 32-lane pass of 300 x 300
    retinas streams ~1 GB of maps through memory; one retina at a time ran 2.25x faster there, lanes
    of one 2.9x slower; at 100 x 100 the three tie, at 50 x 50 lanes of 32 win by 1.9x)."""
    return backend in SHEET_CELLS and shape[0] * shape[1] > SHEET_CELLS[backend]


def lane_chunk(n: int, shape, backend: str) -> int:
    """Retinas per pass of the lane program for a batch of ``n`` retinas of ``shape = (H, W)``.

    On the CPU a pass holds ``LANE_CHUNK`` retinas, so that its maps stay in cache (at batch 1024
    whole-batch passes ran at half the rate of passes of 32-64), or one (``sheet_major``). Elsewhere a
    pass takes up to ``LANE_CELLS`` cells (XLA keeps about 375 bytes of live maps a retina cell: 2^25
    cells is about 12.6 GB), split evenly over the fewest passes, so that a GPU gets the largest batch
    its memory holds and little padding."""
    h, w = shape
    if sheet_major(shape, backend):
        return 1
    if backend in LANE_CHUNK:
        return LANE_CHUNK[backend]
    most = max(1, LANE_CELLS // (h * w))
    if n <= most:
        return most
    return -(-n // -(-n // most))


def over_lanes(program, arrays, config, lanes_per_sheet: int = 1, bare: bool = False):
    """``program(*lanes, config)`` (leaves ``[N]``), each of ``lanes`` an ``[H, W, N]`` array, on
    ``arrays``: a tuple of ``[..., H, W]`` arrays of one shape (the retina, its seen mask), leaves
    shaped like their batch. The batching behind ``reflex`` and ``tectum.reflex_height``.

    Batches above ``LANE_CHUNK / lanes_per_sheet`` run chunk by chunk (``lax.map``, one compiled chunk
    program): a chunk's maps stay in cache, where a whole batch's [H, W, N] maps are streamed from
    memory by every stage (docs/measurements.md). A GPU wants the whole batch at once, up to what its
    memory holds: a pass of at most ``LANE_CELLS`` lane cells (``lane_chunk``; without it the height
    reflex asked an H200 for 82 GiB at 65,536 maps). ``lanes_per_sheet``: lanes the program makes of
    each sheet (the height reflex: one per height slice), so that a chunk holds as many lanes as the
    darkness reflex's. Padding sheets are zeros (an empty, unseen retina: not valid). ``bare``: the
    program also takes ``[H, W]`` sheets with no lane axis; then large retinas on the CPU run one at a
    time without one (``sheet_major``)."""
    batch = arrays[0].shape[:-2]
    flat = [a.reshape((-1,) + a.shape[-2:]) for a in arrays]
    n, (h, w) = flat[0].shape[0], flat[0].shape[1:]
    backend = jax.default_backend()
    if bare and sheet_major((h, w), backend):
        out = jax.lax.map(lambda xs: program(*xs, config), tuple(flat))
        return jax.tree_util.tree_map(lambda v: v.reshape(batch), out)
    if backend in LANE_CHUNK:
        chunk = max(1, LANE_CHUNK[backend] // lanes_per_sheet)
    else:
        chunk = lane_chunk(n, (h * lanes_per_sheet, w), backend)
    if n <= chunk:
        out = program(*(jnp.moveaxis(f, 0, -1) for f in flat), config)
    else:
        m = -(-n // chunk)
        pad = [(0, m * chunk - n), (0, 0), (0, 0)]
        chunks = tuple(jnp.moveaxis(jnp.pad(f, pad).reshape(m, chunk, h, w), 1, -1) for f in flat)
        out = jax.lax.map(lambda xs: program(*xs, config), chunks)
        out = jax.tree_util.tree_map(lambda v: v.reshape(-1)[:n], out)
    return jax.tree_util.tree_map(lambda v: v.reshape(batch), out)


@jax.jit
def batched_reflex(retina: jax.Array, config: ReflexConfig, seen: jax.Array | None = None) -> GraspCommand:
    """The jitted batch program behind ``reflex``: ``retina [..., H, W]`` float32 (``check_retina``)
    and ``seen`` bool of the same shape (``check_seen``; None: all seen) to commands ``[...]``,
    through the ``LANES`` layout, pass by pass (``over_lanes``)."""
    return over_lanes(_command_lanes, (retina, check_seen(seen, retina)), config, bare=True)


@jax.jit
def _sheets(retina, seen, config):
    return _lift(_sheets_one, retina, seen, config)


def reflex(retina: jax.Array, config: ReflexConfig = ReflexConfig(), seen=None) -> GraspCommand:
    """The grasp reflex: one motor command per retina.

    Args:
      retina: ``(..., H, W)`` darkness proportions in [0, 1] (float; cast to float32).
      config: ``ReflexConfig``.
      seen: ``(..., H, W)`` bool (or one ``(H, W)`` for the whole batch), the squares the retina saw;
        default all. What the retina does not show is unknown, not empty (CONVENTIONS.md): the
        footprint check (``config.veto``) declines a hand whose fingers or palm would lie outside the
        retina or on unseen squares (falling back to the region's best cell where that hand lies in
        view), and unseen squares hold no object for the slot. A picture padded to a square passes
        its padding as unseen (``tectum.image.load_retina(...).seen``).
    Returns:
      ``GraspCommand`` whose leaves have the retina's leading shape: palm ``x, y`` (retina units),
      ``theta`` (radians), ``width`` (retina units), ``strength`` and ``valid``. ``valid`` is False
      where nothing graspable is excited, or the retina is not darkness proportions: a non-finite
      value, or one outside [0, 1] (a uint8 picture passed as 0 / 255 is declined, not read;
      ``validate`` names the bad cells eagerly). Then the other fields are meaningless.
      Differentiable in the retina; ``jax.jit``-compiled.
    Raises:
      ValueError, TypeError: at trace time, for a retina of the wrong rank or dtype.
    """
    retina = check_retina(retina)
    # one program for every batch shape of one bucket ((H, W), (1, H, W) and (3, 4, H, W) alike): the
    # batch is flattened and padded before the jitted program, not inside it
    return run_bucketed(lambda r, s: batched_reflex(r, config, s), (retina, check_seen(seen, retina)), 2)


def sheets(retina: jax.Array, config: ReflexConfig = ReflexConfig(), seen=None) -> Sheets:
    """Every intermediate map of the reflex, for plots and analysis (see ``Sheets``; ``seen`` as for
    ``reflex``)."""
    retina = check_retina(retina)
    return run_bucketed(lambda r, s: _sheets(r, s, config), (retina, check_seen(seen, retina)), 2)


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
