"""Internal: the reflex's lane forms of its stages, written for speed on a batch.

Semi-public, with no stability guarantee (as equinox marks ``equinox/internal``): names here may change
or go without notice. The contract is ``tectum`` (``reflex``, ``sheets``) and the stage modules' readable
forms (``tectum.detectors.tongue_and_bound``, ``tectum.concurrence.concurrence``,
``tectum.select.select``, ``tectum.motor.motor_command``), which the tests hold these forms equal to.

Layout. ``tectum.reflex.reflex`` moves its batch to a trailing lane axis ``[H, W, L]``, so each
shifted-slice tap of the detectors, the read-outs and the pooling is one contiguous vector operation,
and the maps travel between stages as tuples of ``n_orient`` arrays ``[H, W, L]``, never stacked (XLA's
CPU loops run several times faster on these; a concatenate fused with its producers is much slower).
``optimization_barrier`` keeps XLA from fusing a stage's maps into every reader (recomputing them).
The concurrence stage skips the d and e maps: the motor stage needs only each cell's mean openings.
``tectum.reflex`` composes these with its one staging function (``tectum.reflex.stages``); the
chunked, jitted batch program is ``tectum.reflex.batched_reflex``. Measurements: docs/measurements.md.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from tectum._numerics import EPS, box_sum, padded, safe_div, shifted_sum
from tectum.concurrence import both, stencil_taps
from tectum.config import ReflexConfig
from tectum.detectors import field_sums, fire
from tectum.fit import choose, regional
from tectum.motor import GraspCommand
from tectum.select import awkwardness, winner_take_all

__all__ = ["orient_maps", "orient_finger_room", "orient_pool", "orient_select", "command_from_openings"]


def orient_maps(retina, config: ReflexConfig):
    """``tectum.detectors.tongue_and_bound`` as two tuples of ``n_orient`` maps ``[H, W, *lanes]``."""
    sums, index = field_sums(retina, config)
    a, b = zip(*(fire(*(sums[u] for u in row), config) for row in index))
    return jax.lax.optimization_barrier((tuple(a), tuple(b)))


def orient_finger_room(a, b, config: ReflexConfig):
    """Class c and each cell's mean finger openings (``tectum.concurrence.concurrence`` then
    ``finger_room``) on tuples of ``n_orient`` maps ``[H, W, *lanes]``, without the d and e maps:
    with ``D = sum_j d[j]``, ``c = both(D / m, E / m)`` and ``o_left = sum_j o_j d[j] / D``, each sum one
    summed stencil. Returns three tuples ``(c, o_left, o_right)``."""
    n = len(a)
    h, w = a[0].shape[:2]
    m = config.n_openings
    _, summed, r = stencil_taps(config)
    bp = [padded(bk, r) for bk in b]
    c, o_left, o_right = [], [], []
    for k in range(n):
        room = []
        for side, src in ((0, k), (1, (k + n // 2) % n)):
            total, moment = (a[k] * shifted_sum(bp[src], t, (h, w)) for t in summed[side][k])
            room.append((total, safe_div(moment, total)))
        (dl, ol), (dr, orr) = room
        c.append(both(dl / m, dr / m))
        o_left.append(ol)
        o_right.append(orr)
    return jax.lax.optimization_barrier((tuple(c), tuple(o_left), tuple(o_right)))


def orient_pool(x, config: ReflexConfig):
    """``tectum.select.pool`` on a tuple of ``n_orient`` maps ``[H, W, *lanes]``."""
    n = len(x)
    ro, rs = config.region_orients, config.region_size
    if ro == n:
        total = sum(x)
        ko = [total] * n
    else:
        half = ro // 2
        ko = [sum(x[(k + s) % n] for s in range(-half, half + 1)) for k in range(n)]
    return jax.lax.optimization_barrier(tuple(box_sum(v, rs) for v in ko))


def orient_select(c, config: ReflexConfig):
    """``tectum.select.select`` on a tuple of ``n_orient`` maps ``[H, W, *lanes]``; maps come back as
    tuples."""
    sheet = (0, 1)
    awk = awkwardness(c[0].shape[:2], config)
    lanes = (1,) * (c[0].ndim - 2)
    biased = jax.lax.optimization_barrier(tuple(ck * awk[k].reshape(awk.shape[1:] + lanes) for k, ck in enumerate(c)))
    regions = orient_pool(biased, config)
    top = jnp.max(functools.reduce(jnp.maximum, regions), axis=sheet)  # over orientations first
    winner = jax.lax.optimization_barrier(tuple(winner_take_all(regions, top, config.temperature)))
    membership = orient_pool(winner, config)
    strength = sum(jnp.sum(wk * rk, axis=sheet) for wk, rk in zip(winner, regions))
    return regions, winner, membership, strength


def command_from_openings(retina, c, o_left, o_right, membership, strength, config, seen=None, test=None,
                          region=None, noise=None):
    """``tectum.motor.motor_command`` from each cell's d- and e-weighted mean openings instead of d and e,
    on sequences of per-orientation maps with a lane axis.

    Args:
      retina: ``[H, W, *lanes]`` (at most one lane axis), or whatever ``test`` reads; seen: the same
        shape, bool (default: all).
      c, o_left, o_right, membership: sequences of ``n_orient`` maps ``[H, W, *lanes]``
        (``o_left``, ``o_right`` as ``orient_finger_room`` gives them).
      strength: ``[*lanes]``.
      test: None (``tectum.fit.choose``: the darkness reflex's fit and veto), or a plain veto, the
        footprint test of one command ``test(retina, command, config, seen) -> bool`` on whatever
        ``retina`` is (``tectum.height.clear`` reads two sheets): the averaged command if it passes,
        else the region's strongest cell if it passes, else not valid.
      region: the chosen region's firing ``c * membership`` when the caller has it otherwise (the height
        reflex mixes each slice's own, ``tectum.height``); default ``c * membership``. ``c`` is then
        read only by the fit's fallback regions.
    Returns:
      ``GraspCommand`` with leaves ``[*lanes]``.
    """
    sheet = (0, 1)
    k = len(c)
    h, w = c[0].shape[:2]
    lanes = (1,) * (c[0].ndim - 2)
    th = 2 * math.pi * np.arange(k) / k
    cos, sin = np.cos(th).astype(np.float32), np.sin(th).astype(np.float32)
    qx = (jnp.arange(w, dtype=jnp.float32) + 0.5).reshape((1, w) + lanes)
    qy = (jnp.arange(h, dtype=jnp.float32) + 0.5).reshape((h, 1) + lanes)
    half_l = config.finger_length / 2
    if region is None:
        region = tuple(ck * mk for ck, mk in zip(c, membership))
    region = jax.lax.optimization_barrier(tuple(region))
    shift = [ol - orr for ol, orr in zip(o_left, o_right)]
    held = [2 * (ol + orr) - config.max_opening for ol, orr in zip(o_left, o_right)]
    shift, held = jax.lax.optimization_barrier((shift, held))

    def finish(total, m_cos, m_sin, m_gx, m_gy, m_held):
        theta = jnp.arctan2(m_sin, m_cos)
        x = m_gx - half_l * jnp.cos(theta)
        y = m_gy - half_l * jnp.sin(theta)
        width = jnp.minimum(jnp.clip(m_held, 0.0, None) + 2 * config.clearance, config.max_opening)
        return GraspCommand(x, y, theta, width, jnp.broadcast_to(strength, total.shape), total > EPS)

    # The weighted means, summed over orientations first: each is then one reduction over the sheet
    # of one fused map (a cell's slot centre is (qx - shift sin_k, qy + shift cos_k)).
    sums = jax.lax.optimization_barrier((
        sum(region),
        sum(cos[kk] * u for kk, u in enumerate(region)),
        sum(sin[kk] * u for kk, u in enumerate(region)),
        sum(u * (qx - sin[kk] * sh) for kk, (u, sh) in enumerate(zip(region, shift))),
        sum(u * (qy + cos[kk] * sh) for kk, (u, sh) in enumerate(zip(region, shift))),
        sum(u * hd for u, hd in zip(region, held))))
    total, *moments = (jnp.sum(v, sheet) for v in sums)
    averaged = finish(total, *(safe_div(v, total) for v in moments))
    if not config.veto:
        return averaged
    # The region's strongest cell alone, as the command of a one-hot weight on it: the first maximum in
    # (orientation, row, column) order, as argmax over the stacked maps would pick it. Written as
    # max / min-index: XLA's CPU argmax (a variadic reduce) is ~50x slower. Its shift and held are
    # read by index, not by a masked sum over the sheet.
    # Max and min over orientations first (exact in any order): one reduction over the sheet each.
    top = jnp.max(functools.reduce(jnp.maximum, region), sheet)
    cell = jnp.arange(h * w, dtype=jnp.float32).reshape((h, w) + lanes)  # exact below 2**24
    first = jnp.min(functools.reduce(jnp.minimum, [jnp.where(r == top, cell + kk * h * w, np.inf)
                                                   for kk, r in enumerate(region)]), sheet)
    first = first.astype(jnp.int32)
    kb, at = first // (h * w), first % (h * w)
    ib, jb = at // w, at % w

    def read(maps):
        flat = [m.reshape((h * w,) + m.shape[2:]) for m in maps]
        per_k = jnp.stack([jnp.take_along_axis(f, at[None], axis=0)[0] for f in flat])
        return jnp.take_along_axis(per_k, kb[None], axis=0)[0]

    sh_b, held_b = read(shift), read(held)
    cos_b, sin_b = jnp.asarray(cos)[kb], jnp.asarray(sin)[kb]
    best = finish(top, cos_b, sin_b, (jb + 0.5) - sin_b * sh_b, (ib + 0.5) + cos_b * sh_b, held_b)

    def others():  # each orientation's winning region's command, [K, *lanes] (only where needed)
        slot_x = jnp.stack([qx - sin[kk] * sh for kk, sh in enumerate(shift)])
        slot_y = jnp.stack([qy + cos[kk] * sh for kk, sh in enumerate(shift)])
        return finish(*regional(jnp.stack(c), slot_x, slot_y, jnp.stack(held), config))

    return choose(averaged, best, others, retina, config, seen, test, noise)
