"""The reflex on real objects (``tectum.sim.objects``): issue 8's Done-means on one split, beside the
baselines, with the exhaustive search on the true shape as yardstick, and per-object calibration data.

  python -m bench.real --split urdf_train --n 100 --json bench/results/real_urdf_train.json
  python -m bench.real --split rgb_train --n 80 --time-box 1200

Per object (``records`` in the JSON; the split's objects in ``sim.objects.load``'s seeded order):
  exhaustive_on_shape   does any pose of the 5 degree / 0.25 square / 0.5 width grid pass CONVENTIONS.md's
                        soundness on the true shape (``sound``), how many (``n_sound``), the best one
                        (``command``) and its native trial (``held``): does the judge's reading hold?
  every method of ``bench.baselines``: its command, ``valid``, soundness on the retina
                        (``tectum.hand.sound``) and on the true shape (``sim.objects.sound_on_shape``,
                        with the hand's footprint areas), and its native trial (``held``; a command
                        that is not valid is not attempted and fails).
  reflex_forced         the reflex's command with ``valid`` forced True, tried in physics where the
                        reflex declined: would the withheld command have held? (calibration only; a
                        declined command is never a success in the rates).
  object                silhouette area, height, mass, minimum-rotated-rectangle sides (``extent``).

Summary (``done_means``): of objects with a sound grasp by the exhaustive search on the true shape
(``graspable``), the share the reflex grasps soundly (true shape) and the share held in native trials;
of the others, the share declined or failing in physics; calibration: how often the reflex withholds a
command that would have held, and how often it issues one that fails. Targets (issue 8): >= 0.97 sound,
>= 0.95 held, >= 0.95 declined-or-failing. The JSON is rewritten after every chunk of objects, so a
time-boxed or killed run keeps what it measured.
"""
from __future__ import annotations

import argparse
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from bench import _common, baselines
from tectum import GraspCommand, ReflexConfig
from tectum.hand import footprint
from tectum.sim import objects as so
from tectum.sim.trials import TrialConfig

TARGETS = {"graspable_sound": 0.97, "graspable_held": 0.95, "ungraspable_declined_or_failing": 0.95}


@jax.jit
def _retina_footprint(retina, cmd):
    """``(sound [n], Footprint [n])`` on the retina."""
    from tectum.hand import sound
    return jax.vmap(lambda r, c: (sound(r, c), footprint(r, c)))(retina, cmd)


def commands(method, retina, key, cfg=ReflexConfig(), chunk=16):
    """``GraspCommand`` of numpy ``[n]`` for ``method`` on ``retina [n, H, W]``, ``chunk`` at a time
    (the last chunk padded with empty retinas, one compile)."""
    f = baselines.METHODS[method]
    n = len(retina)
    pad = (-n) % chunk
    full = np.concatenate([retina, np.zeros((pad,) + retina.shape[1:], retina.dtype)]) if pad else retina
    parts = [jax.tree_util.tree_map(np.asarray, f(jnp.asarray(full[i:i + chunk]), jax.random.fold_in(key, i), config=cfg))
             for i in range(0, len(full), chunk)]
    return GraspCommand(*(np.concatenate([getattr(p, k) for p in parts])[:n] for k in GraspCommand._fields))


def _rows(cmd):
    return np.stack([cmd.x, cmd.y, cmd.theta, cmd.width], 1).astype(np.float64)


def trials(objs, rows, attempted, tcfg, engine="native"):
    """``(held [n], lift [n], blocked [n])``: ``sim.objects.grasp_trials`` on the attempted rows only."""
    held, lift, blocked = np.zeros(len(objs), bool), np.zeros(len(objs)), np.zeros(len(objs), bool)
    idx = np.flatnonzero(attempted)
    if len(idx):
        res = so.grasp_trials([objs[i] for i in idx], rows[idx], tcfg, engine=engine)
        held[idx], lift[idx], blocked[idx] = res.success, res.lift, res.blocked & res.attempted
    return held, lift, blocked


def _extent(obj):
    xy = np.asarray(obj.shape.minimum_rotated_rectangle.exterior.coords)
    return sorted(float(v) for v in np.linalg.norm(np.diff(xy, axis=0), axis=1)[:2])


