"""bench.reflex: the jitted parallel reflex's throughput over batch sizes and retina sizes, against the
paper's serial organisation (``tectum.serial.reflex``), a learned peer (GG-CNN's forward pass,
``bench.ggcnn``) and the device's own ceilings, all measured in the same run.

  python -m bench.reflex --quick --json out/reflex_cpu.json
  python -m bench.reflex --device gpu --json out/reflex_gpu.json       # batches 1 .. 1,048,576

Stages, in order, the JSON rewritten (atomically) after each:
  ceilings   the dense float32 matmul rate and a large copy's bandwidth (bytes read + written).
  batches    50 x 50 retinas: median scenes/s at each batch size (compile time apart, from
             ``lower().compile()``; batches above one pass of the lane program run pass by pass,
             ``tectum.reflex.lane_chunk``; below one batch of every family, a timed unit is as many
             consecutive batches as hold every family once); the latency of one scene (median and
             99th percentile over calls cycling through one scene of each family).
  roofline   FLOP and bytes per scene from XLA's cost analysis of an unchunked program, our own FLOP
             count from the jaxpr, split by stage (``bench.roofline``), and at the best batch the
             achieved fraction of the datasheet FP32 rate and memory bandwidth (``bench.roofline.PEAKS``)
             and of the ceilings measured above.
  serial     the serial organisation's scenes/s; ``speedup_vs_serial`` at the best batch.
  sizes      at each retina size of ``--sizes`` (square, tiled from 50 x 50 scenes so that objects keep
             the hand's scale), the reflex and GG-CNN at one batch and at one scene, with their FLOP
             and bytes per scene; ``reflex_over_peer`` is the throughput ratio (> 1: the reflex wins).

The height reflex (``tectum.reflex_height``, issue 12) is timed beside it at every batch size of the
batches stage, in the same run, on the same scenes as height maps (each scene's objects prisms of one
height, 4-10 cm, drawn per scene): the two programs' calls alternate, ``height_scenes_per_s`` and
``height_cost_ratio`` (the darkness reflex's median scenes/s over the height reflex's, paired calls:
per scene at that batch; the issue's target is at most 3 at batch). ``--no-height`` skips it; ``--tiny``
times it at the largest batch only; not with ``--devices all``.

Scenes are ``sim.scenes`` families (loaded without MuJoCo) or, with ``--scenes synthetic``, rasterised
random bars. ``--devices all`` shards each batch over every local device (``tectum.shard``). Writes
JSON and a PNG plot beside it.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

CPU_BATCHES = (1, 4, 16, 64, 256, 1024, 4096, 16384)
GPU_BATCHES = (1, 4, 16, 64, 256, 1024, 4096, 16384, 65536, 262144, 1048576)
QUICK_BATCHES = (1, 16, 256, 1024)
TINY_BATCHES = (1, 4)
SIZES = (50, 100, 200, 300, 400)
FAMILIES = ("bar", "ellipse", "pointed_bar", "L", "T", "cross", "small_blob", "lobed_blob", "lumpy",
            "two", "three", "too_wide")
TILE = 50  # side of the scenes the larger retinas are tiled from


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
        by_family = [[s.retina for s in scenes.generate(f, per, seed)] for f in FAMILIES]
        # round robin over the families: every prefix (a batch of the first b scenes) holds the same mix
        r = [fam[i] for i in range(per) for fam in by_family]
        return np.stack(r[:n]).astype(np.float32), "tectum.sim.scenes: " + ", ".join(FAMILIES)
    return synthetic_retinas(n, seed), "synthetic bars"


def tiled(pool: np.ndarray, size: int, n: int, seed: int = 0) -> np.ndarray:
    """``n`` retinas ``size x size``, each a grid of randomly chosen pool scenes (cropped at the edge):
    a wider field of view at the hand's scale, with several objects."""
    rng = np.random.default_rng(seed)
    t = pool.shape[-1]
    k = -(-size // t)
    pick = rng.integers(0, len(pool), (n, k, k))
    grid = pool[pick]  # [n, k, k, t, t]
    return np.ascontiguousarray(grid.transpose(0, 1, 3, 2, 4).reshape(n, k * t, k * t)[:, :size, :size])


def _taken(jax, pool_dev, bsz, starts):
    """Batches of ``bsz`` retinas on the device from each pool position of ``starts`` on, cycling
    through the pool (built there by one jitted take: no host transfer)."""
    import jax.numpy as jnp
    take = jax.jit(lambda p, s: jnp.take(p, (s + jnp.arange(bsz)) % p.shape[0], axis=0))
    return [jax.block_until_ready(take(pool_dev, s)) for s in starts]


def _device_batch(jax, pool_dev, bsz):
    """``bsz`` retinas on the device, cycling through the pool."""
    return _taken(jax, pool_dev, bsz, (0,))[0]


def _device_batches(jax, pool_dev, bsz):
    """Consecutive batches of ``bsz`` pool retinas that together hold every family once at least
    (``scene_pool`` is round robin over ``FAMILIES``): one batch from ``bsz = len(FAMILIES)`` on, more
    below it, so that batch 1 is timed on every family and not on the pool's first scene alone (a
    bar, which the fit answers at its first candidate, where a ``too_wide`` scene tries them all)."""
    return _taken(jax, pool_dev, bsz, [i * bsz for i in range(-(-len(FAMILIES) // bsz))])


def _cycle(jax, fn, xs):
    """A blocking call of ``fn`` on each of ``xs`` in turn: one timed unit of ``len(xs)`` batches."""
    def call():
        for x in xs:
            out = fn(x)
        return jax.block_until_ready(out)
    return call


def _latency(jax, fn, xs, calls):
    """Wall times of ``calls`` one-scene calls of ``fn``, cycling through the scenes ``xs``."""
    for i in range(min(10, calls)):
        jax.block_until_ready(fn(xs[i % len(xs)]))
    lat = []
    for i in range(calls):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(xs[i % len(xs)]))
        lat.append(time.perf_counter() - t0)
    return lat


def _paired(f, g, min_rep, min_s):
    """Median wall times of ``f()`` and ``g()`` (each blocking) over alternating calls, and the pairs:
    under a load that drifts, both programs meet the same machine."""
    tf, tg, start = [], [], time.perf_counter()
    while len(tf) < max(min_rep, 5) or (time.perf_counter() - start < 2 * min_s and len(tf) < 1000):
        for fn, out in ((f, tf), (g, tg)):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    return float(np.median(tf)), float(np.median(tg)), len(tf)


def _per_scene(cost, n):
    return {k: (v / n if v is not None and k != "temp_bytes" else v) for k, v in cost.items()}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(prog="python -m bench.reflex", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer sizes and repeats (a few minutes on 2 CPU cores)")
    p.add_argument("--tiny", action="store_true", help="smallest sizes, for tests")
    p.add_argument("--batch-sizes", type=str, default=None, help="comma-separated, e.g. 1,64,1024")
    p.add_argument("--sizes", type=str, default=None,
                   help="retina sides for the reflex-vs-peer comparison, e.g. 50,100,200,300,400 ('' for none)")
    p.add_argument("--size-batch", type=int, default=None,
                   help="batch of the size comparison (default: one lane pass on a GPU, capped at 16384; 32 on the CPU)")
    p.add_argument("--no-peer", action="store_true", help="skip GG-CNN in the size comparison")
    p.add_argument("--peer-forms", type=str, default=None,
                   help="GG-CNN transposed-conv forms to time, best reported (default: phase on the CPU, phase,dilated elsewhere)")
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
    from bench import _common, ggcnn, roofline
    from tectum import ReflexConfig
    from tectum.reflex import lane_chunk

    _common.use_cache()
    dev = jax.devices()[0]
    on_cpu = dev.platform == "cpu"
    if args.tiny:
        batches, min_rep, min_s, n_serial, n_lat, mm_n, copy_mb, sizes = TINY_BATCHES, 2, 0.0, 2, 5, 256, 16, (50,)
    elif args.quick:
        batches, min_rep, min_s, n_serial, n_lat, mm_n, copy_mb, sizes = QUICK_BATCHES, 3, 0.5, 12, 100, 2048, 256, (50, 300)
    else:
        batches = CPU_BATCHES if on_cpu else GPU_BATCHES
        min_rep, min_s, n_serial, n_lat, mm_n, copy_mb, sizes = 5, 2.0, 64, 1000, 4096 if on_cpu else 8192, \
            512 if on_cpu else 4096, SIZES
    if args.batch_sizes:
        batches = tuple(int(b) for b in args.batch_sizes.split(","))
    if args.sizes is not None:
        sizes = tuple(int(s) for s in args.sizes.split(",") if s.strip())
    forms = tuple(args.peer_forms.split(",")) if args.peer_forms else (("phase",) if on_cpu else ("phase", "dilated"))
    n_serial = args.serial_scenes if args.serial_scenes is not None else n_serial
    n_lat = args.latency_calls or n_lat
    cfg = ReflexConfig()
    backend = jax.default_backend()
    png = args.png or (os.path.splitext(args.json)[0] + ".png" if args.json else None)

    pool, scene_source = scene_pool(min(max(batches), 1024 if not args.tiny else 8), args.scenes)
    pool_dev = jax.device_put(jnp.asarray(pool))
    result = {
        "program": "bench.reflex", "mode": "tiny" if args.tiny else "quick" if args.quick else "full",
        "scenes": scene_source, "device_kind": dev.device_kind, "platform": dev.platform,
        "device_count": jax.device_count(), "machine": _common.machine(jax.devices()),
        "sharded_devices": len(jax.devices()) if args.devices == "all" else 1,
        "versions": _common.machine(jax.devices())["versions"], "datasheet": roofline.peak(dev.device_kind),
        "scenes_per_s": {}, "compile_s": {}, "repeats": {}, "lane_chunk": {},
    }
    if not args.no_height:
        result.update(height_scenes_per_s={}, height_compile_s={}, height_cost_ratio={}, height_paired_calls={})
        heights_pool = jax.device_put(jnp.asarray(
            pool * np.random.default_rng(1).uniform(4.0, 10.0, (len(pool), 1, 1)).astype(np.float32)))
        run_height = jax.jit(lambda x: tectum.reflex_height(x, tectum.HeightConfig(reflex=cfg)))
    save = lambda: _common.write_json(args.json, result)
    prog = _common.Progress(len(batches) + 4 + len(sizes), "ceilings")

    # ceilings
    result["matmul_gflops"] = roofline.matmul_gflops(mm_n, min_rep)
    result["matmul_n"] = mm_n
    result["copy_gbs"] = roofline.copy_gbs(copy_mb * 2 ** 20, min_rep)
    result["copy_mb"] = copy_mb
    save()
    prog.update(1, "batches")

    # batches (50 x 50)
    if args.devices == "all":
        from tectum.shard import reflex_sharded
        run = lambda x: reflex_sharded(x, cfg)
    else:
        run = jax.jit(lambda x: tectum.reflex(x, cfg))
    programs = {}
    for bsz in batches:
        xs = _device_batches(jax, pool_dev, bsz)
        x = xs[0]
        t0 = time.perf_counter()
        if args.devices == "all":
            jax.block_until_ready(run(x))
            call = _cycle(jax, run, xs)
        else:
            compiled = programs[bsz] = run.lower(x).compile()
            call = _cycle(jax, compiled, xs)
        result["compile_s"][str(bsz)] = time.perf_counter() - t0
        call()
        t, reps = roofline.median_time(call, min_rep, min_s)
        result["scenes_per_s"][str(bsz)] = bsz * len(xs) / t
        result["repeats"][str(bsz)] = reps
        result["lane_chunk"][str(bsz)] = lane_chunk(bsz, pool.shape[1:], backend)
        if (not args.no_height and args.devices != "all" and (not args.tiny or bsz == batches[-1])
                and "height_out_of_memory" not in result):
            xhs = _device_batches(jax, heights_pool, bsz)
            try:
                t0 = time.perf_counter()
                compiled_h = run_height.lower(xhs[0]).compile()
                result["height_compile_s"][str(bsz)] = time.perf_counter() - t0
                call_h = _cycle(jax, compiled_h, xhs)
                call_h()
                td, th, n_pairs = _paired(call, call_h, min_rep, min_s)
                result["height_scenes_per_s"][str(bsz)] = bsz * len(xhs) / th
                result["height_cost_ratio"][str(bsz)] = th / td
                result["height_paired_calls"][str(bsz)] = n_pairs
            except jax.errors.JaxRuntimeError as err:  # the device's memory: record it, keep the run
                if "RESOURCE_EXHAUSTED" not in str(err):
                    raise
                result["height_out_of_memory"] = {"batch": bsz, "error": str(err).splitlines()[0][:300]}
                print(f"height reflex out of memory at batch {bsz}: larger batches skipped for it")
            del xhs
        del x, xs
        save()
        prog.update(1, f"batch {bsz}: {result['scenes_per_s'][str(bsz)]:,.0f}/s")
    best_b = max(result["scenes_per_s"], key=result["scenes_per_s"].get)
    best = result["scenes_per_s"][best_b]
    result.update(best_batch=int(best_b), best_scenes_per_s=best, scenes_per_matmul_gflop=best / result["matmul_gflops"])

    ones = [pool_dev[i:i + 1] for i in range(min(len(FAMILIES), len(pool)))]  # one scene a family, in turn
    single = programs.get(1) or jax.jit(lambda x: tectum.reflex(x, cfg)).lower(ones[0]).compile()
    lat = _latency(jax, single, ones, n_lat)
    result.update(latency_ms_p50=float(np.percentile(lat, 50) * 1e3), latency_ms_p99=float(np.percentile(lat, 99) * 1e3),
                  latency_calls=n_lat)
    save()
    prog.update(1, "roofline")

    # roofline (50 x 50): costs of the largest unchunked program measured
    unchunked = [b for b in programs if b <= lane_chunk(b, pool.shape[1:], backend)]
    cb = max(unchunked) if unchunked else 1
    prog_cb = programs.get(cb) or jax.jit(lambda x: tectum.reflex(x, cfg)).lower(pool_dev[:1]).compile()
    xla = _per_scene(roofline.xla_cost(prog_cb), cb)
    ours = roofline.jaxpr_flops(lambda x: tectum.reflex(x, cfg), pool_dev[:1])
    result["roofline"] = {
        "cost_batch": cb, "xla_per_scene": xla, "own_flops_per_scene": ours,
        "at_best_batch_xla_flops": roofline.fractions(best, xla["flops"], xla["bytes_accessed"], dev.device_kind,
                                                      result["matmul_gflops"], result["copy_gbs"]),
        "at_best_batch_own_flops": roofline.fractions(best, ours["total"], xla["bytes_accessed"], dev.device_kind,
                                                      result["matmul_gflops"], result["copy_gbs"]),
        "peak_source": (result["datasheet"] or {}).get("source", "no datasheet entry (CPU): measured ceilings only"),
    }
    save()
    prog.update(1, "serial")

    # serial
    serial_per_s = None
    if n_serial:
        from tectum import serial
        serial.reflex(pool[0], cfg)  # warm-up
        t0 = time.perf_counter()
        for i in range(n_serial):
            serial.reflex(pool[i % len(pool)], cfg)
        serial_per_s = n_serial / (time.perf_counter() - t0)
    result.update(serial_scenes_per_s=serial_per_s, serial="tectum.serial.reflex", serial_scenes=n_serial,
                  speedup_vs_serial=best / serial_per_s if serial_per_s else None)
    save()
    prog.update(1, "sizes")

    # sizes: the reflex against GG-CNN
    params = ggcnn.init(jax.random.PRNGKey(0))
    result["sizes"] = {}
    for size in sizes:
        b = args.size_batch or (batches[-1] if args.tiny else 32 if on_cpu
                                else min(16384, lane_chunk(2 ** 40, (size, size), backend)))
        row = {"batch": b, "peer_forms": list(forms)}
        canv = jax.device_put(jnp.asarray(tiled(pool, size, min(b, 64), seed=size)))
        x = _device_batch(jax, canv, b)
        one = canv[:1]
        f = jax.jit(lambda v: tectum.reflex(v, cfg))
        row["reflex"] = _time_program(jax, f, x, one, min_rep, min_s, max(5, n_lat // 10), roofline)
        if b > lane_chunk(b, (size, size), backend):  # costs from the one-scene program (unchunked)
            row["reflex"]["cost_batch"] = 1
            row["reflex"]["xla_per_scene"] = _per_scene(roofline.xla_cost(f.lower(one).compile()), 1)
        row["reflex"]["own_flops_per_scene"] = roofline.jaxpr_flops(lambda v: tectum.reflex(v, cfg), one)["total"]
        row["reflex"]["lane_chunk"] = lane_chunk(b, (size, size), backend)
        if not args.no_peer:
            peers = {}
            for form in forms:
                g = jax.jit(lambda v, form=form: ggcnn.forward(params, v, form))
                peers[form] = _time_program(jax, g, x, one, min_rep, min_s, max(5, n_lat // 10), roofline)
                peers[form]["own_flops_per_scene"] = ggcnn.flops(size)
            form = max(peers, key=lambda k: peers[k]["scenes_per_s"])
            row["peer"] = dict(peers[form], form=form, name="GG-CNN (Morrison et al. 2018), random weights")
            row["peer_by_form"] = peers
            row["reflex_over_peer"] = row["reflex"]["scenes_per_s"] / row["peer"]["scenes_per_s"]
            row["peer_over_reflex_latency"] = row["peer"]["latency_ms_p50"] / row["reflex"]["latency_ms_p50"]
        for who in ("reflex", "peer"):
            if who in row:
                r = row[who]
                r["roofline"] = roofline.fractions(r["scenes_per_s"], r["xla_per_scene"]["flops"],
                                                   r["xla_per_scene"]["bytes_accessed"], dev.device_kind,
                                                   result["matmul_gflops"], result["copy_gbs"])
        result["sizes"][str(size)] = row
        del x
        result["summary"] = _summary(result)
        save()
        prog.update(1, f"size {size}")
    result["summary"] = _summary(result)
    result["time"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    save()
    prog.close()
    print(_table(result))
    if png:
        _plot(result, png)
    return result


def _time_program(jax, f, x, one, min_rep, min_s, n_lat, roofline):
    """Compile ``f`` at ``x``'s batch and at one scene; scenes/s, one-scene latency, XLA's costs."""
    b = x.shape[0]
    t0 = time.perf_counter()
    compiled = f.lower(x).compile()
    compile_s = time.perf_counter() - t0
    call = lambda: jax.block_until_ready(compiled(x))
    call()
    t, reps = roofline.median_time(call, min_rep, min_s)
    single = f.lower(one).compile()
    lat = _latency(jax, single, [one], n_lat)
    return {"scenes_per_s": b / t, "repeats": reps, "compile_s": compile_s, "cost_batch": b,
            "xla_per_scene": _per_scene(roofline.xla_cost(compiled), b),
            "latency_ms_p50": float(np.percentile(lat, 50) * 1e3), "latency_ms_p99": float(np.percentile(lat, 99) * 1e3)}


def _summary(r: dict) -> dict:
    out = {"best_batch": r.get("best_batch"), "best_scenes_per_s": r.get("best_scenes_per_s"),
           "latency_ms_p50": r.get("latency_ms_p50")}
    ratios = {s: row["reflex_over_peer"] for s, row in r.get("sizes", {}).items() if "reflex_over_peer" in row}
    if ratios:
        out["reflex_over_peer"] = ratios
        out["reflex_beats_peer_at_every_size"] = all(v > 1 for v in ratios.values())
    return out


def _table(r: dict) -> str:
    lines = [f"\nbench.reflex on {r['device_kind']} ({r['platform']}), {r['scenes']}",
             f"matmul {r['matmul_gflops']:.1f} GFLOP/s, copy {r['copy_gbs']:.1f} GB/s"
             + (f"; datasheet {r['datasheet']['fp32_tflops']} TFLOP/s FP32, {r['datasheet']['mem_tbs']} TB/s"
                if r.get("datasheet") else ""),
             f"{'batch':>8} {'scenes/s':>13} {'compile s':>10} {'pass':>6}"
             + (f" {'height/s':>10} {'height cost x':>14}" if r.get("height_scenes_per_s") else "")]
    hs = r.get("height_scenes_per_s") or {}
    for b, v in r["scenes_per_s"].items():
        extra = f" {hs[b]:>10,.0f} {r['height_cost_ratio'][b]:>14.2f}" if b in hs else ""
        lines.append(f"{b:>8} {v:>13,.0f} {r['compile_s'][b]:>10.2f} {r['lane_chunk'][b]:>6}" + extra)
    ser = r.get("serial_scenes_per_s")
    lines.append(f"serial (tectum.serial.reflex): {ser:,.1f} scenes/s; speedup_vs_serial {r['speedup_vs_serial']:,.0f}"
                 if ser else "serial: not run")
    lines.append(f"scenes_per_matmul_gflop {r['scenes_per_matmul_gflop']:.2f}; latency one scene: "
                 f"p50 {r['latency_ms_p50']:.3f} ms, p99 {r['latency_ms_p99']:.3f} ms")
    rf = r.get("roofline")
    if rf:
        x, o = rf["xla_per_scene"], rf["own_flops_per_scene"]
        fr = rf["at_best_batch_xla_flops"]
        lines.append(f"roofline (50 x 50): XLA {_mega(x['flops'])} MFLOP, {_mega(x['bytes_accessed'])} MB a scene; "
                     f"own count {_mega(o['total'])} MFLOP (" + ", ".join(f"{k} {_mega(v)}" for k, v in o.items()
                                                                         if k != "total") + ")")
        lines.append("  at the best batch: " + ", ".join(f"{k} {v:.3g}" for k, v in fr.items() if v is not None))
    if r.get("sizes"):
        lines.append(f"{'size':>5} {'batch':>6} {'reflex/s':>11} {'peer/s':>11} {'ratio':>7} {'reflex ms':>10} "
                     f"{'peer ms':>9} {'reflex MB':>10} {'peer MB':>8} {'form':>8}")
        for s, row in r["sizes"].items():
            rf_, pe = row["reflex"], row.get("peer", {})
            lines.append(f"{s:>5} {row['batch']:>6} {rf_['scenes_per_s']:>11,.1f} {pe.get('scenes_per_s', float('nan')):>11,.1f} "
                         f"{row.get('reflex_over_peer', float('nan')):>7.2f} {rf_['latency_ms_p50']:>10.3f} "
                         f"{pe.get('latency_ms_p50', float('nan')):>9.3f} {_mega(rf_['xla_per_scene']['bytes_accessed']):>10} "
                         f"{_mega(pe.get('xla_per_scene', {}).get('bytes_accessed')):>8} {pe.get('form', '-'):>8}")
    for k, v in r.get("summary", {}).items():
        lines.append(f"  {k}: {v}")
    return "\n".join(lines)


def _mega(v):
    return f"{v / 1e6:.3g}" if v else "-"


def _plot(r: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2 if r.get("sizes") else 1, figsize=(11 if r.get("sizes") else 6, 4), squeeze=False)
    ax = axes[0, 0]
    b = [int(k) for k in r["scenes_per_s"]]
    ax.loglog(b, list(r["scenes_per_s"].values()), "o-", label="parallel reflex (jit), 50 x 50")
    if r.get("serial_scenes_per_s"):
        ax.axhline(r["serial_scenes_per_s"], color="C1", ls="--", label="serial organisation")
    ax.axhline(50 * r["matmul_gflops"], color="C2", ls=":", label="target: 50 scenes per matmul GFLOP")
    ax.set_xlabel("batch size")
    ax.set_ylabel("scenes / s")
    ax.set_title(f"bench.reflex: {r['device_kind']}", fontsize=10)
    ax.legend(fontsize=8)
    if r.get("sizes"):
        ax = axes[0, 1]
        s = [int(k) for k in r["sizes"]]
        ax.loglog(s, [r["sizes"][str(k)]["reflex"]["scenes_per_s"] for k in s], "o-", label="reflex")
        peer = [(k, r["sizes"][str(k)]["peer"]["scenes_per_s"]) for k in s if "peer" in r["sizes"][str(k)]]
        if peer:
            ax.loglog(*zip(*peer), "s--", label="GG-CNN forward (random weights)")
        ax.set_xlabel("retina side (cells)")
        ax.set_ylabel("scenes / s")
        ax.set_title("reflex vs learned peer, same batch", fontsize=10)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
