"""bench.fit: the fit of the hand by negative information (``tectum.fit``, ``ReflexConfig(fit=True)``)
against the footprint veto it replaces (``fit=False``), measured in one run: cost, soundness on the
drawn families, and soundness on real objects of a training split. Issue 8's bounds.

  python -m bench.fit cost --batches 256,1024 --repeats 9 --json bench/results/fit_cost_cpu.json
  python -m bench.fit before --batches 32,256,1024 --repeats 7 --json bench/results/fit_before_cpu.json
  python -m bench.fit families --n 24 --json bench/results/fit_families.json
  python -m bench.fit real --split urdf_train --n 48 --yardstick bench/results/real_urdf_train.json

cost      per-scene time of ``tectum.reflex`` on 50 x 50 family scenes (``bench.reflex.scene_pool``, at
          most ``POOL`` drawn, cycled to the batch) at each batch, both configs compiled first, then
          ``--repeats`` rounds of paired, interleaved calls (the order alternates each round); medians,
          and the median of the rounds' ratios. Issue 8: at the best batch the fit no more than 1.5x
          slower per scene. Then ``by_family``: the same at
          the smallest batch on each family alone (where the cost lies: a scene no pose can grasp
          tries every candidate before it is declined).
families  soundness of both configs on every graspable drawn family (``tectum.sim.scenes.GRASPABLE``):
          ``true`` by CONVENTIONS.md's reading on the scene's polygons (``sim.objects.sound_on_shape``,
          exact areas), ``retina`` by ``tectum.hand.sound`` on the retina's squares (the footprint veto's
          own square-level reading, which a sub-square fit is not bound by). Issue 8: >= 99% sound.
before    the bound itself: ``tectum.reflex`` (default config) of this checkout against the code of
          ``--commit`` (default ``BEFORE``, the last commit before issue 8's fit) on the same retinas
          (the cost pool), each in its own process (a ``git worktree`` of that commit beside this
          one; needs the repository's history), paired interleaved rounds, medians; the best batch
          against the best batch. ``fit=False`` is not that baseline: it keeps the later stages
          (issue 14's adaptation) that the code before the fit did not have.
real      on a training split's first ``--n`` objects in ``bench.real``'s seeded order: of those with a
          sound pose by the exhaustive search on the true shape (graspable), the share each config grasps
          soundly on the true shape, and the share it withholds (``valid=False``); of the others, the
          share declined. The yardstick is read from a ``bench.real`` JSON of the same split, seed and
          cell size where given (its ``exhaustive_on_shape`` records), else computed. Only training splits.

Scenes-per-second are meaningful only as ratios within one run (the machine is shared). No trials here:
physics is ``bench.real``'s.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from bench import _common

CONFIGS = ("off", "fit")
BEFORE = "52082c0"  # the last commit before issue 8's fit (tectum.fit came in a8c2ad2)


def _configs():
    import tectum

    return {"off": tectum.ReflexConfig(fit=False), "fit": tectum.ReflexConfig(fit=True)}


def _paired_rounds(x, repeats, cfgs):
    """Per-scene seconds of ``tectum.reflex`` on ``x [b, H, W]`` under each config: both compiled and
    warmed first, then ``repeats`` rounds of paired calls whose order alternates each round."""
    import jax

    import tectum

    run = {k: (lambda c: lambda: jax.block_until_ready(tectum.reflex(x, c)))(c) for k, c in cfgs.items()}
    for f in run.values():  # compile and warm
        f()
        f()
    t = {k: [] for k in cfgs}
    for r in range(repeats):
        for k in (CONFIGS if r % 2 == 0 else CONFIGS[::-1]):
            t0 = time.perf_counter()
            run[k]()
            t[k].append((time.perf_counter() - t0) / x.shape[0])
    return t


# Scenes drawn at most this many (rasterising is host work: 65,536 scenes of every family took longer
# than a GPU stage's time), cycled to the batch; the round-robin pool keeps its mix in every prefix.
POOL = 1024


def _cycled(pool, b):
    """``b`` retinas: ``pool [n, H, W]`` repeated in order."""
    return pool[np.arange(b) % len(pool)]


def cost(batches, repeats, seed=0, write=None):
    """Per-scene seconds of both configs at each batch: paired interleaved rounds, medians."""
    import jax

    from bench.reflex import scene_pool

    cfgs = _configs()
    out = {}
    for b in batches:
        pool, source = scene_pool(min(b, POOL), "sim", seed)
        t = _paired_rounds(jax.device_put(_cycled(pool, b)), repeats, cfgs)
        ratios = [f / o for f, o in zip(t["fit"], t["off"])]
        out[str(b)] = {"per_scene_s": {k: float(np.median(v)) for k, v in t.items()},
                       "ratio_of_medians": float(np.median(t["fit"]) / np.median(t["off"])),
                       "median_ratio": float(np.median(ratios)), "ratios": ratios, "repeats": repeats,
                       "scenes": source}
        print(f"batch {b}: off {1e3 * np.median(t['off']):.3f} ms/scene, fit {1e3 * np.median(t['fit']):.3f} "
              f"ms/scene, ratio {out[str(b)]['ratio_of_medians']:.3f} (median of rounds {np.median(ratios):.3f})",
              flush=True)
        if write:
            write({"batches": out})
    best = {k: min(batches, key=lambda b: out[str(b)]["per_scene_s"][k]) for k in CONFIGS}
    at_best = out[str(best["off"])]["per_scene_s"]["off"], out[str(best["fit"])]["per_scene_s"]["fit"]
    result = {"batches": out, "best_batch": best, "best_ratio": at_best[1] / at_best[0], "bound": 1.5}
    b = min(batches)
    result["by_family"] = {"batch": b, "families": _by_family(b, repeats, seed, cfgs)}
    if write:
        write(result)
    return result


def _by_family(b, repeats, seed, cfgs):
    """Per-scene seconds of both configs on ``b`` scenes of each family alone (paired interleaved
    rounds, medians): where the fit's cost lies."""
    import jax

    from bench.reflex import FAMILIES
    from tectum.sim import scenes

    out = {}
    for fam in FAMILIES:
        pool = np.stack([s.retina for s in scenes.generate(fam, min(b, POOL), seed)]).astype(np.float32)
        x = jax.device_put(_cycled(pool, b))
        t = _paired_rounds(x, repeats, cfgs)
        per = {k: float(np.median(v)) for k, v in t.items()}
        out[fam] = {"per_scene_s": per, "ratio_of_medians": per["fit"] / per["off"]}
        print(f"  {fam:12s} off {1e3 * per['off']:.3f} ms/scene, fit {1e3 * per['fit']:.3f}, "
              f"ratio {per['fit'] / per['off']:.2f}", flush=True)
    return out


