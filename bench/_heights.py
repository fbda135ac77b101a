"""``bench.success``'s height families (``tectum.sim.heights``): the height reflex, the darkness reflex and
an exhaustive search on the same scenes, judged in 3-D and in grasp trials with the true heights.

Methods:
  height      ``tectum.height.reflex_coverage`` on the scene's exact coverage (``heights.coverage``: what
              a depth camera's pixels give, ``sim.camera.coverage``); the hand descends to its ``z``.
  darkness    ``tectum.reflex`` on the scene's silhouette; the hand descends to the table
              (``TrialConfig.tip_clearance``), as in every 2-D trial.
  exhaustive  at each of the height reflex's slice heights, lowest first, ``bench.baselines.exhaustive``
              (every grid pose) on that slice's obstacle sheet (``tectum.height.coverage_slices``); the
              first pose that is also clear of the slice's grip sheet (``tectum.height.clear``) is
              taken, at that height: the best that the same sheets allow.
Per family and method: ``valid``; ``sound_3d`` (``tectum.sim.heights.sound`` on the true bodies, at the
command's z: the darkness reflex's is ``tip_clearance``); ``success`` (native or MJX trials with the true
heights, ``TrialConfig(supports=1)``); ``held_where_sound``: success over the scenes where the exhaustive
search found a grasp sound in 3-D. Targets (issue 12): held_where_sound >= 0.95 for the height reflex on
every family but ``flat``, ``flat`` declined >= 0.95, on ``stacked`` the height reflex's success >= the
darkness reflex's + 0.30.
"""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

import tectum
from bench import _common, baselines
from tectum import height as th
from tectum.sim import heights, trials

FAMILIES = tuple(heights.HEIGHT_FAMILIES)
METHODS = ("height", "darkness", "exhaustive")
# steps_descend 80 (0.32 s): from 15 cm down without lag. feet 6: a body rests on 6 of its hull's vertices,
# not 4; with 4, a block standing in a corner of a hexagonal support that the 4 feet cut off tipped the
# stack over (1 of 2 stacks of seed 61); with 6, 18 of 18 stacks stood (seeds 61, 70), and the tall family
# held 31/32 against 28/32 (lobed outlines turned on 4 feet; docs/measurements.md).
TRIAL_CONFIG = trials.TrialConfig(supports=1, steps_descend=80, feet=6)


def exhaustive_3d(coverage, config: th.HeightConfig = th.HeightConfig(), chunk: int = 4) -> tectum.HeightCommand:
    """The exhaustive search at the slice heights (module docstring), ``coverage [n, K, H, W]``."""
    cov = jnp.asarray(coverage, jnp.float32)
    grip, obstacle = th.coverage_slices(jnp.moveaxis(cov, 0, -1), config)
    n = cov.shape[0]
    out = None
    for z, g, o in zip(config.levels, grip, obstacle):
        g, o = jnp.moveaxis(g, -1, 0), jnp.moveaxis(o, -1, 0)
        cmd = baselines.exhaustive(o, config=config.reflex, chunk=chunk)
        ok = np.asarray(cmd.valid) & np.asarray(jax.vmap(lambda gg, oo, c: th.clear((gg, oo), c, config.reflex))(g, o, cmd))
        here = tectum.HeightCommand(*(np.asarray(getattr(cmd, f)) for f in ("x", "y", "theta", "width")),
                                    np.full(n, z, np.float32), np.asarray(cmd.strength), ok)
        if out is None:
            out = here
        else:
            take = ~out.valid & here.valid
            out = tectum.HeightCommand(*(np.where(take, b, a) for a, b in zip(out, here)))
    return out


def _sound(scenes, cmd, z=None):
    out = []
    for k, s in enumerate(scenes):
        c = jax.tree_util.tree_map(lambda v: np.asarray(v)[k], cmd)
        if z is not None:
            c = tectum.HeightCommand(c.x, c.y, c.theta, c.width, np.float32(z), c.strength, c.valid)
        out.append(heights.sound(s, c))
    return np.array(out)


