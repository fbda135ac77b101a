"""Grasp quality against the baselines: geometric soundness, trial success, grasps "between" objects,
and compute per grasp, for every scene family and every method of ``bench.baselines``.

  python -m bench.success                        # 2048 scenes a family, every family
  python -m bench.success --quick                # < 2 minutes on a 2-core CPU
  python -m bench.success --n 256 --engine native --json out/success.json
  python -m bench.success --real --n 64          # the real-object families (tectum.sim.objects) too

Per family and method (every rate over all scenes of the family; a command that is not ``valid``
counts as unsound, unsuccessful and not between):
  soundness   CONVENTIONS.md's reading on the scene's true polygons (``tectum.sim.objects.sound_on_scenes``:
              exact areas); ``soundness_retina`` beside it, ``tectum.hand.sound`` on the retina's squares
              (which charges a finger with the whole darkness of a partly covered edge square).
  success     the grasp trial (``sim.trials`` protocol) succeeded; ``engine`` says MJX or native MuJoCo.
  empty_slot  an attempted command whose slot holds less than ``SLOT_MIN`` (one square) of darkness.
  between     (scenes of >= 2 objects) an empty slot whose centre lies inside the convex hull of the
              scene's objects but in none of them: the hand aimed at the gap among the objects, the
              paper's response "between" two stimuli. An empty slot off to one side is a miss, not
              "between".
Real-object families (``REAL``: ``urdf_train``, ``urdf_val``, ``rgb_train``, ``rgb_val``; the training
splits of ``tectum.sim.objects``, each object in its most probable resting pose, seeded yaw and offset):
``soundness`` is judged on the true shape (``sim.objects.sound_on_shape``: CONVENTIONS.md's fractions,
exact areas), ``soundness_retina`` beside it; trials run on ``--engine`` like the drawn families', each
object with its true height and mass (``sim.objects.grasp_trials``: per-trial heights and masses, one
config, so one compiled MJX program serves every object); the exhaustive search on the true shape (``sim.objects.exhaustive_on_shape``) is
the yardstick: ``graspable`` is the share of objects where it finds a sound pose. Their summary group
is ``real``, kept out of ``all`` (issue 4's targets are on the drawn families). ``bench.real`` gives
the per-object data and issue 8's Done-means on one split.

Sensor sweep (``--sensors``, issue 14): instead of the baselines, the reflex on every family's
retinas as a camera gives them (``tectum.sim.scenes.perturb``: each model at each level of ``sweep()``,
then ``done_all``: noise, blur, table and gradient together at half their top levels), with the
retina's adaptation stage (``adapted``, the default) and without it (``raw``,
``ReflexConfig(adapt=False)``). Per condition and config: ``soundness`` judged on the clean scene (the
true picture, not the one the reflex saw: its true polygons, ``sound_on_scenes``; the real objects'
true shape), ``tectum.hand.sound`` on the clean retina's squares beside it as ``soundness_retina``,
``success`` of the command's native MuJoCo trial on the true scene (the adapted reflex's;
``--raw-trials`` the raw one's too, ``--no-trials`` none), and each rate's paired difference from the same config on the clean retina with its standard error (``*_delta_points``,
``*_delta_se_points``); ``summary`` pools the drawn families and gives each real split alone. A real
object the simulated world cannot model (more pieces than a trial holds, or a sliver under what it
resolves: as ``bench.real`` skips them) is judged for soundness but not tried: success is over the
others (``n_trials``; ``not_tried`` names them with the reason).

  python -m bench.success --sensors --n 16 --json bench/results/sensors_families.json
  python -m bench.success --sensors --families urdf_train --n 720 --json bench/results/sensors_urdf_train.json

Compute per grasp (``bench.baselines.compute``): FLOPs from XLA's cost analysis of the one-scene
program, and wall time per grasp measured here (commands computed in fixed chunks of ``--chunk``
scenes after one warm-up chunk, so no compile is timed). For the exhaustive search the FLOPs of the
direct search (every pose scored by ``tectum.hand.sound``'s own quadrature) are reported beside the
summed-area-table search that runs.

Height families (issue 12, ``bench._heights``): ``--height-families stacked flat ...`` (``all``: every
one) compares the height reflex, the darkness reflex and an exhaustive search in 3-D and in trials with
the true heights; given without ``--families``, the 2-D families are skipped. Results go to the JSON's
``height_families`` and ``height_targets``.

Targets (issue 4): the reflex within 5 points of the exhaustive search at >= 1000x less compute, >= 30
points above the centre of gravity, between < 1% in multi-object scenes. The JSON is rewritten after
every family.
"""
from __future__ import annotations

