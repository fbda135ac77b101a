"""bench.tune: the reflex's traced gains tuned on the real-object training splits by an evolution
strategy in JAX, scored beside the hand-set gains on the validation splits.

  python -m bench.tune                                  # seeded, time-boxed: minutes on a 2-core CPU
  python -m bench.tune --n-train 64 --generations 8 --json bench/results/tune.json

Gains: ``inhibition``, ``temperature``, ``bias_turn``, ``bias_reach`` (``ReflexConfig``'s traced
fields that change the command once ``tectum.fit`` sets the width), searched in log space around the
hand-set values, the reflex as the package defaults it (``tectum.fit`` on). Fitness: the share of training objects (``urdf_train`` and ``rgb_train``, the first
``--n-train`` of each in ``sim.objects``' seeded order) on which the reflex's command is sound on the
true shape (``sim.objects.sound_on_shape``, CONVENTIONS.md's reading), minus a small cost on the
distance from the hand-set gains (ties go to the hand-set values). The strategy: antithetic Gaussian
perturbations (``jax.random``), rank-centred fitness, a plain gradient step on the mean, the best
configuration seen kept (elitism). The judge is geometric, not physics: a native trial per candidate
and object is ~40x dearer on this CPU; ``bench.real`` tries the winner in physics.

Validation: the hand-set and the tuned gains on ``urdf_val`` and ``rgb_val`` (never seen by the
search); the JSON says which wins there. The package defaults change only where the tuned values win
on validation (by hand, after reading this file's output: nothing here edits the defaults), and only
where the validation objects in physics (``val_held``, native trials) and the drawn families
(``families_sound``, on their true polygons; issue 8: >= 99%) do not lose by it. The reflex is the
package's default (the fit on).
Why no optax: the command is an argmax over the fit's pose grid, so a gradient through the soft sheets
does not reach the soundness of the command; a differentiable surrogate is future work.
"""
from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from bench import _common
from tectum import ReflexConfig, reflex
from tectum.sim import objects as so

GAINS = ("inhibition", "temperature", "bias_turn", "bias_reach")
DISTANCE_COST = 0.002  # fitness per unit of log-distance from the hand-set gains


def _objects(split, n, seed):
    names = so.names(split)
    order = np.random.default_rng(seed).permutation(len(names))[:n]
    out = []
    for i in order:
        try:
            out.append(so.load_object(split, names[i], seed))
        except ValueError:  # does not fit the retina with the hand round it
            pass
    return out


def _config(base: ReflexConfig, logs) -> ReflexConfig:
    return base.replace(**{g: float(np.exp(v)) for g, v in zip(GAINS, np.asarray(logs))})


def soundness(objs, retina, config: ReflexConfig) -> float:
    """Share of ``objs`` whose reflex command is valid and sound on the true shape."""
    cmd = reflex(retina, config)
    rows = np.stack([np.asarray(v) for v in cmd[:4]], 1)
    valid = np.asarray(cmd.valid)
    ok = [bool(valid[i] and so.sound_on_shape(o, rows[i:i + 1]).sound[0]) for i, o in enumerate(objs)]
    return float(np.mean(ok))


def change_defaults(scores) -> bool:
    """The tuned gains replace the hand-set ones only if they win on validation (sound on the true
    shape) and lose nowhere else that is scored: not in physics on validation, not on any drawn family."""
    h, t = scores["hand_set"], scores["tuned"]
    return bool(t["val_sound"] > h["val_sound"] and t["val_held"] >= h["val_held"]
                and all(t["families_sound"][f] >= v for f, v in h["families_sound"].items()))


