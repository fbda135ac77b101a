"""Grasp-trial throughput: MuJoCo MJX over batch sizes against native MuJoCo on the same trials.

  python -m bench.trials                           # batches 64, 256, 1024, 4096
  python -m bench.trials --quick                   # < 2 minutes on a 2-core CPU
  python -m bench.trials --device gpu --batch-sizes 1024 8192 32768

For each batch size: a batch of different scenes (families in turn) with the reflex's commands; MJX
(``sim.trials``' compiled program, sharded over every local device of the platform when there are
several) with its compile time (``lower().compile()``) apart from its run time; native MuJoCo
(``mujoco.rollout``) on the same models, states and controls, single-threaded and with one thread per
core; MJX's second pass (``sim.trials.retry``: the trials that overflowed the contact budget, again
with ``retry_geom_pairs``), timed apart with its compile (``retry_s``; ``trials_per_s`` is the first
pass); the ratio MJX / native (multithreaded); MJX-native agreement on success; peak memory (host
``ru_maxrss``; on an accelerator, JAX's ``peak_bytes_in_use``).

Where each engine wins, and why. On a CPU native MuJoCo wins by 5-10x per trial: its C pipeline
visits only the contacts that exist and stops the solver when it converges, while MJX solves the
fixed worst-case contact set (``4 * max_geom_pairs`` box-box contacts plus the feet) for the full
Newton iteration count every step, and XLA's CPU backend keeps 1-1.5 cores busy on the batched small
matrix work. MJX wins on a GPU once the batch is large enough to fill it (thousands of trials): the
same fixed-shape program is data-parallel across trials, so its time per batch barely grows until the
device is full, while native throughput is bound by the host's cores. The printed summary states the
crossover measured in the run.
"""
from __future__ import annotations

import argparse
import os
import resource
import time

import jax
import numpy as np

import tectum
from bench import _common, _trials
from tectum.sim import scenes as sim_scenes
from tectum.sim import trials as st
from tectum.sim.trials import TrialConfig

__all__ = ["main"]


def _peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _device_peak_mb(devices):
    peaks = []
    for d in devices:
        try:
            s = d.memory_stats()
        except Exception:
            s = None
        if s and "peak_bytes_in_use" in s:
            peaks.append(s["peak_bytes_in_use"] / 2 ** 20)
    return max(peaks) if peaks else None


def _batch(n, seed, cfg, workers):
    """``n`` different scenes (the families in turn) and their ``TrialSetup`` with the reflex's commands
    (declined ones are not attempted: the batch stepped is ``len(setup.index)``)."""
    fams = list(sim_scenes.FAMILIES)
    per = -(-n // len(fams))
    sc = _trials.generate_sets([(f, per, seed * 100 + i) for i, f in enumerate(fams)], workers=workers)
    order = np.random.default_rng(seed).permutation(len(sc))[:n]
    sc = [sc[i] for i in order]
    cmd = jax.tree_util.tree_map(np.asarray, tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32)))
    return sc, st.prepare([s.polygons for s in sc], cmd, cfg, workers=workers)


