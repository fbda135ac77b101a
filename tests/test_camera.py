"""The depth camera: geometry of the back-projection, and the height reflex fed from it against the
reflex fed the exact height map."""
import math

import jax
import numpy as np
import pytest

import tectum
from bench import _heights
from tectum.sim import heights

camera = pytest.importorskip("tectum.sim.camera")


@pytest.fixture(autouse=True, scope="module")
def _no_cache_writes():
    """No persistent-cache writes from this module: XLA's serialisation of the height reflex's program
    crashed an xdist worker here in 3 of 8 clean-clone runs of the suite over two sessions (a
    segmentation fault or an abort in ``put_executable_and_time`` -> ``serialize``). These programs
    compile in seconds, and the MJX ones elsewhere keep the cache. JAX reads the threshold at each write
    (``jax_enable_compilation_cache`` is read once, when the cache starts)."""
    old = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1e9)
    yield
    jax.config.update("jax_persistent_cache_min_compile_time_secs", old)


def test_back_projection_of_a_flat_table_is_its_grid():
    cam = camera.Camera(size=64)
    depth = np.full((64, 64), cam.height)
    x, y, z = camera.back_project(depth, cam)
    assert np.allclose(z, 0.0)
    half = cam.height * math.tan(math.radians(cam.fovy) / 2)  # half the view at the table
    assert x[0, 0] == pytest.approx(25 - half + half / 64, abs=1e-6) and y[0, 0] > y[-1, 0]
    hm = camera.height_map(depth, cam)
    assert np.all(np.isfinite(hm[12:38, 12:38])) and np.allclose(hm[12:38, 12:38], 0.0)
    lost = depth.copy()
    lost[:] = np.nan
    assert np.all(np.isnan(camera.height_map(lost, cam)))  # no return: unknown, not empty


@pytest.mark.slow
def test_a_tall_box_off_the_axis_is_its_exact_height_map():
    """A 4 x 4 x 12 cm box 12 cm off the optical axis, on the grid: the camera's height map and
    coverage are the exact ones away from its outline, and within half a pixel's width of edge on it
    (a pixel's footprint, split among the squares it covers, straddles the edge: 0.12 cm at the table,
    so at most 0.12 of a square, 12 x 0.12 cm of mean height). Walls seen in perspective weigh nothing;
    kept, they put the squares at the walls' feet off by more (measured: coverage 0.16 against 0.11,
    height 1.75 against 1.35 cm)."""
    box = np.array([[35.0, 20.0], [39.0, 20.0], [39.0, 24.0], [35.0, 24.0]])
    bodies = [heights.Body(box, 0.0, 12.0)]
    depth = camera.depth_image(bodies)
    cam = camera.Camera()
    half_pixel = cam.height * math.tan(math.radians(cam.fovy) / 2) / cam.size  # cm at the table
    hm, cov = camera.height_map(depth), camera.coverage(depth)
    exact_hm, exact_cov = heights.height_map(bodies), heights.coverage(bodies)
    near = np.zeros((50, 50), bool)
    near[19:25, 34:40] = True  # the box's outline squares and their neighbours
    near[20:24, 35:39] = False
    near[20, 35:39] = near[23, 35:39] = True
    near[20:24, 35] = near[20:24, 38] = True
    far = ~near
    np.testing.assert_allclose(hm[far], exact_hm[far], atol=1e-3)
    np.testing.assert_allclose(cov[:, far], exact_cov[:, far], atol=1e-3)
    assert np.max(np.abs(cov - exact_cov)) <= half_pixel
    assert np.max(np.abs(hm - exact_hm)) <= 12.0 * half_pixel
    with pytest.raises(ValueError):
        camera.depth_image(bodies, world_of="boxes")


@pytest.mark.slow
def test_reflex_from_the_camera_decides_alike_and_grasps_soundly():
    """Noiseless renders of stacked, mixed, standing and tall scenes (3 each, seed 9), read as coverage
    from the pixels: the same command (within 1 cm, 10 degrees and 0.5 cm of z;
    ``bench._heights.same_command``) as on the bodies' exact coverage on at least the issue's 95%, the
    same decision on all, and every grasp from the camera sound in 3-D on the true bodies. Measured
    (``bench._heights.camera_agreement``, 24 a family, seed 9: these 12 are the first 3 of each): the
    same command on 94 of 96 (97.9%), the same decision and a sound camera grasp on 96 of 96; from the
    camera's mean-height map against the exact height map 93 of 96. Before the footprints were split
    among squares and widened over hidden strips, and with the trial world's boxes rendered, 44 of 48
    (height maps). Those counts are with the footprint veto; with the fit (the default) these 12 agree
    on 12, every camera grasp sound on the true shapes at its z. docs/measurements.md."""
    sc = [s for f in ("stacked", "mixed", "prisms", "tall") for s in heights.generate_heights(f, 3, seed=9)]
    seen = np.stack([camera.observe_coverage(s) for s in sc])
    exact = tectum.height.reflex_coverage(np.stack([heights.coverage(s.bodies) for s in sc]))
    got = tectum.height.reflex_coverage(seen)
    assert np.all(np.asarray(exact.valid) == np.asarray(got.valid))
    assert all(heights.sound(s, jax.tree_util.tree_map(lambda v: v[k], got)) for k, s in enumerate(sc)
               if bool(got.valid[k]))
    assert _heights.same_command(exact, got, pos=1.0, ang=math.radians(10), width=np.inf, z=0.5).mean() >= 0.95


@pytest.mark.slow
def test_noise_and_missing_pixels_leave_unknown_squares_and_a_sound_grasp():
    s = heights.generate_heights("stacked", 1, seed=12)[0]
    cam = camera.Camera(sigma=0.1, dropout=0.3)
    cov = camera.observe_coverage(s, cam, np.random.default_rng(1))
    assert np.all(np.isfinite(cov[:, 5:45, 5:45]))  # 16 pixels a square: some return in each
    cmd = tectum.height.reflex_coverage(cov)
    assert bool(cmd.valid) and heights.sound(s, cmd)
