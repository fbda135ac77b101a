"""Grasp-trial measurements: the reflex's success per family (MJX), MJX-vs-native agreement on a mixed
sample, and trials/s for one batch of many different scenes. Writes JSON to --out.

  python -m bench.sim_trials --per-family 24 --agree 200 --batch 1024
"""
import argparse
import json
import os
import time

import jax
import numpy as np

import tectum
from sim import scenes
from sim.trials import grasp_trials


def _reflex(sc):
    return jax.tree_util.tree_map(np.asarray, tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32)))


def _commands(cmd):
    return np.stack([cmd.x, cmd.y, cmd.theta, cmd.width], 1).astype(np.float64)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--per-family", type=int, default=24)
    p.add_argument("--agree", type=int, default=200)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--out", default="bench/sim_trials.json")
    a = p.parse_args()
    jax.config.update("jax_compilation_cache_dir", os.path.expanduser("~/.cache/tectum-jax"))
    out = {"device": jax.devices()[0].device_kind, "families": {}}

    sc = [s for f in scenes.FAMILIES for s in scenes.generate(f, a.per_family, seed=100)]
    cmd = _reflex(sc)
    r = grasp_trials([s.polygons for s in sc], cmd)
    fam = np.array([s.family for s in sc])
    for f in scenes.FAMILIES:
        out["families"][f] = float(r.success[fam == f].mean())
    out["single_graspable"] = float(r.success[np.isin(fam, scenes.GRASPABLE)].mean())

    rng = np.random.default_rng(7)
    names = list(scenes.FAMILIES)
    mixed = [scenes.make_scene(names[rng.integers(len(names))], rng) for _ in range(a.agree)]
    c = _commands(_reflex(mixed))
    jitter = rng.random(a.agree) < 0.5  # half the grasps nudged off the reflex's choice: a mix of good and bad
    c[jitter, :2] += rng.normal(0, 1.0, (jitter.sum(), 2))
    c[jitter, 2] += rng.normal(0, 0.3, jitter.sum())
    objs = [s.polygons for s in mixed]
    m, n = grasp_trials(objs, c), grasp_trials(objs, c, engine="native")
    out["agreement"] = float(np.mean(m.success == n.success))
    out["agreement_n"] = a.agree
    out["mixed_success_mjx"], out["mixed_success_native"] = float(m.success.mean()), float(n.success.mean())

    big = [scenes.make_scene(names[rng.integers(len(names))], rng) for _ in range(a.batch)]
    c = _reflex(big)
    t = time.perf_counter()
    rb = grasp_trials([s.polygons for s in big], c)
    out["batch"], out["batch_seconds"] = a.batch, time.perf_counter() - t
    out["batch_trials_per_s"] = a.batch / out["batch_seconds"]
    out["batch_success"] = float(rb.success.mean())
    t = time.perf_counter()
    grasp_trials([s.polygons for s in big], c, engine="native")
    out["native_batch_seconds"] = time.perf_counter() - t
    print(json.dumps(out, indent=1))
    with open(a.out, "w") as fh:
        json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
