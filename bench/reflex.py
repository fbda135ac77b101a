"""bench.reflex: the jitted parallel reflex's throughput over batch sizes, against the paper's serial
organisation (``tectum.serial.reflex``) and the machine's dense float32 matmul rate, measured in the
same run.

  python -m bench.reflex --quick --json out/reflex_cpu.json
  python -m bench.reflex --device gpu --batch-sizes 1024,4096,16384,65536 --json out/reflex_gpu.json

Reports, per batch size, the median scenes/s over repeats (compile time apart, from
``lower().compile()``); the serial organisation's scenes/s on the same scenes; ``speedup_vs_serial``
at the best batch; the latency of one scene (median and 99th percentile after warm-up); the matmul
GFLOP/s and ``scenes_per_matmul_gflop`` (best scenes/s over matmul GFLOP/s: the figure that travels
between machines). Scenes are ``sim.scenes`` families (loaded without MuJoCo) or, with
``--scenes synthetic``, rasterised random bars. ``--devices all`` shards each batch over
every local device (``tectum.shard``). Writes JSON and a PNG plot beside it.

The height reflex (``tectum.reflex_height``, issue 12) is timed beside it at every batch size, in the same
run, on the same scenes as height maps (each scene's objects prisms of one height, 4-10 cm, drawn per
scene): ``height_scenes_per_s`` and ``height_cost_ratio`` (darkness scenes/s over height scenes/s, per
scene at that batch; the issue's target is at most 3 at batch). ``--no-height`` skips it.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from tectum.report import Progress, write_json

FULL_BATCHES = (1, 4, 16, 64, 256, 1024, 4096, 16384)
QUICK_BATCHES = (1, 16, 256, 1024)
TINY_BATCHES = (1, 4)
FAMILIES = ("bar", "ellipse", "pointed_bar", "L", "T", "cross", "small_blob", "lobed_blob", "lumpy",
            "two", "three", "too_wide")


def synthetic_retinas(n: int, seed: int = 0, shape=(50, 50)) -> np.ndarray:
    """Random bars (1.5-4 wide, 6-16 long) at random poses, rasterised exactly."""
    import tectum
    from tectum.hand import rect_polygon

    rng = np.random.default_rng(seed)
    out = np.zeros((n,) + tuple(shape), np.float32)
    for i in range(n):
        c = rng.uniform(15, 35, 2)
        th = rng.uniform(0, 2 * math.pi)
        length, width = rng.uniform(6, 16), rng.uniform(1.5, 4)
        out[i] = tectum.rasterise([rect_polygon(th, c, (-length / 2, length / 2, -width / 2, width / 2))], shape)
    return out


def scene_pool(n: int, source: str, seed: int = 0) -> tuple[np.ndarray, str]:
    if source in ("sim", "auto"):
        from tectum.sim import scenes
        per = -(-n // len(FAMILIES))
        r = [s.retina for f in FAMILIES for s in scenes.generate(f, per, seed)]
        return np.stack(r[:n]).astype(np.float32), "tectum.sim.scenes: " + ", ".join(FAMILIES)
    return synthetic_retinas(n, seed), "synthetic bars"


def _median_time(fn, min_repeats: int, min_seconds: float) -> tuple[float, int]:
    times, start = [], time.perf_counter()
    while len(times) < min_repeats or (time.perf_counter() - start < min_seconds and len(times) < 1000):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), len(times)


def matmul_gflops(jax, n: int, repeats: int) -> float:
    """Dense float32 ``n x n @ n x n`` rate, median of repeats."""
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32)
    f = jax.jit(lambda x, y: x @ y)
    f(a, b).block_until_ready()
    t, _ = _median_time(lambda: f(a, b).block_until_ready(), repeats, 0.5)
    return 2 * n ** 3 / t / 1e9


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(prog="python -m bench.reflex", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer batch sizes and repeats (< 2 min on 2 CPU cores)")
    p.add_argument("--tiny", action="store_true", help="smallest sizes, for tests")
    p.add_argument("--batch-sizes", type=str, default=None, help="comma-separated, e.g. 1,64,1024")
    p.add_argument("--device", choices=("cpu", "gpu"), default=None, help="JAX platform (default: JAX's)")
    p.add_argument("--devices", choices=("one", "all"), default="one", help="shard each batch over all local devices")
    p.add_argument("--scenes", choices=("auto", "sim", "synthetic"), default="auto")
    p.add_argument("--serial-scenes", type=int, default=None, help="scenes timed in the serial organisation")
    p.add_argument("--latency-calls", type=int, default=None)
    p.add_argument("--json", type=str, default=None, help="write results here (and a PNG beside it)")
    p.add_argument("--png", type=str, default=None)
    p.add_argument("--no-height", action="store_true", help="do not time the height reflex beside it")
    args = p.parse_args(argv)

    if args.device:
        os.environ["JAX_PLATFORMS"] = {"cpu": "cpu", "gpu": "cuda"}[args.device]
    import jax
    import jax.numpy as jnp

    import tectum
    from tectum import ReflexConfig

    if args.tiny:
        batches, min_rep, min_s, n_serial, n_lat, mm_n = TINY_BATCHES, 2, 0.0, 2, 5, 256
    elif args.quick:
        batches, min_rep, min_s, n_serial, n_lat, mm_n = QUICK_BATCHES, 3, 0.5, 12, 100, 2048
    else:
        batches, min_rep, min_s, n_serial, n_lat, mm_n = FULL_BATCHES, 5, 2.0, 64, 1000, 4096
    if args.batch_sizes:
        batches = tuple(int(b) for b in args.batch_sizes.split(","))
    n_serial = args.serial_scenes if args.serial_scenes is not None else n_serial
    n_lat = args.latency_calls or n_lat
    cfg = ReflexConfig()
    dev = jax.devices()[0]

    pool, scene_source = scene_pool(min(max(batches), 1024 if not args.tiny else 8), args.scenes)
    matmul = matmul_gflops(jax, mm_n, min_rep)

    if args.devices == "all":
        from tectum.shard import reflex_sharded
        run = lambda x: reflex_sharded(x, cfg)
    else:
        run = jax.jit(lambda x: tectum.reflex(x, cfg))

    heights_pool = pool * np.random.default_rng(1).uniform(4.0, 10.0, (len(pool), 1, 1)).astype(np.float32)
    run_height = jax.jit(lambda x: tectum.reflex_height(x, tectum.HeightConfig(reflex=cfg)))
    height_per_s, height_compile_s = {}, {}
    scenes_per_s, compile_s, repeats, programs = {}, {}, {}, {}
    bar = Progress(len(batches) + 2, "bench.reflex")
    for bsz in batches:
        idx = np.arange(bsz) % len(pool)
        x = jax.device_put(jnp.asarray(pool[idx]))
        t0 = time.perf_counter()
        if args.devices == "all":
            jax.block_until_ready(run(x))
        else:
            compiled = programs[bsz] = run.lower(x).compile()
        compile_s[bsz] = time.perf_counter() - t0
        call = (lambda: jax.block_until_ready(run(x))) if args.devices == "all" else (lambda: jax.block_until_ready(compiled(x)))
        call()
        t, reps = _median_time(call, min_rep, min_s)
        scenes_per_s[bsz], repeats[bsz] = bsz / t, reps
        if not args.no_height:
            xh = jax.device_put(jnp.asarray(heights_pool[idx]))
            t0 = time.perf_counter()
            compiled_h = run_height.lower(xh).compile()
            height_compile_s[bsz] = time.perf_counter() - t0
            call_h = lambda: jax.block_until_ready(compiled_h(xh))
            call_h()
            th, _ = _median_time(call_h, min_rep, min_s)
            height_per_s[bsz] = bsz / th
        bar.step(f"batch {bsz}: {bsz / t:,.0f} scenes/s" + (f", height {bsz / th:,.0f}" if not args.no_height else ""))

    one = jax.device_put(jnp.asarray(pool[:1]))
    single = programs.get(1) or jax.jit(lambda x: tectum.reflex(x, cfg)).lower(one).compile()
    for _ in range(10):
        jax.block_until_ready(single(one))
    lat = []
    for i in range(n_lat):
        t0 = time.perf_counter()
        jax.block_until_ready(single(one))
        lat.append(time.perf_counter() - t0)
    bar.step("latency")

    serial_per_s, serial_source = None, None
    try:
        from tectum import serial
        serial.reflex(pool[0], cfg)  # warm-up
        t0 = time.perf_counter()
        for i in range(n_serial):
            serial.reflex(pool[i % len(pool)], cfg)
        serial_per_s = n_serial / (time.perf_counter() - t0)
        serial_source = "tectum.serial.reflex"
    except ImportError:
        pass
    bar.step("serial")
    bar.close()

    best_b = max(scenes_per_s, key=scenes_per_s.get)
    best = scenes_per_s[best_b]
    import jaxlib

    result = {
        "speedup_vs_serial": best / serial_per_s if serial_per_s else None,
        "scenes_per_matmul_gflop": best / matmul,
        "matmul_gflops": matmul,
        "latency_ms_p50": float(np.percentile(lat, 50) * 1e3),
        "latency_ms_p99": float(np.percentile(lat, 99) * 1e3),
        "scenes_per_s": {str(b): v for b, v in scenes_per_s.items()},
        "compile_s": {str(b): v for b, v in compile_s.items()},
        "best_batch": best_b,
        "best_scenes_per_s": best,
        "serial_scenes_per_s": serial_per_s,
        "serial": serial_source,
        "serial_scenes": n_serial,
        "repeats": {str(b): v for b, v in repeats.items()},
        "latency_calls": n_lat,
        "matmul_n": mm_n,
        "scenes": scene_source,
        "sharded_devices": len(jax.devices()) if args.devices == "all" else 1,
        "mode": "tiny" if args.tiny else "quick" if args.quick else "full",
        "device_kind": dev.device_kind,
        "platform": dev.platform,
        "device_count": jax.device_count(),
        "machine": {"node": platform.node(), "system": platform.system(), "machine": platform.machine(),
                    "processor": platform.processor() or _cpu_model(), "cpu_count": os.cpu_count()},
        "versions": {"python": platform.python_version(), "jax": jax.__version__, "jaxlib": jaxlib.__version__,
                     "numpy": np.__version__},
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "height_scenes_per_s": {str(b): v for b, v in height_per_s.items()} or None,
        "height_compile_s": {str(b): v for b, v in height_compile_s.items()} or None,
        "height_cost_ratio": {str(b): scenes_per_s[b] / v for b, v in height_per_s.items()} or None,
    }
    _table(result)
    write_json(args.json, result)
    png = args.png or (os.path.splitext(args.json)[0] + ".png" if args.json else None)
    if png:
        _plot(result, png)
    return result


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


def _table(r: dict) -> None:
    print(f"\nbench.reflex on {r['device_kind']} ({r['platform']}), {r['scenes']}")
    hs = r.get("height_scenes_per_s") or {}
    print(f"{'batch':>7} {'scenes/s':>12} {'compile s':>10}" + (f" {'height/s':>10} {'cost x':>7}" if hs else ""))
    for b, v in r["scenes_per_s"].items():
        extra = f" {hs[b]:>10,.0f} {r['height_cost_ratio'][b]:>7.2f}" if b in hs else ""
        print(f"{b:>7} {v:>12,.0f} {r['compile_s'][b]:>10.2f}" + extra)
    ser = r["serial_scenes_per_s"]
    print(f"serial (tectum.serial.reflex): {ser:,.1f} scenes/s" if ser else "serial: not available")
    sp = r["speedup_vs_serial"]
    print(f"speedup_vs_serial {sp:,.0f}" if sp else "speedup_vs_serial n/a")
    print(f"matmul {r['matmul_gflops']:.1f} GFLOP/s; scenes_per_matmul_gflop {r['scenes_per_matmul_gflop']:.2f}")
    print(f"latency one scene: p50 {r['latency_ms_p50']:.3f} ms, p99 {r['latency_ms_p99']:.3f} ms")


def _plot(r: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    b = [int(k) for k in r["scenes_per_s"]]
    v = list(r["scenes_per_s"].values())
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.loglog(b, v, "o-", label="parallel reflex (jit)")
    if r["serial_scenes_per_s"]:
        ax.axhline(r["serial_scenes_per_s"], color="C1", ls="--", label="serial organisation")
    ax.axhline(50 * r["matmul_gflops"], color="C2", ls=":", label="target: 50 scenes per matmul GFLOP")
    ax.set_xlabel("batch size")
    ax.set_ylabel("scenes / s")
    ax.set_title(f"bench.reflex: {r['device_kind']}", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