import argparse
import functools
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from bench import _common, _heights, _trials, baselines
from tectum.sim import scenes as sim_scenes
from tectum.sim.objects import sound_on_scenes
from tectum.sim.trials import TrialConfig
from tectum import GraspCommand, ReflexConfig
from tectum import reflex as tectum_reflex
from tectum.hand import SLOT_MIN, footprint, sound

MULTI = ("two", "three")
REAL = ("urdf_train", "urdf_val", "rgb_train", "rgb_val")
DEFAULT_FAMILIES = tuple(sim_scenes.GRASPABLE) + ("too_wide",) + MULTI


@jax.jit
def _geometry(retina, cmd):
    """``(sound [n], slot dark area [n])``."""
    def one(r, c):
        return sound(r, c), footprint(r, c).slot
    return jax.vmap(one)(retina, cmd)


def _between(polygons, cmd, slot, attempted, cfg):
    """``[n]`` bool: an attempted command with an empty slot whose centre lies in the convex hull of
    the scene's objects but in none of them."""
    from matplotlib.path import Path
    from scipy.spatial import ConvexHull

    out = np.zeros(len(polygons), bool)
    half_l = cfg.finger_length / 2
    for k, polys in enumerate(polygons):
        if len(polys) < 2 or not attempted[k] or slot[k] >= SLOT_MIN:
            continue
        p = (cmd.x[k] + half_l * math.cos(cmd.theta[k]), cmd.y[k] + half_l * math.sin(cmd.theta[k]))
        pts = np.concatenate(polys)
        hull = Path(pts[ConvexHull(pts).vertices])
        out[k] = hull.contains_point(p) and not any(Path(q).contains_point(p) for q in polys)
    return out


def _commands(name, retina, key, cfg, chunk, exhaustive_chunk=4):
    """Commands for every scene in chunks of ``chunk`` (the last padded), and seconds spent (compile
    excluded: one warm-up chunk first)."""
    f = baselines.METHODS[name]
    if name == "exhaustive":
        f = functools.partial(f, chunk=exhaustive_chunk)
    n = len(retina)
    pad = (-n) % chunk
    full = np.concatenate([retina, np.zeros((pad,) + retina.shape[1:], retina.dtype)]) if pad else retina
    jax.block_until_ready(f(jnp.asarray(full[:chunk]), jax.random.fold_in(key, 10 ** 6), config=cfg))
    parts, t = [], 0.0
    for i in range(0, len(full), chunk):
        x = jnp.asarray(full[i:i + chunk])
        t0 = time.perf_counter()
        parts.append(jax.block_until_ready(f(x, jax.random.fold_in(key, i), config=cfg)))
        t += time.perf_counter() - t0
    cmd = jax.tree_util.tree_map(lambda *v: np.concatenate([np.asarray(a) for a in v])[:n], *parts)
    return GraspCommand(*cmd), t


