"""The reflex on real objects (``tectum.sim.objects``): issue 8's Done-means on one split, beside the
baselines, with the exhaustive search on the true shape as yardstick, and per-object calibration data.

  python -m bench.real --split urdf_train --n 100 --json bench/results/real_urdf_train.json
  python -m bench.real --split rgb_train --n 80 --time-box 1200
  python -m bench.real --split rgb_train --n 80 --methods reflex --reuse bench/results/real_rgb_train.json
  (the reflex as the package defaults it, with the fit; ``--no-fit``: the footprint veto)
  python -m bench.real --agreement bench/results/real_rgb_train.json --json bench/results/real_agreement_rgb_train.json
  python -m bench.real --calibration bench/results/real_*_train_fit.json --json bench/results/real_calibration.json

``--agreement`` reruns a finished run's very trials in native MuJoCo and MJX (one compiled program for
every object: heights and masses per trial) and reports their agreement (``agreement``);
``--calibration`` reports the reflex's and the judge's calibration against physics (``calibration``).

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
of the others, the share declined or failing in physics; ``held_where_search_held``: of the graspable
objects whose exhaustive pose held in its trial (what physics confirms this hand can hold), the share
each method holds; calibration: how often the reflex withholds a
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
from tectum.hand import FINGER_TOL, INNER_MIN, PALM_TOL, SLOT_MIN, footprint
from tectum.sim import objects as so
from tectum.raster import polygon_area
from tectum.sim.trials import MIN_OBJECT_AREA, MIN_OBJECT_SIZE, TrialConfig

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


def command_rows(cmd):
    """``[n, 4]`` float64 rows (x, y, theta, width) of a ``GraspCommand``."""
    return np.stack([cmd.x, cmd.y, cmd.theta, cmd.width], 1).astype(np.float64)


def trials(objs, rows, attempted, tcfg, engine="native"):
    """``{success, lift, stable, blocked}`` (``[n]`` each): ``sim.objects.grasp_trials`` (each object
    with its own height and mass) on the attempted rows only; the others fail, are not simulated,
    and have ``lift`` 0."""
    n = len(objs)
    attempted = np.asarray(attempted, bool) & np.all(np.isfinite(rows), 1)
    out = {"success": np.zeros(n, bool), "lift": np.zeros(n), "stable": np.ones(n, bool), "blocked": np.zeros(n, bool)}
    idx = np.flatnonzero(attempted)
    if len(idx):
        res = so.grasp_trials([objs[i] for i in idx], rows[idx], tcfg, engine=engine)
        out["success"][idx], out["lift"][idx], out["stable"][idx] = res.success, res.lift, res.stable
        out["blocked"][idx] = res.blocked & res.attempted
    return out


def sound_true(objs, cmd, rcfg=ReflexConfig()):
    """``[n]`` bool: ``cmd`` (a ``GraspCommand`` ``[n]``) valid and sound on each object's true shape."""
    rows, valid = command_rows(cmd), np.asarray(cmd.valid, bool)
    return valid & np.array([so.sound_on_shape(o, rows[i:i + 1], max_opening=rcfg.max_opening,
                                               finger_length=rcfg.finger_length,
                                               finger_width=rcfg.finger_width).sound[0] for i, o in enumerate(objs)])


def _held_part(obj, command, rcfg):
    """What the slot holds at ``command``: the object's extent across the slot (``held_width``: a tight
    fit when near the opening) and along it (``held_length``: from ``held_from`` to ``held_to``, in the
    hand frame's ``s``; a short part when much under the finger length)."""
    import shapely

    from tectum.hand import parts, rect_polygon

    x, y, th, w = command
    slot = shapely.Polygon(rect_polygon(th, (x, y), parts(w, rcfg.finger_length, rcfg.finger_width)["slot"]))
    inside = obj.shape.intersection(slot)
    if inside.is_empty:
        return {}
    pts = np.concatenate([np.asarray(g.exterior.coords) for g in getattr(inside, "geoms", [inside]) if g.geom_type == "Polygon"])
    d = pts - [x, y]
    s_, t_ = d @ [math.cos(th), math.sin(th)], d @ [-math.sin(th), math.cos(th)]
    return {"held_width": float(t_.max() - t_.min()), "held_length": float(s_.max() - s_.min()),
            "held_from": float(s_.min()), "held_to": float(s_.max())}


