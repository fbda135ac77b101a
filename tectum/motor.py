"""Motor command: firing-weighted averages over the chosen region give (x, y, theta, width)."""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["GraspCommand", "motor_command", "command_from_openings"]


class GraspCommand(NamedTuple):
    """A grasp command (CONVENTIONS.md); every leaf has the retina's batch shape.

    x, y: palm centre at the base of the fingers, retina units (float32).
    theta: approach direction, palm toward fingertips, radians in (-pi, pi].
    width: gap between the fingers' inner faces, retina units, ``0 < width <= max_opening``.
    strength: class c excitation of the chosen region (biased), >= 0.
    valid: False where nothing graspable is excited or the retina holds a non-finite value.
    """
    x: jnp.ndarray
    y: jnp.ndarray
    theta: jnp.ndarray
    width: jnp.ndarray
    strength: jnp.ndarray
    valid: jnp.ndarray


_EPS = 1e-12


def _safe_div(num, den):
    ok = den > _EPS
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def motor_command(retina, c, d, e, membership, strength, config):
    """Firing-weighted averages within the chosen region: the motor command.

    Paper: "The hand position and orientation command is obtained by computing the sum of the x and y
    coordinates and angle for each class e cell in the region weighted by the firing rate of each
    cell. It is this weighting process which allows the determination of position and angle to a
    greater precision than the spacing of the cells. The command for finger width is computed in a
    similar manner from class d and class e cells within the chosen region."

    Our reading, with the choices the paper leaves open:
      * weights are class c firing times membership of the chosen region (c is the concurrence of
        that cell's d and e, so this weighs e cells by the left finger's room too);
      * angle: the weighted mean of unit vectors ``(cos theta_k, sin theta_k)``;
      * each d (e) cell reports room for the left (right) finger at its opening ``o``; the d- (e-)
        weighted mean opening ``o_L`` (``o_R``) is the middle of the free gap between the object
        and the fully open finger. So ``o_L - o_R`` is the object's offset from the cell's centre
        line (the hand centres on the object by it) and ``2 (o_L + o_R) - max_opening`` is the
        object's width; the hand opens to that width plus ``clearance`` on each side, at most
        ``max_opening``;
      * position: the weighted mean of the cells' slot centres (their receptive fields' centres,
        where the object is), and the palm then stands half a finger length behind it along the
        mean angle. Averaging palms instead would pull the hand onto a small object that is
        approached from several angles (the paper's warning); averaging what the hand holds does not.

      * negative information: the hand at the averaged command is checked against the retina
        through its own footprint (an efference copy read by the same kind of fields as the
        detectors, ``tectum.hand.footprint``). If a finger or the palm would land on darkness, or
        the slot would hold nothing, the response is suppressed and the region's most excited
        cell answers alone; if its hand lands on darkness too, the command is not ``valid``.
        This is the paper's remedy ("excitation caused by objects not in the chosen region could
        be used to prevent those motor responses which would bump into other objects"; small
        objects "picked up from any orientation").

    Args:
      retina: ``[H, W]``, for the footprint check.
      c: ``[K, H, W]``; d, e: ``[n_openings, K, H, W]``; membership: ``[K, H, W]`` in [0, 1].
      strength: scalar, the chosen region's biased firing.
    Returns:
      ``GraspCommand`` of scalars; ``valid`` says the region fired and the hand's footprint is clear.
    """
    from tectum.concurrence import openings

    o = jnp.asarray(openings(config), jnp.float32).reshape((-1,) + (1,) * (d.ndim - 1))
    o_left = _safe_div(jnp.sum(d * o, 0), jnp.sum(d, 0))
    o_right = _safe_div(jnp.sum(e * o, 0), jnp.sum(e, 0))
    return command_from_openings(retina, list(c), list(o_left), list(o_right), list(membership), strength, config)


def _clear(retina, commands, config, clear=None):
    """``clear`` (default ``tectum.hand.clear``) of every candidate command: leaves ``[n, *lanes]``,
    returns ``[n, *lanes]`` (one footprint program for all candidates, not one per candidate).
    ``retina`` is whatever ``clear`` reads: an array or a tuple of arrays ``[H, W, *lanes]``."""
    if clear is None:
        from tectum.hand import clear

    each = jax.vmap(clear, in_axes=(None, 0, None))
    ndim = {leaf.ndim for leaf in jax.tree_util.tree_leaves(retina)}
    if ndim == {2}:
        return each(retina, commands, config)
    if ndim != {3}:
        raise ValueError(f"the motor stage takes [H, W] or [H, W, lanes] retinas, got ranks {sorted(ndim)}")
    return jax.vmap(each, in_axes=(2, 1, None), out_axes=1)(retina, commands, config)


def command_from_openings(retina, c, o_left, o_right, membership, strength, config, clear=None):
    """``motor_command`` from each cell's d- and e-weighted mean openings instead of d and e.

    Args:
      retina: ``[H, W, *lanes]`` (at most one lane axis), or whatever ``clear`` reads.
      c, o_left, o_right, membership: sequences of ``n_orient`` maps ``[H, W, *lanes]``
        (``o_left``, ``o_right`` as ``tectum.concurrence.finger_room`` gives them).
      strength: ``[*lanes]``.
      clear: the veto's footprint test ``clear(retina, command, config) -> bool`` of one unbatched
        command on one sheet (default ``tectum.hand.clear``).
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
    region = jax.lax.optimization_barrier(tuple(ck * mk for ck, mk in zip(c, membership)))
    shift = [ol - orr for ol, orr in zip(o_left, o_right)]
    held = [2 * (ol + orr) - config.max_opening for ol, orr in zip(o_left, o_right)]
    shift, held = jax.lax.optimization_barrier((shift, held))

    def finish(total, m_cos, m_sin, m_gx, m_gy, m_held):
        theta = jnp.arctan2(m_sin, m_cos)
        x = m_gx - half_l * jnp.cos(theta)
        y = m_gy - half_l * jnp.sin(theta)
        width = jnp.minimum(jnp.clip(m_held, 0.0, None) + 2 * config.clearance, config.max_opening)
        return GraspCommand(x, y, theta, width, strength, total > _EPS)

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
    averaged = finish(total, *(_safe_div(v, total) for v in moments))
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
    ok = _clear(retina, jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), averaged, best), config, clear)
    ok_avg, ok_best = averaged.valid & ok[0], best.valid & ok[1]
    out = jax.tree_util.tree_map(lambda a, b: jnp.where(ok_avg, a, jnp.where(ok_best, b, a)), averaged, best)
    return out._replace(valid=ok_avg | ok_best)