def evaluate_chunk(objs, methods, key, rcfg, tcfg, engine="native"):
    """Records (one dict an object) for ``objs``."""
    retina = np.stack([o.retina for o in objs]).astype(np.float32)
    recs = [{"name": o.name, "split": o.split, "area": o.area, "height": o.height, "mass": o.mass,
             "extent": _extent(o), "holes": len(o.holes), "rings": len(o.polygons),
             "pose_probability": o.pose_probability} for o in objs]
    search = [so.exhaustive_on_shape(o, max_opening=rcfg.max_opening, finger_length=rcfg.finger_length,
                                     finger_width=rcfg.finger_width) for o in objs]
    ex_rows = np.stack([s.command for s in search])
    ex_ok = np.array([s.sound for s in search])
    held, lift, _ = trials(objs, np.nan_to_num(ex_rows), ex_ok, tcfg, engine)
    for r, s, h, li in zip(recs, search, held, lift):
        r["exhaustive_on_shape"] = {"sound": s.sound, "n_sound": s.n_sound, "command": s.command,
                                    "score": s.score, "held": bool(h), "lift": float(li)}
    for m in methods:
        cmd = commands(m, retina, key, rcfg)
        rows, valid = _rows(cmd), np.asarray(cmd.valid, bool)
        ok_r, fp_r = (jax.tree_util.tree_map(np.asarray, v) for v in
                      _retina_footprint(jnp.asarray(retina), GraspCommand(*(jnp.asarray(v) for v in cmd))))
        shape_fp = [so.sound_on_shape(o, rows[i:i + 1], max_opening=rcfg.max_opening,
                                      finger_length=rcfg.finger_length, finger_width=rcfg.finger_width)
                    for i, o in enumerate(objs)]
        finite = np.all(np.isfinite(rows), 1)
        held, lift, blocked = trials(objs, np.nan_to_num(rows), valid & finite, tcfg, engine)
        if m == "reflex":
            declined = ~valid & finite
            f_held, f_lift, f_blocked = trials(objs, np.nan_to_num(rows), declined, tcfg, engine)
        for i, r in enumerate(recs):
            sf = shape_fp[i]
            r[m] = {"command": rows[i], "valid": bool(valid[i]), "strength": float(cmd.strength[i]),
                    "sound_retina": bool(ok_r[i] & valid[i]), "sound_true": bool(sf.sound[0] & valid[i]),
                    "retina_footprint": {k: float(getattr(fp_r, k)[i]) for k in fp_r._fields},
                    "true_footprint": {k: float(getattr(sf, k)[0]) for k in ("slot", "inner", "left", "right", "palm")},
                    "sound_true_ignoring_valid": bool(sf.sound[0]),
                    "held": bool(held[i]), "lift": float(lift[i]), "blocked": bool(blocked[i])}
            if m == "reflex" and declined[i]:
                r["reflex_forced"] = {"held": bool(f_held[i]), "lift": float(f_lift[i]), "blocked": bool(f_blocked[i])}
    return recs


def _rate(mask, of):
    n = int(np.sum(of))
    return {"rate": float(np.sum(mask & of) / n) if n else None, "count": int(np.sum(mask & of)), "of": n}