def untriable(obj, tcfg):
    """Why the trials cannot model ``obj`` under ``tcfg`` (a ``TrialConfig``), or ``""``: its
    silhouette in more pieces than a trial holds (each piece a body: ``max_objects``), or a piece
    thinner or smaller than the simulated world resolves (``sim.trials.MIN_OBJECT_SIZE`` /
    ``MIN_OBJECT_AREA``; the trials would refuse the whole batch)."""
    if len(obj.polygons) > tcfg.max_objects:
        return f"{len(obj.polygons)} separate pieces"
    for p in obj.polygons:
        span = np.ptp(np.asarray(p, float), 0)  # retina units: the trials' centimetres
        area = abs(polygon_area(np.asarray(p, float)))
        if area < MIN_OBJECT_AREA or span.min() < MIN_OBJECT_SIZE:
            return f"a piece of {span[0]:.3g} x {span[1]:.3g} cm, {area:.3g} cm^2: under what the trials resolve"
    return ""


def _extent(obj):
    xy = np.asarray(obj.shape.minimum_rotated_rectangle.exterior.coords)
    return sorted(float(v) for v in np.linalg.norm(np.diff(xy, axis=0), axis=1)[:2])


def evaluate_chunk(objs, methods, key, rcfg, tcfg, engine="native", mjx=False, reuse=None):
    """Records (one dict an object) for ``objs``. Every trial of the chunk runs in one
    ``sim.objects.grasp_trials`` call (one batch, one config: heights and masses per trial). With
    ``mjx`` the same trials also run in MJX: each attempted trial's record gains ``held_mjx``.
    ``reuse``: name -> a former run's ``exhaustive_on_shape`` record (same split, seed and cell): its
    search is taken instead of repeated (the search is the run's dearest part; its pose is tried again)."""
    hand = dict(max_opening=rcfg.max_opening, finger_length=rcfg.finger_length, finger_width=rcfg.finger_width)
    retina = np.stack([o.retina for o in objs]).astype(np.float32)
    recs = [{"name": o.name, "split": o.split, "area": o.area, "height": o.height, "mass": o.mass,
             "extent": _extent(o), "holes": len(o.holes), "rings": len(o.polygons),
             "pose_probability": o.pose_probability} for o in objs]
    reuse = reuse or {}
    def reused(e):  # JSON wrote NaN / -inf as null
        return so.ShapeSearch(bool(e["sound"]), np.array([np.nan if v is None else v for v in e["command"]], float),
                              int(e["n_sound"]), -np.inf if e["score"] is None else float(e["score"]))
    search = [reused(reuse[o.name]) if o.name in reuse else so.exhaustive_on_shape(o, **hand) for o in objs]
    asks = {"exhaustive_on_shape": (np.stack([s.command for s in search]), np.array([s.sound for s in search]))}
    cmds, fps = {}, {}
    for m in methods:
        cmd = cmds[m] = commands(m, retina, key, rcfg)
        rows, valid = command_rows(cmd), np.asarray(cmd.valid, bool)
        fps[m] = (jax.tree_util.tree_map(np.asarray, _retina_footprint(jnp.asarray(retina), GraspCommand(*(jnp.asarray(v) for v in cmd)))),
                  [so.sound_on_shape(o, rows[i:i + 1], **hand) for i, o in enumerate(objs)])
        asks[m] = (rows, valid)
        if m == "reflex":
            asks["reflex_forced"] = (rows, ~valid)  # the declined commands, tried anyway (calibration)
    kinds = list(asks)
    all_rows, all_ask = np.concatenate([asks[k][0] for k in kinds]), np.concatenate([asks[k][1] for k in kinds])
    t = trials(objs * len(kinds), all_rows, all_ask, tcfg, engine)
    if mjx:
        t["success_mjx"] = trials(objs * len(kinds), all_rows, all_ask, tcfg, "mjx")["success"]
    n = len(objs)
    out = {k: {f: v[j * n:(j + 1) * n] for f, v in t.items()} for j, k in enumerate(kinds)}
    mj = lambda res, i: {"held_mjx": bool(res["success_mjx"][i])} if mjx else {}
    for i, (o, r, s) in enumerate(zip(objs, recs, search)):
        e = out["exhaustive_on_shape"]
        r["exhaustive_on_shape"] = {"sound": s.sound, "n_sound": s.n_sound, "command": s.command,
                                    "score": s.score, "held": bool(e["success"][i]), "lift": float(e["lift"][i]),
                                    "blocked": bool(e["blocked"][i]), **(mj(e, i) if s.sound else {}),
                                    **(_held_part(o, s.command, rcfg) if s.sound else {}),
                                    **({"true_footprint": _true_footprint(o, s.command, hand)} if s.sound else {})}
        for m in methods:
            (ok_r, fp_r), shape_fp = fps[m]
            sf, valid, res = shape_fp[i], bool(cmds[m].valid[i]), out[m]
            r[m] = {"command": asks[m][0][i], "valid": valid, "strength": float(cmds[m].strength[i]),
                    "sound_retina": bool(ok_r[i]) and valid, "sound_true": bool(sf.sound[0]) and valid,
                    "retina_footprint": {k: float(getattr(fp_r, k)[i]) for k in fp_r._fields},
                    "true_footprint": {k: float(getattr(sf, k)[0]) for k in ("slot", "inner", "left", "right", "palm")},
                    "sound_true_ignoring_valid": bool(sf.sound[0]),
                    "held": bool(res["success"][i]), "lift": float(res["lift"][i]), "blocked": bool(res["blocked"][i]),
                    **(mj(res, i) if valid and np.all(np.isfinite(asks[m][0][i])) else {})}
        f = out.get("reflex_forced")
        if f is not None and asks["reflex_forced"][1][i] and np.all(np.isfinite(asks["reflex"][0][i])):
            r["reflex_forced"] = {"held": bool(f["success"][i]), "lift": float(f["lift"][i]), "blocked": bool(f["blocked"][i]),
                                  **mj(f, i)}
    return recs


