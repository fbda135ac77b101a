"""The reflex on height maps: occupancy, agreement with the darkness reflex on standing prisms, symmetries,
stacked and flat objects, unknown squares, gradients, bad input."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tectum
from bench import _heights
from conftest import angle_diff
from tectum import height
from tectum.hand import rect_polygon
from tectum.raster import rasterise
from tectum.sim import heights

CFG = tectum.HeightConfig()


def _near_interior(dark):
    """Squares whose 3 x 3 neighbourhood holds a square the object covers whole (the two-level model
    is exact there; elsewhere, at corners, it reads the highest partial neighbour as the top)."""
    full = np.pad(dark > 1 - 1e-6, 1)
    return np.any([full[i:i + dark.shape[0], j:j + dark.shape[1]] for i in range(3) for j in range(3)], 0)


def _check_silhouette(occ, dark, atol=1e-4, total=0.5):
    near = _near_interior(dark)
    np.testing.assert_allclose(occ[near], dark[near], atol=atol)
    assert np.abs(occ - dark).sum() < total  # squares of area, over the whole sheet


def test_occupancy_of_a_standing_prism_is_its_silhouette():
    bar = rect_polygon(0.7, (20.3, 18.9), (0.0, 12.0, -1.3, 1.3))
    hm = heights.height_map([heights.Body(bar, 0.0, 6.0)])
    dark = rasterise([bar])
    for z in (0.0, 0.5, 5.9):
        _check_silhouette(np.asarray(height.occupancy(hm, z)), dark)
    assert float(jnp.max(height.occupancy(hm, 6.0))) == 0.0


def test_occupancy_of_a_stacked_block_above_its_support_is_its_silhouette():
    """Exact on the squares whose neighbourhood holds only the support's top and the block (where the
    support's own edge comes within a square, three levels meet and the two-level reading is off)."""
    from scipy.ndimage import minimum_filter

    for s in heights.generate_heights("stacked", 4, seed=5):
        base, top = s.bodies
        occ = np.asarray(height.occupancy(s.height, 0.5 * (base.top + top.top)))
        dark = rasterise([top.polygon])
        two_level = _near_interior(dark) & (minimum_filter(s.height, 3, mode="constant", cval=0.0) >= base.top - 1e-4)
        assert two_level[dark > 0].sum() >= 4  # some of the block is checked
        np.testing.assert_allclose(occ[two_level], dark[two_level], atol=1e-4)
        assert occ.min() >= 0 and occ.max() <= 1


def test_true_sheets_of_a_stack_are_its_silhouette_then_its_top():
    """Below the support's top both bodies reach above z: the obstacle is the silhouette (the stacked
    polygons overlap, and are not summed); above it, the top block alone."""
    for s in heights.generate_heights("stacked", 3, seed=46):
        base, top = s.bodies
        grip, obstacle = heights.true_sheets(s.bodies, 0.5, CFG.grip)
        np.testing.assert_allclose(obstacle, s.retina, atol=1e-6)
        grip, obstacle = heights.true_sheets(s.bodies, base.top + 0.1, CFG.grip)
        np.testing.assert_allclose(obstacle, rasterise([top.polygon]), atol=1e-6)


