"""Grasp trials: place the hand, lower it, close, lift, hold; in MuJoCo MJX (batched) or native MuJoCo.

Protocol (``TrialConfig``, dt 4 ms, 200 steps = 0.8 s): the hand starts with its fingertips
``start_clearance`` above the objects' tops at ``(x, y, theta)`` with the fingers ``width`` apart;
descends to ``tip_clearance`` above the table; closes with force-limited fingers; lifts ``lift_height``;
holds. ``success``: the command was attempted, the simulation stable, some object ended at least
``success_lift`` above where it started, and the fingers did not close on nothing (gap > ``min_gap``).

The staged API (as brax's ``pipeline.init`` / ``step``): ``prepare(objects, commands, config)`` checks
the batch and builds a ``TrialSetup`` (one model per attempted trial, initial states, controls; a
declined or malformed command is never attempted), ``run(setup, engine)`` steps it (``RawTrials``),
``outcome(setup, raw)`` scores it (``TrialResult``); ``grasp_trials`` is those three calls. The
renderer (``tectum.sim.render``) and the benchmarks call these, nothing private.

One compiled program per (config, batch size): every model has the same topology (``sim.world``) and
the scene enters only through batched model fields (``_BATCHED``), per trial inside
``jax.lax.map(..., batch_size=config.map_batch)``, the batch padded to whole chunks. Chunks of 32 and
never a remainder chunk: on the CPU, two batched Cholesky calls of the Newton solver running at once
deadlock XLA's intra-op pool (docs/measurements.md tells how it was found).

Fixed sizes. Newton, 4 iterations and 6 line-search steps (fewer gave NaNs and poor agreement with
native); pyramidal cones; implicitfast with joint damping so dt = 4 ms stays stable. Contacts:
feet-table (12 sphere-plane contacts, cheap) and hand-object boxes (box-box, 4 contacts a pair);
``max_geom_pairs`` (8: fingers and palm on up to 8 boxes) keeps the nearest hand-box pairs by bounding
sphere, so the box-box budget is ``4 * max_geom_pairs`` contacts whatever the scene. A trial in which
more hand-box pairs than that come within 1 mm at some step (``overflow``) is stepped again with
``retry_geom_pairs`` (24: every pair of the hand with one object's boxes; ``retry``, called by ``run``),
and only an overflow of that budget makes a trial unstable: on curved objects a sound grasp can bring
more than 8 pairs near, and those trials were all counted failures where native MuJoCo held them
(docs/measurements.md). ``_dropped`` replays MJX's own cull, for diagnosis only (it culls touching
pairs on curved objects, yet those trials lift like native's). On a GPU the same call runs there;
``impl="warp"`` would replace the fixed-size contact list with ``naconmax``/``njmax`` budgets.

Native MuJoCo (``engine="native"``) is the referee: the same models, compiled per scene with ``MjSpec``
(editing ``geom_size`` in place loses contacts), stepped by ``mujoco.rollout``; it has no contact
budget (box-box up to 8 contacts), and a reset after divergence (time jumps back) is unstable.
Measurements (success per family, MJX-native agreement, trials/s): docs/measurements.md.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import world
from ._quiet import import_mjx
from .scenes import polygon_distance
from tectum.hand import HAND, Hand, HandDimensions
from tectum.raster import check_polygon, polygon_area
from tectum.shard import global_batch, local_rows

mjx = import_mjx()

__all__ = ["TrialConfig", "TrialResult", "TrialSetup", "RawTrials", "prepare", "run", "outcome", "grasp_trials",
           "mjx_program", "retry", "MIN_OBJECT_SIZE", "MIN_OBJECT_AREA"]

MIN_OBJECT_SIZE = 0.2  # cm: the thinnest object side the world models (a foot is 0.2 cm in radius)
MIN_OBJECT_AREA = 0.04  # cm^2

_BATCHED = ("body_inertia", "body_invweight0", "body_iquat", "body_mass", "body_pos", "body_subtreemass",
            "dof_M0", "dof_invweight0", "geom_aabb", "geom_pos", "geom_quat", "geom_rbound", "geom_size",
            "qpos0", "qpos_spring")


@dataclasses.dataclass(frozen=True)
class TrialConfig(HandDimensions):
    """The world and the protocol; hashable, every field static (it keys the compiled program).

    Lengths in cm, forces in N, masses in kg, times in s unless stated.
    """
    height: float = 3.0  # object prisms' height (issue 3)
    density: float = 0.7  # g/cm^3, wood: a 16 x 4 bar weighs 134 g
    object_friction: float = 0.5  # object feet and boxes, MuJoCo's default-like sliding friction
    table_friction: float = 0.5  # so objects slide a little when pushed rather than tip
    finger_friction: float = 1.0  # rubber pads; contact friction is the larger of the two
    hand: Hand = HAND  # paper Fig. 1 (w, l, fw) and the fingers' depth below the palm: 4 cm, taller
    # than objects, so the whole side of an object is gripped
    finger_mass: float = 0.05  # light fingers, so closing does not knock objects away
    palm_mass: float = 0.5  # with gravity compensation the servos only fight contacts
    palm_kp: float = 2000.0  # N/m: 5 N of contact moves the palm 2.5 mm
    palm_damping: float = 50.0  # N s/m: near-critical for the palm's 0.6 kg at palm_kp
    finger_kp: float = 2000.0  # N/m: saturates at grip_force 5 mm from the target
    finger_damping: float = 40.0  # N s/m: fingers close at grip_force / damping = 25 cm/s
    grip_force: float = 10.0  # per finger, a small electric gripper's: it must hold torque, not only
    # weight: a 250 g blob held by its lobe 11 cm from its centroid needs ~0.25 N m about the closing
    # axis; at 5 N the blob pivoted on its far edge and dragged (rise 4.3-4.9 cm, tilt 40 deg); at 10 N
    # it comes off the table tilting 15-20 deg (at 20 N not much better: soft-contact creep)
    press_force: float = 20.0  # the z servo's limit: a palm on an object stops, it does not crush
    max_objects: int = 3  # object slots in every model (the "three" family)
    boxes_per_object: int = 8  # 2-4% area error on curved shapes (sim.world.object_boxes)
    feet: int = 4  # support points per object: a rectangle's corners
    dt: float = 0.004  # the largest step that stayed stable (docs/measurements.md)
    iterations: int = 4  # Newton iterations (docs/measurements.md: fewer gave NaNs)
    ls_iterations: int = 6  # line-search iterations (docs/measurements.md)
    max_geom_pairs: int = 8  # hand-box pairs solved per step: fingers and palm on up to 8 boxes
    retry_geom_pairs: int = 24  # MJX trials that overflowed max_geom_pairs are stepped again with this many
    # (every pair of the hand's 3 geoms with one object's 8 boxes); 0, or not above max_geom_pairs: never
    retry_batch: int = 8  # trials per vmap chunk of that second pass (at most map_batch)
    start_clearance: float = 1.0  # fingertips start this far above the tallest object top
    tip_clearance: float = 0.3  # fingertips stop this far above the table (table contacts are off)
    lift_height: float = 10.0  # issue 3
    success_lift: float = 5.0  # issue 3
    min_gap: float = 0.2  # a closed hand with less than this between its fingers holds nothing
    blocked_margin: float = 0.5  # fingertips this far above their goal after descending: blocked
    table_size: float = 50.0  # the retina's patch of table; objects must lie on it
    steps_descend: int = 40  # 0.16 s to lower 4.3 cm
    steps_settle: int = 10  # 0.04 s for the palm servo to reach its target
    steps_close: int = 40  # 0.16 s: fingers cross 2.5 cm at 25 cm/s and squeeze
    steps_lift: int = 80  # 0.32 s: 10 cm at 31 cm/s, slow enough that the grip is quasi-static
    steps_hold: int = 30  # 0.12 s: a slipping object shows it
    map_batch: int = 32  # trials per vmap chunk; whole chunks only (module docstring: the deadlock)
    supports: int = 0  # object slots (1 .. supports) that may rest on the slot before them (sim.world: stacks)

    def __post_init__(self):
        if not isinstance(self.hand, Hand):
            raise TypeError(f"TrialConfig.hand is a tectum.hand.Hand, got {type(self.hand).__name__}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "hand":
                continue
            if f.type in ("int", int):
                least = 0 if f.name in _MAY_BE_ZERO else 1
                if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < least:
                    raise ValueError(f"TrialConfig.{f.name} is a count >= {least}, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
                raise ValueError(f"TrialConfig.{f.name} must be a finite number, got {v!r}")
            if v < 0 or (v == 0 and f.name not in _MAY_BE_ZERO):
                raise ValueError(f"TrialConfig.{f.name} must be {'>= 0' if f.name in _MAY_BE_ZERO else '> 0'}, got {v!r}")

    @property
    def n_steps(self) -> int:
        return self.steps_descend + self.steps_settle + self.steps_close + self.steps_lift + self.steps_hold

    def replace(self, **changes) -> "TrialConfig":
        return dataclasses.replace(self, **changes)


_MAY_BE_ZERO = ("object_friction", "table_friction", "finger_friction", "palm_damping", "finger_damping",
                 "start_clearance", "tip_clearance", "min_gap", "blocked_margin", "supports", "retry_geom_pairs")


class TrialResult(NamedTuple):
    """Per-trial outcomes, leaves ``[n]`` (``object_pose`` ``[n, 7]``).

    success: well-formed command, stable simulation, an object lifted >= success_lift, fingers not shut.
    lift: the most-lifted object's rise, cm.
    stable: finite state throughout and (MJX) within the contact budget / (native) never reset.
    attempted: the command was finite, ``0 < width <= max_opening`` and (for a GraspCommand) valid;
      other trials are never simulated (``prepare``): success False, lift 0, stable, the object at rest.
    held: index of the most-lifted object in the trial's list.
    object_pose: that object's final (x, y, z) in cm and quaternion (w, x, y, z).
    gap: final gap between the fingers' inner faces, cm.
    blocked: the descent stopped ``blocked_margin`` or more above its goal (the hand landed on something).
    overflow: (MJX) more hand-box pairs came within 1 mm than the budget at some step: ``max_geom_pairs``,
      or ``retry_geom_pairs`` where the trial was stepped again (``retried``).
    finite: the state stayed finite.
    retried: (MJX) the trial overflowed ``max_geom_pairs`` and was stepped again with ``retry_geom_pairs``
      (its outcome is that second pass's).
    """
    success: np.ndarray
    lift: np.ndarray
    stable: np.ndarray
    attempted: np.ndarray
    held: np.ndarray
    object_pose: np.ndarray
    gap: np.ndarray
    blocked: np.ndarray
    overflow: np.ndarray
    finite: np.ndarray
    retried: np.ndarray


# --- inputs -----------------------------------------------------------------------------------------

def _inside(outer, points):
    """Every point of ``points [m, 2]`` inside (or on) the simple polygon ``outer`` (winding number)."""
    a, b = outer, np.roll(outer, -1, 0)
    u, v = a[None] - points[:, None], b[None] - points[:, None]  # [m, k, 2]
    ang = np.arctan2(u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0], np.einsum("pkd,pkd->pk", u, v))
    return bool(np.all(np.abs(ang.sum(1)) > np.pi))


def _per_object(values, objects, name, width=None):
    """``(n, v, polys)`` per trial: ``values[n]`` as float64 ``[m]`` (or ``[m, width]``), one row per
    object of ``objects[n]``; ``ValueError`` naming ``name`` where a count does not match."""
    if len(values) != len(objects):
        raise ValueError(f"{len(values)} entries of {name} for {len(objects)} trials")
    for n, (v, polys) in enumerate(zip(values, objects)):
        v = np.asarray(v, np.float64).reshape((-1,) if width is None else (-1, width))
        if len(v) != len(polys):
            raise ValueError(f"trial {n}: {len(v)} {name} for {len(polys)} objects")
        yield n, v, polys


def _check_levels(levels, objects, cfg):
    """Validated ``(base, top)`` cm per object per trial (default ``(0, cfg.height)``); a body with
    ``base > 0`` must rest on the object before it (its top at that base, its polygon inside that
    one) within the config's ``supports``."""
    if levels is None:
        return None
    out = []
    for n, lv, polys in _per_object(levels, objects, "levels", 2):
        if not np.all(np.isfinite(lv)) or np.any(lv[:, 0] < 0) or np.any(lv[:, 1] <= lv[:, 0]):
            raise ValueError(f"trial {n}: levels are (base, top) with 0 <= base < top, got {lv.tolist()}")
        for i in np.flatnonzero(lv[:, 0] > 0):
            if not (1 <= i <= cfg.supports and abs(lv[i - 1, 1] - lv[i, 0]) < 1e-6 and _inside(polys[i - 1], polys[i])):
                raise ValueError(f"trial {n}: object {i} starts {lv[i, 0]:.3g} cm up but does not rest on object "
                                 f"{i - 1} (its top there, its polygon inside; config.supports={cfg.supports})")
        out.append(lv)
    return out


def _check_masses(masses, objects):
    """Validated kg per object per trial (None: every prism of ``config.density``)."""
    if masses is None:
        return None
    out = []
    for n, ms, _ in _per_object(masses, objects, "masses"):
        if not np.all(np.isfinite(ms)) or np.any(ms <= 0):
            raise ValueError(f"trial {n}: masses are positive kg, got {ms.tolist()}")
        out.append(ms)
    return out


def _check_objects(objects, cfg, stacked=None):
    """Validated polygons per trial, or ``ValueError`` naming the trial. ``stacked(n, i, j)``: objects
    ``i`` and ``j`` of trial ``n`` may overlap (one rests on the other)."""
    if isinstance(objects, np.ndarray) or not hasattr(objects, "__len__"):
        raise TypeError("objects is a sequence with one entry per trial: a list of polygons [m, 2] (cm)")
    if len(objects) == 0:
        raise ValueError("no trials: objects is empty (one entry, a list of polygons, per trial)")
    checked = []
    for n, polys in enumerate(objects):
        if isinstance(polys, np.ndarray) and polys.ndim == 2:
            polys = [polys]
        if not 1 <= len(polys) <= cfg.max_objects:
            raise ValueError(f"trial {n}: {len(polys)} objects, expected 1 to {cfg.max_objects}")
        try:
            polys = [check_polygon(p) for p in polys]
        except ValueError as e:
            raise ValueError(f"trial {n}: {e}") from None
        for p in polys:
            if p.min() < 0 or p.max() > cfg.table_size:
                raise ValueError(f"trial {n}: object off the table's [0, {cfg.table_size}] cm patch")
            span = p.max(0) - p.min(0)
            if abs(polygon_area(p)) < MIN_OBJECT_AREA or span.min() < MIN_OBJECT_SIZE:
                raise ValueError(f"trial {n}: object of {span[0]:.3g} x {span[1]:.3g} cm, area "
                                 f"{abs(polygon_area(p)):.3g} cm^2: below the {MIN_OBJECT_SIZE} cm / "
                                 f"{MIN_OBJECT_AREA} cm^2 the simulated world resolves")
        for i, p in enumerate(polys):
            for j, q in enumerate(polys[i + 1:], i + 1):
                if polygon_distance(p, q) <= 0 and not (stacked is not None and stacked(n, i, j)):
                    raise ValueError(f"trial {n}: objects overlap")
        checked.append(polys)
    return checked


def _commands(commands, n, cfg):
    """``(cmd [n, 4] float64, attempted [n] bool, z [n] or None)``: attempted rows are valid (for a
    ``GraspCommand``), finite and ``0 < width <= max_opening``; ``z``, the fingertips' grasp height
    (cm), from a ``tectum.HeightCommand`` or a fifth column, finite and >= 0 where attempted."""
    valid = np.ones(n, bool)
    z = None
    if hasattr(commands, "z"):
        z = np.asarray(commands.z, np.float64).reshape(-1)
    elif not hasattr(commands, "theta") and np.ndim(commands) == 2 and np.shape(commands)[1] == 5:
        commands = np.asarray(commands, np.float64)
        commands, z = commands[:, :4], commands[:, 4]
    if hasattr(commands, "theta"):
        if hasattr(commands, "valid"):
            v = np.asarray(commands.valid, bool).reshape(-1)
            if v.shape != (n,):
                raise ValueError(f"{v.shape[0]} commands for {n} trials (objects): one command per trial")
            valid = v
        commands = np.stack([np.asarray(getattr(commands, k), np.float64).reshape(-1)
                             for k in ("x", "y", "theta", "width")], 1)
    cmd = np.asarray(commands, np.float64)
    if cmd.ndim == 2 and cmd.shape[1] == 4 and cmd.shape[0] != n:
        raise ValueError(f"{cmd.shape[0]} commands for {n} trials (objects): one command per trial")
    if cmd.shape != (n, 4):
        raise ValueError(f"commands must be [{n}, 4] (x, y, theta, width), got {cmd.shape}")
    ok = valid & np.all(np.isfinite(cmd), 1) & (cmd[:, 3] > 0) & (cmd[:, 3] <= cfg.max_opening + 1e-6)
    if z is not None:
        if z.shape != (n,):
            raise ValueError(f"{z.shape[0]} grasp heights for {n} trials")
        ok &= np.isfinite(z) & (z >= 0)
    return cmd, ok, z


def _z_start(cfg, top=None):
    """Fingertip height (cm) where the hand starts: ``start_clearance`` above the tallest top."""
    return (cfg.height if top is None else top) + cfg.start_clearance


def _initial_qpos(model, cmd, cfg, z_start):
    """``[nq]``: the hand at the command above the objects, objects where the model put them."""
    q = model.qpos0.copy()
    x, y, theta, width = cmd
    q[:6] = [x * world.CM, y * world.CM, z_start * world.CM, theta, width / 2 * world.CM,
             width / 2 * world.CM]
    return q


def _controls(cmd, cfg, z_start, z_grip=None):
    """``[n_steps, 6]`` servo targets (SI): descend (to fingertips at ``z_grip``, default
    ``tip_clearance``, never below it), settle, close, lift, hold."""
    x, y, theta, width = cmd
    z0, z1 = z_start, cfg.tip_clearance if z_grip is None else max(float(z_grip), cfg.tip_clearance)
    z = np.concatenate([np.linspace(z0, z1, cfg.steps_descend), np.full(cfg.steps_settle + cfg.steps_close, z1),
                        np.linspace(z1, z1 + cfg.lift_height, cfg.steps_lift), np.full(cfg.steps_hold, z1 + cfg.lift_height)])
    open_steps = cfg.steps_descend + cfg.steps_settle
    finger = np.where(np.arange(cfg.n_steps) < open_steps, width / 2, 0.0)
    c = np.zeros((cfg.n_steps, 6))
    c[:, 0], c[:, 1], c[:, 2], c[:, 3] = x * world.CM, y * world.CM, z * world.CM, theta
    c[:, 4] = c[:, 5] = finger * world.CM
    return c


def _build_one(job):
    """The model of one trial, its objects' boxes cut along the grip angle ``theta``."""
    polys, cfg, theta, levels, masses = job
    m = world.build(polys, cfg, theta, levels, masses)
    m.geom_sameframe[:] = 0  # keep this trace-time flag equal across scenes; it only saves work
    return m


def _build(objects, thetas, cfg, workers=1, levels=None, masses=None):
    """One model per trial; ``workers > 1`` builds them in that many spawned processes (~80 ms a scene)."""
    levels = [None] * len(objects) if levels is None else levels
    masses = [None] * len(objects) if masses is None else masses
    jobs = [(polys, cfg, float(t), lv, ms) for polys, t, lv, ms in zip(objects, thetas, levels, masses)]
    if workers > 1 and len(jobs) > 8:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:  # no fork of a process whose JAX is up
            return pool.map(_build_one, jobs, chunksize=16)
    return [_build_one(j) for j in jobs]


# --- the staged API: prepare -> run -> outcome ------------------------------------------------------

class TrialSetup(NamedTuple):
    """Everything a batch of trials needs before it is stepped (``prepare``).

    objects: the ``n`` trials' checked polygons (cm).
    commands: ``[n, 4]`` float64 ``(x, y, theta, width)`` as given.
    attempted: ``[n]`` bool: the command is valid, finite and ``0 < width <= max_opening``. Only these
      trials are simulated; the others are never attempted and never succeed.
    index: ``[m]`` the attempted trials' positions in the batch.
    models: ``m`` ``MjModel`` (one per attempted trial, its objects' boxes cut along its grip).
    qpos: ``[m, nq]`` initial states (SI); ctrl: ``[m, n_steps, 6]`` servo targets (SI).
    config: the ``TrialConfig``.
    """
    objects: list
    commands: np.ndarray
    attempted: np.ndarray
    index: np.ndarray
    models: list
    qpos: np.ndarray
    ctrl: np.ndarray
    config: TrialConfig
    grasp_z: np.ndarray | None = None  # [n] the fingertips' goal height (cm), from a command's z
    levels: list | None = None  # per trial [k, 2] (base, top) cm per object, as checked; None: (0, config.height)


class RawTrials(NamedTuple):
    """What stepping returns (``run``), leaves ``[m]`` over ``TrialSetup.index`` (an MJX program's
    outputs may be padded beyond ``m``; ``outcome`` reads the first ``m``).

    qpos: final state ``[m, nq]`` (SI). finite: the state stayed finite (native: and never reset).
    overflow: (MJX) the contact budget was exceeded at some step. z_close: palm z (m) when the fingers
    start closing. retried: (MJX) stepped again with ``retry_geom_pairs`` (``run``); None: no trial was.
    """
    qpos: np.ndarray
    finite: np.ndarray
    overflow: np.ndarray
    z_close: np.ndarray
    retried: np.ndarray | None = None


def prepare(objects, commands, config: TrialConfig = TrialConfig(), workers: int = 1, levels=None,
            masses=None) -> TrialSetup:
    """Check a batch of trials and build what stepping needs.

    Args:
      objects: sequence of length ``n >= 1``; entry ``k`` is a list of CCW simple polygons ``[m, 2]``
        (retina units = cm on the table, at most ``config.max_objects``, not overlapping, on the
        table's patch).
      commands: ``[n, 4]`` rows ``(x, y, theta, width)`` (cm, radians) or a ``tectum.GraspCommand`` with
        leaves ``[n]``: one command per trial. With a grasp height (``[n, 5]`` rows ending in ``z``, or
        a ``tectum.HeightCommand``) the fingertips descend to ``z`` cm (never below
        ``tip_clearance``) instead of to ``tip_clearance``.
      config: ``TrialConfig``.
      workers: processes that build the models (1: in this process).
      levels: per trial, ``(base, top)`` cm per object (default ``(0, config.height)`` each): prisms
        of their own heights; an object with ``base > 0`` rests on the object before it (its polygon
        inside that one's, ``config.supports`` >= its index). The hand starts above the tallest top.
      masses: per trial, kg per object (default: ``config.density`` times each prism's volume). With
        ``levels``, objects of their own heights and masses (real objects, ``sim.objects``) share one
        config and so one compiled MJX program: heights and masses enter only batched model fields.
    Returns:
      ``TrialSetup``; a declined command (``valid=False``), a non-finite one or one whose width is
      outside ``(0, max_opening]`` is not attempted: no model, never simulated.
    Raises:
      ValueError: no trials, malformed, clockwise, self-intersecting, overlapping, off-table or
        too small objects, a command count that is not the trial count.
    """
    cfg = config
    raw_levels = None if levels is None else [np.asarray(lv, np.float64).reshape(-1, 2) for lv in levels]
    stacked = None if raw_levels is None else (lambda n, i, j: n < len(raw_levels) and j < len(raw_levels[n]) and raw_levels[n][j, 0] > 0)
    objects = _check_objects(objects, cfg, stacked)
    levels = _check_levels(levels, objects, cfg)
    masses = _check_masses(masses, objects)
    cmd, attempted, z = _commands(commands, len(objects), cfg)
    index = np.flatnonzero(attempted)
    models = _build([objects[i] for i in index], cmd[index, 2], cfg, workers,
                    None if levels is None else [levels[i] for i in index],
                    None if masses is None else [masses[i] for i in index])
    start = [_z_start(cfg, None if levels is None else levels[i][:, 1].max()) for i in index]
    nq = models[0].nq if models else 0
    qpos = (np.stack([_initial_qpos(m, cmd[i], cfg, z0) for m, i, z0 in zip(models, index, start)]) if models
            else np.zeros((0, nq)))
    ctrl = (np.stack([_controls(cmd[i], cfg, z0, None if z is None else z[i]) for i, z0 in zip(index, start)])
            if models else np.zeros((0, cfg.n_steps, len(world.HAND_JOINTS))))
    return TrialSetup(objects, cmd, attempted, index, models, qpos, ctrl, cfg, z, levels)


def run(setup: TrialSetup, engine: str = "mjx", threads: int = 2, devices=None, batch: int | None = None) -> RawTrials:
    """Step every attempted trial of ``setup``.

    Args:
      engine: ``"mjx"`` (one compiled batch; ``mjx_program``) or ``"native"`` (C MuJoCo,
        ``mujoco.rollout`` on ``threads`` threads).
      devices: for MJX, shard the batch over these devices (default: one device, unsharded). With
        several processes (``jax.distributed``) and ``devices=jax.devices()``, every process calls
        ``run`` together with its own ``setup`` (at least one attempted trial each) and gets back its
        own trials' outputs (``mjx_program``).
      batch: for MJX, pad the stepped batch to at least this many trials, so that batches with
        different numbers of declined commands share one compiled shape.
    Returns:
      ``RawTrials`` of numpy arrays ``[m]``.
    """
    if engine not in ("mjx", "native"):
        raise ValueError(f"engine must be 'mjx' or 'native', got {engine!r}")
    m = len(setup.index)
    if m == 0:
        return RawTrials(np.zeros((0, 0)), np.zeros(0, bool), np.zeros(0, bool), np.zeros(0))
    if engine == "native":
        return _run_native(setup.models, setup.qpos, setup.ctrl, setup.config, threads)
    program, args = mjx_program(setup, devices, batch)
    return retry(setup, RawTrials(*local_rows(tuple(program(*args)), m)), devices)


def retry(setup: TrialSetup, raw: RawTrials, devices=None) -> RawTrials:
    """``raw`` (its first ``len(setup.index)`` rows) with the trials that overflowed ``max_geom_pairs``
    stepped again with ``retry_geom_pairs`` hand-box pairs, in chunks of ``retry_batch`` (a second
    compiled program), and marked ``retried``. Why: MJX keeps the ``max_geom_pairs`` pairs nearest by
    bounding sphere, and a trial with more pairs near than that may have lost a contact, so its outcome
    is not physics'; on curved objects a sound grasp can bring more than 8 pairs near, and such trials
    were counted unstable where native MuJoCo held them (docs/measurements.md). When ``devices`` span
    several processes, each process steps its own overflowed trials on its own devices among them (a
    program of one process: the processes' overflows differ, so the pass cannot be collective)."""
    cfg, m = setup.config, len(setup.index)
    raw = RawTrials(*(np.asarray(v)[:m] for v in raw[:4]))  # a program's outputs may be padded beyond m
    over = np.flatnonzero(raw.overflow)
    if cfg.retry_geom_pairs <= cfg.max_geom_pairs or over.size == 0:
        return raw
    if devices is not None:
        devices = [d for d in devices if d.process_index == jax.process_index()] or None
    again = cfg.replace(max_geom_pairs=cfg.retry_geom_pairs, retry_geom_pairs=0,
                        map_batch=min(cfg.map_batch, cfg.retry_batch))
    sub = setup._replace(index=setup.index[over], models=[setup.models[i] for i in over], qpos=setup.qpos[over],
                         ctrl=setup.ctrl[over], config=again)
    program, args = mjx_program(sub, devices)
    second = local_rows(tuple(program(*args)), over.size)
    merged = [np.array(v) for v in raw[:4]]
    for full, part in zip(merged, second):
        full[over] = np.asarray(part)
    retried = np.zeros(m, bool)
    retried[over] = True
    return RawTrials(*merged, retried=retried)


def outcome(setup: TrialSetup, raw: RawTrials) -> TrialResult:
    """The ``TrialResult`` of every trial of ``setup`` from the attempted ones' ``raw`` outputs; a trial
    not attempted has ``success=False``, ``lift=0``, ``stable=True`` and its first object's start pose."""
    cfg, n, m = setup.config, len(setup.objects), len(setup.index)
    retried = np.zeros(m, bool) if raw.retried is None else np.asarray(raw.retried)[:m]
    raw = [np.asarray(v)[:m] for v in raw[:4]]
    out = _not_attempted(setup)
    if m == 0:
        return out
    goal = None if setup.grasp_z is None else setup.grasp_z[setup.index]
    res = _outcome([setup.objects[i] for i in setup.index], setup.qpos, *raw, retried, cfg, goal)
    merged = {}
    for f in TrialResult._fields:
        full = np.array(getattr(out, f))
        full[setup.index] = getattr(res, f)
        merged[f] = full
    return TrialResult(**merged)


def grasp_trials(objects, commands, config: TrialConfig = TrialConfig(), engine: str = "mjx", *,
                 threads: int = 2, devices=None, workers: int = 1, batch: int | None = None,
                 levels=None, masses=None) -> TrialResult:
    """Run one grasp trial per (objects, command): ``outcome(setup, run(setup, engine))`` with
    ``setup = prepare(objects, commands, config)``.

    Args:
      objects, commands, config, workers, levels, masses: as ``prepare``.
      engine, threads, devices, batch: as ``run``.
    Returns:
      ``TrialResult`` of numpy arrays ``[n]``.
    Raises:
      ValueError: as ``prepare``; an unknown engine. Declined, non-finite or out-of-range commands do
        not raise: those trials have ``attempted=False`` and never succeed.
    """
    if engine not in ("mjx", "native"):
        raise ValueError(f"engine must be 'mjx' or 'native', got {engine!r}")
    setup = prepare(objects, commands, config, workers, levels, masses)
    return outcome(setup, run(setup, engine, threads=threads, devices=devices, batch=batch))


# --- MJX ---------------------------------------------------------------------------------------------

def _hand_box_pairs(model, cfg):
    """Geom ids ``[p, 2]`` of every hand-geom / object-box pair (the box-box collision group)."""
    hand = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in ("palm", "left", "right")]
    boxes = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"obj{i}_box{k}")
             for i in range(cfg.max_objects) for k in range(cfg.boxes_per_object)]
    return np.array([(h, b) for h in hand for b in boxes])