def _sensor_sweep(families, a, rcfg, tcfg):
    """``--sensors``: soundness and trial success per family, perturbation and level, adapted and raw
    (module docstring); the JSON is rewritten after every family."""
    configs = {"adapted": rcfg} if a.no_raw else {"adapted": rcfg, "raw": rcfg.replace(adapt=False)}
    conditions = [("clean", None, {})] + sim_scenes.sweep() + [
        ("done_all", 0.5, {m: max(sim_scenes.LEVELS[m]) / 2 for m in ("noise", "blur", "table", "gradient")})]
    trials = not a.no_trials
    tried = [k for k in configs if k == "adapted" or a.raw_trials]
    result = {"program": "bench.success --sensors", "machine": _common.machine(), "n_per_family": a.n,
              "seed": a.seed, "trials": "native MuJoCo (tectum.sim.trials prepare/run/outcome)" if trials else None,
              "levels": {k: list(v) for k, v in sim_scenes.LEVELS.items()},
              "definitions": {"soundness": "the reflex's command (from the perturbed retina) sound on the clean "
                                           "scene: its true polygons (sim.objects.sound_on_scenes); on the real "
                                           "objects their true shape (sim.objects.sound_on_shape); "
                                           "soundness_retina tectum.hand.sound on the clean retina's squares; "
                                           "invalid counts as unsound",
                              "success": "the command's grasp trial on the true scene succeeded (declined: fails)",
                              "delta_points": "100 (rate - rate on the clean retina), same config, paired scenes",
                              "delta_se_points": "its standard error, 100 sqrt(var(d) / n) over the paired "
                                                 "per-scene differences d in {-1, 0, 1}",
                              "done_all": "noise, blur, table, gradient together at half their top levels"},
              "families": {}}
    prog = _common.Progress(len(families) * (len(conditions) + int(trials)), "sensors")

    for fi, fam in enumerate(families):
        if fam in REAL:
            from bench import real
            from tectum.sim import objects as so
            objs = so.load(fam, a.n, seed=a.seed)
            scenes = [o.scene for o in objs]
        else:
            scenes = sim_scenes.generate(fam, a.n, seed=a.seed * 1000 + fi)
        clean = np.stack([sc.retina for sc in scenes]).astype(np.float32)
        n = len(clean)
        cmds, flags = [], {}
        for si, (model, level, kw) in enumerate(conditions):
            x = clean if model == "clean" else sim_scenes.perturb(clean, np.random.default_rng([a.seed, fi, si]), **kw)
            for name, cfg in configs.items():
                cmd = GraspCommand(*(np.asarray(v) for v in tectum_reflex(jnp.asarray(x), cfg)))
                ok = np.asarray(_geometry(jnp.asarray(clean), cmd)[0]) & cmd.valid
                f = {"soundness_retina": ok,
                     "soundness": real.sound_true(objs, cmd, cfg) if fam in REAL else sound_on_scenes(scenes, cmd, cfg.hand)}
                f["valid"] = np.asarray(cmd.valid, bool)
                flags[(model, level, name)] = f
                cmds.append(cmd)
            prog.update(1, f"{fam}: {model} {level or ''}")
        if trials:
            keys = [key for key in flags if key[2] in tried]
            sel = [cmds[i] for i, key in enumerate(flags) if key[2] in tried]
            prog.update(0, f"{fam}: {len(sel) * n} native trials")
            # the objects the simulated world can model (as bench.real): a silhouette in more pieces than
            # a trial holds, or a sliver under what it resolves, is not tried (its trial would refuse it);
            # success is over the others, named with the reason in the JSON
            why = [""] * n if fam not in REAL else [real.untriable(o, tcfg) for o in objs]
            tried_at = np.flatnonzero([not w for w in why])
            m = len(tried_at)
            sel = [jax.tree_util.tree_map(lambda v: np.asarray(v)[tried_at], c) for c in sel]
            allc = GraspCommand(*(np.concatenate([getattr(c, k) for c in sel]) for k in GraspCommand._fields))
            if fam in REAL:
                res = real.trials([objs[i] for i in tried_at] * len(sel), real.command_rows(allc), allc.valid,
                                  tcfg)["success"]
            else:
                res = _trials.run([sc.polygons for sc in scenes] * len(sel), allc, tcfg, engine="native",
                                  workers=a.workers).success
            for k, key in enumerate(keys):
                flags[key]["success"] = np.asarray(res[k * m:(k + 1) * m], bool)
            prog.update(1)
        out = {"n": n}
        if trials:
            out["n_trials"] = m
            out["not_tried"] = [{"name": objs[i].name, "reason": w} for i, w in enumerate(why) if w]
        for (model, level, name), f in flags.items():
            base = flags[("clean", None, name)]
            cell = {}
            for k, v in f.items():
                cell[k] = float(np.mean(v))
                if k != "valid":
                    d = v.astype(float) - base[k].astype(float)
                    cell[k + "_delta_points"] = 100 * float(d.mean())
                    cell[k + "_delta_se_points"] = 100 * float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else None
            slot = out.setdefault(model, {}) if model != "clean" else out
            (slot.setdefault(str(level), {}) if model != "clean" else slot.setdefault("clean", {}))[name] = cell
        result["families"][fam] = out
        result["summary"] = _sensor_summary(result)
        _common.write_json(a.json, result)
    prog.close()
    print(_sensor_table(result))
    return result


