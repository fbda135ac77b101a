"""The reflex on a batch sharded over two CPU devices (a 1-D mesh, ``tectum.shard``) equals the
unsharded run. A fresh process, so that ``--xla_force_host_platform_device_count=2`` applies; the
unsharded commands come from this process (the suite's batch-8 program: in the two-device process it
would be compiled afresh, its cache key holding the device assignment)."""
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

RETINAS = textwrap.dedent("""
    import numpy as np
    import tectum
    from tectum.hand import rect_polygon
    rng = np.random.default_rng(0)
    r = np.stack([tectum.rasterise([rect_polygon(rng.uniform(0, 6.3), rng.uniform(15, 35, 2),
                                                 (-5, 5, -rng.uniform(0.8, 2), rng.uniform(0.8, 2)))], (50, 50))
                  for _ in range(5)]).astype(np.float32)
""")
SCRIPT = RETINAS + textwrap.dedent("""
    import json, sys
    import jax
    from tectum.shard import reflex_sharded, batch_sharding
    assert jax.local_device_count() == 2, jax.devices()
    sharded = reflex_sharded(r)
    assert len(sharded.x.sharding.device_set) == 2, sharded.x.sharding
    plain = {k: np.asarray(v) for k, v in json.loads(sys.argv[1]).items()}
    assert np.array_equal(np.asarray(sharded.valid), plain["valid"])
    for f in ("x", "y", "theta", "width", "strength"):
        np.testing.assert_allclose(np.asarray(getattr(sharded, f)), plain[f], rtol=1e-6, atol=1e-5)
    assert batch_sharding().mesh.axis_names == ("batch",)
    print("OK", int(plain["valid"].sum()))
""")


@pytest.mark.slow
def test_sharded_batch_equals_unsharded():
    import tectum

    scope = {}
    exec(RETINAS, scope)  # the same five retinas here
    plain = json.dumps({k: np.asarray(v).tolist() for k, v in tectum.reflex(scope["r"])._asdict().items()})
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_COMPILATION_CACHE_DIR=os.path.expanduser("~/.cache/tectum-jax"))
    proc = subprocess.run([sys.executable, "-c", SCRIPT, plain], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith("OK")