_NEAR = 0.001  # m: boxes closer than this count as near for the contact budget
_TOUCH = 1e-4  # m: boxes closer than this count as touching (MJX makes a contact below distance 0)


def _gap(m, d, pairs):
    """``[p]`` m: the largest separation of each pair's boxes along the 15 axes of the separating axis
    test for two oriented boxes (positive: apart by at least that much; <= 0: overlapping)."""
    a, b = pairs[:, 0], pairs[:, 1]
    ra, rb = d.geom_xmat[a], d.geom_xmat[b]  # columns are the boxes' axes
    ha, hb = m.geom_size[a], m.geom_size[b]
    t = d.geom_xpos[b] - d.geom_xpos[a]
    ax_a, ax_b = jnp.swapaxes(ra, 1, 2), jnp.swapaxes(rb, 1, 2)  # [p, 3 axes, 3]
    cross = jnp.cross(ax_a[:, :, None], ax_b[:, None, :]).reshape(-1, 9, 3)
    axes = jnp.concatenate([ax_a, ax_b, cross], 1)  # [p, 15, 3]
    reach_a = jnp.sum(jnp.abs(jnp.einsum("pkx,pix->pki", axes, ax_a)) * ha[:, None], -1)
    reach_b = jnp.sum(jnp.abs(jnp.einsum("pkx,pix->pki", axes, ax_b)) * hb[:, None], -1)
    apart = jnp.abs(jnp.einsum("pkx,px->pk", axes, t))
    norm = jnp.linalg.norm(axes, axis=-1)  # parallel edges give a null cross axis: skipped
    sep = jnp.where(norm > 1e-6, (apart - reach_a - reach_b) / jnp.maximum(norm, 1e-6), -jnp.inf)
    return jnp.max(sep, 1)