def test_height_reflex_gives_the_darkness_command_on_standing_prisms():
    """Prisms standing on the table, every object 4-10 cm tall (``bench._heights.standing_prisms``: the
    single graspable families, two and three objects; 66 scenes): on their exact coverage the lowest
    slice's sheets are the darkness retina, so the height reflex gives the darkness reflex's command on
    at least the issue's 98%: with the fit (both defaults: the height reflex fits the hand on the chosen
    slice's coverage above ``z``, palm stand-off included, as the darkness reflex does) and with the
    footprint veto (``fit=False`` for both). Read from the mean-height map (the two-level model) at
    least 95% (measured 65 of 66 with the fit): the map does not say how much of a square a thin bar
    covers where no square shows its top whole. Counts: docs/measurements.md."""
    pairs = _heights.standing_prisms(6, seed=21)
    r = np.stack([p[1] for p in pairs]).astype(np.float32)
    cov = np.stack([heights.coverage(b) for b, _ in pairs])
    for fit in (True, False):
        cfg = CFG.replace(reflex=CFG.reflex.replace(fit=fit))
        d = tectum.reflex(r, cfg.reflex)
        h = height.reflex_coverage(cov, cfg)
        same = _heights.same_command(d, h)
        assert same.mean() >= 0.98, f"fit={fit}: {same.sum()} of {len(same)}"
        # The grasp height: the lowest slice, or raised (``height._raise``) by whole steps to where the
        # fingers' depth still lies on the part: never above the tallest object's top.
        z, valid = np.asarray(h.z), np.asarray(h.valid)
        tallest = np.array([max(b.top for b in bodies) for bodies, _ in pairs])
        steps = (z - CFG.levels[0]) / CFG.raise_step
        assert np.all(np.abs(steps - np.round(steps))[valid] < 1e-3) and np.all(z[valid] >= CFG.levels[0] - 1e-3)
        raised = valid & (z > CFG.levels[0] + 1e-3)
        assert np.all(z[raised] + CFG.finger_depth <= tallest[raised] + 1e-3)
        assert raised.mean() >= 0.5  # 4-10 cm prisms: most are held above the lowest slice
        if fit:  # the map's reading, through the same program
            maps = np.stack([heights.height_map(b) for b, _ in pairs])
            hm = tectum.reflex_height(maps, cfg)
            assert _heights.same_command(d, hm).mean() >= 0.95
            # reflex_height reads each pass's maps as coverage inside its lane program: exactly the
            # commands of the batch's coverage read first (66 maps: three passes of 32 on the CPU)
            hc = height.reflex_coverage(height.coverage_of_map(maps), cfg)
            for k in hm._fields:
                np.testing.assert_array_equal(np.asarray(getattr(hm, k)), np.asarray(getattr(hc, k)), err_msg=k)


def test_coverage_of_bodies_and_of_their_height_map():
    """``heights.coverage`` at the slices' levels is exact (a prism's silhouette below its top, nothing
    above); ``height.coverage_of_map`` reads the same on a prism whose edge squares see its top and the
    table (the two-level model's exact case)."""
    bar = rect_polygon(0.7, (20.3, 18.9), (0.0, 12.0, -1.3, 1.3))
    bodies = [heights.Body(bar, 0.0, 3.0)]
    levels = height.coverage_levels(CFG)
    assert levels == tuple(0.5 + k for k in range(15))  # slices, their grip heights, the raised heights' reach
    cov = heights.coverage(bodies)
    dark = rasterise([bar])
    for k, z in enumerate(levels):
        np.testing.assert_allclose(cov[k], dark if z < 3.0 else 0.0, atol=1e-6)
    from_map = np.asarray(height.coverage_of_map(heights.height_map(bodies)))
    for k in range(len(levels)):
        _check_silhouette(from_map[k], cov[k]) if levels[k] < 3.0 else np.testing.assert_array_equal(from_map[k], 0.0)
    with pytest.raises(ValueError):
        height.reflex_coverage(cov[:5])


def _rotate(c, n):
    return n - c[1], c[0], c[2] + math.pi / 2


def _equivariant(transform, maps):
    ok = []
    for hm in maps:
        pose0 = (50.0, 25.0, math.pi)
        h1, pose1, expect = transform(hm, pose0)
        c0 = tectum.reflex_height(hm, CFG.replace(reflex=CFG.reflex.replace(start_pose=pose0)))
        c1 = tectum.reflex_height(h1, CFG.replace(reflex=CFG.reflex.replace(start_pose=pose1)))
        want = expect((float(c0.x), float(c0.y), float(c0.theta)))
        got = (float(c1.x), float(c1.y), float(c1.theta))
        ok.append(bool(c0.valid) == bool(c1.valid) and (not bool(c0.valid) or (
            abs(want[0] - got[0]) < 0.05 and abs(want[1] - got[1]) < 0.05
            and abs(angle_diff(want[2], got[2])) < math.radians(0.5) and abs(float(c0.z - c1.z)) < 1e-3)))
    return float(np.mean(ok))


