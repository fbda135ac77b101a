"""Strong and weak scaling of the reflex and the MJX trials over the devices present, with the parallel
efficiency.

  python -m bench.scaling reflex --json out/scaling_reflex.json          # every local device
  python -m bench.scaling trials --json out/scaling_trials.json
  python -m bench.scaling reflex --cpu-devices 2                          # 2 fake CPU devices
  python -m bench.distributed -n 2 -- python -m bench.scaling reflex --baseline out/s1.json

Strong scaling: one batch of ``--batch`` items over 1, 2, 4, ... devices; weak scaling: ``--per-device``
items on every device. For each device count ``k`` the batch is split over a 1-D mesh of ``k`` devices
(``tectum.shard`` for the reflex, ``bench._trials``' sharded MJX program for the trials), compiled
apart (``lower().compile()``), and timed on inputs already on the devices: the median over repeats of
the slowest process's time (every process times its own part; the times are gathered). Speed-up and
parallel efficiency are against the smallest device count measured (or ``--baseline``, a one-process
run's JSON with the same sizes): strong ``E(k) = k0 t(k0) / (k t(k))``, weak ``E(k) = t(k0) / t(k)``.

Devices: every local device of the platform (GPUs of a host; ``--cpu-devices N`` makes N fake CPU
devices with ``--xla_force_host_platform_device_count``), and under ``bench.distributed`` (JAX's
distributed runtime) every process's: then a count ``k`` takes ``k / P`` devices of each of the ``P``
processes. On a CPU, fake devices and processes share the same cores: the figures measure the
overhead of sharding, not a speed-up (the JSON says which devices were used).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

__all__ = ["main", "efficiency"]

DEFAULTS = {  # (strong batch, weak per-device batch, repeats) by workload and size
    ("reflex", "full"): (4096, 1024, 7), ("reflex", "quick"): (1024, 256, 5), ("reflex", "tiny"): (64, 32, 2),
    ("trials", "full"): (256, 64, 3), ("trials", "quick"): (64, 32, 2), ("trials", "tiny"): (8, 4, 1),
}


def efficiency(rows: list[dict], kind: str, base: dict | None = None) -> list[dict]:
    """Add ``speedup`` and ``efficiency`` to ``rows`` (each with ``devices``, ``seconds``, ``items``),
    against ``base`` (default: the row with the fewest devices). Strong: ``speedup = t0 / t``,
    ``efficiency = speedup * k0 / k``; weak (the batch grows with k): ``speedup = (items / t) /
    (items0 / t0)``, ``efficiency = t0 / t``."""
    if not rows:
        return rows
    base = base or min(rows, key=lambda r: r["devices"])
    k0, t0 = base["devices"], base["seconds"]
    for r in rows:
        if kind == "strong":
            r["speedup"] = t0 / r["seconds"]
            r["efficiency"] = r["speedup"] * k0 / r["devices"]
        else:
            r["speedup"] = (r["items"] / r["seconds"]) / (base["items"] / t0)
            r["efficiency"] = t0 / r["seconds"]
        r["baseline_devices"] = k0
    return rows


def _counts(arg, per_process, processes):
    """Device counts: multiples of the process count, ``k / P`` devices of each process."""
    if arg:
        counts = sorted({int(c) for c in arg.split(",")})
    else:
        counts = sorted({2 ** i for i in range(8) if 2 ** i <= per_process} | {per_process})
        counts = [c * processes for c in counts]
    bad = [c for c in counts if c % processes or not 1 <= c // processes <= per_process]
    if bad:
        raise SystemExit(f"device counts {bad}: need multiples of {processes} processes, at most "
                         f"{per_process} devices each")
    return counts


def _mesh_devices(jax, k):
    """``k`` devices: the first ``k / P`` of every process, in process order."""
    per = k // jax.process_count()
    by_proc = {}
    for d in jax.devices():
        by_proc.setdefault(d.process_index, []).append(d)
    return [d for p in sorted(by_proc) for d in by_proc[p][:per]]


def _slowest(jax, times):
    """Per repeat, the slowest process's time; the median of those."""
    t = np.asarray(times, np.float64)
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        t = np.asarray(multihost_utils.process_allgather(t)).max(0)
    return float(np.median(t)), t.tolist()


def _time(jax, compiled, args, repeats):
    jax.block_until_ready(compiled(*args))  # warm
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return _slowest(jax, times)


