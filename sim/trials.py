"""Grasp trials: place the hand, lower it, close, lift, hold; in MuJoCo MJX (batched) or native MuJoCo.

Protocol (``TrialConfig``, dt 4 ms, 200 steps = 0.8 s): the hand starts with its fingertips
``start_clearance`` above the objects' tops at ``(x, y, theta)`` with the fingers ``width`` apart;
descends to ``tip_clearance`` above the table; closes with force-limited fingers; lifts ``lift_height``;
holds. ``success``: the command was well formed, the simulation stable, some object ended at least
``success_lift`` above where it started, and the fingers did not close on nothing (gap > ``min_gap``).

One compiled program per (config, batch size): every model has the same topology (``sim.world``) and
the scene enters only through batched model fields (``_BATCHED``), per trial inside
``jax.lax.map(..., batch_size=config.map_batch)``, the batch padded inside the program to whole chunks.

The CPU deadlock, found (gdb on the frozen process, jax/jaxlib 0.10.2): the Newton solver's Cholesky is
jaxlib's LAPACK FFI kernel (``lapack_spotrf_ffi``), which splits a large enough batch of matrices over
XLA's intra-op thread pool (``jax::ParallelBatchMap``) and waits on a ``BlockingCounter`` from inside a
pool worker. On 2 cores the pool has 2 workers; when XLA's thunk executor runs two such Cholesky calls
at once (a ``lax.map`` scan and its remainder vmap, e.g. 288 = 256 + 32, or independent branches of
one wide vmap), both workers sit waiting for sub-tasks that no free worker can run: every thread
asleep, forever. It is not OpenBLAS (its threads idle in ``blas_thread_server``; it is made
single-threaded anyway, ``_single_threaded_lapack``). Avoided by: chunks of 32 (below the size at which
the kernel splits its batch, as measured here, where 256-wide chunks with a 32 remainder froze and
256 alone did not), and never a remainder chunk (the padding). XLA flags do not reach that pool.

Measured (this 2-core CPU, shared with other engineers' jobs, load 6-8: absolute speeds are a fraction
of an idle machine's; ratios are from the same run). ``bench/sim_trials.py --per-family 16 --agree 200
--batch 1024``, grip 10 N: reflex success on single graspable objects 0.965 (bar, pointed_bar, L, T,
cross, lobed_blob 1.0; small_blob, lumpy 0.94; ellipse 0.81: 2 of its 3 failures are ``overflow``,
native lifts them), two/three 0.94; too_wide: the reflex declines all 192 scenes tried (seeds 100, 21),
so 0 attempted, 0 succeed. MJX and native agreed on 195 of 200 mixed trials (0.975: 95 reflex grasps
MJX 0.95 / native 1.0, 40 off-centre 0.025 both, 30 palm-on-top 0, 30 empty air 0, 5 too-wide 0; every
disagreement is MJX failing a grasp native holds, mostly ``overflow``). One batch of 1024 different
scenes, one compiled program (32 chunks of 32): build 70 s (Python slabbing), compile 34 s, run 122 s =
8.4 trials/s (5.4 with building); native ``rollout`` on the same 1024, building included, 17 s (60
trials/s, ~7x MJX's stepping alone); MJX-native agreement on those 1024: 0.972.
Palm-on-top on a 6 x 2 bar once overflowed: the grip angle rounded for the box cache left the bar as six
strips (``sim.world._FREE_MERGE``), so the palm met 6 boxes; it is one box now. ``tests/test_trials.py``
with ``-n 2``: 20 tests in 140 s on the loaded machine.

Solver and budget, for speed on the CPU: Newton, 4 iterations and 6 line-search steps (1-2 gave NaNs
and poor agreement with native); pyramidal cones; implicitfast with joint damping so dt = 4 ms stays
stable. Contacts: feet-table (12 sphere-plane contacts, cheap) and hand-object boxes (box-box, 4
contacts a pair); ``max_geom_pairs`` keeps the nearest ``max_geom_pairs`` hand-box pairs by bounding
sphere, so the box-box budget is ``4 * max_geom_pairs`` contacts whatever the scene. A step where more
hand-box pairs than that come within 1 mm (``_maybe_touching``) sets ``overflow`` and makes the trial
unstable. That count is a budget check, not an exact one: ``_dropped`` replays MJX's own cull (top
``max_geom_pairs`` by bounding-sphere distance, ``geom_rbound``) and flags a step where it left out a
pair that touched. Measured (96 native-replayed trials, reflex and palm-on-top, on ellipses, blobs,
lumpy, lobed, pointed, two): reflex grasps touch at most 7-9 hand-box pairs, within the budget, yet the
sphere ranking (long strips, a 4 cm palm sphere) culls a touching pair in 7-8 of 8 ellipse grasps and
often one finger's every touching pair for some steps; re-ranking through ``geom_rbound`` (xy radii,
zero radii, inscribed sizes) or 12 pairs did not fix it. Those trials still lift like native's, so
a cull is not counted unstable (``_dropped`` is kept for diagnosis, not run in the trial). On a GPU the same call runs there; ``impl="warp"`` would replace
the fixed-size contact list with ``naconmax``/``njmax`` budgets and native-like collision functions.

Native MuJoCo (``engine="native"``) is the referee: the same padded models, compiled per scene with
``MjSpec`` (editing ``geom_size`` in place loses contacts), stepped by ``mujoco.rollout``; it has no
contact budget (box-box up to 8 contacts), and a reset after divergence (time jumps back) is unstable.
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
from mujoco import mjx

from . import world
from .scenes import polygon_distance
from tectum.raster import check_polygon

__all__ = ["TrialConfig", "TrialResult", "grasp_trials"]

_BATCHED = ("body_inertia", "body_invweight0", "body_iquat", "body_mass", "body_pos", "body_subtreemass",
            "dof_M0", "dof_invweight0", "geom_aabb", "geom_pos", "geom_quat", "geom_rbound", "geom_size",
            "qpos0", "qpos_spring")


@dataclasses.dataclass(frozen=True)
class TrialConfig:
    """The world and the protocol; hashable, every field static (it keys the compiled program).

    Lengths in cm, forces in N, masses in kg, times in s unless stated.
    """
    height: float = 3.0  # object prisms' height (issue 3)
    density: float = 0.7  # g/cm^3, wood: a 16 x 4 bar weighs 134 g
    object_friction: float = 0.5  # object feet and boxes, MuJoCo's default-like sliding friction
    table_friction: float = 0.5  # so objects slide a little when pushed rather than tip
    finger_friction: float = 1.0  # rubber pads; contact friction is the larger of the two
    finger_length: float = 5.0  # paper Fig. 1, l
    finger_width: float = 1.0  # paper Fig. 1, fw
    max_opening: float = 5.0  # paper Fig. 1, w
    finger_height: float = 4.0  # taller than objects, so the whole side of an object is gripped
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
    dt: float = 0.004  # the largest step that stayed stable (MJX.md)
    iterations: int = 4  # Newton iterations (MJX.md: fewer gave NaNs)
    ls_iterations: int = 6  # line-search iterations (MJX.md)
    max_geom_pairs: int = 8  # hand-box pairs solved per step: fingers and palm on up to 8 boxes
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

    @property
    def n_steps(self) -> int:
        return self.steps_descend + self.steps_settle + self.steps_close + self.steps_lift + self.steps_hold

    def replace(self, **changes) -> "TrialConfig":
        return dataclasses.replace(self, **changes)


class TrialResult(NamedTuple):
    """Per-trial outcomes, leaves ``[n]`` (``object_pose`` ``[n, 7]``).

    success: well-formed command, stable simulation, an object lifted >= success_lift, fingers not shut.
    lift: the most-lifted object's rise, cm.
    stable: finite state throughout and (MJX) within the contact budget / (native) never reset.
    attempted: the command was finite, ``0 < width <= max_opening`` and (for a GraspCommand) valid;
      other trials are simulated with the hand off the table and never succeed.
    held: index of the most-lifted object in the trial's list.
    object_pose: that object's final (x, y, z) in cm and quaternion (w, x, y, z).
    gap: final gap between the fingers' inner faces, cm.
    blocked: the descent stopped ``blocked_margin`` or more above its goal (the hand landed on something).
    overflow: (MJX) more hand-box pairs came within 1 mm than ``max_geom_pairs`` at some step.
    finite: the state stayed finite.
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