def _maybe_touching(m, d, pairs, margin=_NEAR):
    """``[p]`` bool: the pair's boxes are within ``margin`` of each other (``_gap``)."""
    return _gap(m, d, pairs) <= margin


def _dropped(m, d, pairs, k, touching):
    """bool: MJX's ``max_geom_pairs`` cull (``mjx._src.collision_driver.collision``: the ``k`` pairs of
    the box-box group nearest by bounding sphere, ``geom_rbound``) left out a pair that touches
    (``touching [p]``), so a contact was lost this step. ``pairs`` is that whole group (the hand-box
    pairs: nothing else is box-box here). For diagnosis (the module docstring), not run in trials."""
    if pairs.shape[0] <= k:
        return jnp.array(False)
    dist = jnp.linalg.norm(d.geom_xpos[pairs[:, 1]] - d.geom_xpos[pairs[:, 0]], axis=-1) - (
        m.geom_rbound[pairs[:, 0]] + m.geom_rbound[pairs[:, 1]])
    _, idx = jax.lax.top_k(-dist, k)
    kept = jnp.zeros(pairs.shape[0], bool).at[idx].set(True)
    return jnp.any(touching & ~kept)


def _mjx_trial(base, pairs, cfg, fields, qpos, ctrl):
    """One trial: final qpos ``[nq]``, finite, overflow, palm z after descending (m)."""
    m = base.tree_replace(fields)
    d = mjx.make_data(m).replace(qpos=qpos, ctrl=ctrl[0])
    d = mjx.forward(m, d)
    close_at = cfg.steps_descend + cfg.steps_settle

    def step(carry, inp):
        d, finite, overflow, z_close = carry
        t, u = inp
        d = mjx.step(m, d.replace(ctrl=u))
        finite = finite & jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        gap = _gap(m, d, pairs)
        overflow = overflow | (jnp.sum(gap <= _NEAR) > cfg.max_geom_pairs)
        z_close = jnp.where(t == close_at - 1, d.qpos[2], z_close)
        return (d, finite, overflow, z_close), None

    init = (d, jnp.array(True), jnp.array(False), jnp.array(0.0, qpos.dtype))
    (d, finite, overflow, z_close), _ = jax.lax.scan(step, init, (jnp.arange(cfg.n_steps), ctrl))
    return d.qpos, finite, overflow, z_close