def _sensor_summary(result):
    """Per group (drawn families, each real split) and condition: the adapted reflex's rates and
    deltas against its clean retina, pooled over scenes (weights n)."""
    fams = result["families"]
    groups = {"families": [f for f in fams if f not in REAL]}
    groups.update({f: [f] for f in fams if f in REAL})
    out = {}
    for g, members in groups.items():
        if not members:
            continue
        ns = np.array([fams[f]["n"] for f in members], float)
        rows = {}
        for model, levels in fams[members[0]].items():
            if not isinstance(levels, dict):
                continue
            for level, cell in ([("-", levels)] if model == "clean" else levels.items()):
                for name in cell:
                    cells = [(fams[f][model] if model == "clean" else fams[f][model][level])[name] for f in members]
                    row = {}
                    for k in cells[0]:
                        if cells[0][k] is None:
                            continue
                        if k.endswith("_se_points"):  # independent families: SEs add in quadrature
                            row[k] = float(np.sqrt(np.sum((ns * np.array([c[k] for c in cells])) ** 2)) / ns.sum())
                        else:
                            row[k] = float(np.average([c[k] for c in cells], weights=ns))
                    rows[f"{model} {level} {name}"] = row
        out[g] = {"n": int(ns.sum()), "rows": rows}
    return out


def _sensor_table(result):
    lines = []
    for g, r in result["summary"].items():
        lines.append(f"[{g}] n={r['n']}: soundness (delta +- se, points) | success (delta +- se)")
        for k, row in r["rows"].items():
            s = row["soundness"], row.get("soundness_delta_points", 0), row.get("soundness_delta_se_points", 0)
            t = (f"{row['success']:.3f} ({row['success_delta_points']:+.1f} +- {row['success_delta_se_points']:.1f})"
                 if "success" in row else "-")
            lines.append(f"  {k:<22} {s[0]:.3f} ({s[1]:+.1f} +- {s[2]:.1f}) | {t}")
    return "\n".join(lines)


