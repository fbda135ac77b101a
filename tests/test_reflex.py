"""The parallel reflex: kernels, detector responses, symmetries, batching, selection limits, bad input,
and the paper's behaviours."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import tectum
from tectum import paper
from tectum.detectors import kernel_radius, kernels
from tectum.hand import rect_polygon
from tectum.raster import rasterise

from conftest import ANG_TOL, POS_TOL, angle_diff as _angle_diff, bar as _bar, one as _one, sound_on_polygons

CFG = tectum.ReflexConfig()


# --- kernels -------------------------------------------------------------------------------------

def test_kernel_shapes_and_areas():
    k = kernels(CFG)
    r = kernel_radius(CFG)
    assert k.shape == (8, 4, 2 * r + 1, 2 * r + 1)
    w, l, fw = CFG.max_opening, CFG.finger_length, CFG.finger_width
    areas = [w * l, 2 * l * fw + fw * (w + 2 * fw), l * w / 2, l * fw]
    np.testing.assert_allclose(k.sum((2, 3)), np.broadcast_to(areas, (8, 4)), rtol=1e-5)
    assert k.min() >= 0 and k.max() <= 1 + 1e-6


def test_kernels_rotate_exactly():
    """On a square grid a quarter turn is exact: kernel k + 2 is kernel k turned by 90 degrees."""
    k = kernels(CFG)
    for o in range(8):
        np.testing.assert_allclose(k[(o + 2) % 8], np.rot90(k[o], -1, axes=(1, 2)), atol=1e-6)


def test_diagonal_kernels_are_built_by_area():
    k = kernels(CFG)[1, 0]  # class a excitatory field at 45 degrees
    frac = k[(k > 1e-6) & (k < 1 - 1e-6)]
    assert frac.size > 8  # partial squares along the rotated edges, not a rounded staircase
    np.testing.assert_allclose(k, k.T, atol=1e-6)  # symmetric about its own axis (the diagonal)


def test_hand_computed_detector_response():
    """A bar 2 wide along +x, its end at x = 20.5, centred on y = 25.5."""
    bar = np.array([[20.5, 24.5], [40.0, 24.5], [40.0, 26.5], [20.5, 26.5]])
    s = tectum.sheets(rasterise([bar]))
    # Class a at 0 degrees, cell (25, 22): slot x in [20, 25], y in [23, 28] holds 4.5 x 2 of bar;
    # flanks (y in [22, 23] and [28, 29]) and palm (x in [19, 20]) are empty.
    assert float(s.a[0, 25, 22]) == pytest.approx(9.0 / 25.0, rel=1e-5)
    # Class b at 0 degrees centred on that cell's left finger, (22.5, 28.5): its row is empty and
    # its inward side (y in [25.5, 28]) holds 4.5 x 1 of bar, over an area of 5 x 2.5.
    assert float(s.b[0, 28, 22]) == pytest.approx(4.5 / 12.5, rel=1e-5)
    # Moving the palm onto the bar (cell (25, 24): palm x in [21, 22]) inhibits the cell.
    e = 2.0 * 5.0
    assert float(s.a[0, 25, 24]) == pytest.approx(e / 25.0 * math.exp(-CFG.inhibition * 2.0), rel=1e-4)


def _np_correlate(img, k):
    r = k.shape[-1] // 2
    pad = np.pad(img, r)
    h, w = img.shape
    out = np.zeros(k.shape[:1] + img.shape)
    for di in range(2 * r + 1):
        for dj in range(2 * r + 1):
            out += k[:, di, dj, None, None] * pad[None, di:di + h, dj:dj + w]
    return out


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_detectors_equal_a_direct_numpy_convolution(seed):
    rng = np.random.default_rng(seed)
    img = (rng.random((24, 31)) * (rng.random((24, 31)) < 0.3)).astype(np.float32)
    k = kernels(CFG).astype(np.float64)
    s = tectum.sheets(img)
    seen_by_cells = np.asarray(s.retina, np.float64)  # the detectors read the adapted retina (tectum.adapt)
    maps = _np_correlate(seen_by_cells, k.reshape(-1, *k.shape[2:])).reshape(8, 4, *img.shape)
    w, l, g = CFG.max_opening, CFG.finger_length, CFG.inhibition
    a = maps[:, 0] / (w * l) * np.exp(-g * maps[:, 1])
    b = maps[:, 2] / (w * l / 2) * np.exp(-g * maps[:, 3])
    np.testing.assert_allclose(np.asarray(s.a), a, atol=2e-6)
    np.testing.assert_allclose(np.asarray(s.b), b, atol=2e-6)


# --- symmetries ----------------------------------------------------------------------------------

def _rotate_command(cmd, n):
    """A quarter turn counter-clockwise about the centre of an n x n retina."""
    return float(n - cmd[1]), float(cmd[0]), float(cmd[2] + math.pi / 2)


def _agrees(c1, c2, tol_pos=0.05, tol_ang=math.radians(0.5)):
    return (abs(c1[0] - c2[0]) < tol_pos and abs(c1[1] - c2[1]) < tol_pos
            and abs(_angle_diff(c1[2], c2[2])) < tol_ang)


def test_quarter_turn_rolls_the_orientation_axis_by_two():
    r = paper.retina("fig5")
    s0 = tectum.sheets(r)
    start = (50.0, 25.0, math.pi)
    s1 = tectum.sheets(np.rot90(r, -1).copy(), CFG.replace(start_pose=_rotate_command(start, 50)))
    for name in ("a", "b", "c"):
        turned = np.rot90(np.asarray(getattr(s0, name)), -1, axes=(1, 2))
        np.testing.assert_allclose(np.asarray(getattr(s1, name)), np.roll(turned, 2, axis=0), atol=1e-6)


def _equivariance_rate(scenes, transform):
    ok = []
    for sc in scenes:
        r0, pose0 = sc.retina.astype(np.float32), (50.0, 25.0, math.pi)
        r1, pose1, expect = transform(r0, pose0)
        c0 = tectum.reflex(r0, CFG.replace(start_pose=pose0))
        c1 = tectum.reflex(r1, CFG.replace(start_pose=pose1))
        want = expect((float(c0.x), float(c0.y), float(c0.theta)))
        ok.append(bool(c0.valid) == bool(c1.valid)
                  and (not bool(c0.valid) or _agrees(want, (float(c1.x), float(c1.y), float(c1.theta)))))
    return float(np.mean(ok))


def _scenes(n_per_family, seed):
    from tectum.sim.scenes import GRASPABLE, generate
    return [s for f in GRASPABLE for s in generate(f, n_per_family, seed=seed)]


def test_command_follows_quarter_turns():
    def turn(r, pose):
        return np.rot90(r, -1).copy(), _rotate_command(pose, 50), lambda c: _rotate_command(c, 50)
    assert _equivariance_rate(_scenes(6, seed=11), turn) >= 0.97


def test_command_follows_shifts():
    def shift(r, pose, di=3, dj=-4):
        # Scenes keep 7 squares from the edges, so rolling by less moves nothing across.
        moved = np.roll(r, (di, dj), axis=(0, 1))
        return moved, (pose[0] + dj, pose[1] + di, pose[2]), lambda c: (c[0] + dj, c[1] + di, c[2])
    assert _equivariance_rate(_scenes(6, seed=12), shift) >= 0.97


# --- batching, jit, selection ----------------------------------------------------------------------

def test_batch_equals_single_scenes_and_jit_equals_no_jit():
    rs = np.stack([paper.retina(n) for n in paper.SCENES])
    batch = tectum.reflex(rs.reshape(3, 1, 50, 50))
    assert batch.x.shape == (3, 1)
    singles = [tectum.reflex(r) for r in rs]
    with jax.disable_jit():  # op by op (slow: one scene stands for the rest)
        singles[0] = tectum.reflex(rs[0])
    for i, e in enumerate(singles):
        b = _one(batch, (i, 0))
        for f in ("x", "y", "width", "strength"):
            assert float(getattr(b, f)) == pytest.approx(float(getattr(e, f)), abs=POS_TOL)
        assert abs(_angle_diff(float(b.theta), float(e.theta))) < ANG_TOL
        assert bool(b.valid) == bool(e.valid)


def test_second_call_does_not_recompile():
    from tectum.reflex import batched_reflex
    r = paper.retina("fig4")
    tectum.reflex(r, CFG)
    n = batched_reflex._cache_size()
    tectum.reflex(paper.retina("fig6"), CFG.replace(inhibition=3.0, temperature=0.01))
    assert batched_reflex._cache_size() == n
    tectum.reflex(np.stack([r] * 3), CFG)  # batches of one bucket share a program
    n = batched_reflex._cache_size()
    tectum.reflex(np.stack([r] * 4).reshape(2, 2, 50, 50), CFG)
    assert batched_reflex._cache_size() == n


def test_buckets_are_powers_of_two_then_multiples_of_a_pass():
    from tectum.reflex import BUCKET, bucket
    assert [bucket(n) for n in (0, 1, 2, 3, 5, 12, 16, 17, 32)] == [0, 1, 2, 4, 8, 16, 16, 32, 32]
    assert [bucket(n) for n in (BUCKET + 1, 2 * BUCKET, 2 * BUCKET + 1)] == [2 * BUCKET, 2 * BUCKET, 3 * BUCKET]
    assert all(n <= bucket(n) <= max(2 * n - 1, n + BUCKET - 1) for n in range(1, 300))


def test_traced_parameters_sweep_is_a_vmap():
    # the temperature, as in tests/test_edges.py's sweep: one vmapped program for both (~40 s cold)
    r = jnp.asarray(paper.retina("fig6"))
    temps = [0.003, 0.01, 0.03]
    swept = jax.vmap(lambda t: tectum.reflex(r, CFG.replace(temperature=t)))(jnp.array(temps))
    for i, t in enumerate(temps):
        one = tectum.reflex(r, CFG.replace(temperature=t))
        assert float(swept.x[i]) == pytest.approx(float(one.x), abs=POS_TOL)


def test_soft_winner_sums_to_one_and_tends_to_the_hard_choice():
    r = paper.retina("fig6")
    peaks = []
    for t in (0.3, 0.03, 0.003, 1e-5):
        s = tectum.sheets(r, CFG.replace(temperature=t))
        win = np.asarray(s.winner)
        assert win.sum() == pytest.approx(1.0, abs=1e-5)
        peaks.append(win.max())
    assert all(a <= b + 1e-6 for a, b in zip(peaks, peaks[1:]))  # sharper as it cools
    assert peaks[-1] > 0.999
    assert np.argmax(win) == np.argmax(np.asarray(s.regions))  # the hard argmax


def test_gradient_wrt_retina_is_finite():
    r = jnp.asarray(paper.retina("fig4"))
    g = jax.grad(lambda x: tectum.reflex(x).x)(r)
    assert g.shape == r.shape and bool(jnp.all(jnp.isfinite(g)))
    assert float(jnp.abs(g).sum()) > 0


# --- bad input -------------------------------------------------------------------------------------

def test_validate_names_bad_cells():
    r = np.zeros((50, 50))
    r[3, 4] = np.nan
    with pytest.raises(ValueError, match=r"non-finite.*\(3, 4\)"):
        tectum.validate(r)
    r = np.zeros((50, 50))
    r[7, 8] = 1.5
    r[9, 1] = -0.1
    with pytest.raises(ValueError, match=r"2 .*outside \[0, 1\].*\(7, 8\)"):
        tectum.validate(r)
    with pytest.raises(ValueError, match="shape"):
        tectum.validate(np.zeros(50))
    with pytest.raises(ValueError, match="dtype"):
        tectum.validate(np.array([["a"]]))
    assert tectum.validate(paper.retina("fig4")).dtype == np.float32


def test_reflex_raises_at_trace_time_on_bad_shape_or_dtype():
    with pytest.raises(ValueError, match="shape"):
        tectum.reflex(jnp.zeros(50))
    with pytest.raises(TypeError, match="dtype"):
        tectum.reflex(jnp.zeros((50, 50), jnp.complex64))


def test_nonfinite_or_empty_retina_is_not_valid():
    r = paper.retina("fig4").copy()
    r[10, 10] = np.inf
    rs = np.stack([r, np.zeros((50, 50), np.float32), paper.retina("fig4")])
    cmd = tectum.reflex(rs)
    assert list(np.asarray(cmd.valid)) == [False, False, True]


def test_too_wide_objects_are_not_valid():
    from tectum.sim.scenes import generate
    sc = generate("too_wide", 12, seed=3)
    cmd = tectum.reflex(np.stack([s.retina for s in sc]))
    ok = sound_on_polygons(sc, cmd)  # CONVENTIONS.md's reading on the true shape
    assert not np.any(np.asarray(cmd.valid) & ~ok)  # never a valid command that is not sound


# --- the paper's behaviours ------------------------------------------------------------------------

def test_fig4_grasps_the_lobe():
    cmd = tectum.reflex(paper.retina("fig4"))
    assert bool(cmd.valid)
    # The blob's body ends near x = 26.5; the lobe reaches x = 33.5. The fingers hold the lobe.
    slot_centre = float(cmd.x) + 2.5 * math.cos(float(cmd.theta))
    assert 26.5 < slot_centre < 33.5 and abs(float(cmd.y) - 25.0) < 1.0


def test_fig5_hand_follows_the_object_axis():
    cmd = tectum.reflex(paper.retina("fig5"))
    axis = math.radians(256.0)
    err = abs(_angle_diff(2 * float(cmd.theta), 2 * axis)) / 2  # either end
    assert bool(cmd.valid) and math.degrees(err) < 15.0


def test_fig6_picks_the_squared_off_upper_object_from_the_right():
    cmd = tectum.reflex(paper.retina("fig6"))
    assert bool(cmd.valid)
    assert 33.0 < float(cmd.y) < 37.0  # the upper object (the bar at y 33.5 - 36.5)
    assert float(cmd.x) > 30.0 and abs(_angle_diff(float(cmd.theta), math.pi)) < math.radians(20)


# --- soundness (Done means) -------------------------------------------------------------------------

def _soundness(family, n, seed):
    """Sound on the true shape (CONVENTIONS.md: polygons, not the retina's squares: the fit, on by
    default, places fingers inside partly dark boundary squares)."""
    from tectum.sim.scenes import generate
    sc = generate(family, n, seed=seed)
    cmd = tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32))
    return float(np.mean(sound_on_polygons(sc, cmd)))


def test_commands_are_sound_on_single_graspable_objects():
    from tectum.sim.scenes import GRASPABLE
    rates = {f: _soundness(f, 24, seed=5) for f in GRASPABLE}
    print("soundness by family:", rates)
    assert np.mean(list(rates.values())) >= 0.99  # issue 8: the families stay >= 99% sound
    assert min(rates.values()) >= 0.9


# --- the paper's weakness, and our fix --------------------------------------------------------------

def _paper_palm_average(retina, config):
    """The paper's literal rule: average the palm positions of the chosen region's cells."""
    s = tectum.sheets(retina, config)
    w = np.asarray(s.c * s.membership)
    th = np.arange(8) * math.pi / 4
    qx, qy = np.meshgrid(np.arange(50) + 0.5, np.arange(50) + 0.5)
    px = qx[None] - 2.5 * np.cos(th)[:, None, None]
    py = qy[None] - 2.5 * np.sin(th)[:, None, None]
    theta = math.atan2((w * np.sin(th)[:, None, None]).sum(), (w * np.cos(th)[:, None, None]).sum())
    return tectum.GraspCommand(*(jnp.float32(v) for v in ((w * px).sum() / w.sum(), (w * py).sum() / w.sum(),
                                                          theta, 5.0, 0.0)), jnp.bool_(True))


def test_small_objects_no_longer_get_the_hand_on_top():
    """Paper: "negative information is needed when the object is so small that it can be picked up
    from any orientation ... the average location of excitation lies within the boundaries of the
    object". With the paper's spatial regions and palm averages that is what happens; with regions
    in pose space, averages of what the hand holds, and the footprint veto it does not."""
    from tectum.sim.scenes import generate
    sc = generate("small_blob", 12, seed=2)
    rs = [s.retina.astype(np.float32) for s in sc]
    spatial = CFG.replace(region_orients=8, veto=False)
    on_top = [float(max(f.palm, f.left, f.right)) > tectum.hand.FINGER_TOL
              for f in (tectum.hand.footprint(jnp.asarray(r), _paper_palm_average(r, spatial)) for r in rs)]
    assert np.mean(on_top) > 0.8
    cmd = tectum.reflex(np.stack(rs))
    assert np.all(sound_on_polygons(sc, cmd))