def _height_maps(seed):
    return [s.height for f in ("stacked", "mixed", "prisms") for s in heights.generate_heights(f, 5, seed=seed)]


def test_command_follows_quarter_turns():
    def turn(hm, pose):
        return np.rot90(hm, -1).copy(), _rotate(pose, 50), lambda c: _rotate(c, 50)
    assert _equivariant(turn, _height_maps(31)) >= 0.97


def test_command_follows_shifts():
    def shift(hm, pose, di=3, dj=-4):
        return np.roll(hm, (di, dj), axis=(0, 1)), (pose[0] + dj, pose[1] + di, pose[2]), \
            lambda c: (c[0] + dj, c[1] + di, c[2])
    assert _equivariant(shift, _height_maps(32)) >= 0.97


def test_stacked_blocks_are_grasped_by_the_top_above_the_support():
    """On their exact coverage, 8 of 8 (seed 41). From the mean-height map 7 of 8: where the top
    block's corner meets the base's edge three levels share a 3 x 3 neighbourhood and the two-level
    reading overstates the block (scene 3: 0.29 against 0.08 of a square), so the veto declines a
    grasp that is sound. docs/measurements.md."""
    sc = heights.generate_heights("stacked", 8, seed=41)
    h = height.reflex_coverage(np.stack([heights.coverage(s.bodies) for s in sc]))
    d = tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32))
    assert not np.any(np.asarray(d.valid))  # the silhouette is the wide base: nothing to hold
    for k, s in enumerate(sc):
        cmd = jax.tree_util.tree_map(lambda v: v[k], h)
        base, top = s.bodies
        assert bool(cmd.valid) and base.top <= float(cmd.z) <= top.top - CFG.grip
        assert heights.sound(s, cmd)


def test_veto_reads_grip_under_the_slot_and_obstacle_under_the_hand():
    """``height.clear`` (one footprint: the slot reads the grip sheet, fingers and palm the obstacle
    sheet) equals ``tectum.hand.clear`` on both sheets, on commands around stacked blocks, at every
    slice: grip <= obstacle square by square."""
    from tectum.hand import clear as both
    s = heights.generate_heights("stacked", 1, seed=45)[0]
    grip, obstacle = height.height_slices(jnp.asarray(s.height), CFG)
    rng = np.random.default_rng(0)
    c = s.bodies[1].polygon.mean(0)
    cmds = tectum.GraspCommand(*(jnp.asarray(v, jnp.float32) for v in (
        c[0] + rng.uniform(-6, 6, 96), c[1] + rng.uniform(-6, 6, 96), rng.uniform(-math.pi, math.pi, 96),
        rng.uniform(1.0, 5.0, 96), np.ones(96), np.ones(96, bool))))
    own = tectum.reflex_height(s.height)  # a sound grasp at its slice, so both outcomes occur
    cmds = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, jnp.asarray(b)[None]]), cmds,
                                  tectum.GraspCommand(own.x, own.y, own.theta, own.width, own.strength, own.valid))
    seen = []
    for g, o in zip(grip, obstacle):
        assert bool(jnp.all(g <= o))
        one = jax.vmap(lambda cmd: height.clear((g, o), cmd, CFG.reflex))(cmds)
        two = jax.vmap(lambda cmd: both(g, cmd, CFG.reflex) & both(o, cmd, CFG.reflex))(cmds)
        np.testing.assert_array_equal(np.asarray(one), np.asarray(two))
        seen += list(np.asarray(one))
    assert any(seen) and not all(seen)


def test_flat_objects_are_declined():
    # 8 scenes: the batch bucket of the stacked test's programs (tectum.reflex.bucket), compiled once
    sc = heights.generate_heights("flat", 8, seed=42)
    h = tectum.reflex_height(np.stack([s.height for s in sc]))
    d = tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32))
    assert not np.any(np.asarray(h.valid))
    assert np.mean(np.asarray(d.valid)) > 0.9  # their silhouettes look graspable