def _true_footprint(obj, command, hand):
    """Object area (squares) under each part of the hand at ``command`` [4], on the true shape."""
    fp = so.sound_on_shape(obj, np.asarray(command, float)[None], **hand)
    return {k: float(getattr(fp, k)[0]) for k in ("slot", "inner", "left", "right", "palm")}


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
                  "held_where_search_held": _rate(h, g & ex_held),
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


def _trial_list(result):
    """``[(record index, kind, command [4], stored held)]``: every trial ``result`` attempted (the
    exhaustive pose of a graspable object, each method's issued command, the reflex's forced one)."""
    out = []
    for i, r in enumerate(result["records"]):
        if r["exhaustive_on_shape"]["sound"]:
            out.append((i, "exhaustive_on_shape", r["exhaustive_on_shape"]["command"], r["exhaustive_on_shape"]["held"]))
        for m in result["methods"]:
            if r[m]["valid"] and np.all(np.isfinite(r[m]["command"])):
                out.append((i, m, r[m]["command"], r[m]["held"]))
        if "reflex_forced" in r:
            out.append((i, "reflex_forced", r["reflex"]["command"], r["reflex_forced"]["held"]))
    return out


def agreement(result, tcfg=TrialConfig(), time_box=None, path=None, chunk=32):
    """MJX against native MuJoCo on the very trials of a finished ``bench.real`` run (its stored
    commands, each object reloaded from its name and seed): both engines run every attempted trial
    afresh (``sim.objects.grasp_trials``: one config, one compiled MJX program for every object), and
    the fresh native outcome is compared with the stored one too (the run is deterministic). Results
    are written to ``path`` after every ``chunk`` trials."""
    todo = _trial_list(result)
    cache = {}
    out = {"program": "bench.real --agreement", "machine": _common.machine(), "split": result["split"],
           "seed": result["seed"], "source_elapsed_s": result.get("elapsed_s"), "trials": []}
    t0 = time.perf_counter()
    for start in range(0, len(todo), chunk):
        part = todo[start:start + chunk]
        objs = []
        for i, _, _, _ in part:
            r = result["records"][i]
            if i not in cache:
                cache[i] = so.load_object(r["split"], r["name"], result["seed"], cell=result.get("cell_cm", 1.0))
            objs.append(cache[i])
        rows = np.array([c for _, _, c, _ in part], float)
        tn = time.perf_counter()
        nat = so.grasp_trials(objs, rows, tcfg, engine="native")
        tm = time.perf_counter()
        mj = so.grasp_trials(objs, rows, tcfg, engine="mjx")
        te = time.perf_counter()
        for k, (i, kind, c, stored) in enumerate(part):
            out["trials"].append({"name": result["records"][i]["name"], "kind": kind, "command": list(map(float, c)),
                                  "stored": bool(stored), "native": bool(nat.success[k]), "mjx": bool(mj.success[k]),
                                  "lift_native": float(nat.lift[k]), "lift_mjx": float(mj.lift[k]),
                                  "mjx_overflow": bool(mj.overflow[k]), "mjx_stable": bool(mj.stable[k]),
                                  "mjx_retried": bool(mj.retried[k])})
        out.setdefault("seconds", {"native": 0.0, "mjx": 0.0})
        out["seconds"]["native"] += tm - tn
        out["seconds"]["mjx"] += te - tm
        tr = out["trials"]
        agree = np.array([t["native"] == t["mjx"] for t in tr])
        out["summary"] = {"n": len(tr), "of_planned": len(todo),
                          "mjx_agrees_with_native": _rate(agree, np.ones_like(agree)),
                          "native_reproduces_stored": _rate(np.array([t["native"] == t["stored"] for t in tr]), np.ones_like(agree)),
                          "held_native": _rate(np.array([t["native"] for t in tr]), np.ones_like(agree)),
                          "held_mjx": _rate(np.array([t["mjx"] for t in tr]), np.ones_like(agree)),
                          "mjx_overflow": int(sum(t["mjx_overflow"] for t in tr)),
                          "by_kind": {k: _rate(np.array([t["native"] == t["mjx"] for t in tr if t["kind"] == k]),
                                               np.ones(sum(t["kind"] == k for t in tr), bool))
                                      for k in sorted({t["kind"] for t in tr})}}
        out["elapsed_s"] = time.perf_counter() - t0
        if path:
            _common.write_json(path, out)
        if time_box and time.perf_counter() - t0 > time_box:
            out["stopped"] = f"time box {time_box} s passed after {len(tr)} of {len(todo)} trials"
            break
    if path:
        _common.write_json(path, out)
    return out


