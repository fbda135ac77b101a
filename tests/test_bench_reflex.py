"""``python -m bench.reflex`` runs at tiny sizes and writes the JSON keys the README and issue 4 read.
Never asserts on a timing."""
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
KEYS = {"speedup_vs_serial", "scenes_per_matmul_gflop", "matmul_gflops", "latency_ms_p50", "latency_ms_p99",
        "scenes_per_s", "compile_s", "device_kind", "machine", "versions"}


@pytest.mark.slow
def test_bench_reflex_tiny_writes_json_and_plot(tmp_path):
    out = tmp_path / "reflex.json"
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=os.path.expanduser("~/.cache/tectum-jax"))
    proc = subprocess.run([sys.executable, "-m", "bench.reflex", "--tiny", "--batch-sizes", "1", "--json", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert KEYS <= set(r)
    # one batch (each batch is a program of its own, ~30 s cold on 2 cores): 1, which the latency reads too
    assert set(r["scenes_per_s"]) == {"1"} and all(v > 0 for v in r["scenes_per_s"].values())
    assert r["latency_ms_p99"] >= r["latency_ms_p50"] > 0
    assert (tmp_path / "reflex.png").stat().st_size > 0
    assert "speedup_vs_serial" in proc.stdout
    assert set(r["height_cost_ratio"]) == {"1"} and r["height_cost_ratio"]["1"] > 0  # issue 12: timed beside it


def test_small_batches_are_timed_on_every_family():
    """``bench.reflex``'s pool is round robin over its families (scene ``i`` is family ``i % 12``'s
    ``i // 12``-th scene), and below one batch of every family a timed unit is as many consecutive
    batches as hold every family once: batch 1 is not timed on the pool's first scene alone."""
    import jax
    import numpy as np

    from bench.reflex import FAMILIES, _device_batches, scene_pool
    from tectum.sim import scenes

    pool, _ = scene_pool(2 * len(FAMILIES), "sim")
    for i in (0, len(FAMILIES) - 1, len(FAMILIES) + 3):
        fam = FAMILIES[i % len(FAMILIES)]
        np.testing.assert_array_equal(pool[i], scenes.generate(fam, 2, 0)[i // len(FAMILIES)].retina.astype(np.float32))
    label = jax.device_put(np.arange(len(pool), dtype=np.float32)[:, None, None] * np.ones((1, 2, 2), np.float32))
    for b in (1, 5, len(FAMILIES), 32):
        xs = _device_batches(jax, label, b)
        taken = np.concatenate([np.asarray(x)[:, 0, 0] for x in xs]).astype(int)
        assert all(x.shape[0] == b for x in xs)
        assert {i % len(FAMILIES) for i in taken} == set(range(len(FAMILIES))), b
        assert len(xs) == -(-len(FAMILIES) // b)