# --- inputs -----------------------------------------------------------------------------------------

def _check_objects(objects, cfg):
    """Validated polygons per trial, or ``ValueError`` naming the trial."""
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
        for i, p in enumerate(polys):
            for q in polys[i + 1:]:
                if polygon_distance(p, q) <= 0:
                    raise ValueError(f"trial {n}: objects overlap")
        checked.append(polys)
    return checked


def _commands(commands, n, cfg):
    """``(cmd [n, 4] float64 with bad rows replaced by an off-table pose, attempted [n] bool)``."""
    valid = np.ones(n, bool)
    if hasattr(commands, "theta"):
        valid = np.broadcast_to(np.asarray(commands.valid, bool), (n,)).copy() if hasattr(commands, "valid") else valid
        commands = np.stack([np.asarray(getattr(commands, k), np.float64).reshape(-1)
                             for k in ("x", "y", "theta", "width")], 1)
    cmd = np.asarray(commands, np.float64)
    if cmd.shape != (n, 4):
        raise ValueError(f"commands must be [{n}, 4] (x, y, theta, width), got {cmd.shape}")
    ok = valid & np.all(np.isfinite(cmd), 1) & (cmd[:, 3] > 0) & (cmd[:, 3] <= cfg.max_opening + 1e-6)
    safe = np.array([-0.5 * cfg.table_size, -0.5 * cfg.table_size, 0.0, cfg.max_opening])
    return np.where(ok[:, None], cmd, safe), ok


