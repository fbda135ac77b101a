"""Grasp trials: known grasps, impossible ones, MJX against native MuJoCo, batching, compilation, bad
input, and the reflex's own commands on every scene family.

MJX pads every batch to whole chunks of ``TrialConfig.map_batch`` (32), so all of these share one
compiled shape (~20-70 s cold on 2 cores, a few s from the persistent cache).
"""
import math

import jax
import numpy as np
import pytest

import tectum
from tectum.sim import scenes, trials
from tectum.sim.trials import TrialConfig, grasp_trials
from tectum.hand import rect_polygon

from conftest import BAR, BAR_GRASP

LIFT_TOL = 0.5  # cm: MJX float32 against itself in another batch
AGREE_MIN = 0.85  # on 96 trials (measured 0.896 with the fit's tight fits, 2026-12-16; 0.977 on 608 real-object trials, bench.real --agreement); the 95% target is measured on ~200 trials (sim/trials.py)
REFLEX_MIN = 0.7  # success floor of the reflex on single graspable objects, pooled
PER_FAMILY = 8
BATCH = 32

TILTED = rect_polygon(0.3, (25, 25), (-5, 5, -1, 1))  # 10 x 2 cm at 0.3 rad
WIDE = rect_polygon(0.0, (25, 25), (-5, 5, -5, 5))  # 10 x 10 cm


def _end_of(angle, centre, half_length):
    u = np.array([math.cos(angle), math.sin(angle)])
    return np.asarray(centre) + (half_length + 1.0) * u


# name, objects, command, should succeed
_tip = _end_of(0.3, (25, 25), 5.0)
CASES = [
    ("bar across its width, fingers to its middle", [BAR], BAR_GRASP, True),
    ("tilted bar near its end", [TILTED], (_tip[0], _tip[1], 0.3 + math.pi, 3.0), True),
    ("bar, the other end", [BAR], (20.5, 25, 0.0, 3.0), True),
    ("empty air", [BAR], (40, 40, 0.0, 3.0), False),
    ("palm on top of the bar", [BAR], (25.5, 25, math.pi / 2, 4.0), False),
    ("wider than the opening", [WIDE], (31, 25, math.pi, 5.0), False),
    ("non-finite command", [BAR], (math.nan, 25, 0.0, 3.0), False),
    ("width beyond the opening", [BAR], (29.5, 25, math.pi, 7.0), False),
]


STEPS_MJX = pytest.mark.slow  # on every test that steps MJX


@pytest.fixture(scope="module")
def known():
    objs = [c[1] for c in CASES]
    cmds = np.array([c[2] for c in CASES], float)
    return objs, cmds, grasp_trials(objs, cmds), grasp_trials(objs, cmds, engine="native")


@STEPS_MJX
@pytest.mark.parametrize("k", range(len(CASES)), ids=[c[0] for c in CASES])
def test_known_grasps(known, k):
    _, _, mjx_result, native_result = known
    want = CASES[k][3]
    assert bool(mjx_result.success[k]) == want and bool(native_result.success[k]) == want
    assert mjx_result.stable[k] and native_result.stable[k]
    if want:
        assert mjx_result.lift[k] > 9.0 and 1.0 < mjx_result.gap[k] < 2.2  # 2 cm bar, soft contacts


@STEPS_MJX
def test_palm_on_top_is_blocked_and_bad_commands_flagged(known):
    _, _, r, _ = known
    assert r.blocked[4] and r.blocked[5]
    assert not r.attempted[6] and not r.attempted[7] and r.attempted[:6].all()


@STEPS_MJX
def test_tongue_tip():
    """A blob (8 x 8) with a tongue 3 wide sticking out 6: fingers either side of the tongue's tip."""
    blob = np.array([[17, 21], [25, 21], [25, 23.5], [31, 23.5], [31, 26.5], [25, 26.5], [25, 29], [17, 29]], float)
    command = tectum.GraspCommand(32.0, 25.0, math.pi, 4.5, 1.0, True)
    assert bool(tectum.hand.sound(tectum.rasterise([blob]), command))
    r = grasp_trials([[blob]], np.array([command[:4]]))
    assert r.success[0], r  # held by its tip, the blob tilts and slips a little: no full lift


@STEPS_MJX
def test_batch_equals_its_trials_one_by_one(known):
    objs, cmds, batch, _ = known
    for k in (0, 4):
        one = grasp_trials([objs[k]], cmds[k:k + 1])
        assert one.success[0] == batch.success[k]
        assert abs(one.lift[0] - batch.lift[k]) < LIFT_TOL