def _plot(result, path):
    if not path:
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fams = list(result["families"])
    methods = list(baselines.METHODS)
    fig, axes = plt.subplots(2, 1, figsize=(max(8, 1.1 * len(fams)), 7), sharex=True)
    width = 0.8 / len(methods)
    for ax, key in zip(axes, ("success", "soundness")):
        for i, m in enumerate(methods):
            vals = [result["families"][f].get(m, {}).get(key) or 0.0 for f in fams]
            ax.bar(np.arange(len(fams)) + (i - len(methods) / 2 + 0.5) * width, vals, width, label=m)
        ax.set_ylabel(key)
        ax.set_ylim(0, 1)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(ncol=len(methods), fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.08), frameon=False)
    axes[1].set_xticks(np.arange(len(fams)), fams, rotation=30)
    fig.suptitle(f"grasp success and soundness, n={result['n_per_family']} a family, "
                      f"{result['engine']} trials, {result['machine']['device_kind']}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _summary(result):
    fams = result["families"]
    methods = list(baselines.METHODS)
    out = {}
    for group, members in (("graspable", [f for f in fams if f in sim_scenes.GRASPABLE]),
                           ("multi", [f for f in fams if f in MULTI]), ("all", [f for f in fams if f not in REAL]),
                           ("real", [f for f in fams if f in REAL])):
        if not members:
            continue
        g = {}
        for m in methods:
            ns = [fams[f]["n"] for f in members]
            avg = lambda k: float(np.average([fams[f][m][k] for f in members], weights=ns))
            g[m] = {k: avg(k) for k in ("soundness", "success", "empty_slot", "between", "valid")}
        out[group] = g
    comp = result.get("compute", {})
    targets = {}
    main = out.get("all", {})
    if "reflex" in main and "exhaustive" in main:
        targets["reflex_minus_exhaustive_success_points"] = 100 * (main["reflex"]["success"] - main["exhaustive"]["success"])
        targets["reflex_minus_exhaustive_soundness_points"] = 100 * (main["reflex"]["soundness"] - main["exhaustive"]["soundness"])
    if "reflex" in main and "centre_of_gravity" in main:
        targets["reflex_minus_cog_success_points"] = 100 * (main["reflex"]["success"] - main["centre_of_gravity"]["success"])
    if "multi" in out:
        targets["reflex_between_multi"] = out["multi"]["reflex"]["between"]
    rf, ex = comp.get("reflex", {}), comp.get("exhaustive", {})
    if rf.get("flops_per_grasp") and ex.get("flops_per_grasp"):
        targets["exhaustive_over_reflex_flops"] = ex["flops_per_grasp"] / rf["flops_per_grasp"]
        if ex.get("direct_search_flops_per_grasp"):
            targets["direct_exhaustive_over_reflex_flops"] = ex["direct_search_flops_per_grasp"] / rf["flops_per_grasp"]
    if rf.get("seconds_per_grasp") and ex.get("seconds_per_grasp"):
        targets["exhaustive_over_reflex_seconds"] = ex["seconds_per_grasp"] / rf["seconds_per_grasp"]
    met = {}
    if "reflex_minus_exhaustive_success_points" in targets:
        met["within_5_points_of_exhaustive"] = targets["reflex_minus_exhaustive_success_points"] >= -5
    if "direct_exhaustive_over_reflex_flops" in targets:
        met["1000x_less_compute_than_direct_exhaustive"] = targets["direct_exhaustive_over_reflex_flops"] >= 1000
    if "exhaustive_over_reflex_flops" in targets:
        met["1000x_less_compute_than_sat_exhaustive"] = targets["exhaustive_over_reflex_flops"] >= 1000
    if "reflex_minus_cog_success_points" in targets:
        met["30_points_above_cog"] = targets["reflex_minus_cog_success_points"] >= 30
    if "reflex_between_multi" in targets:
        met["between_below_1pct"] = targets["reflex_between_multi"] < 0.01
    targets["met"] = met
    return out, targets


def _table(result):
    methods = list(baselines.METHODS)
    short = {"reflex": "reflex", "centre_of_gravity": "cog", "principal_axis": "paxis",
             "random_on_object": "random", "exhaustive": "exhaust"}
    lines = [f"success / soundness (n={result['n_per_family']} a family, {result['engine']} trials, "
             f"{result['machine']['device_kind']} {result['machine']['host']})",
             f"{'family':<12}" + "".join(f"{short[m]:>15}" for m in methods)]
    for f, r in result["families"].items():
        lines.append(f"{f:<12}" + "".join(f"{r[m]['success']:>8.3f}/{r[m]['soundness']:.3f}" for m in methods))
    for g, r in result.get("summary", {}).items():
        lines.append(f"{'[' + g + ']':<12}" + "".join(f"{r[m]['success']:>8.3f}/{r[m]['soundness']:.3f}" for m in methods))
    if "multi" in result.get("summary", {}):
        lines.append(f"{'between':<12}" + "".join(f"{result['summary']['multi'][m]['between']:>15.4f}" for m in methods))
    comp = result.get("compute", {})
    if comp:
        lines.append(f"{'MFLOP/grasp':<12}" + "".join(
            f"{(comp[m].get('flops_per_grasp') or float('nan')) / 1e6:>15.3f}" for m in methods if m in comp))
        lines.append(f"{'ms/grasp':<12}" + "".join(
            f"{1e3 * (comp[m].get('seconds_per_grasp') or float('nan')):>15.3f}" for m in methods if m in comp))
    for k, v in result.get("targets", {}).items():
        lines.append(f"  {k}: {v}")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=2048, help="scenes per family")
    p.add_argument("--quick", action="store_true", help="8 scenes a family (< 2 min on 2 cores)")
    p.add_argument("--tiny", action="store_true", help="4 scenes of three families (tests)")
    p.add_argument("--families", nargs="+", default=None)
    p.add_argument("--height-families", nargs="+", default=None,
                   help=f"height families ({', '.join(_heights.FAMILIES)} or all); alone, no 2-D families run")
    p.add_argument("--real", action="store_true", help=f"add the real-object families {REAL}")
    p.add_argument("--engine", choices=("auto", "mjx", "native"), default="auto",
                   help="auto: MJX on an accelerator, native MuJoCo on the CPU (faster there, docs/measurements.md)")
    p.add_argument("--device", default=None, help="cpu or gpu (default: JAX's default backend)")
    p.add_argument("--chunk", type=int, default=64, help="scenes per command batch")
    p.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 1)), help="processes building scenes")
    p.add_argument("--exhaustive-chunk", type=int, default=None,
                   help="scenes per step of the exhaustive search (default 4 on the CPU, 32 elsewhere)")
    p.add_argument("--map-batch", type=int, default=None,
                   help="MJX trials per vmap inside lax.map (default: sim's on the CPU, the whole batch elsewhere)")
    p.add_argument("--sensors", action="store_true",
                   help="soundness under the camera models (tectum.sim.scenes.perturb), adapted and raw; no trials")
    p.add_argument("--no-trials", action="store_true", help="--sensors: soundness only, no trials")
    p.add_argument("--raw-trials", action="store_true", help="--sensors: trials of the raw reflex too")
    p.add_argument("--no-raw", action="store_true", help="--sensors: the adapted reflex only (no raw rows)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default="out/success.json")
    p.add_argument("--png", default=None, help="plot (default: the JSON path with .png)")
    a = p.parse_args(argv)
    if a.quick:
        a.n, a.chunk = min(a.n, 8), min(a.chunk, 8)
    if a.tiny:
        a.n, a.chunk = 4, 4
        a.families = a.families or ["bar", "too_wide", "two"]
    height_families = a.height_families or []
    if height_families == ["all"]:
        height_families = list(_heights.FAMILIES)
    if [f for f in height_families if f not in _heights.FAMILIES]:
        p.error(f"unknown height families; known: {list(_heights.FAMILIES)}")
    families = (a.families or ([] if height_families else list(DEFAULT_FAMILIES))) + (list(REAL) if a.real else [])
    unknown = [f for f in families if f not in sim_scenes.FAMILIES and f not in REAL]
    if unknown:
        p.error(f"unknown families {unknown}; known: {list(sim_scenes.FAMILIES) + list(REAL)}")
    _common.use_cache()
    devices = _common.select_device(a.device)
    if a.sensors:
        return _sensor_sweep(families, a, ReflexConfig(), TrialConfig())
    engine = a.engine if a.engine != "auto" else ("native" if devices[0].platform == "cpu" else "mjx")
    png = a.png or (os.path.splitext(a.json)[0] + ".png" if a.json else None)
    rcfg, tcfg = ReflexConfig(), TrialConfig()
    on_cpu = devices[0].platform == "cpu"
    a.exhaustive_chunk = a.exhaustive_chunk or (4 if on_cpu else 32)
    if a.map_batch or not on_cpu:
        mb = a.map_batch or a.n * len(baselines.METHODS)
        tcfg = tcfg.replace(map_batch=mb, retry_batch=mb)  # a card steps a second pass's trials together too
    result = {"program": "bench.success", "machine": _common.machine(devices), "engine": engine,
              "n_per_family": a.n, "chunk": a.chunk, "seed": a.seed, "families": {}, "compute": {},
              "definitions": {"between": "attempted, slot < 1 square of darkness, slot centre inside the "
                                         "objects' convex hull and outside every object (>= 2 objects)",
                              "rates": "over all scenes; invalid commands count as failures"},
              "trial_config": None}
    result["trial_config"] = {k: getattr(tcfg, k) for k in ("dt", "n_steps", "iterations", "max_geom_pairs", "map_batch",
                                                             "retry_geom_pairs", "retry_batch")}
    methods = list(baselines.METHODS)
    prog = _common.Progress(len(families) * (len(methods) + 2) + len(height_families), "start")
    key = jax.random.PRNGKey(a.seed)
    t_start = time.perf_counter()
    for fi, fam in enumerate(families):
        prog.update(0, f"{fam}: scenes")
        t0 = time.perf_counter()
        if fam in REAL:
            from bench import real
            from tectum.sim import objects as so
            objs = so.load(fam, a.n, seed=a.seed)
            sc = [o.scene for o in objs]
        else:
            sc = _trials.generate(fam, a.n, seed=a.seed * 1000 + fi)
        gen_s = time.perf_counter() - t0
        prog.update(1)
        retina = np.stack([s.retina for s in sc]).astype(np.float32)
        polys = [s.polygons for s in sc]
        fam_out = {"n": len(sc), "scene_seconds": gen_s}
        if fam in REAL:
            fam_out["graspable"] = float(np.mean([so.exhaustive_on_shape(o).sound for o in objs]))
        cmds = []
        for m in methods:
            prog.update(0, f"{fam}: {m}")
            cmd, secs = _commands(m, retina, jax.random.fold_in(key, fi), rcfg, a.chunk, a.exhaustive_chunk)
            ok, slot = (np.array(v) for v in _geometry(jnp.asarray(retina), GraspCommand(*(jnp.asarray(v) for v in cmd))))
            valid = np.asarray(cmd.valid, bool)
            ok &= valid
            empty = valid & (slot < SLOT_MIN)
            fam_out[m] = {"soundness": ok.mean(), "valid": valid.mean(), "empty_slot": empty.mean(),
                          "between": _between(polys, cmd, slot, valid, rcfg).mean(),
                          "seconds_per_grasp": secs / len(sc)}
            fam_out[m]["soundness_retina"] = fam_out[m]["soundness"]
            if fam in REAL:
                fam_out[m]["soundness"] = real.sound_true(objs, cmd, rcfg).mean()
            else:
                fam_out[m]["soundness"] = sound_on_scenes(sc, cmd, rcfg.hand).mean()
            cmds.append(cmd)
            if m not in result["compute"]:
                flops, nbytes = baselines.flops_per_grasp(m, retina.shape[1:], rcfg)
                result["compute"][m] = {"flops_per_grasp": flops, "bytes_per_grasp": nbytes}
            prog.update(1)
        prog.update(0, f"{fam}: trials ({engine})")
        t0 = time.perf_counter()
        allc = GraspCommand(*(np.concatenate([np.asarray(getattr(c, f)) for c in cmds]) for f in GraspCommand._fields))
        if fam in REAL:  # each object its own height and mass (module docstring)
            t = real.trials(objs * len(methods), real.command_rows(allc), np.asarray(allc.valid, bool), tcfg, engine)
            res = argparse.Namespace(attempted=np.asarray(allc.valid, bool), **t)
            fam_out["engine"] = engine
        else:
            res = _trials.run(polys * len(methods), allc, tcfg, engine=engine, workers=a.workers,
                              devices=devices if engine == "mjx" else None,
                              batch=len(allc.x))  # MJX: one batch shape, one compile, however many are declined
        fam_out["trial_seconds"] = time.perf_counter() - t0
        fam_out["trials_simulated"] = int(res.attempted.sum())
        n = len(sc)
        for i, m in enumerate(methods):
            s = slice(i * n, (i + 1) * n)
            fam_out[m].update(success=res.success[s].mean(), stable=res.stable[s].mean(),
                              blocked=(res.blocked[s] & res.attempted[s]).mean(), retried=res.retried[s].mean())
        result["families"][fam] = fam_out
        for m in methods:
            ts = [result["families"][f][m]["seconds_per_grasp"] for f in result["families"]]
            ns = [result["families"][f]["n"] for f in result["families"]]
            result["compute"][m]["seconds_per_grasp"] = float(np.average(ts, weights=ns))
        if "exhaustive" in result["compute"] and "direct_search_flops_per_grasp" not in result["compute"]["exhaustive"]:
            result["compute"]["exhaustive"]["direct_search_flops_per_grasp"] = _direct_search_flops(retina.shape[1:], rcfg)
        result["summary"], result["targets"] = _summary(result)
        result["elapsed_s"] = time.perf_counter() - t_start
        _common.write_json(a.json, result)
        prog.update(1)
    if height_families:
        def save(heights_result):
            result["height_families"] = heights_result
            result["height_targets"] = _heights.targets(heights_result)
            result["elapsed_s"] = time.perf_counter() - t_start
            _common.write_json(a.json, result)
        _heights.run(height_families, a.n, a.seed, engine, prog, on_family=save)
    prog.close()
    if families:
        _plot(result, png)
        print(_table(result))
    if height_families:
        print(_height_table(result))
    return result


def _height_table(result):
    lines = ["height family | method | valid | sound 3-D | success | held where sound",
             "---|---|---|---|---|---"]
    for fam, out in result["height_families"].items():
        for m in _heights.METHODS:
            r = out[m]
            held = "-" if r["held_where_sound"] is None else f"{r['held_where_sound']:.3f}"
            lines.append(f"{fam} | {m} | {r['valid']:.3f} | {r['sound_3d']:.3f} | {r['success']:.3f} | {held}")
    lines.append(f"targets: {result['height_targets']}")
    return "\n".join(lines)


def _direct_search_flops(shape, cfg):
    """FLOPs of the direct exhaustive search: ``tectum.hand.sound`` (its own quadrature) on every pose
    of the same grid (XLA's cost analysis of one call, times the number of poses)."""
    _, _, p, _ = baselines.exhaustive_grid(shape, cfg)
    poses = baselines.EXHAUSTIVE_ANGLES * len(baselines.EXHAUSTIVE_WIDTHS) * p * p
    one = jax.jit(lambda r, c: sound(r, c, cfg.hand))
    z = jnp.float32(0.0)
    cost = one.lower(jnp.zeros(shape, jnp.float32), GraspCommand(z, z, z, z + 3, z, True)).compile().cost_analysis()
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    return float(cost["flops"]) * poses if cost and "flops" in cost else None


if __name__ == "__main__":
    main()