# Bins of the true shape's object area under the more covered finger (squares; a default finger is
# 5 squares, CONVENTIONS.md allows 6% = 0.3): where does physics stop agreeing with the judge?
OVERLAP_BINS = (0.0, 1e-3, 0.02, 0.05, 0.1, 0.2, 0.3, np.inf)


def calibration(result, rcfg=ReflexConfig()):
    """The reflex's calibration against physics, and the judge's, from a ``bench.real`` run:

    reflex    issued / declined against held / failed in native trials (a declined command forced
              into a trial says whether it would have held), by the veto's cause (``_why``).
    judge     every attempted trial of every method (and the exhaustive poses), by whether it is sound
              on the true shape (CONVENTIONS.md's fractions) and by how much object the fingers and
              the palm cover: the share held in physics. This is what a footprint threshold should be
              calibrated against.
    """
    recs = result["records"]
    hand = dict(max_opening=rcfg.max_opening, finger_length=rcfg.finger_length, finger_width=rcfg.finger_width)
    v = np.array([r["reflex"]["valid"] for r in recs], bool)
    h = np.array([r["reflex"]["held"] for r in recs], bool)
    forced = np.array([r.get("reflex_forced", {}).get("held", False) for r in recs], bool)
    g = np.array([r["exhaustive_on_shape"]["sound"] for r in recs], bool)
    rep = {"n": len(recs), "reflex": {
        "issued_held": int(np.sum(v & h)), "issued_failed": int(np.sum(v & ~h)),
        "declined_would_hold": int(np.sum(~v & forced)), "declined_would_fail": int(np.sum(~v & ~forced)),
        "withheld_would_hold": _rate(forced & ~v, ~v), "issued_fails": _rate(~h & v, v),
        "declined_would_hold_on_graspable": _rate(forced & ~v & g, ~v & g),
        "declined_but_exhaustive_pose_held": _rate(~v & np.array([r["exhaustive_on_shape"]["held"] for r in recs]), ~v),
        "by_cause": {}}}
    from collections import Counter
    for cause, n in Counter(_why(r) if not (r["reflex"]["valid"] and r["reflex"]["held"]) else "issued, held"
                            for r in recs).most_common():
        rep["reflex"]["by_cause"][cause] = n
    rows = []  # (finger cover, palm cover, sound on the true shape, held, kind)
    for r in recs:
        e = r["exhaustive_on_shape"]
        if e["sound"]:
            fp = e.get("true_footprint")
            if fp is None:  # records from before the footprint was stored: the object reloads exactly
                obj = so.load_object(r["split"], r["name"], result["seed"], cell=result.get("cell_cm", 1.0))
                fp = e["true_footprint"] = _true_footprint(obj, e["command"], hand)
            rows.append((max(fp["left"], fp["right"]), fp["palm"], True, e["held"], "exhaustive_on_shape"))
        for m in result["methods"]:
            x = r[m]
            if x["valid"] and np.all(np.isfinite(x["command"])):
                fp = x["true_footprint"]
                rows.append((max(fp["left"], fp["right"]), fp["palm"], x["sound_true"], x["held"], m))
        if "reflex_forced" in r:
            fp = r["reflex"]["true_footprint"]
            rows.append((max(fp["left"], fp["right"]), fp["palm"], r["reflex"]["sound_true_ignoring_valid"],
                         r["reflex_forced"]["held"], "reflex_forced"))
    finger, palm, sound, held = (np.array([x[k] for x in rows]) for k in range(4))
    sound, held = sound.astype(bool), held.astype(bool)
    rep["judge"] = {"trials": len(rows), "sound_held": _rate(held, sound), "unsound_held": _rate(held, ~sound),
                    "finger_cover_bins": [], "sound_finger_cover_bins": []}
    for lo, hi in zip(OVERLAP_BINS[:-1], OVERLAP_BINS[1:]):
        in_bin = (finger >= lo) & (finger < hi)
        rep["judge"]["finger_cover_bins"].append({"from": lo, "to": hi, **_rate(held, in_bin & (palm < 1e-3))})
        rep["judge"]["sound_finger_cover_bins"].append({"from": lo, "to": hi, **_rate(held, in_bin & sound)})
    return rep