def run(families, n, seed, engine, prog=None, on_family=None):
    """``{family: {method: {...}}}`` (module docstring); ``on_family(result)`` after each family."""
    result = {}
    tip = TRIAL_CONFIG.tip_clearance
    for fam in families:
        # Each family's scenes depend on the seed and the family, not on which families run with it.
        sc = heights.generate_heights(fam, n, seed=seed * 1000 + 500 + FAMILIES.index(fam))
        cov = np.stack([heights.coverage(s.bodies, shape=s.height.shape) for s in sc])
        retina = np.stack([s.retina for s in sc]).astype(np.float32)
        t0 = time.perf_counter()
        cmds = {"height": jax.tree_util.tree_map(np.asarray, th.reflex_coverage(cov))}
        t_h = time.perf_counter() - t0
        cmds["darkness"] = jax.tree_util.tree_map(np.asarray, tectum.reflex(retina))
        cmds["exhaustive"] = exhaustive_3d(cov)
        sound = {"height": _sound(sc, cmds["height"]), "darkness": _sound(sc, cmds["darkness"], z=tip),
                 "exhaustive": _sound(sc, cmds["exhaustive"])}
        objs = [[b.polygon for b in s.bodies] for s in sc]
        levels = [[(b.base, b.top) for b in s.bodies] for s in sc]
        rows = np.concatenate([np.stack([np.asarray(getattr(cmds[m], f), np.float64) for f in ("x", "y", "theta", "width")]
                                        + [np.asarray(cmds[m].z, np.float64) if m != "darkness" else np.full(n, tip)], 1)
                               for m in METHODS])
        valid = np.concatenate([np.asarray(cmds[m].valid, bool) for m in METHODS])
        rows[~valid] = np.nan  # declined: never attempted
        t0 = time.perf_counter()
        res = trials.grasp_trials(objs * len(METHODS), rows, TRIAL_CONFIG, engine=engine, levels=levels * len(METHODS))
        fam_out = {"n": n, "trial_seconds": time.perf_counter() - t0, "height_reflex_seconds_with_compile": t_h}
        exists = sound["exhaustive"]
        for i, m in enumerate(METHODS):
            s = slice(i * n, (i + 1) * n)
            ok = res.success[s]
            fam_out[m] = {"valid": float(np.mean(cmds[m].valid)), "sound_3d": float(np.mean(sound[m])),
                          "success": float(np.mean(ok)), "blocked": float(np.mean(res.blocked[s] & res.attempted[s])),
                          "held_where_sound": float(np.mean(ok[exists])) if exists.any() else None,
                          "sound_exists": float(np.mean(exists))}
        result[fam] = fam_out
        if on_family is not None:
            on_family(result)
        if prog is not None:
            prog.update(1, fam)
    return result


def targets(result):
    """The issue's Done-means checks on a ``run`` result (None where a family was not run)."""
    out = {}
    held = [result[f]["height"]["held_where_sound"] for f in result if f != "flat"]
    held = [h for h in held if h is not None]
    out["held_where_sound_min"] = min(held) if held else None
    out["held_where_sound_ok"] = None if not held else bool(min(held) >= 0.95)
    if "flat" in result:
        declined = 1 - result["flat"]["height"]["valid"]
        out["flat_declined"], out["flat_declined_ok"] = declined, bool(declined >= 0.95)
    if "stacked" in result:
        gain = result["stacked"]["height"]["success"] - result["stacked"]["darkness"]["success"]
        out["stacked_gain"], out["stacked_gain_ok"] = gain, bool(gain >= 0.30)
    return out


# Agreement (issue 12): the height reflex against the darkness reflex on standing prisms, and against itself
# fed a depth camera. "The same command": the tests' tolerances (tests/test_height.py, tests/test_camera.py).
SAME_POS, SAME_ANG, SAME_WIDTH = 0.5, np.radians(3.0), 0.25


def standing_prisms(n_per_family: int, seed: int):
    """Scenes of prisms standing on the table, every object 4-10 cm tall (as tall as the fingers or
    taller): ``n_per_family`` of each single graspable family of ``tectum.sim.scenes`` and of its two-
    and three-object families, heights drawn per object. ``(bodies, retina)`` per scene."""
    from tectum.sim import scenes
    rng = np.random.default_rng(seed)
    out = []
    for fam in tuple(scenes.GRASPABLE) + ("two", "three"):
        for sc in scenes.generate(fam, n_per_family, seed=seed):
            out.append(([heights.Body(p, 0.0, rng.uniform(4.0, 10.0)) for p in sc.polygons], sc.retina))
    return out


