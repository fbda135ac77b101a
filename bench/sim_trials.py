"""Grasp-trial measurements: the reflex's success per family (MJX), impossible grasps, MJX-vs-native
agreement on a mixed sample of good and bad grasps, and trials/s for one batch of many different scenes
(one compiled program), with model building (Python) timed apart from stepping (MJX). Writes JSON.

  python -m bench.sim_trials --per-family 24 --agree 200 --batch 1024
"""
import argparse
import json
import math
import os
import platform
import time

import jax
import numpy as np

import tectum
from tectum.report import write_json
from tectum.sim import scenes
from tectum.sim import trials as st
from tectum.sim.trials import TrialConfig, grasp_trials


def _reflex(sc):
    cmd = tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32))
    cmd = jax.tree_util.tree_map(np.asarray, cmd)
    out = np.stack([cmd.x, cmd.y, cmd.theta, cmd.width], 1).astype(np.float64)
    out[~np.asarray(cmd.valid, bool)] = np.nan  # the reflex declined: not attempted (it once ran anyway)
    return out


def _palm_on_top(poly, rng):
    """The palm's centre on the object's centroid, fingers pointing any way."""
    theta = rng.uniform(0, 2 * math.pi)
    c = poly.mean(0) + 0.5 * np.array([math.cos(theta), math.sin(theta)])
    return [c[0], c[1], theta, 4.0]


def _empty_air(sc, rng):
    """A closed hand 8 cm beyond every object."""
    allp = np.concatenate(sc.polygons)
    for _ in range(100):
        p = rng.uniform(8, 42, 2)
        if np.min(np.linalg.norm(allp - p, axis=1)) > 8:
            return [p[0], p[1], rng.uniform(0, 2 * math.pi), 3.0]
    return [2.0, 2.0, 0.0, 3.0]


def mixed_sample(n, rng):
    """``(objects, commands, kind)``: 50% reflex grasps on every family, 20% off-centre (the reflex's
    grasp moved 1.5-3 cm sideways), 15% palm on top, 15% empty air."""
    names = list(scenes.FAMILIES)
    sc = [scenes.make_scene(names[i % len(names)], rng) for i in range(n)]
    cmd = _reflex(sc)
    kind = np.array(["reflex"] * n, object)
    k = rng.permutation(n)
    off, top, air = k[:n // 5], k[n // 5:n // 5 + 3 * n // 20], k[n // 5 + 3 * n // 20:n // 5 + 3 * n // 10]
    side = rng.choice([-1, 1], len(off)) * rng.uniform(1.5, 3.0, len(off))
    cmd[off, 0] += -np.sin(cmd[off, 2]) * side
    cmd[off, 1] += np.cos(cmd[off, 2]) * side
    kind[off] = "off_centre"
    for i in top:
        cmd[i] = _palm_on_top(sc[i].polygons[0], rng)
    kind[top] = "palm_on_top"
    for i in air:
        cmd[i] = _empty_air(sc[i], rng)
    kind[air] = "empty_air"
    kind[[i for i in range(n) if sc[i].family == "too_wide" and kind[i] == "reflex"]] = "too_wide"
    return [s.polygons for s in sc], cmd, kind


def _timed_mjx(objects, cmd, cfg):
    """grasp_trials' MJX path in its stages: ``(result, build_s, compile_s, run_s, stepped)``."""
    t0 = time.perf_counter()
    setup = st.prepare(objects, cmd, cfg)
    program, args = st.mjx_program(setup)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    compiled = program.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    run_s = time.perf_counter() - t0
    return st.outcome(setup, out), build_s, compile_s, run_s, len(setup.index)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--per-family", type=int, default=24)
    p.add_argument("--agree", type=int, default=200)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--out", default="bench/sim_trials.json")
    a = p.parse_args()
    jax.config.update("jax_compilation_cache_dir", os.path.expanduser("~/.cache/tectum-jax"))
    cfg = TrialConfig()
    out = {"device": jax.devices()[0].device_kind, "platform": jax.default_backend(),
           "cpu_count": os.cpu_count(), "machine": platform.processor() or platform.machine(),
           "config": {k: getattr(cfg, k) for k in ("dt", "n_steps", "max_geom_pairs", "map_batch")},
           "families": {}}

    sc = [s for f in scenes.FAMILIES for s in scenes.generate(f, a.per_family, seed=100)]
    cmd = _reflex(sc)
    r = grasp_trials([s.polygons for s in sc], cmd)
    fam = np.array([s.family for s in sc])
    for f in scenes.FAMILIES:
        out["families"][f] = {"success": float(r.success[fam == f].mean()), "stable": float(r.stable[fam == f].mean())}
    single = np.isin(fam, scenes.GRASPABLE)
    out["single_graspable"] = float(r.success[single].mean())
    out["failures"] = [{"family": str(fam[i]), "index": int(i % a.per_family), "seed": 100,
                        "command": [round(float(v), 3) for v in cmd[i]], "lift": float(r.lift[i]),
                        "gap": float(r.gap[i]), "blocked": bool(r.blocked[i]), "stable": bool(r.stable[i])}
                       for i in np.flatnonzero(single & ~r.success)]
    print(json.dumps({k: out[k] for k in ("families", "single_graspable")}, indent=1), flush=True)

    rng = np.random.default_rng(7)
    objs, c, kind = mixed_sample(a.agree, rng)
    m, n = grasp_trials(objs, c), grasp_trials(objs, c, engine="native")
    out["agreement"] = float(np.mean(m.success == n.success))
    out["agreement_n"] = a.agree
    out["mixed"] = {k: {"n": int(np.sum(kind == k)), "success_mjx": float(m.success[kind == k].mean()),
                        "success_native": float(n.success[kind == k].mean()),
                        "agree": float(np.mean((m.success == n.success)[kind == k]))} for k in np.unique(kind)}
    print(json.dumps({k: out[k] for k in ("agreement", "mixed")}, indent=1), flush=True)

    names = list(scenes.FAMILIES)
    big = [scenes.make_scene(names[i % len(names)], rng) for i in range(a.batch)]
    c = _reflex(big)
    rb, build_s, compile_s, run_s, stepped = _timed_mjx([s.polygons for s in big], c, cfg)
    out["batch"] = {"n": a.batch, "stepped": stepped, "build_s": build_s, "compile_s": compile_s, "run_s": run_s,
                    "trials_per_s": stepped / run_s, "trials_per_s_with_build": stepped / (run_s + build_s),
                    "success": float(rb.success.mean()), "stable": float(rb.stable.mean())}
    t = time.perf_counter()
    rn = grasp_trials([s.polygons for s in big], c, engine="native")
    out["batch"]["native_s_with_build"] = time.perf_counter() - t
    out["batch"]["agreement"] = float(np.mean(rn.success == rb.success))
    print(json.dumps(out["batch"], indent=1))
    write_json(a.out, out)


if __name__ == "__main__":
    main()