class _Reflex:
    """The reflex on retinas of the ``sim.scenes`` families (loaded without MuJoCo)."""
    unit = "scenes"

    def __init__(self, jax, n_local, seed):
        from bench.reflex import scene_pool
        pool, self.source = scene_pool(min(n_local, 1024), "sim", seed + 1000 * jax.process_index())
        self.data = pool[np.arange(n_local) % len(pool)]

    def prepare(self, jax, devices, n_local):
        from tectum import ReflexConfig
        from tectum.shard import batch_sharding, global_batch, reflex_program
        sharding = batch_sharding(devices)
        retina, _ = global_batch(self.data[:n_local], sharding)
        return reflex_program(sharding), (retina, ReflexConfig())


class _Trials:
    """MJX grasp trials of the ``sim.scenes`` graspable families with the reflex's commands (models
    built once, each process its own); the items are attempted trials (``tectum.sim.trials.prepare``)."""
    unit = "trials"

    def __init__(self, jax, n_local, seed, workers=1, map_batch=None):
        import tectum
        from bench import _trials
        from tectum.sim import scenes as sim_scenes
        from tectum.sim import trials
        fams = list(sim_scenes.GRASPABLE)
        want = n_local + n_local // 4 + 4  # the reflex declines a few: prepare enough to attempt n_local
        per = -(-want // len(fams))
        base = seed + 1000 * jax.process_index()
        sc = _trials.generate_sets([(f, per, base + i) for i, f in enumerate(fams)], workers=workers)
        sc = [sc[i] for i in np.random.default_rng(base).permutation(len(sc))[:want]]
        cmd = jax.tree_util.tree_map(np.asarray, tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32)))
        self.setup = trials.prepare([s.polygons for s in sc], cmd, trials.TrialConfig(), workers)
        if len(self.setup.index) < n_local:
            raise SystemExit(f"only {len(self.setup.index)} of {want} commands attempted; {n_local} needed")
        self.map_batch = map_batch
        self.source = "sim.scenes graspable families (shuffled), reflex commands"

    def prepare(self, jax, devices, n_local):
        from tectum.sim import trials
        s = self.setup
        per_device = n_local * jax.process_count() // len(devices)
        cfg = s.config.replace(map_batch=self.map_batch or per_device)
        head = s._replace(index=s.index[:n_local], models=s.models[:n_local], qpos=s.qpos[:n_local],
                          ctrl=s.ctrl[:n_local], config=cfg)
        return trials.mjx_program(head, devices)


