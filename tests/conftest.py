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
import pytest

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


def reflex_in_passes(retina, config=None, seen=None):
    """``tectum.reflex`` on a batch ``[n, H, W]``, ``tectum.reflex.BUCKET`` (32) retinas a call (the last
    call padded by the reflex's own bucketing): every batch of more than 16 retinas runs the one compiled
    batch-32 program that the suite compiles anyway, where one call would compile a program for its
    bucket (64, 96, 128, 224: 25-60 s each on 2 cores). On the CPU the reflex runs 32 retinas a pass
    whatever the batch (``tectum.reflex.LANE_CHUNK``), so the commands are those of one call."""
    import tectum
    from tectum.reflex import BUCKET

    config = tectum.ReflexConfig() if config is None else config
    n = len(retina)
    parts = [tectum.reflex(retina[i:i + BUCKET], config, None if seen is None else seen[i:i + BUCKET])
             for i in range(0, n, BUCKET)]
    return tectum.GraspCommand(*(np.concatenate([np.asarray(v) for v in f]) for f in zip(*parts)))


def sheets_one_by_one(retina, config=None, seen=None):
    """``tectum.sheets`` of each retina of ``[n, H, W]`` alone, stacked: the one-retina sheets program,
    which the suite compiles anyway, where a batch would compile its bucket's (~50 s cold on 2 cores).
    The sheets are vmapped per retina (``tectum.reflex._lift``), so a batch of one computes the same."""
    import tectum

    config = tectum.ReflexConfig() if config is None else config
    each = [tectum.sheets(r, config, None if seen is None else seen[k]) for k, r in enumerate(retina)]
    return jax.tree_util.tree_map(lambda *v: np.stack([np.asarray(x) for x in v]), *each)


# --- scheduling over xdist workers: ``-n N`` runs as ``--dist loadgroup --no-loadscope-reorder`` -----------
# Every test file is one work unit, so a module's fixtures are computed once, on one worker, and its tests
# find the programs its earlier tests compiled. Files that compile the same programs share a unit, so that
# the later ones read them from the persistent cache instead of compiling them at the same time on the other
# worker: test_adapt and the notebooks (05 runs test_adapt's batch-32 programs, adapted and raw), test_reflex
# and test_edges (one vmapped temperature sweep). Units go
# out heaviest first (measured cold on 2 cores, 2026-12-24), so that no long unit starts last.
UNITS = {"test_notebooks.py": "adapt+notebooks", "test_adapt.py": "adapt+notebooks",
         "test_reflex.py": "reflex+edges", "test_edges.py": "reflex+edges"}
HEAVY_FIRST = ["adapt+notebooks", "reflex+edges", "test_bench.py", "test_height.py", "test_cli.py", "test_fast.py",
               "test_distributed.py", "test_height_trials.py", "test_serial.py", "test_sharding.py",
               "test_objects.py", "test_trials.py", "test_trial_api.py", "test_bench_reflex.py", "test_fit.py",
               "test_seen.py", "test_camera.py", "test_house.py", "test_roofline.py", "test_scenes.py"]


def pytest_configure(config):
    """``-n N`` with xdist's default scheduling (``load``) becomes ``loadgroup`` in the order below; an
    explicit ``--dist`` other than ``load`` is kept. Set here, not in pyproject's addopts, so that pytest
    without xdist (``-p no:xdist``, the GPU run's environment) still runs the suite."""
    opt = config.option
    if hasattr(config, "workerinput"):  # a worker: send the units with its collection
        opt.loadgroup = True
    elif getattr(opt, "dist", "no") == "load" and getattr(opt, "numprocesses", None):
        opt.dist, opt.loadscopereorder = "loadgroup", False


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    def unit(item):
        name = os.path.basename(str(item.fspath))
        return UNITS.get(name, name)

    rank = {u: k for k, u in enumerate(HEAVY_FIRST)}
    if config.pluginmanager.hasplugin("xdist"):
        for item in items:
            item.add_marker(pytest.mark.xdist_group(unit(item)))
    items.sort(key=lambda item: rank.get(unit(item), len(rank)))  # stable: file order within a unit