@functools.lru_cache(maxsize=None)
def _single_threaded_lapack():
    """Make the OpenBLAS behind jaxlib's CPU LAPACK (scipy's, through ``scipy.linalg.cython_lapack``)
    single-threaded. The Newton solver's Cholesky runs there; its thread pool, called from XLA's own
    worker threads, is where the batched trials deadlocked with every thread asleep (docs/measurements.md).
    On 24 x 24 matrices its threads only add hand-offs."""
    import ctypes
    import glob
    import os

    import scipy

    for path in glob.glob(os.path.join(os.path.dirname(scipy.__file__), os.pardir, "scipy.libs", "libscipy_openblas*.so")):
        try:
            ctypes.CDLL(path).scipy_openblas_set_num_threads(1)
        except (OSError, AttributeError):
            pass


@functools.lru_cache(maxsize=None)
def _mjx_program(cfg):
    """The jitted batch runner for ``cfg`` (one per config; jax caches one compile per batch shape)."""
    if jax.default_backend() == "cpu":
        _single_threaded_lapack()
    def run(base, pairs, fields, qpos, ctrl):
        def one(xs):
            # float32 matrix products: a GPU's default is TF32 (10-bit mantissa), too coarse for the
            # constraint solver (on the H200, before this: MJX agreed with native on 0.90 of trials
            # and held 0.60 of sound ellipse grasps that native held 1.00); no effect on the CPU
            with jax.default_matmul_precision("highest"):
                return _mjx_trial(base, pairs, cfg, *xs)
        n = qpos.shape[0]
        pad = -n % cfg.map_batch  # whole chunks only: a remainder vmap would run beside the scan
        xs = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, jnp.repeat(a[:1], pad, 0)]), (fields, qpos, ctrl))
        out = jax.lax.map(one, xs, batch_size=cfg.map_batch)
        return RawTrials(*jax.tree_util.tree_map(lambda a: a[:n], out))
    return jax.jit(run)