def _z_start(cfg):
    return cfg.height + cfg.start_clearance


def _initial_qpos(model, cmd, cfg):
    """``[nq]``: the hand at the command above the objects, objects where the model put them."""
    q = model.qpos0.copy()
    x, y, theta, width = cmd
    q[:6] = [x * world.CM, y * world.CM, _z_start(cfg) * world.CM, theta, width / 2 * world.CM,
             width / 2 * world.CM]
    return q


def _controls(cmd, cfg):
    """``[n_steps, 6]`` servo targets (SI): descend, settle, close, lift, hold."""
    x, y, theta, width = cmd
    z0, z1 = _z_start(cfg), cfg.tip_clearance
    z = np.concatenate([np.linspace(z0, z1, cfg.steps_descend), np.full(cfg.steps_settle + cfg.steps_close, z1),
                        np.linspace(z1, z1 + cfg.lift_height, cfg.steps_lift), np.full(cfg.steps_hold, z1 + cfg.lift_height)])
    open_steps = cfg.steps_descend + cfg.steps_settle
    finger = np.where(np.arange(cfg.n_steps) < open_steps, width / 2, 0.0)
    c = np.zeros((cfg.n_steps, 6))
    c[:, 0], c[:, 1], c[:, 2], c[:, 3] = x * world.CM, y * world.CM, z * world.CM, theta
    c[:, 4] = c[:, 5] = finger * world.CM
    return c


def _build(objects, cfg, cmd=None):
    """One model per trial; with ``cmd`` ``[n, 4]`` the objects are sliced along each trial's grip."""
    models = []
    for k, polys in enumerate(objects):
        m = world.build(polys, cfg, None if cmd is None else cmd[k][2])
        m.geom_sameframe[:] = 0  # keep this trace-time flag equal across scenes; it only saves work
        models.append(m)
    return models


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
    worker threads, is where the batched trials deadlocked with every thread asleep (shared/notes/MJX.md).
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
            return _mjx_trial(base, pairs, cfg, *xs)
        n = qpos.shape[0]
        pad = -n % cfg.map_batch  # whole chunks only: a remainder vmap would run beside the scan
        xs = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, jnp.repeat(a[:1], pad, 0)]), (fields, qpos, ctrl))
        out = jax.lax.map(one, xs, batch_size=cfg.map_batch)
        return jax.tree_util.tree_map(lambda a: a[:n], out)
    return jax.jit(run)


