"""Motor command: firing-weighted averages over the chosen region give (x, y, theta, width).

``motor_command`` is the readable form, on one sheet of stacked maps; the reflex's lane form is
``tectum._lanes.command_from_openings`` (the same command, written for speed on a batch).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from tectum._numerics import EPS, openings, safe_div
from tectum.config import ReflexConfig
from tectum.fit import choose, regional

__all__ = ["GraspCommand", "motor_command"]


class GraspCommand(NamedTuple):
    """A grasp command (CONVENTIONS.md); every leaf has the retina's batch shape.

    x, y: palm centre at the base of the fingers, retina units (float32).
    theta: approach direction, palm toward fingertips, radians in (-pi, pi].
    width: gap between the fingers' inner faces, retina units, ``0 < width <= max_opening``.
    strength: class c excitation of the chosen region (biased), >= 0.
    valid: False where nothing graspable is excited or the retina holds a non-finite value.
    """
    x: jax.Array
    y: jax.Array
    theta: jax.Array
    width: jax.Array
    strength: jax.Array
    valid: jax.Array


def motor_command(retina: jax.Array, c: jax.Array, d: jax.Array, e: jax.Array, membership: jax.Array,
                  strength: jax.Array, config: ReflexConfig, seen=None, noise=None) -> GraspCommand:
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

      * negative information: the hand at the averaged command is fitted to the retina through
        its own footprint (an efference copy read by fields of the hand's shape, ``tectum.fit``): a
        small winner-take-all over stand-offs of the palm (a fingertip grasp of a short part, the
        paper's "picking up an object with the fingertips when it is shaped so that a full hand grip
        is impossible"), sideways shifts and openings, judged at sub-square precision. If no pose
        near the average is sound, the averaged command turned by a few degrees about its slot centre,
        then each orientation's winning region (``tectum.fit.regional``: the next regions of the
        selection, strongest first) answer in turn, fitted alike; if no hand has a sound pose, the
        command is not ``valid``. This is also the paper's
        remedy for small objects "picked up from any orientation" and for "motor responses which
        would bump into other objects". What the retina did not see is unknown, not empty
        (CONVENTIONS.md): a hand part outside the retina or on a square not ``seen`` counts as dark.

    Args:
      retina: ``[H, W]``, for the footprint check (one sheet: lift a batch with ``jax.vmap``).
      c: ``[K, H, W]``; d, e: ``[n_openings, K, H, W]``; membership: ``[K, H, W]`` in [0, 1].
      strength: scalar, the chosen region's biased firing.
      seen: ``[H, W]`` bool, the squares the retina saw (default: all).
      noise: scalar, the adaptation's sensor-noise estimate (``tectum.adapt.noise_level``), which
        raises the evidence the fit asks of a pose (``tectum.fit.poses``; default 0).
    Returns:
      ``GraspCommand`` of scalars; ``valid`` says the region fired and the hand's footprint is clear.
    """
    o = jnp.asarray(openings(config), jnp.float32).reshape((-1,) + (1,) * (d.ndim - 1))
    o_left = safe_div(jnp.sum(d * o, 0), jnp.sum(d, 0))
    o_right = safe_div(jnp.sum(e * o, 0), jnp.sum(e, 0))
    k, h, w = c.shape
    th = 2 * jnp.pi * jnp.arange(k) / k
    cos, sin = jnp.cos(th)[:, None, None], jnp.sin(th)[:, None, None]
    shift = o_left - o_right  # the object's offset from the cell's centre line, to its left
    slot_x = (jnp.arange(w) + 0.5)[None, None, :] - sin * shift
    slot_y = (jnp.arange(h) + 0.5)[None, :, None] + cos * shift
    held = 2 * (o_left + o_right) - config.max_opening

    def finish(total, m_cos, m_sin, m_x, m_y, m_held):
        theta = jnp.arctan2(m_sin, m_cos)
        x = m_x - config.finger_length / 2 * jnp.cos(theta)
        y = m_y - config.finger_length / 2 * jnp.sin(theta)
        width = jnp.minimum(jnp.clip(m_held, 0.0, None) + 2 * config.clearance, config.max_opening)
        return GraspCommand(x, y, theta, width, jnp.broadcast_to(strength, total.shape), total > EPS)

    def command(weight):
        total = jnp.sum(weight)
        mean = lambda v: safe_div(jnp.sum(weight * v), total)
        return finish(total, mean(cos), mean(sin), mean(slot_x), mean(slot_y), mean(held))

    region = c * membership
    averaged = command(region)
    if not config.veto:
        return averaged
    first = jnp.argmax(region.reshape(-1))  # the region's most excited cell, first in (k, i, j) order
    best = command(jnp.where(jnp.arange(region.size) == first, region.reshape(-1), 0.0).reshape(region.shape))
    full = lambda v: jnp.broadcast_to(v, c.shape)
    others = lambda: finish(*regional(c, full(slot_x), full(slot_y), held, config))
    return choose(averaged, best, others, retina, config, seen, noise=noise)