def _mjx_timed(setup, devices):
    """MJX on one batch: ``(raw outputs, compile_s, run_s)``; sharded over ``devices`` if several."""
    program, args = st.mjx_program(setup, devices)
    t0 = time.perf_counter()
    compiled = program.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, compile_s, time.perf_counter() - t0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[64, 256, 1024, 4096])
    p.add_argument("--quick", action="store_true", help="batch 32 only (< 2 minutes on 2 cores)")
    p.add_argument("--tiny", action="store_true", help="batch 8 (tests)")
    p.add_argument("--device", default=None, help="cpu or gpu (default: JAX's default backend)")
    p.add_argument("--no-native", action="store_true", help="skip native MuJoCo (e.g. at GPU batch sizes)")
    p.add_argument("--native-max", type=int, default=4096, help="largest batch also run natively")
    p.add_argument("--native-1thread-max", type=int, default=None,
                   help="largest batch also run natively on one thread (default: --native-max)")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="native multithreaded rollout threads")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes building scenes")
    p.add_argument("--map-batch", type=int, default=None,
                   help="MJX trials per vmap inside lax.map (default: sim's on the CPU, the whole batch elsewhere)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default="out/trials.json")
    p.add_argument("--png", default=None)
    a = p.parse_args(argv)
    if a.quick:
        a.batch_sizes = [32]
    if a.tiny:
        a.batch_sizes = [8]
    _common.use_cache()
    devices = _common.select_device(a.device)
    cfg = TrialConfig()
    result = {"program": "bench.trials", "machine": _common.machine(devices), "native_threads": a.threads,
              "trial_config": {k: getattr(cfg, k) for k in ("dt", "n_steps", "iterations", "ls_iterations",
                                                          "max_geom_pairs", "map_batch")},
              "batches": {}}
    png = a.png or (os.path.splitext(a.json)[0] + ".png" if a.json else None)
    prog = _common.Progress(len(a.batch_sizes) * 4, "start")
    for b in a.batch_sizes:
        row = {"map_batch": None}
        prog.update(0, f"batch {b}: scenes")
        t0 = time.perf_counter()
        if a.map_batch or devices[0].platform != "cpu":
            cfg = TrialConfig().replace(map_batch=a.map_batch or b, retry_batch=a.map_batch or b)
        sc, setup = _batch(b, a.seed + b, cfg, a.workers)
        row["scene_seconds"] = time.perf_counter() - t0
        row["map_batch"] = cfg.map_batch
        sim = len(setup.index)  # trials stepped: the reflex's declined commands are never attempted
        row["simulated"] = sim
        prog.update(1, f"batch {b}: mjx")
        raw, comp_s, run_s = _mjx_timed(setup, devices)
        t0 = time.perf_counter()
        raw = st.retry(setup, raw, devices)  # the overflowed trials again (padding dropped)
        retry_s = time.perf_counter() - t0
        mjx_res = st.outcome(setup, raw)
        row["mjx"] = {"compile_s": comp_s, "run_s": run_s, "trials_per_s": sim / run_s,
                      "retried": int(mjx_res.retried.sum()), "retry_s": retry_s,
                      "success": mjx_res.success.mean(), "stable": mjx_res.stable.mean(),
                      "peak_host_mb": _peak_rss_mb(), "peak_device_mb": _device_peak_mb(devices),
                      "devices": len(devices)}
        prog.update(1, f"batch {b}: native")
        if not a.no_native and b <= a.native_max:
            one_max = a.native_max if a.native_1thread_max is None else a.native_1thread_max
            for name, threads in (("native_1thread", 1), ("native_mt", a.threads)):
                if threads == 1 and b > one_max:
                    continue
                t0 = time.perf_counter()
                raw = st.run(setup, "native", threads=threads)
                secs = time.perf_counter() - t0
                res = st.outcome(setup, raw)
                row[name] = {"threads": threads, "run_s": secs, "trials_per_s": sim / secs,
                             "success": res.success.mean(), "peak_host_mb": _peak_rss_mb()}
                prog.update(1)
            row["mjx_over_native_mt"] = row["mjx"]["trials_per_s"] / row["native_mt"]["trials_per_s"]
            if "native_1thread" in row:
                row["mjx_over_native_1thread"] = row["mjx"]["trials_per_s"] / row["native_1thread"]["trials_per_s"]
            row["agreement_mjx_native"] = float(np.mean(mjx_res.success == res.success))
        else:
            prog.update(2)
        result["batches"][str(b)] = row
        result["summary"] = _summary(result)
        _common.write_json(a.json, result)
        prog.update(1)
    prog.close()
    _plot(result, png)
    print(_table(result))
    return result


def _summary(result):
    rows = result["batches"]
    best_mjx = max(rows, key=lambda b: rows[b]["mjx"]["trials_per_s"])
    out = {"best_mjx_batch": int(best_mjx), "best_mjx_trials_per_s": rows[best_mjx]["mjx"]["trials_per_s"]}
    nat = [b for b in rows if "native_mt" in rows[b]]
    if nat:
        best_nat = max(nat, key=lambda b: rows[b]["native_mt"]["trials_per_s"])
        out["best_native_mt_trials_per_s"] = rows[best_nat]["native_mt"]["trials_per_s"]
        out["best_mjx_over_best_native_mt"] = out["best_mjx_trials_per_s"] / out["best_native_mt_trials_per_s"]
        wins = [int(b) for b in nat if rows[b]["mjx_over_native_mt"] > 1]
        out["mjx_wins_at_batches"] = wins
        kind = result["machine"]["device_kind"]
        if wins:
            out["verdict"] = (f"MJX on {kind} beats native MuJoCo ({result['native_threads']} threads) from batch "
                              f"{min(wins)}: a fixed-shape program, data-parallel across trials, fills the device.")
        else:
            out["verdict"] = (f"Native MuJoCo ({result['native_threads']} threads) beats MJX on {kind} at every "
                              f"batch measured, by {1 / max(rows[b]['mjx_over_native_mt'] for b in nat):.1f}x at "
                              "best: MJX solves the worst-case contact set for every iteration of every step; "
                              "native C visits only live contacts and stops when converged.")
    return out


def _table(result):
    m = result["machine"]
    lines = [f"grasp trials/s on {m['device_kind']} ({m['host']}, {m['cpu_count']} CPU cores, "
             f"{m['device_count']} device(s)), {result['trial_config']['n_steps']} steps a trial",
             f"{'batch':>7} {'mjx/s':>9} {'compile':>8} {'nat1/s':>8} {'natMT/s':>8} {'mjx/natMT':>9} "
             f"{'agree':>6} {'host MB':>8} {'dev MB':>8}"]
    for b, r in result["batches"].items():
        nat1, natm = r.get("native_1thread", {}), r.get("native_mt", {})
        f = lambda v, w, d=1: f"{v:>{w}.{d}f}" if isinstance(v, (int, float)) else f"{'-':>{w}}"
        lines.append(f"{b:>7} {f(r['mjx']['trials_per_s'], 9)} {f(r['mjx']['compile_s'], 8)} "
                     f"{f(nat1.get('trials_per_s'), 8)} {f(natm.get('trials_per_s'), 8)} "
                     f"{f(r.get('mjx_over_native_mt'), 9, 3)} {f(r.get('agreement_mjx_native'), 6, 3)} "
                     f"{f(r['mjx']['peak_host_mb'], 8, 0)} {f(r['mjx'].get('peak_device_mb'), 8, 0)}")
    for k, v in result.get("summary", {}).items():
        lines.append(f"  {k}: {v}")
    return "\n".join(lines)


def _plot(result, path):
    if not path:
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["batches"]
    bs = [int(b) for b in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(bs, [rows[str(b)]["mjx"]["trials_per_s"] for b in bs], "o-", label="MJX")
    for name in ("native_1thread", "native_mt"):
        pts = [(b, rows[str(b)][name]["trials_per_s"]) for b in bs if name in rows[str(b)]]
        if pts:
            ax.plot(*zip(*pts), "s--", label=name.replace("_", " "))
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("batch size (trials)")
    ax.set_ylabel("trials / s")
    ax.set_title(f"grasp trials, {result['machine']['device_kind']}")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
