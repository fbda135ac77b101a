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