@functools.lru_cache(maxsize=None)
def _base_model(cfg):
    """The MJX model every batch starts from: all object slots parked. It must be the same object for
    every batch, since its numpy (trace-time) fields key the compiled program."""
    m = world.build([], cfg)
    m.geom_sameframe[:] = 0
    return mjx.put_model(m, device=jax.local_devices()[0])  # MJX picks jax.devices()[0]: another process's, in a multi-process run


@functools.lru_cache(maxsize=None)
def _sharded_program(cfg, mesh):
    spec = PartitionSpec("trials")
    return jax.jit(jax.shard_map(_mjx_program(cfg), mesh=mesh, in_specs=(PartitionSpec(), PartitionSpec(), spec, spec, spec),
                                 out_specs=spec, check_vma=False))


def mjx_program(setup: TrialSetup, devices=None, batch: int | None = None):
    """The compiled-on-demand MJX program of ``setup`` and its arguments: ``program(*args)`` steps every
    attempted trial and returns ``RawTrials`` of arrays padded beyond ``len(setup.index)`` (``outcome``
    reads the first ones). Public so that a benchmark can ``program.lower(*args).compile()`` and time
    compilation apart from stepping; ``run`` is the everyday call.

    The batch is padded on the host to whole ``map_batch`` chunks (batches of 1 to 32 share one program)
    (at least ``batch`` trials, if given) and, over several ``devices``, to a multiple of their count; then each device runs the same
    batched program on its slice (``shard_map`` over a 1-D mesh ``("trials",)``), so a trial's numbers
    are the unsharded run's. When ``devices`` span several processes, each process's padded batch is its
    part of the global one (``tectum.shard.global_batch``: padded to a common length with copies of its
    last trial, assembled with ``jax.make_array_from_process_local_data``); read it back with
    ``tectum.shard.local_rows``.
    """
    # the second pass's settings do not enter the stepped program: one program for configs that differ in them
    cfg, models = setup.config.replace(retry_geom_pairs=0, retry_batch=1), setup.models
    if not models:
        raise ValueError(f"no attempted trials to step (process {jax.process_index()})")
    devices = [jax.local_devices()[0]] if devices is None else list(devices)
    n, k = len(models), len(devices)
    total = -(-max(n, batch or 0) // cfg.map_batch) * cfg.map_batch
    total = -(-total // k) * k
    idx = np.concatenate([np.arange(n), np.zeros(total - n, int)])
    base = _base_model(cfg)
    pairs = jnp.asarray(_hand_box_pairs(models[0], cfg))
    batch = ({f: np.stack([getattr(models[i], f) for i in idx]) for f in _BATCHED}, setup.qpos[idx], setup.ctrl[idx])
    if k == 1:
        put = lambda a: jax.device_put(jnp.asarray(a, jnp.float32), devices[0])
        return _mjx_program(cfg), (base, pairs) + jax.tree_util.tree_map(put, batch)
    mesh = Mesh(np.array(devices), ("trials",))
    sharded, replicated = NamedSharding(mesh, PartitionSpec("trials")), NamedSharding(mesh, PartitionSpec())
    host = lambda a: jax.device_put(np.asarray(a), replicated)  # from the host: no copy between hosts' devices
    consts = (jax.tree_util.tree_map(host, base), host(pairs))
    if len({d.process_index for d in devices}) > 1:
        glob, _ = global_batch(jax.tree_util.tree_map(lambda a: np.asarray(a, np.float32), batch), sharded, fill="edge")
        return _sharded_program(cfg, mesh), consts + tuple(glob)
    put = lambda a: jax.device_put(jnp.asarray(a, jnp.float32), sharded)
    return _sharded_program(cfg, mesh), consts + jax.tree_util.tree_map(put, batch)


# --- native ------------------------------------------------------------------------------------------

def _run_native(models, qpos, ctrl, cfg, threads=2):
    """``mujoco.rollout`` of every trial on ``threads`` threads: ``(final qpos, stable, overflow,
    palm z when the fingers start closing)``; stable means finite and never reset after divergence."""
    from mujoco import rollout

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = []
    for m, q in zip(models, qpos):
        d = mujoco.MjData(m)
        d.qpos[:] = q
        d.ctrl[:] = ctrl[0, 0]
        state = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, state, spec)
        states.append(state)
    datas = [mujoco.MjData(models[0]) for _ in range(threads)]
    traj, _ = rollout.rollout(models, datas, np.stack(states), ctrl)
    nq = models[0].nq
    close_at = cfg.steps_descend + cfg.steps_settle
    final = traj[:, -1]
    finite = np.all(np.isfinite(traj.reshape(len(models), -1)), 1)
    no_reset = np.abs(final[:, 0] - cfg.n_steps * cfg.dt) < cfg.dt / 2  # state[0] is time
    return RawTrials(final[:, 1:1 + nq], finite & no_reset, np.zeros(len(models), bool), traj[:, close_at - 1, 1 + 2])


def _outcome(objects, q0, q1, finite, overflow, z_close, retried, cfg, goal=None):
    n_obj = np.array([len(o) for o in objects])
    slots = np.arange(cfg.max_objects)
    z_index = 6 + 7 * slots + 2
    rise = np.where(slots[None] < n_obj[:, None], (q1[:, z_index] - q0[:, z_index]) / world.CM, -np.inf)
    rise = np.where(np.isfinite(q1[:, z_index]), rise, -np.inf)
    held = np.argmax(rise, 1)
    lift = np.where(finite, rise[np.arange(len(held)), held], np.nan)
    base = 6 + 7 * held
    pose = np.stack([q1[np.arange(len(held)), base + k] for k in range(7)], 1)
    pose[:, :3] /= world.CM
    gap = (q1[:, 4] + q1[:, 5]) / world.CM
    stable = finite & ~overflow
    goal = cfg.tip_clearance if goal is None else np.maximum(goal, cfg.tip_clearance)
    blocked = z_close / world.CM > goal + cfg.blocked_margin
    success = stable & (np.nan_to_num(lift, nan=-1.0) >= cfg.success_lift) & (gap > cfg.min_gap)
    return TrialResult(success=success, lift=lift, stable=stable, attempted=np.ones(len(held), bool), held=held,
                       object_pose=pose, gap=gap, blocked=blocked, overflow=overflow, finite=finite,
                       retried=retried)


def _not_attempted(setup):
    """The result of trials that are not simulated: nothing moves, nothing succeeds."""
    n = len(setup.objects)
    pose = np.zeros((n, 7))
    for k, polys in enumerate(setup.objects):
        _, centroid, _ = world.prism_inertia(polys[0], setup.config.height, setup.config.density)
        base = 0.0 if setup.levels is None else setup.levels[k][0, 0]  # the body's origin: its prism's base
        pose[k] = [centroid[0], centroid[1], base, 1.0, 0.0, 0.0, 0.0]
    return TrialResult(success=np.zeros(n, bool), lift=np.zeros(n), stable=np.ones(n, bool),
                       attempted=setup.attempted.copy(), held=np.zeros(n, int), object_pose=pose,
                       gap=np.zeros(n), blocked=np.zeros(n, bool), overflow=np.zeros(n, bool),
                       finite=np.ones(n, bool), retried=np.zeros(n, bool))
