"""Helpers and tolerances the tests share (import them: ``from conftest import bar, POS_TOL``), and
JAX's persistent compilation cache for every test (the trials' MJX programs take 20-70 s to compile
cold on 2 cores, a few seconds from the cache).

``pytest -m "not slow"`` is the fast loop: tests marked ``slow`` run MJX, execute notebooks or start
a subprocess that runs a program.
"""
import math
import os

import jax
import numpy as np

from tectum.hand import rect_polygon

jax.config.update("jax_compilation_cache_dir", os.path.expanduser("~/.cache/tectum-jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
POS_TOL = 1e-3  # retina units: the same command from float32 sums in another order
ANG_TOL = 1e-3  # radians, likewise
MAP_RTOL = {np.float32: 1e-5}  # a sheet's map against its reference, by dtype
MAP_ATOL = {np.float32: 1e-6}
BAR = rect_polygon(0.0, (25, 25), (-3, 3, -1, 1))  # a 6 x 2 cm bar in the middle of the table
BAR_GRASP = (29.5, 25.0, math.pi, 3.5)  # across its width from the right, fingers at its middle: held


def angle_diff(a, b):
    """``a - b`` wrapped to [-pi, pi)."""
    return (a - b + math.pi) % (2 * math.pi) - math.pi


def bar(theta=0.4, start=(15.0, 20.0), length=12.0, width=2.0) -> np.ndarray:
    """A ``length x width`` bar polygon ``[4, 2]`` from ``start`` along ``theta``."""
    return rect_polygon(theta, start, (0.0, length, -width / 2, width / 2))


def bar_retina(theta=0.3, centre=(25.0, 25.0), length=10.0, width=2.0, shape=(50, 50)) -> np.ndarray:
    """The retina ``[H, W]`` of a bar centred on ``centre``."""
    from tectum.raster import rasterise

    return rasterise([rect_polygon(theta, centre, (-length / 2, length / 2, -width / 2, width / 2))], shape)


def one(tree, i):
    """Entry ``i`` of every leaf of ``tree`` (a ``GraspCommand`` of a batch)."""
    return jax.tree_util.tree_map(lambda v: v[i], tree)


def sound_on_polygons(scene_list, cmd) -> np.ndarray:
    """``[n]`` bool: each command of ``cmd`` (a ``GraspCommand`` ``[n]``) valid and sound by
    CONVENTIONS.md's reading on its scene's true polygons (``tectum.sim.objects.sound_on_scenes``).
    Skips the test where shapely (the ``objects`` extra) is missing."""
    import pytest

    pytest.importorskip("shapely")
    from tectum.sim.objects import sound_on_scenes

    return sound_on_scenes(scene_list, jax.tree_util.tree_map(lambda v: np.asarray(v).reshape(-1), cmd))
