"""GPU smoke test: the reflex (GPU against CPU, and pass by pass past one lane pass), a small MJX batch
(against native MuJoCo on the same trials) and sharding over the GPUs. Skipped where JAX has no GPU
(``jax.devices("gpu")`` fails), as in CI; ``bench/gpu_run.sh`` runs it on a card first."""
import os

import jax
import numpy as np
import pytest

try:
    GPUS = jax.devices("gpu")
except Exception:  # no CUDA plugin, or JAX_PLATFORMS excludes it
    GPUS = []

pytestmark = pytest.mark.skipif(not GPUS, reason="no GPU: jax.devices('gpu') failed")

if GPUS:
    jax.config.update("jax_compilation_cache_dir", os.path.expanduser("~/.cache/tectum-jax"))

FAMILIES = ("bar", "ellipse", "T", "lumpy", "two", "too_wide")
AGREE_MIN = 0.85  # MJX-native success agreement on a small sample (the 95% target is bench.trials')
POS_TOL = 0.05  # retina units: GPU against CPU float32 (reductions in another order)


@pytest.fixture(scope="module")
def scenes():
    from tectum.sim import scenes as sim_scenes
    return [s for i, f in enumerate(FAMILIES) for s in sim_scenes.generate(f, 8, seed=40 + i)]


def _on(device, fn, *args):
    with jax.default_device(device):
        return jax.tree_util.tree_map(np.asarray, fn(*(jax.device_put(a, device) for a in args)))


def _same(a, b, tol=POS_TOL):
    """[n] bool: the same validity, and where valid the same pose (x, y, width, theta mod 2 pi)."""
    dth = np.angle(np.exp(1j * (a.theta - b.theta)))
    close = (np.abs(a.x - b.x) < tol) & (np.abs(a.y - b.y) < tol) & (np.abs(a.width - b.width) < tol) & (np.abs(dth) < 0.01)
    return (a.valid == b.valid) & (~a.valid | close)


def test_reflex_gpu_matches_cpu(scenes):
    import tectum
    r = np.stack([s.retina for s in scenes]).astype(np.float32)
    gpu = _on(GPUS[0], tectum.reflex, r)
    cpu = _on(jax.devices("cpu")[0], tectum.reflex, r)
    assert gpu.valid.any()
    assert _same(gpu, cpu).mean() >= 1 - 1.5 / len(r)  # at most one borderline scene differs


def test_reflex_gpu_pass_by_pass_matches_one_pass(scenes):
    """A batch larger than one lane pass (``lane_chunk``) runs pass by pass, its last pass padded;
    every retina's command is the one it gets in a small batch."""
    import tectum
    from tectum.reflex import lane_chunk
    r = np.stack([s.retina for s in scenes]).astype(np.float32)
    n = lane_chunk(2 ** 40, r.shape[1:], "gpu") + 7
    assert lane_chunk(n, r.shape[1:], "gpu") < n
    big = _on(GPUS[0], lambda x: tectum.reflex(x[np.arange(n) % len(r)]), r)
    small = _on(GPUS[0], tectum.reflex, r)
    idx = np.arange(n) % len(r)
    tiled = jax.tree_util.tree_map(lambda v: v[idx], small)
    assert _same(big, tiled, tol=1e-4).all()


def test_mjx_on_gpu_agrees_with_native(scenes):
    import tectum
    from bench import _trials
    from tectum.sim.trials import TrialConfig
    objs = [s.polygons for s in scenes]
    with jax.default_device(jax.devices("cpu")[0]):
        cmd = jax.tree_util.tree_map(np.asarray, tectum.reflex(np.stack([s.retina for s in scenes]).astype(np.float32)))
    cfg = TrialConfig().replace(map_batch=len(objs))
    mjx = _trials.run(objs, cmd, cfg, engine="mjx", devices=GPUS[:1])
    nat = _trials.run(objs, cmd, cfg, engine="native")
    assert mjx.finite.all()
    assert np.array_equal(mjx.attempted, nat.attempted)
    assert nat.success.any()
    assert np.mean(mjx.success == nat.success) >= AGREE_MIN


def test_sharded_over_gpus_equals_unsharded(scenes):
    import tectum
    from tectum.shard import reflex_sharded
    r = np.stack([s.retina for s in scenes]).astype(np.float32)[:len(scenes) - 1]  # pads to the device count
    sharded = jax.tree_util.tree_map(np.asarray, reflex_sharded(r, devices=GPUS))
    plain = _on(GPUS[0], tectum.reflex, r)
    assert _same(sharded, plain, tol=1e-4).all()


@pytest.mark.skipif(len(GPUS) < 2, reason="fewer than two GPUs: the sharded MJX program needs two")
def test_mjx_sharded_over_gpus_equals_one_gpu(scenes):
    import tectum
    from bench import _trials
    from tectum.sim.trials import TrialConfig
    sc = scenes[:16]
    objs = [s.polygons for s in sc]
    cmd = jax.tree_util.tree_map(np.asarray, tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32)))
    cfg = TrialConfig().replace(map_batch=len(objs))
    one = _trials.run(objs, cmd, cfg, devices=GPUS[:1])
    many = _trials.run(objs, cmd, cfg, devices=GPUS)
    assert np.array_equal(one.success, many.success)