def calibration_markdown(result, rep) -> str:
    c, j = rep["reflex"], rep["judge"]
    f = lambda x: f"{x['count']}/{x['of']}" + (f" ({x['rate']:.2f})" if x["rate"] is not None else "")
    lines = [f"### {result['split']}: {rep['n']} objects (reflex {result.get('reflex_config', 'default')})", "",
             "| reflex | held in physics | failed in physics |", "|---|---|---|",
             f"| issued | {c['issued_held']} | {c['issued_failed']} |",
             f"| declined (forced into a trial) | {c['declined_would_hold']} | {c['declined_would_fail']} |", "",
             f"- withheld a command that would have held: {f(c['withheld_would_hold'])} of declined; on graspable "
             f"objects {f(c['declined_would_hold_on_graspable'])}; declined where the exhaustive pose held: "
             f"{f(c['declined_but_exhaustive_pose_held'])}",
             f"- issued a command that failed: {f(c['issued_fails'])} of issued", "",
             "| outcome, by cause | objects |", "|---|---|"]
    lines += [f"| {k} | {n} |" for k, n in c["by_cause"].items()]
    lines += ["", f"The judge (CONVENTIONS.md on the true shape) against physics, {j['trials']} attempted trials "
              f"(every method, the exhaustive poses, the forced reflex commands): sound held {f(j['sound_held'])}, "
              f"unsound held {f(j['unsound_held'])}.", "",
              "| object under the more covered finger (squares) | held, palm clear | held, sound |", "|---|---|---|"]
    for a, b in zip(j["finger_cover_bins"], j["sound_finger_cover_bins"]):
        lines.append(f"| [{a['from']:g}, {a['to']:g}) | {f(a)} | {f(b)} |")
    return "\n".join(lines)


