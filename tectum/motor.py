"""Motor command: firing-weighted averages over the chosen region give (x, y, theta, width)."""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

__all__ = ["GraspCommand"]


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