def _families(config, n, seed):
    """Share of ``n`` scenes of each drawn family (``sim.scenes``) whose command is valid and sound on
    the scene's true polygons (``sim.objects.sound_on_scenes``, CONVENTIONS.md's reading: the fit
    places fingers inside partly covered boundary squares, which the retina's squares would charge)."""
    from tectum.sim import scenes

    out = {}
    for f in scenes.FAMILIES:
        sc = scenes.generate(f, n, seed=seed + 3)
        cmd = jax.tree_util.tree_map(np.asarray, reflex(jnp.asarray(np.stack([s.retina for s in sc]).astype(np.float32)), config))
        out[f] = float(np.mean(so.sound_on_scenes(sc, cmd, config.hand)))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n-train", type=int, default=24, help="objects of each training split")
    p.add_argument("--n-val", type=int, default=24, help="objects of each validation split")
    p.add_argument("--population", type=int, default=6, help="perturbations a generation (even: antithetic)")
    p.add_argument("--generations", type=int, default=4)
    p.add_argument("--sigma", type=float, default=0.3, help="log-space perturbation scale")
    p.add_argument("--lr", type=float, default=0.3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-box", type=float, default=900.0, help="seconds: stop after the generation that passes it")
    p.add_argument("--n-family", type=int, default=24, help="scenes of each drawn family scored beside validation")
    p.add_argument("--json", default="bench/results/tune.json")
    a = p.parse_args(argv)
    _common.use_cache()
    base = ReflexConfig()
    train = _objects("urdf_train", a.n_train, a.seed) + _objects("rgb_train", a.n_train, a.seed)
    val = _objects("urdf_val", a.n_val, a.seed) + _objects("rgb_val", a.n_val, a.seed)
    r_train = np.stack([o.retina for o in train]).astype(np.float32)
    r_val = np.stack([o.retina for o in val]).astype(np.float32)
    home = jnp.log(jnp.asarray([float(getattr(base, g)) for g in GAINS]))
    fitness = lambda logs: soundness(train, r_train, _config(base, logs)) - DISTANCE_COST * float(
        jnp.linalg.norm(logs - home))
    key = jax.random.PRNGKey(a.seed)
    mean = home
    best = (fitness(home), home)
    result = {"program": "bench.tune", "machine": _common.machine(), "seed": a.seed, "gains": list(GAINS),
              "train": {"splits": ["urdf_train", "rgb_train"], "n": len(train)},
              "validation": {"splits": ["urdf_val", "rgb_val"], "n": len(val)},
              "hand_set": {g: float(getattr(base, g)) for g in GAINS}, "history": [],
              "fitness": "share sound on the true shape (sim.objects.sound_on_shape) - "
                         f"{DISTANCE_COST} x log-distance from the hand-set gains"}
    t0 = time.perf_counter()
    half = max(1, a.population // 2)
    for gen in range(a.generations):
        key, sub = jax.random.split(key)
        eps = jax.random.normal(sub, (half, len(GAINS)))
        eps = jnp.concatenate([eps, -eps])
        fit = jnp.asarray([fitness(mean + a.sigma * e) for e in eps])
        for e, f in zip(eps, fit):
            if f > best[0]:
                best = (float(f), mean + a.sigma * e)
        ranks = jnp.argsort(jnp.argsort(fit)).astype(jnp.float32)
        centred = ranks / (len(fit) - 1) - 0.5
        mean = mean + a.lr / (len(fit) * a.sigma) * (centred @ eps)
        result["history"].append({"generation": gen, "mean": dict(zip(GAINS, np.exp(np.asarray(mean)).tolist())),
                                  "fitness": np.asarray(fit).tolist(), "best_fitness": best[0],
                                  "elapsed_s": time.perf_counter() - t0})
        _common.write_json(a.json, result)
        print(f"generation {gen}: fitness {np.asarray(fit).round(3)} best {best[0]:.3f}", flush=True)
        if time.perf_counter() - t0 > a.time_box:
            result["stopped"] = f"time box {a.time_box} s passed after generation {gen}"
            break
    tuned = _config(base, best[1])
    result["tuned"] = {g: float(getattr(tuned, g)) for g in GAINS}
    result["scores"] = {
        "hand_set": {"train_sound": soundness(train, r_train, base), "val_sound": soundness(val, r_val, base)},
        "tuned": {"train_sound": soundness(train, r_train, tuned), "val_sound": soundness(val, r_val, tuned)},
    }
    result["tuned_wins_on_validation"] = result["scores"]["tuned"]["val_sound"] > result["scores"]["hand_set"]["val_sound"]
    # what the defaults answer to beyond the fitness: physics on the validation objects (native trials,
    # true heights and masses) and the drawn families' soundness on their polygons (issue 8: >= 99%)
    for name, cfg in (("hand_set", base), ("tuned", tuned)):
        cmd = jax.tree_util.tree_map(np.asarray, reflex(r_val, cfg))
        result["scores"][name]["val_held"] = float(np.mean(so.grasp_trials(val, cmd).success))
        result["scores"][name]["families_sound"] = _families(cfg, a.n_family, a.seed)
    result["elapsed_s"] = time.perf_counter() - t0
    result["change_defaults"] = change_defaults(result["scores"])
    result["elapsed_s"] = time.perf_counter() - t0
    _common.write_json(a.json, result)
    print(result["scores"], "tuned wins on validation:", result["tuned_wins_on_validation"],
          "change the defaults:", result["change_defaults"])
    return result


if __name__ == "__main__":
    main()