def _features(rec, result, rcfg=ReflexConfig()):
    """Shape features of a graspable object from its exhaustive pose: ``tight`` (the part held is at least
    ``opening - 1`` across: under half a square spare a side), ``short`` (the part reaches less than
    ``l / 2`` along the fingers, or starts beyond the first square: a fingertip grasp), ``wide`` (the whole
    object's narrow side exceeds the opening: only a part can be held), ``few`` (< 50 sound poses)."""
    ex = rec["exhaustive_on_shape"]
    if "held_width" not in ex:  # records from before held_part: the object is reloaded (deterministic)
        obj = so.load_object(rec["split"], rec["name"], result["seed"], cell=result.get("cell_cm", 1.0))
        ex.update(_held_part(obj, np.asarray(ex["command"], float), rcfg))
    return {"tight": ex["held_width"] >= ex["command"][3] - 1.0,
            "short": ex["held_length"] < rcfg.finger_length / 2 or ex["held_from"] > 1.0,
            "wide": rec["extent"][0] > rcfg.max_opening, "few": ex["n_sound"] < 50}


def _why(rec, m="reflex"):
    """Why method ``m`` did not hold a graspable object: declined (the veto's part), unsound, or physics."""
    r = rec[m]
    fp = r["retina_footprint"]
    if not r["valid"]:
        if max(fp["left"], fp["right"]) > FINGER_TOL or fp["palm"] > PALM_TOL:
            why = "declined: finger or palm on the object (retina)"
        elif fp["slot"] < SLOT_MIN or fp["inner"] < INNER_MIN:
            why = "declined: slot or its inner half too empty (retina)"
        else:
            why = "declined: nothing graspable excited"
        return why + (", forced command held" if rec.get("reflex_forced", {}).get("held") else "")
    if not r["sound_true"]:
        tf = r["true_footprint"]
        return "issued, unsound on the true shape (" + ("finger/palm on it" if max(tf["left"], tf["right"], tf["palm"]) > 0.3 else "slot too empty") + ")"
    return "issued, sound, failed in physics" + (" (blocked: landed on it)" if r["blocked"] else "")


