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

    sc, objs, levels = _batch(["stacked"], 4, seed=61)  # 4: the pointed-tip test's batch bucket
    for polys, lv in zip(objs[:2], levels[:2]):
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


# Pointed bars standing on the table on which the fitted palm landed on the tip before the fit stood
# it off (the height families, n = 64, seed 0: prisms 3, 5, 32 and tall 0; docs/measurements.md),
# (polygon, top).
POINTED = [
    ([[19.75, 32.196], [28.162, 34.746], [31.155, 37.683], [27.035, 38.462], [18.624, 35.912]], 9.2),
    ([[26.726, 23.609], [31.612, 27.325], [33.794, 30.831], [29.833, 29.663], [24.948, 25.947]], 5.24),
    ([[15.393, 33.776], [22.671, 32.434], [25.568, 33.004], [23.065, 34.57], [15.787, 35.912]], 8.8),
    ([[11.169, 35.109], [16.409, 31.362], [19.668, 31.128], [18.393, 34.136], [13.153, 37.884]], 8.92),
]


def test_the_palm_stands_off_a_pointed_tip_and_the_grasp_holds():
    """The palm plate reaches as low as the fingertips. The fit's 5% allowance under the palm, and its
    sub-square picture, which cuts a sharp tip short, put both reflexes' palms on these tips, and the
    descent stopped there (3 of 4 blocked). The fit's palm stand-off (``tectum.fit.PALM_GAP``) keeps
    the palm plate off the true polygon (one keeps 0.06% of its area on a tip: the picture's error),
    and both reflexes, with one command, hold all four in native trials."""
    shapely = pytest.importorskip("shapely.geometry")
    from bench._heights import same_command
    from tectum.hand import parts, rect_polygon

    sc = [heights.from_objects([type("O", (), {"polygons": [np.array(p)], "height": t})()]) for p, t in POINTED]
    objs = [[b.polygon for b in s.bodies] for s in sc]
    levels = [[(b.base, b.top) for b in s.bodies] for s in sc]
    d = tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32))
    h = tectum.reflex_height(np.stack([s.height for s in sc]))
    assert same_command(d, h).all()
    hand = tectum.ReflexConfig().hand
    for k, (p, _) in enumerate(POINTED):
        palm = parts(float(d.width[k]), hand.finger_length, hand.finger_width)["palm"]
        plate = shapely.Polygon(rect_polygon(float(d.theta[k]), (float(d.x[k]), float(d.y[k])), palm))
        # before: 0.5-2.1% of the plate's area on the tip; now at most a sliver the picture cannot see
        assert plate.intersection(shapely.Polygon(p)).area <= 1e-3 * plate.area, k
    for cmd in (d, h):
        res = trials.grasp_trials(objs, cmd, CFG, engine="native", levels=levels)
        assert res.success.all() and not res.blocked.any()
