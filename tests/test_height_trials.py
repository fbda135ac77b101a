"""Grasp trials with true heights: stacked bodies resting on each other, the hand descending to the
height reflex's z; native MuJoCo the referee, MJX against it."""
import numpy as np
import pytest

import tectum
from tectum.sim import heights

trials = pytest.importorskip("tectum.sim.trials")
from bench._heights import TRIAL_CONFIG as CFG  # supports=1, 6 feet a body: stacks stand


def _batch(families, n, seed):
    sc = [s for f in families for s in heights.generate_heights(f, n, seed=seed)]
    objs = [[b.polygon for b in s.bodies] for s in sc]
    levels = [[(b.base, b.top) for b in s.bodies] for s in sc]
    return sc, objs, levels


def test_a_stacked_block_rests_on_its_support_and_the_darkness_reflex_declines_it():
    """It failed (the bodies' heights moved 0.4 and -1.2 cm, tolerance 0.2) while ``sim.world.feet``
    could leave a body's centre of mass outside its feet: the first scene's top block tipped off its
    support; it rests since (measured against the old feet: docs/measurements.md)."""
    from tectum.sim import render

    sc, objs, levels = _batch(["stacked"], 2, seed=61)
    for polys, lv in zip(objs, levels):
        away = (4.0, 4.0, 0.0, 3.0, 0.5)  # the hand closes on the empty corner of the table
        traj = render.simulate(polys, away, CFG, levels=lv)
        assert np.all(np.abs(traj.object_z[-1]) < 0.2)  # neither fell: the top stands on the base
    d = tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32))
    assert not np.asarray(d.valid).any()


def test_the_height_reflex_lifts_the_top_block_in_native_mujoco():
    sc, objs, levels = _batch(["stacked"], 4, seed=62)
    h = tectum.reflex_height(np.stack([s.height for s in sc]))
    res = trials.grasp_trials(objs, h, CFG, engine="native", levels=levels)
    assert res.success.all() and np.all(res.held == 1)  # the top block, not the base
    assert np.all(np.abs(res.object_pose[:, 2] - np.array([lv[1][0] for lv in levels])) > 4.0)


def test_levels_are_checked():
    sc, objs, levels = _batch(["stacked"], 1, seed=63)
    cmd = np.array([[25.0, 25.0, 0.0, 3.0, 3.0]])
    with pytest.raises(ValueError, match="rest"):
        trials.prepare(objs, cmd, CFG.replace(supports=0), levels=levels)
    with pytest.raises(ValueError, match="overlap"):
        trials.prepare(objs, cmd, CFG)  # without levels the two polygons overlap on the table
    with pytest.raises(ValueError, match="base < top"):
        trials.prepare(objs, cmd, CFG, levels=[[(0.0, 2.0), (2.0, 1.0)]])


@pytest.mark.slow
def test_mjx_agrees_with_native_on_stacked_and_standing_trials():
    sc, objs, levels = _batch(["stacked", "mixed"], 4, seed=64)
    h = tectum.reflex_height(np.stack([s.height for s in sc]))
    native = trials.grasp_trials(objs, h, CFG, engine="native", levels=levels)
    mjx = trials.grasp_trials(objs, h, CFG, engine="mjx", levels=levels)
    assert np.mean(native.success == mjx.success) >= 7 / 8
    assert native.success.mean() >= 0.75