@STEPS_MJX
def test_one_compile_per_batch_shape(known):
    program = trials._mjx_program(TrialConfig())
    before = program._cache_size()
    sc = scenes.generate("two", len(CASES), seed=9)
    cmds = np.array([[s.polygons[0][:, 0].max() + 1, s.polygons[0][:, 1].mean(), math.pi, 4.0] for s in sc])
    grasp_trials([s.polygons for s in sc], cmds)
    assert program._cache_size() == before


@pytest.mark.parametrize("objects, message", [
    ([[BAR[::-1]]], "counter-clockwise"),
    ([[np.array([[20, 20], [30, 30], [30, 20], [20, 30]], float)]], "not simple|counter-clockwise"),
    ([[BAR - 30]], "off the table"),
    ([[BAR, BAR + 0.5]], "overlap"),
    ([[BAR, BAR + 10, BAR + 20, BAR - 10]], "objects, expected"),
])
def test_bad_objects_raise(objects, message):
    with pytest.raises(ValueError, match=message):
        grasp_trials(objects, np.zeros((1, 4)) + [25, 25, 0, 3])


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="one command per trial"):
        grasp_trials([[BAR]], np.zeros((2, 4)))
    with pytest.raises(ValueError, match="engine"):
        grasp_trials([[BAR]], np.zeros((1, 4)), engine="bullet")


@pytest.fixture(scope="module")
def reflex_trials():
    sc = [s for f in scenes.FAMILIES for s in scenes.generate(f, PER_FAMILY, seed=21)]
    retina = np.stack([s.retina for s in sc]).astype(np.float32)
    cmd = jax.tree_util.tree_map(np.asarray, tectum.reflex(retina))
    objs = [s.polygons for s in sc]
    parts = [grasp_trials(objs[i:i + BATCH], jax.tree_util.tree_map(lambda a: a[i:i + BATCH], cmd))
             for i in range(0, len(sc), BATCH)]
    mjx_result = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts)
    return sc, mjx_result, grasp_trials(objs, cmd, engine="native")


@STEPS_MJX
def test_reflex_on_every_family(reflex_trials):
    sc, r, _ = reflex_trials
    fam = np.array([s.family for s in sc])
    for f in scenes.FAMILIES:
        print(f"{f:12s} success {r.success[fam == f].mean():.2f}")
    single = np.isin(fam, scenes.GRASPABLE)
    assert r.success[single].mean() >= REFLEX_MIN
    assert not r.success[fam == "too_wide"].any()


@STEPS_MJX
def test_mjx_agrees_with_native(reflex_trials):
    _, r, n = reflex_trials
    agree = np.mean(r.success == n.success)
    print(f"MJX-native agreement {agree:.3f} on {len(r.success)} trials")
    assert agree >= AGREE_MIN


def test_feet_carry_the_centre_of_mass():
    """A rigid prism on a plane is carried by its base's hull: the feet's support must hold the centre
    of mass, or the body tips over with nothing touching it. Farthest-point feet alone left it outside
    on 2 of these 40 lumpy scenes (and on urdf 641); the test holds it ``FOOT_MARGIN`` inside, or 0.3
    of the way to the hull's own edge where the hull is thinner than that."""
    from scipy.spatial import ConvexHull

    from tectum.sim import world

    rect = np.array([[0, 0], [6, 0], [6, 2], [0, 2]], float)
    assert {tuple(f) for f in world.feet(rect, 4)} == {tuple(v) for v in rect}  # a rectangle: its corners
    shapes = [p for f, n in (("lumpy", 40), ("two", 12), ("pointed_bar", 12)) for s in scenes.generate(f, n, seed=5)
              for p in s.polygons]
    for p in shapes:
        _, c, _ = world.prism_inertia(p, 1.0, 1.0)
        eq = ConvexHull(p).equations
        room = -np.max(eq[:, :2] @ c + eq[:, 2])
        assert world._depth(world.feet(p, 4), c) >= min(world.FOOT_MARGIN, 0.3 * room), p


def test_an_object_rests_still_on_its_feet():
    """Native trial with the hand in empty air: the object must not move. Lumpy scene 5 of seed 5 turned
    over by itself (179 degrees) on farthest-point feet."""
    blob = scenes.generate("lumpy", 6, seed=5)[5].polygons
    r = grasp_trials([blob], np.array([[45.0, 45.0, 0.0, 3.0]]), engine="native")
    q = r.object_pose[0]
    tilt = 2 * math.degrees(math.acos(min(1.0, abs(q[3]))))  # the body's turn (it starts unturned)
    assert r.attempted[0] and r.stable[0] and abs(r.lift[0]) < 0.05 and tilt < 1.0, (r.lift, q)