def failure_modes(result) -> str:
    """Markdown: the reflex's failures on the graspable objects of ``result`` (a ``bench.real`` JSON),
    by cause and shape feature, and where the exhaustive pose itself fails in physics."""
    from collections import Counter

    recs = result["records"]
    g = [r for r in recs if r["exhaustive_on_shape"]["sound"]]
    feats = {r["name"]: _features(r, result) for r in g}
    s = result["summary"]
    lines = [f"### {result['split']}: {len(recs)} objects, {len(g)} graspable (exhaustive search on the true shape)", "",
             f"- reflex on graspable: sound {s['methods']['reflex']['graspable_sound']['rate']:.3f}, "
             f"held {s['methods']['reflex']['graspable_held']['rate']:.3f}; on the rest declined or failing "
             f"{s['methods']['reflex']['ungraspable_declined_or_failing']['rate']}",
             f"- exhaustive pose (true shape) held in physics: {s['exhaustive_on_shape_held_given_graspable']['rate']:.3f}",
             f"- calibration: withheld a command that would have held {s['calibration']['withheld_would_hold']['count']}"
             f"/{s['calibration']['withheld_would_hold']['of']} declined; issued one that failed "
             f"{s['calibration']['issued_fails']['count']}/{s['calibration']['issued_fails']['of']} issued", "",
             "| feature of the graspable object | objects | reflex held | exhaustive pose held |", "|---|---|---|---|"]
    for k, label in (("tight", "tight fit (< 0.5 spare a side)"), ("short", "short part / fingertip grasp"),
                     ("wide", "wider than the opening overall"), ("few", "few sound poses (< 50)")):
        sub = [r for r in g if feats[r["name"]][k]]
        if sub:
            lines.append(f"| {label} | {len(sub)} | {np.mean([r['reflex']['held'] for r in sub]):.2f} | "
                         f"{np.mean([r['exhaustive_on_shape']['held'] for r in sub]):.2f} |")
    causes = Counter(_why(r) for r in g if not r["reflex"]["held"])
    lines += ["", "| why the reflex did not hold a graspable object | objects |", "|---|---|"]
    lines += [f"| {c} | {n} |" for c, n in causes.most_common()]
    bad = [r for r in g if not r["exhaustive_on_shape"]["held"]]
    if bad:
        kinds = Counter("+".join(k for k, v in feats[r["name"]].items() if v) or "none" for r in bad)
        lines += ["", f"Exhaustive poses that failed in physics ({len(bad)}), by feature: "
                  + ", ".join(f"{k} {n}" for k, n in kinds.most_common())]
    return "\n".join(lines)