@functools.lru_cache(maxsize=None)
def _base_model(cfg):
    """The MJX model every batch starts from: all object slots parked. It must be the same object for
    every batch, since its numpy (trace-time) fields key the compiled program."""
    m = world.build([], cfg)
    m.geom_sameframe[:] = 0
    return mjx.put_model(m, device=jax.local_devices()[0])  # MJX picks jax.devices()[0]: another process's, in a multi-process run


def _run_mjx(models, qpos, ctrl, cfg):
    """Padded on the host to whole ``map_batch`` chunks, so batches of 1 to 32 share one program."""
    n = len(models)
    idx = np.concatenate([np.arange(n), np.zeros(-n % cfg.map_batch, int)])
    base = _base_model(cfg)
    fields = {k: jnp.asarray(np.stack([getattr(models[i], k) for i in idx]), jnp.float32) for k in _BATCHED}
    pairs = jnp.asarray(_hand_box_pairs(models[0], cfg))
    out = _mjx_program(cfg)(base, pairs, fields, jnp.asarray(qpos[idx], jnp.float32), jnp.asarray(ctrl[idx], jnp.float32))
    return tuple(np.asarray(o)[:n] for o in out)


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
    return final[:, 1:1 + nq], finite & no_reset, np.zeros(len(models), bool), traj[:, close_at - 1, 1 + 2]


# --- the public call ---------------------------------------------------------------------------------

def grasp_trials(objects, commands, config: TrialConfig = TrialConfig(), engine: str = "mjx") -> TrialResult:
    """Run one grasp trial per (objects, command).

    Args:
      objects: sequence of length ``n``; entry ``k`` is a list of CCW simple polygons ``[m, 2]`` (retina
        units = cm on the table, at most ``config.max_objects``, not overlapping, on the table's patch).
      commands: ``[n, 4]`` rows ``(x, y, theta, width)`` (cm, radians) or a ``tectum.GraspCommand`` with
        leaves ``[n]``.
      config: ``TrialConfig``.
      engine: ``"mjx"`` (one compiled batch) or ``"native"`` (C MuJoCo, ``mujoco.rollout``).
    Returns:
      ``TrialResult`` of numpy arrays ``[n]``.
    Raises:
      ValueError: malformed, clockwise, self-intersecting, overlapping or off-table objects, wrong
        command shape, unknown engine. Non-finite or out-of-range commands do not raise: those trials
        have ``attempted=False`` and never succeed.
    """
    if engine not in ("mjx", "native"):
        raise ValueError(f"engine must be 'mjx' or 'native', got {engine!r}")
    objects = _check_objects(objects, config)
    n = len(objects)
    cmd, attempted = _commands(commands, n, config)
    models = _build(objects, config, cmd)
    qpos = np.stack([_initial_qpos(m, c, config) for m, c in zip(models, cmd)])
    ctrl = np.stack([_controls(c, config) for c in cmd])
    run = _run_mjx if engine == "mjx" else _run_native
    q_final, finite, overflow, z_close = run(models, qpos, ctrl, config)
    return _outcome(objects, qpos, q_final, finite, overflow, z_close, attempted, config)


def _outcome(objects, q0, q1, finite, overflow, z_close, attempted, cfg):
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
    blocked = z_close / world.CM > cfg.tip_clearance + cfg.blocked_margin
    success = attempted & stable & (np.nan_to_num(lift, nan=-1.0) >= cfg.success_lift) & (gap > cfg.min_gap)
    return TrialResult(success=success, lift=lift, stable=stable, attempted=attempted, held=held,
                       object_pose=pose, gap=gap, blocked=blocked, overflow=overflow, finite=finite)