def _measure(jax, work, counts, sizes, repeats, progress):
    rows = []
    for k, items in zip(counts, sizes):
        devices = _mesh_devices(jax, k)
        n_local = items // jax.process_count()
        program, args = work.prepare(jax, devices, n_local)
        t0 = time.perf_counter()
        compiled = program.lower(*args).compile()
        compile_s = time.perf_counter() - t0
        secs, all_t = _time(jax, compiled, args, repeats)
        rows.append({"devices": k, "items": items, "seconds": secs, "items_per_s": items / secs,
                     "compile_s": compile_s, "repeat_seconds": all_t})
        progress(f"{k} devices, {items} {work.unit}: {items / secs:,.1f}/s")
    return rows


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(prog="python -m bench.scaling", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("workload", choices=("reflex", "trials"))
    p.add_argument("--counts", default=None, help="device counts, e.g. 1,2 (default: 1, 2, 4, ... and all)")
    p.add_argument("--batch", default=None, help="strong scaling: the fixed batch(es), e.g. 1024,8192")
    p.add_argument("--per-device", default=None, help="weak scaling: items per device, e.g. 256,4096")
    p.add_argument("--map-batch", type=int, default=None,
                   help="MJX trials per vmap chunk (default: sim's 32 on the CPU, a device's whole slice elsewhere)")
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--quick", action="store_true", help="small sizes (minutes on 2 CPU cores)")
    p.add_argument("--tiny", action="store_true", help="smallest sizes (tests)")
    p.add_argument("--device", choices=("cpu", "gpu"), default=None, help="JAX platform (default: JAX's)")
    p.add_argument("--cpu-devices", type=int, default=None, help="fake CPU devices (XLA's host device count)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes building MJX models")
    p.add_argument("--baseline", default=None, help="a one-process run's JSON: its fewest-device rows are t0")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.device:
        os.environ["JAX_PLATFORMS"] = {"cpu": "cpu", "gpu": "cuda"}[a.device]
    if a.cpu_devices:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={a.cpu_devices}").strip()
    from bench.distributed import initialize
    distributed = initialize()
    import jax

    from bench import _common
    _common.use_cache()
    size = "tiny" if a.tiny else "quick" if a.quick else "full"
    batch, per_dev, repeats = DEFAULTS[(a.workload, size)]
    ints = lambda v, d: [int(x) for x in str(v).split(",")] if v else [d]
    batches, per_devs, repeats = ints(a.batch, batch), ints(a.per_device, per_dev), a.repeats or repeats
    procs = jax.process_count()
    counts = _counts(a.counts, jax.local_device_count(), procs)
    if any(b % c for b in batches for c in counts):
        raise SystemExit(f"--batch {batches} must split evenly over every device count {counts}")
    n_local = max(batches + [b * counts[-1] for b in per_devs]) // procs
    lead = jax.process_index() == 0
    say = (lambda m: print(f"bench.scaling {a.workload}: {m}", file=sys.stderr, flush=True)) if lead else (lambda m: None)

    say(f"{procs} process(es), {len(jax.devices())} {jax.devices()[0].device_kind} device(s); building inputs")
    on_cpu = jax.devices()[0].platform == "cpu"
    work = (_Reflex(jax, n_local, a.seed) if a.workload == "reflex" else
            _Trials(jax, n_local, a.seed, a.workers, a.map_batch or (32 if on_cpu else None)))
    source = (f"{procs} processes (jax.distributed, gloo collectives on the CPU), "
              f"{jax.local_device_count()} device(s) each" if distributed else
              f"{len(jax.devices())} fake CPU devices (--xla_force_host_platform_device_count)"
              if on_cpu and len(jax.devices()) > 1 else f"{len(jax.devices())} local device(s)")
    result = {"program": "bench.scaling", "workload": a.workload, "unit": work.unit, "inputs": work.source,
              "machine": _common.machine(jax.devices()), "processes": procs, "device_source": source,
              "mode": size, "repeats": repeats, "timing": "median over repeats of the slowest process's "
              "time, compiled program, inputs on the devices",
              "note": ("CPU devices share this host's cores: the efficiencies measure the overhead of "
                       "sharding, not a speed-up" if on_cpu else "every device a separate accelerator")}
    base_strong = base_weak = None
    if a.baseline:
        with open(a.baseline) as fh:
            b = json.load(fh)
        pick = lambda rows: min(rows, key=lambda r: r["devices"]) if rows else None
        base_strong = {g["batch"]: pick(g["rows"]) for g in b["strong"]}
        base_weak = {g["per_device"]: pick(g["rows"]) for g in b["weak"]}
        result["baseline"] = {"path": a.baseline, "device_source": b.get("device_source")}

    def write():
        if lead:
            _common.write_json(a.json, result)

    result["strong"], result["weak"] = [], []
    for b in batches:
        rows = _measure(jax, work, counts, [b] * len(counts), repeats, say)
        result["strong"].append({"batch": b, "rows": efficiency(rows, "strong", (base_strong or {}).get(b))})
        write()
    for b in per_devs:
        rows = _measure(jax, work, counts, [b * k for k in counts], repeats, say)
        result["weak"].append({"per_device": b, "rows": efficiency(rows, "weak", (base_weak or {}).get(b))})
        write()
    result["best"] = _best(result)
    write()
    if lead:
        print(_table(result))
    return result


def _best(r) -> dict:
    """Per scaling kind and device count: the highest efficiency over the batch sizes measured."""
    out = {}
    for kind in ("strong", "weak"):
        best = {}
        for group in r[kind]:
            for row in group["rows"]:
                k = str(row["devices"])
                if k not in best or row["efficiency"] > best[k]["efficiency"]:
                    best[k] = {"efficiency": row["efficiency"], "items": row["items"], "items_per_s": row["items_per_s"]}
        out[kind] = best
    return out


def _table(r) -> str:
    lines = [f"bench.scaling {r['workload']} on {r['machine']['device_kind']}: {r['device_source']}",
             f"  ({r['note']})"]
    groups = [(kind, key, g) for kind, key in (("strong", "batch"), ("weak", "per_device")) for g in r[kind]]
    for kind, key, group in groups:
        lines.append(f"{kind} scaling ({key} {group[key]}):")
        lines.append(f"{'devices':>8} {'items':>8} {'seconds':>10} {r['unit'] + '/s':>12} {'speedup':>8} "
                     f"{'efficiency':>10} {'compile s':>9}")
        for row in group["rows"]:
            lines.append(f"{row['devices']:>8} {row['items']:>8} {row['seconds']:>10.4f} {row['items_per_s']:>12,.1f} "
                         f"{row['speedup']:>8.2f} {row['efficiency']:>10.2f} {row['compile_s']:>9.1f}")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