# Run in each tree's own process (its tectum on PYTHONPATH): times ``tectum.reflex`` on the saved
# retinas at each batch, once a line asked for; "ready" once every batch is compiled and warmed.
_WORKER = """
import sys, time, numpy as np, jax, tectum
x = np.load(sys.argv[1])["x"]
xs = {b: jax.device_put(x[np.arange(b) % len(x)]) for b in map(int, sys.argv[2].split(","))}
for v in xs.values():
    jax.block_until_ready(tectum.reflex(v)); jax.block_until_ready(tectum.reflex(v))
print("ready", flush=True)
for line in sys.stdin:
    v = xs[int(line)]; t0 = time.perf_counter(); jax.block_until_ready(tectum.reflex(v))
    print(time.perf_counter() - t0, flush=True)
"""


def before(batches, repeats, commit=BEFORE, seed=0):
    """Per-scene seconds of ``tectum.reflex`` (each tree's default config) here and at ``commit`` on
    the same retinas: paired interleaved rounds, medians, the ratio at each batch and best against
    best (issue 8's bound: at most 1.5)."""
    import os
    import subprocess
    import sys
    import tempfile

    from bench.reflex import scene_pool
    from tectum.cache import MIN_COMPILE_SECONDS, jax_cache_dir

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    git = lambda *a: subprocess.run(["git", *a], cwd=root, capture_output=True, text=True)
    full = git("rev-parse", "--verify", f"{commit}^{{commit}}")
    if full.returncode != 0:
        raise SystemExit(f"bench.fit before: commit {commit} is not in this repository's history "
                         "(a shallow clone? fetch the history first)")
    pool, source = scene_pool(min(max(batches), POOL), "sim", seed)
    with tempfile.TemporaryDirectory() as tmp:
        tree = os.path.join(tmp, "before")
        add = git("worktree", "add", "--detach", tree, full.stdout.strip())
        if add.returncode != 0:
            raise SystemExit(f"bench.fit before: git worktree add failed: {add.stderr.strip()}")
        try:
            np.savez(os.path.join(tmp, "pool.npz"), x=pool.astype(np.float32))
            arg = ",".join(map(str, batches))
            path = lambda r: os.pathsep.join([r] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))
            # JAX's persistent cache for both workers, started one after the other (compiling is not timed): a
            # tree whose programs equal this one's (``commit="HEAD"``, the test) reads them instead of compiling
            env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": jax_cache_dir(),
                   "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": str(MIN_COMPILE_SECONDS)}
            procs = {}
            for k, r in (("here", root), ("before", tree)):  # each tree's tectum first on its path
                procs[k] = subprocess.Popen([sys.executable, "-c", _WORKER, os.path.join(tmp, "pool.npz"), arg],
                                            cwd=r, env={**env, "PYTHONPATH": path(r)}, text=True,
                                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
                if procs[k].stdout.readline().strip() != "ready":
                    raise SystemExit(f"bench.fit before: the {k} worker failed (its error is above)")
            t = {k: {b: [] for b in batches} for k in procs}
            for r in range(repeats):
                for b in batches:
                    for k in (("here", "before") if r % 2 == 0 else ("before", "here")):
                        procs[k].stdin.write(f"{b}\n")
                        procs[k].stdin.flush()
                        t[k][b].append(float(procs[k].stdout.readline()) / b)
            for p in procs.values():
                p.stdin.close()
                p.wait(timeout=60)
        finally:
            git("worktree", "remove", "--force", tree)
    per = {k: {str(b): float(np.median(v)) for b, v in d.items()} for k, d in t.items()}
    out = {"commit": commit, "scenes": source, "repeats": repeats, "per_scene_s": per,
           "ratio": {str(b): per["here"][str(b)] / per["before"][str(b)] for b in batches},
           "best_ratio": min(per["here"].values()) / min(per["before"].values()), "bound": 1.5}
    for b in batches:
        print(f"batch {b}: here {1e3 * per['here'][str(b)]:.3f} ms/scene, before ({commit}) "
              f"{1e3 * per['before'][str(b)]:.3f}, ratio {out['ratio'][str(b)]:.2f}", flush=True)
    print(f"best against best: {out['best_ratio']:.2f} (bound 1.5)", flush=True)
    return out


def _judge_true(geoms, cmd, shape):
    from tectum.sim.objects import sound_on_shape

    rows = np.stack([np.asarray(cmd.x), np.asarray(cmd.y), np.asarray(cmd.theta), np.asarray(cmd.width)], 1)
    rows = rows.astype(np.float64)
    ok = np.array([sound_on_shape(g, rows[i:i + 1], retina_shape=shape).sound[0] for i, g in enumerate(geoms)])
    return ok & np.asarray(cmd.valid, bool)


def families(n, seed):
    """Soundness (true shape and retina squares) of both configs on every graspable drawn family."""
    import jax
    import jax.numpy as jnp
    import shapely

    import tectum
    from tectum.sim import scenes

    fams = list(scenes.GRASPABLE)
    sc = {f: scenes.generate(f, n, seed=seed) for f in fams}
    out = {}
    for name, cfg in _configs().items():
        per = {}
        for f in fams:
            rs = np.stack([s.retina for s in sc[f]]).astype(np.float32)
            cmd = tectum.reflex(rs, cfg)
            geoms = [shapely.union_all([shapely.Polygon(p) for p in s.polygons]) for s in sc[f]]
            true = _judge_true(geoms, cmd, rs.shape[1:])
            retina = np.asarray(jax.vmap(tectum.hand.sound)(jnp.asarray(rs), cmd)) & np.asarray(cmd.valid)
            per[f] = {"valid": float(np.mean(cmd.valid)), "true": float(true.mean()), "retina": float(retina.mean())}
        out[name] = {"families": per, **{k: float(np.mean([p[k] for p in per.values()])) for k in ("valid", "true", "retina")}}
        print(name, {k: round(out[name][k], 4) for k in ("valid", "true", "retina")}, flush=True)
    return {"n_per_family": n, "seed": seed, "configs": out, "bound": 0.99}


def real(split, n, seed, cell, yardstick=None):
    """Soundness on the true shape and withheld commands of both configs on a training split."""
    import shapely  # noqa: F401  (sim.objects needs it)

    import tectum
    from tectum.sim import objects as so

    if split not in ("urdf_train", "rgb_train"):
        raise SystemExit("bench.fit real develops on the training splits only (urdf_train, rgb_train)")
    known = {}
    if yardstick:
        y = json.load(open(yardstick))
        if (y["split"], y["seed"], y.get("cell_cm", 1.0)) != (split, seed, cell):
            raise SystemExit(f"{yardstick} is of another split, seed or cell size")
        known = {r["name"]: r["exhaustive_on_shape"]["sound"] for r in y["records"]}
    names = so.names(split)
    order = np.random.default_rng(seed).permutation(len(names))[:n]
    objs, graspable = [], []
    for i in order:
        try:
            o = so.load_object(split, names[i], seed, cell=cell)
        except ValueError:
            continue
        if yardstick and o.name not in known:
            continue  # bench.real skipped it (does not fit, or in pieces)
        objs.append(o)
        graspable.append(known[o.name] if o.name in known else bool(so.exhaustive_on_shape(o).sound))
    g = np.array(graspable, bool)
    rs = np.stack([o.retina for o in objs]).astype(np.float32)
    out = {}
    for name, cfg in _configs().items():
        cmd = tectum.reflex(rs, cfg)
        v = np.asarray(cmd.valid, bool)
        true = _judge_true([o.shape for o in objs], cmd, rs.shape[1:])
        out[name] = {"graspable_sound": float(true[g].mean()), "graspable_withheld": int((~v & g).sum()),
                     "graspable_issued_unsound": int((v & ~true & g).sum()),
                     "ungraspable_declined": float((~v[~g]).mean()) if (~g).any() else None,
                     "per_object": [{"name": o.name, "graspable": bool(gg), "valid": bool(vv), "sound": bool(tt)}
                                    for o, gg, vv, tt in zip(objs, g, v, true)]}
        print(f"{split} {name}: graspable {int(g.sum())}/{len(objs)}, sound {out[name]['graspable_sound']:.3f}, "
              f"withheld {out[name]['graspable_withheld']}, issued unsound {out[name]['graspable_issued_unsound']}, "
              f"ungraspable declined {out[name]['ungraspable_declined']}", flush=True)
    return {"split": split, "seed": seed, "cell_cm": cell, "objects": len(objs), "graspable": int(g.sum()),
            "yardstick": yardstick or "exhaustive_on_shape, computed", "configs": out, "target": 0.97}


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m bench.fit", description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=("cost", "before", "families", "real"))
    p.add_argument("--batches", default="256,1024")
    p.add_argument("--repeats", type=int, default=9)
    p.add_argument("--n", type=int, default=24)
    p.add_argument("--seed", type=int, default=None, help="default: 5 (families), 0 (cost, real)")
    p.add_argument("--split", default="urdf_train", choices=("urdf_train", "rgb_train"))
    p.add_argument("--cell", type=float, default=1.0)
    p.add_argument("--yardstick", default=None, help="a bench.real JSON of the same split, seed and cell")
    p.add_argument("--commit", default=BEFORE, help="bench.fit before: the code to compare with")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    _common.use_cache()
    result = {"program": f"bench.fit {a.what}", "machine": _common.machine()}
    batches = [int(b) for b in a.batches.split(",")]
    seed = (5 if a.what == "families" else 0) if a.seed is None else a.seed
    if a.what == "cost":
        partial = (lambda r: _common.write_json(a.json, {**result, **r, "partial": True})) if a.json else None
        result.update(cost(batches, a.repeats, seed, partial))
    elif a.what == "before":
        result.update(before(batches, a.repeats, a.commit, seed))
    elif a.what == "families":
        result.update(families(a.n, seed))
    else:
        result.update(real(a.split, a.n, seed, a.cell, a.yardstick))
    if a.json:
        _common.write_json(a.json, result)
    return result


if __name__ == "__main__":
    main()