def same_command(a, b, pos=SAME_POS, ang=SAME_ANG, width=SAME_WIDTH, z=None) -> np.ndarray:
    """``[n]`` bool: the same validity, and the same (x, y, theta, width) (and ``z`` within ``z`` cm,
    if given) where valid."""
    ax, bx = (np.stack([np.asarray(getattr(c, f), np.float64) for f in ("x", "y", "theta", "width")], -1) for c in (a, b))
    dth = (ax[:, 2] - bx[:, 2] + np.pi) % (2 * np.pi) - np.pi
    close = (np.hypot(ax[:, 0] - bx[:, 0], ax[:, 1] - bx[:, 1]) < pos) & (np.abs(dth) < ang) & (np.abs(ax[:, 3] - bx[:, 3]) < width)
    if z is not None:
        close &= np.abs(np.asarray(a.z) - np.asarray(b.z)) < z
    av, bv = np.asarray(a.valid), np.asarray(b.valid)
    return (av == bv) & (close | ~av)


def prism_agreement(n_per_family: int, seed: int) -> dict:
    """The height reflex on the exact coverage (``heights.coverage``) and on the mean-height map against
    the darkness reflex's own command in the same mode: both with the fit (the default; both stand the
    palm off the object in the fit, ``tectum.fit.PALM_GAP``) and both with the footprint veto
    (``fit=False``)."""
    pairs = standing_prisms(n_per_family, seed)
    retina = np.stack([r for _, r in pairs]).astype(np.float32)
    cov = np.stack([heights.coverage(b) for b, _ in pairs])
    hm = np.stack([heights.height_map(b) for b, _ in pairs])
    out = {"n": len(pairs), "seed": seed, "n_per_family": n_per_family}
    for mode, fit in (("fit", True), ("veto", False)):
        cfg = th.HeightConfig(reflex=th.HeightConfig().reflex.replace(fit=fit))
        dark = tectum.reflex(retina, cfg.reflex)
        for k, h in (("coverage", th.reflex_coverage(cov, cfg)), ("height_map", tectum.reflex_height(hm, cfg))):
            same = same_command(dark, h)
            out[f"{k}_vs_darkness_{mode}"] = {"same": int(same.sum()), "rate": float(same.mean()),
                                              "misses": [int(i) for i in np.flatnonzero(~same)]}
            low = np.abs(np.asarray(h.z) - cfg.levels[0]) < 1e-3
            out[f"{k}_{mode}_lowest_slice"] = float(low[np.asarray(h.valid)].mean())
    return out


def camera_agreement(n_per_family: int, seed: int, families=heights.SOUND_FAMILIES, camera=None) -> dict:
    """The height reflex fed a noiseless depth camera (``tectum.sim.camera``) against itself fed the
    exact scene, on ``n_per_family`` scenes of each family (seed ``seed``): coverage from the camera's
    pixels against the bodies' exact coverage, and the camera's mean-height map against the exact
    height map. "The same command": validity, and within 1 cm, 10 degrees and 0.5 cm of ``z`` where
    valid (``tests/test_camera.py``); ``same_with_width`` also within 0.5 cm of width."""
    from tectum.sim import camera as cam
    camera = cam.Camera() if camera is None else camera
    sc = [s for f in families for s in heights.generate_heights(f, n_per_family, seed=seed)]
    t0 = time.perf_counter()
    depth = [cam.depth_image(s.bodies, camera) for s in sc]
    seconds = time.perf_counter() - t0
    shape = sc[0].height.shape
    inputs = {"coverage": (np.stack([heights.coverage(s.bodies, shape=shape) for s in sc]),
                           np.stack([cam.coverage(d, camera, None, shape) for d in depth]), th.reflex_coverage),
              "height_map": (np.stack([s.height for s in sc]),
                             np.stack([cam.height_map(d, camera, shape) for d in depth]), tectum.reflex_height)}
    out = {"n": len(sc), "seed": seed, "families": list(families), "render_seconds": seconds}
    for k, (exact, seen, fn) in inputs.items():
        e, g = fn(exact), fn(seen)
        same = same_command(e, g, pos=1.0, ang=np.radians(10), width=np.inf, z=0.5)
        snd = _sound(sc, g)
        out[k] = {"same": int(same.sum()), "rate": float(same.mean()), "misses": [int(i) for i in np.flatnonzero(~same)],
                  "same_with_width": int(same_command(e, g, pos=1.0, ang=np.radians(10), width=0.5, z=0.5).sum()),
                  "same_decision": int(np.sum(np.asarray(e.valid) == np.asarray(g.valid))),
                  "camera_valid": int(np.sum(g.valid)), "camera_sound": int(snd.sum()),
                  "exact_sound": int(_sound(sc, e).sum())}
    return out