def test_unknown_squares_are_not_touched():
    """A bar whose right flank is unknown from its edge square on (NaN, a camera's missing pixels) is
    not grasped: every grasp of it puts a finger there. Unknown is not empty. (With the band a square
    further out, columns 27-29, the fit finds a fingertip's width of seen table beside the bar's edge
    at x = 26.25 and grasps it from its end, within ``tectum.hand.UNSEEN_TOL``.)"""
    bar = rect_polygon(math.pi / 2, (25.0, 15.0), (0.0, 14.0, -1.25, 1.25))
    hm = heights.height_map([heights.Body(bar, 0.0, 5.0)])
    assert bool(tectum.reflex_height(hm).valid)
    blind = hm.copy()
    blind[:, 26:30] = np.nan
    assert not bool(tectum.reflex_height(blind).valid)


def _untied(h, gap):
    """``[H, W]`` bool: squares that are not one of two or more squares within ``gap`` of a 3 x 3
    window's maximum (minimum). There the neighbourhood levels ``hi`` (``lo``) of the two-level
    reading are tied maxima, whose derivative is a subgradient (``jnp.maximum`` splits it), so a
    finite difference along them need not equal the gradient; elsewhere the reflex is smooth."""
    n, m = h.shape
    bad = np.zeros(h.shape, bool)
    for p, ext in ((np.pad(h, 1, constant_values=-np.inf), np.max), (np.pad(h, 1, constant_values=np.inf), np.min)):
        for i in range(n):
            for j in range(m):
                win = p[i:i + 3, j:j + 3]
                near = np.argwhere(np.abs(win - ext(win)) < gap) + (i - 1, j - 1)
                if len(near) > 1:
                    near = near[(near >= 0).all(1) & (near < (n, m)).all(1)]
                    bad[near[:, 0], near[:, 1]] = True
    return ~bad


def test_gradient_wrt_height_map_is_the_finite_difference():
    """d x / d height on a stacked scene: finite, nonzero on the top block's edge squares, and along
    its own direction on the untied squares equal to the central finite difference (measured: 0.1360
    against 0.1368 at eps = 0.01; seeds 45, 46 within 0.2%). Compiles the gradient of the height
    reflex (its three slices are lanes) once, jitted: 37-58 s cold on the team's 2 cores at load 4-7
    since ``tectum._numerics.shifted_sum`` states its adjoint, 584 s before (the test 105 s cold)."""
    eps = 0.01
    h = heights.generate_heights("stacked", 1, seed=43)[0].height
    fx = lambda x: tectum.reflex_height(x).x
    g = np.asarray(jax.jit(jax.grad(fx))(jnp.asarray(h)))  # one program (eager grad compiles two)
    assert g.shape == h.shape and np.all(np.isfinite(g))
    g = np.where(_untied(h, 2 * eps), g, 0.0)
    assert np.count_nonzero(g) >= 4
    v = g / np.linalg.norm(g)
    fd = (float(fx(h + eps * v)) - float(fx(h - eps * v))) / (2 * eps)
    assert fd == pytest.approx(float(np.linalg.norm(g)), rel=0.05)


def test_batch_equals_single_maps():
    maps = np.stack([s.height for s in heights.generate_heights("mixed", 3, seed=44)])
    batch = tectum.reflex_height(maps.reshape(3, 1, 50, 50))
    assert batch.z.shape == (3, 1)
    for k in range(3):
        one = tectum.reflex_height(maps[k])
        assert float(batch.x[k, 0]) == pytest.approx(float(one.x), abs=1e-3)
        assert float(batch.z[k, 0]) == pytest.approx(float(one.z), abs=1e-4)


def test_bad_input_raises():
    with pytest.raises(ValueError):
        tectum.reflex_height(np.zeros(5))
    with pytest.raises(TypeError):
        tectum.reflex_height(np.zeros((4, 4), bool))
    with pytest.raises(TypeError):
        tectum.reflex_height(np.zeros((4, 4)), config="no")