def figure(result, path, k=12):
    """A grid of ``k`` graspable objects of ``result`` (reflex failures first): the retina, the true
    outline, the reflex's command (orange; grey dashed where declined) and the exhaustive pose (green)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tectum import plot

    g = [r for r in result["records"] if r["exhaustive_on_shape"]["sound"]]
    pick = ([r for r in g if not r["reflex"]["held"]] + [r for r in g if r["reflex"]["held"]])[:k]
    cols = 4
    fig, axes = plt.subplots((len(pick) + cols - 1) // cols, cols, figsize=(3 * cols, 3.1 * ((len(pick) + cols - 1) // cols)),
                             squeeze=False)
    for ax, r in zip(axes.ravel(), pick):
        obj = so.load_object(r["split"], r["name"], result["seed"], cell=result.get("cell_cm", 1.0))
        plot.retina(ax, obj.retina)
        for ring in obj.polygons + obj.holes:
            ax.plot(*np.vstack([ring, ring[:1]]).T, color="tab:blue", lw=0.8)
        ex = np.asarray(r["exhaustive_on_shape"]["command"], float)
        plot.hand(ax, GraspCommand(*ex, 0.0, True), colour="tab:green", alpha=0.5)
        rc = np.asarray(r["reflex"]["command"], float)
        if np.all(np.isfinite(rc)):
            plot.hand(ax, GraspCommand(*rc, 0.0, True), colour="tab:orange" if r["reflex"]["valid"] else "0.6",
                      alpha=0.7 if r["reflex"]["valid"] else 0.4)
        c = np.mean(np.concatenate(obj.polygons), 0)
        ax.set_xlim(c[0] - 11, c[0] + 11)
        ax.set_ylim(c[1] - 11, c[1] + 11)
        state = "held" if r["reflex"]["held"] else ("declined" if not r["reflex"]["valid"] else "failed")
        ax.set_title(f"{r['name'][-24:]}: reflex {state}, exh. {'held' if r['exhaustive_on_shape']['held'] else 'dropped'}",
                     fontsize=7)
        ax.tick_params(labelsize=6)
    for ax in axes.ravel()[len(pick):]:
        ax.axis("off")
    fig.suptitle(f"{result['split']}: reflex (orange; grey = declined) and the exhaustive pose on the true shape (green)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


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
    p.add_argument("--modes", nargs="+", metavar="JSON", default=None,
                   help="print the failure modes (markdown) of finished runs' JSON and exit")
    p.add_argument("--figure", default=None, metavar="PNG", help="with --modes: draw the first JSON's objects here")
    p.add_argument("--fit", action=argparse.BooleanOptionalAction, default=ReflexConfig().fit,
                   help="the reflex with the fit (tectum.fit, the package default) or, with --no-fit, the footprint veto")
    p.add_argument("--reuse", metavar="JSON", default=None,
                   help="take the exhaustive search of a former run of the same split, seed and cell")
    p.add_argument("--mjx", action="store_true", help="also run every attempted trial in MJX (held_mjx)")
    p.add_argument("--agreement", metavar="JSON", default=None,
                   help="rerun a finished run's trials in native MuJoCo and MJX; write the agreement to --json")
    p.add_argument("--calibration", nargs="+", metavar="JSON", default=None,
                   help="print the calibration report (markdown) of finished runs; with --json also write it as JSON")
    a = p.parse_args(argv)
    if a.calibration:
        import json
        reps, text = {}, []
        for path in a.calibration:
            res = json.load(open(path))
            reps[path] = calibration(res)
            text.append(calibration_markdown(res, reps[path]))
        print("\n\n".join(text))
        if a.json != p.get_default("json"):
            _common.write_json(a.json, {"program": "bench.real --calibration", "reports": reps})
        return reps
    if a.agreement:
        import json
        _common.use_cache()
        out = agreement(json.load(open(a.agreement)), time_box=a.time_box, path=a.json)
        print(out["summary"])
        return out
    if a.modes and a.figure:
        import json
        figure(json.load(open(a.modes[0])), a.figure)
    if a.modes:
        import json
        text = "\n\n".join(failure_modes(json.load(open(path))) for path in a.modes)
        print(text)
        return text
    _common.use_cache()
    if "reflex" in a.methods:
        a.methods = ["reflex"] + [m for m in a.methods if m != "reflex"]
    rcfg, tcfg = ReflexConfig(fit=a.fit), TrialConfig()
    key = jax.random.PRNGKey(a.seed)
    names = so.names(a.split)
    order = np.random.default_rng(a.seed).permutation(len(names))[:a.n]
    result = {"program": "bench.real", "machine": _common.machine(), "split": a.split, "seed": a.seed,
              "cell_cm": a.cell, "engine": a.engine, "methods": a.methods, "n_requested": a.n,
              "reflex_config": "fit" if a.fit else "veto (fit=False)", "mjx": a.mjx,
              "definitions": {
                  "graspable": "exhaustive_on_shape finds a pose sound on the true shape (CONVENTIONS.md: fingers and "
                               "palm <= 6% covered, slot >= 20%, inner half >= 4%, hand on the retina)",
                  "held": "native MuJoCo trial success with the object's height and mass; not valid: not attempted",
                  "withheld_would_hold": "of objects where the reflex declined, the share whose command, forced, held",
                  "issued_fails": "of objects where the reflex issued a command, the share that failed in physics"},
              "skipped": [], "records": []}
    reuse = {}
    if a.reuse:
        import json
        old = json.load(open(a.reuse))
        if (old["split"], old["seed"], old.get("cell_cm", 1.0)) != (a.split, a.seed, a.cell):
            raise SystemExit(f"--reuse {a.reuse}: a run of {old['split']} seed {old['seed']}, not of this split and seed")
        reuse = {r["name"]: r["exhaustive_on_shape"] for r in old["records"]}
        result["reused_search_from"] = a.reuse
    prog = _common.Progress(len(order), a.split)
    t0 = time.perf_counter()
    for start in range(0, len(order), a.chunk):
        objs = []
        for i in order[start:start + a.chunk]:
            try:
                obj = so.load_object(a.split, names[i], a.seed, cell=a.cell)
            except ValueError as e:  # does not fit the retina with the hand round it
                result["skipped"].append({"name": names[i], "reason": str(e)})
                continue
            why = untriable(obj, tcfg)
            if why:  # in pieces, or a sliver the simulated world cannot model
                result["skipped"].append({"name": names[i], "reason": why})
                continue
            objs.append(obj)
        if objs:
            result["records"] += evaluate_chunk(objs, a.methods, jax.random.fold_in(key, start), rcfg, tcfg, a.engine, a.mjx, reuse)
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
