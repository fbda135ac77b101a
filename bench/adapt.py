"""bench.adapt: what the retina's adaptation stage (``tectum.adapt``) costs the reflex per scene.

  python -m bench.adapt --json out/adapt_cpu.json

Times ``tectum.reflex`` with ``ReflexConfig(adapt=True)`` (the default) and ``adapt=False`` (the
paper's raw retina) on the same scenes (``sim.scenes`` families), at each batch size, in one run:
the two programs are compiled apart (``lower().compile()``) and their repeats interleaved, so both see
the same machine load; each figure is a median over repeats, of wall time and of the process's CPU
time (``time.process_time``, every thread: on a shared machine less moved by other processes). Two
pools: the exact retinas (``clean``) and the same scenes as a camera gives them (``camera``: every
sensor model at half its top level, ``sim.scenes.perturb``), where the stage's deconvolution is kept.
Reports seconds per scene of each and their ratio (issue 14: at most 1.2 at batch). Writes JSON.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from bench import _common


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch-sizes", default="1,32,256,1024")
    p.add_argument("--repeats", type=int, default=15, help="timed calls of each program per batch size")
    p.add_argument("--device", default=None, help="cpu or gpu (default: JAX's default backend)")
    p.add_argument("--json", default="out/adapt.json")
    a = p.parse_args(argv)
    devices = _common.select_device(a.device)
    import jax
    import jax.numpy as jnp

    import tectum
    from bench.reflex import scene_pool

    batches = [int(b) for b in a.batch_sizes.split(",")]
    from tectum.sim import scenes

    clean, source = scene_pool(min(max(batches), 1024), "sim")
    camera = scenes.perturb(clean, np.random.default_rng(14), **{m: max(v) / 2 for m, v in scenes.LEVELS.items()})
    configs = {"adapted": tectum.ReflexConfig(), "raw": tectum.ReflexConfig(adapt=False)}
    run = jax.jit(tectum.reflex)
    result = {"program": "bench.adapt", "machine": _common.machine(devices), "scenes": source,
              "camera": "every sensor model at half its top level", "repeats": a.repeats, "batches": {}}
    for bsz in batches:
        idx = np.arange(bsz) % len(clean)
        xs = {name: jax.device_put(jnp.asarray(pool[idx]), devices[0]) for name, pool in
              (("clean", clean), ("camera", camera))}
        progs = {k: run.lower(xs["clean"], c).compile() for k, c in configs.items()}
        out = result["batches"][str(bsz)] = {}
        for name, x in xs.items():
            times = {k: [] for k in configs}
            cpu = {k: [] for k in configs}
            for k, c in configs.items():
                jax.block_until_ready(progs[k](x, c))
            for i in range(a.repeats):  # interleaved, the order alternating (ABBA): drift cancels
                for k in (list(configs) if i % 2 == 0 else list(configs)[::-1]):
                    t0, c0 = time.perf_counter(), time.process_time()
                    jax.block_until_ready(progs[k](x, configs[k]))
                    times[k].append(time.perf_counter() - t0)
                    cpu[k].append(time.process_time() - c0)
            per = {k: float(np.median(v)) / bsz for k, v in times.items()}
            per_cpu = {k: float(np.median(v)) / bsz for k, v in cpu.items()}
            out[name] = {"seconds_per_scene": per, "ratio": per["adapted"] / per["raw"],
                         "cpu_seconds_per_scene": per_cpu, "cpu_ratio": per_cpu["adapted"] / per_cpu["raw"]}
            print(f"batch {bsz:>5} {name:>6}: adapted {1e6 * per['adapted']:9.1f} us/scene, raw "
                  f"{1e6 * per['raw']:9.1f} us/scene, ratio {per['adapted'] / per['raw']:.3f} "
                  f"(CPU time {per_cpu['adapted'] / per_cpu['raw']:.3f})", flush=True)
            _common.write_json(a.json, result)
    return result


if __name__ == "__main__":
    main()