def summarise(records, methods):
    """The Done-means and calibration numbers over ``records``."""
    g = np.array([r["exhaustive_on_shape"]["sound"] for r in records], bool)
    out = {"n": len(records), "graspable": int(g.sum()), "ungraspable": int((~g).sum())}
    ex_held = np.array([r["exhaustive_on_shape"]["held"] for r in records], bool)
    out["exhaustive_on_shape_held_given_graspable"] = _rate(ex_held, g)
    per = {}
    for m in methods:
        v = np.array([r[m]["valid"] for r in records], bool)
        st = np.array([r[m]["sound_true"] for r in records], bool)
        sr = np.array([r[m]["sound_retina"] for r in records], bool)
        h = np.array([r[m]["held"] for r in records], bool)
        per[m] = {"graspable_sound": _rate(st, g), "graspable_held": _rate(h, g),
                  "ungraspable_declined_or_failing": _rate(~v | ~h, ~g),
                  "sound_true": _rate(st, np.ones_like(g)), "sound_retina": _rate(sr, np.ones_like(g)),
                  "held": _rate(h, np.ones_like(g)), "valid": _rate(v, np.ones_like(g))}
    out["methods"] = per
    if "reflex" in methods:
        v = np.array([r["reflex"]["valid"] for r in records], bool)
        h = np.array([r["reflex"]["held"] for r in records], bool)
        forced = np.array([r.get("reflex_forced", {}).get("held", False) for r in records], bool)
        out["calibration"] = {
            "withheld_would_hold": _rate(forced & ~v, ~v),  # of declined commands, the share that held when forced
            "withheld_would_hold_of_all": _rate(forced & ~v, np.ones_like(v)),
            "issued_fails": _rate(~h & v, v),  # of issued commands, the share that failed in physics
            "issued_fails_of_all": _rate(~h & v, np.ones_like(v)),
        }
        rf = per["reflex"]
        out["done_means"] = {k: {"value": rf[k]["rate"], "target": t,
                                 "met": rf[k]["rate"] is not None and rf[k]["rate"] >= t} for k, t in TARGETS.items()}
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--split", default="urdf_train", choices=so.TRAINING,
                   help="a training split (held-out splits are not for development)")
    p.add_argument("--n", type=int, default=100, help="objects (the split's first n in its seeded order)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cell", type=float, default=1.0, help="cm a retina square (sim.objects' scales)")
    p.add_argument("--chunk", type=int, default=16, help="objects per chunk (JSON rewritten after each)")
    p.add_argument("--methods", nargs="+", default=list(baselines.METHODS))
    p.add_argument("--engine", choices=("native", "mjx"), default="native")
    p.add_argument("--time-box", type=float, default=None, help="seconds: stop after the chunk that passes it")
    p.add_argument("--json", default="out/real.json")
    a = p.parse_args(argv)
    _common.use_cache()
    if "reflex" in a.methods:
        a.methods = ["reflex"] + [m for m in a.methods if m != "reflex"]
    rcfg, tcfg = ReflexConfig(), TrialConfig()
    key = jax.random.PRNGKey(a.seed)
    names = so.names(a.split)
    order = np.random.default_rng(a.seed).permutation(len(names))[:a.n]
    result = {"program": "bench.real", "machine": _common.machine(), "split": a.split, "seed": a.seed,
              "cell_cm": a.cell, "engine": a.engine, "methods": a.methods, "n_requested": a.n,
              "definitions": {
                  "graspable": "exhaustive_on_shape finds a pose sound on the true shape (CONVENTIONS.md: fingers and "
                               "palm <= 6% covered, slot >= 20%, inner half >= 4%, hand on the retina)",
                  "held": "native MuJoCo trial success with the object's height and mass; not valid: not attempted",
                  "withheld_would_hold": "of objects where the reflex declined, the share whose command, forced, held",
                  "issued_fails": "of objects where the reflex issued a command, the share that failed in physics"},
              "skipped": [], "records": []}
    prog = _common.Progress(len(order), a.split)
    t0 = time.perf_counter()
    for start in range(0, len(order), a.chunk):
        objs = []
        for i in order[start:start + a.chunk]:
            try:
                objs.append(so.load_object(a.split, names[i], a.seed, cell=a.cell))
            except ValueError as e:  # does not fit the retina with the hand round it
                result["skipped"].append({"name": names[i], "reason": str(e)})
        if objs:
            result["records"] += evaluate_chunk(objs, a.methods, jax.random.fold_in(key, start), rcfg, tcfg, a.engine)
        result["summary"] = summarise(result["records"], a.methods)
        result["elapsed_s"] = time.perf_counter() - t0
        _common.write_json(a.json, result)
        prog.update(len(order[start:start + a.chunk]))
        if a.time_box and time.perf_counter() - t0 > a.time_box:
            result["stopped"] = f"time box {a.time_box} s passed after {len(result['records'])} objects"
            _common.write_json(a.json, result)
            break
    prog.close()
    print(table(result))
    return result


def table(result):
    s = result["summary"]
    lines = [f"{result['split']}: {s['n']} objects, {s['graspable']} graspable by exhaustive search on the true shape "
             f"(its best pose held {s['exhaustive_on_shape_held_given_graspable']['rate']})",
             f"{'method':<18}{'G sound':>9}{'G held':>9}{'notG decl/fail':>16}{'sound':>8}{'held':>8}{'valid':>8}"]
    for m, r in s["methods"].items():
        f = lambda k: "   -" if r[k]["rate"] is None else f"{r[k]['rate']:.3f}"
        lines.append(f"{m:<18}{f('graspable_sound'):>9}{f('graspable_held'):>9}{f('ungraspable_declined_or_failing'):>16}"
                     f"{f('sound_true'):>8}{f('held'):>8}{f('valid'):>8}")
    if "calibration" in s:
        c = s["calibration"]
        lines.append(f"reflex withheld a command that would have held: {c['withheld_would_hold']['count']} of "
                     f"{c['withheld_would_hold']['of']} declined; issued one that failed: {c['issued_fails']['count']} of "
                     f"{c['issued_fails']['of']} issued")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
