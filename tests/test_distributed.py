"""Two CPU processes on JAX's distributed runtime (a coordinator on the loopback address,
``bench.distributed``), each holding part of a batch: the gathered reflex commands equal one process's.
Slow: process 1 compiles its programs afresh every time (JAX's persistent cache is written by process 0
only, and on the CPU its key holds the device assignment). MJX trials sharded over a device mesh are
tested in one process (tests/test_bench.py, two host devices): the same ``tectum.shard`` rows, and an
MJX compile in a second process cost this test 2-4 minutes of the suite's 15."""
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import POS_TOL, ROOT

# Both processes: the same scenes; process 0 holds the first 5 retinas, process 1 the rest
# (unequal parts, so the padding to a common length is exercised).
WORKER = textwrap.dedent("""
    import json, os, sys
    from bench.distributed import initialize
    assert initialize()
    import jax, numpy as np
    import tectum
    from tectum.shard import all_rows, reflex_local
    from tectum.sim import scenes
    assert jax.process_count() == 2 and len(jax.devices()) == 2 * jax.local_device_count()
    p = jax.process_index()
    sc = scenes.generate("bar", 3, seed=3) + scenes.generate("two", 4, seed=3)
    retina = np.stack([s.retina for s in sc] + [np.zeros((50, 50))]).astype(np.float32)  # 8, one empty
    r_part = retina[:5] if p == 0 else retina[5:]
    cmd = all_rows(reflex_local(r_part))
    if p == 0:
        with open(os.environ["TECTUM_TEST_OUT"], "w") as fh:
            json.dump({"cmd": {k: np.asarray(v).tolist() for k, v in cmd._asdict().items()},
                       "devices": [str(d) for d in jax.devices()]}, fh)
""")


@pytest.mark.slow
def test_two_processes_equal_one(tmp_path):
    import jax

    import tectum
    from tectum.sim import scenes

    out = tmp_path / "two.json"
    env = dict(os.environ, JAX_PLATFORMS="cpu", TECTUM_TEST_OUT=str(out), PYTHONPATH=ROOT,
               JAX_COMPILATION_CACHE_DIR=os.path.expanduser("~/.cache/tectum-jax"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1")
    env.pop("XLA_FLAGS", None)
    proc = subprocess.run([sys.executable, "-m", "bench.distributed", "-n", "2", "--timeout", "900", "--",
                           sys.executable, "-c", WORKER], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=960)
    assert proc.returncode == 0, proc.stderr[-4000:]
    two = json.loads(out.read_text())
    assert len(two["devices"]) == 2

    sc = scenes.generate("bar", 3, seed=3) + scenes.generate("two", 4, seed=3)
    retina = np.stack([s.retina for s in sc] + [np.zeros((50, 50))]).astype(np.float32)
    one = jax.tree_util.tree_map(np.asarray, tectum.reflex(retina))
    assert two["cmd"]["valid"] == one.valid.tolist()
    assert not one.valid[-1] and one.valid[:7].all()
    for f in ("x", "y", "theta", "width", "strength"):
        np.testing.assert_allclose(two["cmd"][f], getattr(one, f), rtol=1e-6, atol=POS_TOL, err_msg=f)


def test_global_batch_pads_and_local_rows_reads_back():
    """One process: ``global_batch`` pads to the mesh (zeros or copies of the last row) and
    ``local_rows`` returns exactly the rows given; ``all_rows`` is the identity."""
    import jax

    from tectum.shard import all_rows, batch_sharding, global_batch, local_rows

    sharding = batch_sharding(jax.local_devices()[:1])
    local = {"a": np.arange(6.0).reshape(3, 2), "b": np.array([1, 2, 3])}
    glob, n = global_batch(local, sharding, fill="edge")
    assert n == 3 and glob["a"].shape == (3, 2)
    back = local_rows(glob, n)
    np.testing.assert_array_equal(back["a"], local["a"])
    np.testing.assert_array_equal(back["b"], local["b"])
    np.testing.assert_array_equal(all_rows(local)["b"], local["b"])
    with pytest.raises(ValueError, match="same length"):
        global_batch({"a": np.zeros(2), "b": np.zeros(3)}, sharding)
    with pytest.raises(ValueError, match="at least one row"):
        global_batch(np.zeros((0, 2)), sharding, fill="edge")


def test_scaling_efficiency():
    """Strong: E = k0 t0 / (k t); weak: E = t0 / t, speed-up in items per second."""
    from bench.scaling import efficiency

    strong = efficiency([{"devices": 1, "items": 64, "seconds": 1.0}, {"devices": 2, "items": 64, "seconds": 0.625}],
                        "strong")
    assert strong[1]["speedup"] == pytest.approx(1.6) and strong[1]["efficiency"] == pytest.approx(0.8)
    weak = efficiency([{"devices": 2, "items": 64, "seconds": 1.0}, {"devices": 4, "items": 128, "seconds": 1.25}],
                      "weak")
    assert weak[0]["efficiency"] == 1.0 and weak[1]["efficiency"] == pytest.approx(0.8)
    assert weak[1]["speedup"] == pytest.approx(1.6) and weak[1]["baseline_devices"] == 2
