"""The reflex in a three-dimensional world: heights -> height slices -> the darkness reflex's
stages on each slice -> a soft winner-take-all over slices -> a command with a grasp height ``z``.

Paper (conclusion): "The most important alteration would be to have the system function in a three
dimensional world ... Most of Guzman's features are local in nature ... the reflex is of value only if
it is extremely fast." The detectors stay local and the same: only what they look at changes.

The scene: the height (cm, = retina units) of the surface above each point of the table (the table is
0), given square by square (below: ``Input``). A non-finite square is unknown (a camera's missing
pixel): a finger may not go there and it holds nothing to grip.

The hand's vertical geometry: its fingers reach ``finger_depth`` (the sim's 4 cm) below the palm, and
the palm plate reaches as low as the fingertips (``tectum.sim.world``). A grasp at height ``z`` lowers
the fingertips to ``z`` above the table and closes the fingers there; they press on whatever lies
between ``z`` and ``z + finger_depth``.

Height slices (our choice, where the issue leaves it open): ``n_slices`` static grasp heights
``z_s = floor + s * finger_depth / 2`` (0.5, 2.5 and 4.5 cm for the sim's hand). Half the fingers' depth
apart, so whatever an object rests on, some slice puts the fingertips at most 2 cm above its support,
leaving at least half the finger on the object above; three slices reach supports up to 4.5 cm high
while keeping the cost near three darkness reflexes (the issue's budget). At each slice two
darkness-like sheets, read by the SAME kernels (``tectum.detectors.tap_program``, ``tongue_and_bound``):

  grip     coverage above ``z_s + grip``: object reaching at least ``grip`` (1 cm) above the fingertips,
           read by the excitatory fields (class a's slot, class b's inward side): something to hold;
  obstacle coverage above ``z_s``: anything taller than the fingertips, read by the inhibitory fields
           (class a's finger flanks and palm row, class b's finger row): where a finger or the palm
           goes down, nothing may stand taller than the fingers' lowest point.

Then the darkness reflex's concurrence and selection (their lane forms, ``tectum._lanes``) run
on every slice at once (slices are lanes). Across slices, a second soft winner-take-all with the same
tempered softmax picks the grasp height: slice ``s`` competes with its strongest region's pooled firing,
biased by ``exp(-bias_height * (z_s - z_0) / finger_depth)``: an awkwardness bias, as the paper's for
the arm, that prefers the lower grasp (more finger on the object, less torque) when two slices see the
same grasp. The motor stage (``command_from_openings``) reads the slices' maps mixed by those weights;
``z`` is the weighted mean slice height, then raised (``_raise``, our choice) by whole ``raise_step``s
(up to ``raise_to``) while the part in the slot still reaches the fingers' top: a tall object is held
with the fingers' whole depth as high up as it allows, its centre of mass hanging below the grip
rather than turning it out (raising never puts the hand on anything: coverage only shrinks upward).

The hand at ``z`` (``ReflexConfig.fit``, the default, as the darkness reflex's): the darkness reflex's
fit by negative information (``tectum.fit.choose``: stand-off, centring, opening, its fallback
candidates) on the obstacle sheet of the slice the command was chosen at (the largest slice weight,
per map), coverage above ``z_s``, with unknown squares unseen. For this purpose that sheet is a
darkness retina: the slot must hold object above ``z``, a finger that goes down to ``z`` must find
nothing above ``z`` under it, and the palm likewise (conservatively: the palm stops higher). The fit's
fallback regions read the slices' class c mixed by the slice weights. The fit's palm stand-off
(``tectum.fit.PALM_GAP``) keeps the palm plate, which reaches the fingertips' height, off what stands
taller than ``z``, as it keeps the darkness reflex's off the object. With ``fit=False``: the
footprint veto on both sheets mixed alike (``clear``: fingers and palm off the obstacle sheet and off
unknown squares, which count as unseen for ``tectum.hand.sound``, as does everything beyond the map;
slot holding grip sheet). Flat objects lower than ``floor + grip`` never excite class a: the command
is declined (``valid=False``).

Input, in one of two forms (both read into the same sheets, then one program):

  coverage  ``reflex_coverage``: ``[..., K, H, W]``, for each height of ``coverage_levels`` (every
            ``z_s`` and ``z_s + grip``) the fraction of each square covered by something taller: exactly
            what the sheets are. A depth camera gives it from its pixels (``tectum.sim.camera.coverage``),
            a scene from its bodies (``tectum.sim.heights.coverage``). On prisms standing on the table
            and taller than ``floor + grip`` the lowest slice's two sheets are then the darkness retina
            itself, so the height reflex's (x, y, theta, width) are the darkness reflex's (both with
            the fit, or both with the veto, ``fit=False``; ``tests/test_height.py``).
  height map ``reflex_height``: ``[..., H, W]`` mean heights, read as coverage by a model
            (``coverage_of_map``). A square's mean height does not say how much of it is above ``z``.
            Our model: a square holds at most two surfaces, the highest and the lowest of its 3 x 3
            neighbourhood, ``hi`` and ``lo``, in the proportion that gives its mean height ``h``; the
            part above ``z`` is then 1 (``z < lo``), ``(h - lo) / (hi - lo)`` (``lo <= z < hi``) or 0.
            For a prism's edge square whose neighbours show the prism's top and the table, that is
            exactly the proportion of it that the prism covers. It is off where no square of a
            neighbourhood shows an object's top whole (a thin bar: the highest partial square is taken
            for the top) and where three levels meet (a block's corner near its support's edge): the
            map does not hold that information (docs/measurements.md: 97.7% agreement with the
            darkness reflex on standing prisms, against 100% from coverage).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from tectum._lanes import command_from_openings, orient_finger_room, orient_select
from tectum._numerics import padded, shifted_sum
from tectum.config import ReflexConfig
from tectum.detectors import fire, kernel_radius, tap_program
from tectum.hand import footprint, sound
from tectum.reflex import over_lanes, run_bucketed

__all__ = ["HeightConfig", "HeightCommand", "HeightSheets", "occupancy", "coverage_levels", "coverage_of_map",
           "height_slices", "coverage_slices", "tongue_and_bound", "clear", "reflex_height", "reflex_coverage",
           "height_sheets"]


class HeightCommand(NamedTuple):
    """``tectum.GraspCommand``'s fields and meaning, plus ``z``: the fingertips' height above the table
    when the fingers close (cm). Leaves have the height map's batch shape."""
    x: jnp.ndarray
    y: jnp.ndarray
    theta: jnp.ndarray
    width: jnp.ndarray
    z: jnp.ndarray
    strength: jnp.ndarray
    valid: jnp.ndarray


@dataclasses.dataclass(frozen=True)
class HeightConfig:
    """The height reflex: the darkness reflex's config and the slices.

    reflex: ``ReflexConfig`` (the hand, the kernels, gains, ``fit``: the fit, default, or the footprint
      veto; shared with the darkness reflex).
    Static:
      n_slices: grasp heights ``z_s = floor + s * finger_depth / 2``, ``s < n_slices``.
      floor: the lowest fingertip height, cm (the sim stops its fingertips 0.3 cm above the table).
      grip: the least object height above the fingertips worth closing on, cm (less is a pinch on a
        sliver; flat objects below ``floor + grip`` are declined).
      raise_step, raise_to: the grasp heights a command may be raised to, ``floor + k raise_step`` up
        to ``raise_to`` cm (``_raise``; ``raise_to < floor + raise_step``: never raised).
    Traced:
      bias_height: awkwardness cost of grasping one finger depth higher (favours low grasps on ties).
    """
    reflex: ReflexConfig = ReflexConfig()
    n_slices: int = dataclasses.field(default=3, metadata=dict(static=True))
    floor: float = dataclasses.field(default=0.5, metadata=dict(static=True))
    grip: float = dataclasses.field(default=1.0, metadata=dict(static=True))
    raise_step: float = dataclasses.field(default=1.0, metadata=dict(static=True))
    raise_to: float = dataclasses.field(default=10.5, metadata=dict(static=True))
    bias_height: Any = 0.2

    def __post_init__(self):
        if self.n_slices < 1 or not self.floor >= 0 or not self.grip > 0:
            raise ValueError("n_slices >= 1, floor >= 0 and grip > 0 are required")
        if not self.raise_step > 0:
            raise ValueError("raise_step > 0 is required")

    @property
    def finger_depth(self) -> float:
        """How far the fingers reach below the palm, cm (``reflex.hand.finger_depth``)."""
        return float(self.reflex.hand.finger_depth)

    @property
    def levels(self) -> tuple[float, ...]:
        """The slices' grasp heights ``z_s``, cm."""
        return tuple(self.floor + s * self.finger_depth / 2 for s in range(self.n_slices))

    @property
    def raised(self) -> tuple[float, ...]:
        """The grasp heights above the lowest slice that a command may be raised to (``raise_step``
        apart, up to ``raise_to``), cm; empty when ``raise_to`` is below the first of them."""
        n = int(math.floor((self.raise_to - self.floor) / self.raise_step + 1e-6))
        return tuple(self.floor + k * self.raise_step for k in range(1, n + 1))

    def replace(self, **changes) -> "HeightConfig":
        return dataclasses.replace(self, **changes)


jax.tree_util.register_dataclass(
    HeightConfig,
    data_fields=["reflex", "bias_height"],
    meta_fields=[f.name for f in dataclasses.fields(HeightConfig) if f.metadata.get("static")],
)


def _neighbourhood(x, reduce, fill):
    """``reduce`` (``jnp.maximum`` / ``jnp.minimum``) over each square's 3 x 3 neighbourhood of
    ``x [H, W, *lanes]`` (squares beyond the edge: ``fill``), as shifted slices."""
    h, w = x.shape[:2]
    xp = jnp.pad(x, [(1, 1), (1, 1)] + [(0, 0)] * (x.ndim - 2), constant_values=fill)
    rows = functools.reduce(reduce, [xp[s:s + h] for s in range(3)])
    return functools.reduce(reduce, [rows[:, s:s + w] for s in range(3)])


def _levels_around(height):
    """``(h, lo, hi, known)``: the height map with unknown squares at 0, its 3 x 3 min and max over
    known squares, and the known mask; all ``[H, W, *lanes]``."""
    known = jnp.isfinite(height)
    h = jnp.where(known, height, 0.0)
    lo = _neighbourhood(jnp.where(known, h, jnp.inf), jnp.minimum, jnp.inf)
    hi = _neighbourhood(jnp.where(known, h, -jnp.inf), jnp.maximum, -jnp.inf)
    lo, hi = jnp.minimum(jnp.where(jnp.isfinite(lo), lo, h), h), jnp.maximum(jnp.where(jnp.isfinite(hi), hi, h), h)
    return h, lo, hi, known


def _above(h, lo, hi, z):
    span = hi - lo
    ok = span > 1e-6
    part = jnp.where(ok, (h - lo) / jnp.where(ok, span, 1.0), 0.0)
    return jnp.where(z < lo, 1.0, jnp.where(z >= hi, 0.0, jnp.clip(part, 0.0, 1.0)))


def occupancy(height, z: float) -> jnp.ndarray:
    """The proportion of each square above height ``z`` read from a mean-height map (the module
    docstring's two-level model).

    Args:
      height: ``[H, W, *lanes]`` mean surface heights, cm (non-finite: unknown, gives 0).
      z: cm.
    Returns:
      ``[H, W, *lanes]`` in [0, 1], a darkness-like sheet.
    """
    h, lo, hi, known = _levels_around(jnp.asarray(height, jnp.float32))
    return jnp.where(known, _above(h, lo, hi, z), 0.0)


def coverage_levels(config: HeightConfig = HeightConfig()) -> tuple[float, ...]:
    """The heights (cm, ascending) at which the reflex reads a square's coverage: every slice's grasp
    height ``z_s`` (its obstacle sheet) and ``z_s + grip`` (its grip sheet), and the fingers' top
    ``z' + finger_depth`` at every raised height ``z'`` (``HeightConfig.raised``); ``0.5, 1.5, ..., 14.5``
    (15) for the default config. The layout of ``reflex_coverage``'s input."""
    out = []
    reach = tuple(z + config.finger_depth for z in config.raised)
    for z in sorted(config.levels + tuple(z + config.grip for z in config.levels) + reach):
        if not out or z - out[-1] > 1e-6:
            out.append(z)
    return tuple(out)


def _level_index(config, z):
    levels = coverage_levels(config)
    return min(range(len(levels)), key=lambda k: abs(levels[k] - z))


def _map_coverage(height, config):
    """The two-level reading of a mean-height map ``[H, W, *lanes]``: a tuple of maps like it, one per
    height of ``coverage_levels``; unknown squares NaN."""
    h, lo, hi, known = _levels_around(jnp.asarray(height, jnp.float32))
    return tuple(jnp.where(known, _above(h, lo, hi, z), jnp.nan) for z in coverage_levels(config))


def coverage_of_map(height_map, config: HeightConfig = HeightConfig()) -> jnp.ndarray:
    """A mean-height map ``[..., H, W]`` (cm; non-finite: unknown) read as coverage ``[..., K, H, W]``
    at ``coverage_levels(config)`` by the two-level model (module docstring); unknown squares stay NaN.
    Exact on a prism's edge squares whose 3 x 3 neighbourhood shows its top and the table; off where
    no square of a neighbourhood shows an object's top (a thin bar) or three levels meet."""
    hm = jnp.asarray(height_map, jnp.float32)
    x = jnp.moveaxis(hm.reshape((-1,) + hm.shape[-2:]), 0, -1)  # [H, W, N]
    cov = jnp.stack(_map_coverage(x, config))
    return jnp.moveaxis(cov, -1, 0).reshape(hm.shape[:-2] + cov.shape[:3])


def _sheets(above, config: HeightConfig):
    """``(grip, obstacle, known)`` from coverage maps ``above`` (a tuple of ``K`` maps ``[H, W, *lanes]``
    at ``coverage_levels``): each a tuple of ``n_slices`` maps, and the known mask. A square is unknown
    where any level is non-finite: there it holds nothing to grip and is an obstacle. Coverage is
    clipped to [0, 1] and the grip sheet to the obstacle sheet (what reaches above ``z + grip`` reaches
    above ``z``)."""
    known = functools.reduce(jnp.logical_and, [jnp.isfinite(a) for a in above])
    a = [jnp.clip(jnp.where(known, x, 0.0), 0.0, 1.0) for x in above]
    obstacle = tuple(jnp.where(known, a[_level_index(config, z)], 1.0) for z in config.levels)
    grip = tuple(jnp.minimum(a[_level_index(config, z + config.grip)], o) for z, o in zip(config.levels, obstacle))
    return grip, obstacle, known


def height_slices(height, config: HeightConfig = HeightConfig()):
    """The slices' two sheets of a mean-height map ``[H, W, *lanes]``, ``(grip, obstacle)``, each a
    tuple of ``n_slices`` maps ``[H, W, *lanes]`` (the two-level reading, ``coverage_of_map``).
    Unknown squares hold nothing to grip and are an obstacle."""
    return _sheets(_map_coverage(height, config), config)[:2]


def coverage_slices(coverage, config: HeightConfig = HeightConfig()):
    """The slices' two sheets of coverage maps ``[K, H, W, *lanes]`` (``coverage_levels``), as
    ``height_slices``'s."""
    return _sheets(tuple(coverage), config)[:2]


_EXCITATORY = (0, 2)  # fields of ``tap_program``'s rows: a exc., a inh., b exc., b inh.


def tongue_and_bound(grip, obstacle, config: ReflexConfig):
    """Class a and b firing with the darkness reflex's kernels (``tectum.detectors``), the excitatory
    fields reading ``grip`` and the inhibitory ones ``obstacle`` (``[H, W, *lanes]`` each): two tuples
    of ``n_orient`` maps ``[H, W, *lanes]``. Each unique kernel is applied only to the sheets that its
    fields read."""
    taps, index = tap_program(config)
    r = kernel_radius(config)
    sheets = (padded(grip, r), padded(obstacle, r))
    reads = [[(u, 0 if f in _EXCITATORY else 1) for f, u in enumerate(row)] for row in index]
    sums = {}
    for u, s in (key for row in reads for key in row):
        if (u, s) not in sums:
            sums[u, s] = shifted_sum(sheets[s], taps[u], grip.shape[:2])
    a, b = zip(*(fire(*(sums[key] for key in row), config) for row in reads))
    return jax.lax.optimization_barrier((tuple(a), tuple(b)))


def clear(sheets, command, config: ReflexConfig, seen=None) -> jnp.ndarray:
    """The veto in 3-D: the hand of ``command`` is sound on ``sheets = (grip, obstacle)`` ``[H, W]``:
    fingers and palm off the obstacle sheet (and off squares not ``seen``), the slot holding the grip
    sheet (``tectum.hand.sound`` with the slot reading ``grip``). Since grip <= obstacle square by
    square, that is ``tectum.hand.clear`` on both sheets, with one footprint's gathers, not two."""
    grip, obstacle = sheets
    return sound(obstacle, command, config.hand, seen, slot_retina=grip)


class HeightSheets(NamedTuple):
    """The height reflex's intermediate maps, for plots: ``grip``, ``obstacle``, ``c``: ``[S, ...]``
    (``c`` is ``[S, K, H, W]``); ``slice_weight`` ``[S]``; ``command``."""
    grip: jnp.ndarray
    obstacle: jnp.ndarray
    c: jnp.ndarray
    slice_weight: jnp.ndarray
    command: HeightCommand


def _stages(above, config: HeightConfig):
    """The reflex on coverage maps (a tuple of ``K`` maps ``[H, W, L]``, ``coverage_levels``):
    ``(sheets, command)``; slices become lanes ``[H, W, S * L]`` (slice-major) for the detectors,
    concurrence and selection."""
    rc = config.reflex
    n, s = above[0].shape[-1], config.n_slices
    with jax.named_scope("height_slices"):
        grip, obstacle, known = _sheets(above, config)
        grip_l, obstacle_l = jnp.concatenate(grip, -1), jnp.concatenate(obstacle, -1)
    with jax.named_scope("detectors"):
        a, b = tongue_and_bound(grip_l, obstacle_l, rc)
    with jax.named_scope("concurrence"):
        c, o_left, o_right = orient_finger_room(a, b, rc)
    with jax.named_scope("select"):
        regions, _, membership, strength = orient_select(c, rc)
    with jax.named_scope("select_height"):
        levels = jnp.asarray(config.levels, jnp.float32)
        bias = jnp.exp(-config.bias_height * (levels - levels[0]) / config.finger_depth)[:, None]
        top = jnp.max(functools.reduce(jnp.maximum, regions), axis=(0, 1)).reshape(s, n) * bias
        scale = rc.temperature * jnp.max(top, 0) + 1e-12
        weight = jax.nn.softmax(top / scale, axis=0)  # [S, L]

        def mix(x):  # [H, W, S * L] -> [H, W, L], weighted over slices
            return jnp.sum(x.reshape(x.shape[:2] + (s, n)) * weight, axis=2)

        region = tuple(mix(ck * mk) for ck, mk in zip(c, membership))
        o_left, o_right = tuple(map(mix, o_left)), tuple(map(mix, o_right))
        strength = jnp.sum(strength.reshape(s, n) * weight, 0)
    chosen = jnp.argmax(weight, 0)  # [L]: the slice the command is chosen at
    with jax.named_scope("motor_command"):
        if rc.veto and rc.fit:  # the fit on the chosen slice's obstacle sheet: coverage above its z_s
            per_slice = obstacle_l.reshape(obstacle_l.shape[:2] + (s, n))
            retina = jnp.take_along_axis(per_slice, chosen[None, None, None], axis=2)[:, :, 0]
            cmd = command_from_openings(retina, tuple(map(mix, c)), o_left, o_right, None, strength, rc,
                                        known, region=region)
        else:  # the footprint veto on both sheets, mixed
            cmd = command_from_openings((mix(grip_l), mix(obstacle_l)), region, o_left, o_right,
                                        (1.0,) * len(c), strength, rc, known, clear)
    with jax.named_scope("grasp_height"):
        z = _raise(above, known, cmd, jnp.sum(weight * levels[:, None], 0), chosen, config)
    valid = cmd.valid & (strength > rc.min_strength)
    command = HeightCommand(cmd.x, cmd.y, cmd.theta, cmd.width, z, strength, valid)
    return (grip, obstacle, c, weight), command


def _per_lane(f, *maps_and_leaves):
    """``f`` of one lane: maps ``[H, W, L]`` and command-like leaves ``[L]``, vmapped over ``L``."""
    axes = tuple(2 if getattr(a, "ndim", 0) == 3 else 0 for a in jax.tree_util.tree_leaves(maps_and_leaves))
    treedef = jax.tree_util.tree_structure(maps_and_leaves)
    return jax.vmap(lambda *xs: f(*jax.tree_util.tree_unflatten(treedef, xs)), in_axes=axes)(
        *jax.tree_util.tree_leaves(maps_and_leaves))


# Quadrature points per unit length of ``_raise``'s slot reading (``tectum.hand.footprint``): 10 along
# the slot, 14 across; a half-or-not test of 13 levels a command, not a veto, so coarser than the
# footprint test's 8 per unit.
_SLOT_POINTS = 2


def _raise(above, known, command, z, chosen, config: HeightConfig):
    """The grasp height: the slices' ``z`` (their weighted mean), raised to the highest of
    ``config.raised`` at which the part in the slot still reaches the fingers' top (``z' +
    finger_depth``) on at least half the slot area it fills at the chosen slice's grip height.

    Why: a tall object held low turns about the fingers and lifts its far side last; held near its
    top, its centre of mass hangs below the grip. On the height families (n = 64, seed 0, native),
    the 4 lobed blobs 9-14 cm tall held by their tongue at ``z = 0.5`` rose 3.8-4.1 cm (under the
    5 cm of a success) turning; at ``z = top - 4.5`` 3 of them held. Raising never puts a finger or the
    palm on anything: what stands above ``z'`` stands above ``z`` (coverage only shrinks with height),
    and the hand at ``z`` was clear. The slot is read on the retina's squares (``tectum.hand.footprint``,
    every level at the same ``_SLOT_POINTS`` points); ``above`` is the tuple of coverage maps ``[H, W, L]``."""
    raised = config.raised
    if not raised:
        return z
    hand = config.reflex.hand
    at = lambda h: above[_level_index(config, h)]
    grips = tuple(at(zs + config.grip) for zs in config.levels)
    reach = tuple(at(h + config.finger_depth) for h in raised)

    def one(grip, reach, seen, cmd, chosen):
        maps = tuple(jnp.clip(m, 0.0, 1.0) for m in grip + reach)
        read = footprint(maps[0], cmd, hand, seen, slot_retina=maps, points=_SLOT_POINTS).slot
        held = read[:len(grip)][chosen]
        there = read[len(grip):] >= 0.5 * held
        return jnp.max(jnp.where(there, jnp.asarray(raised, jnp.float32), 0.0))
    top = _per_lane(one, grips, reach, known, command, chosen)
    return jnp.where(command.valid, jnp.maximum(z, top), z)


def _command_lanes(*args):
    return _stages(args[:-1], args[-1])[1]


# Maps per pass of the lane program on the CPU: as many as the darkness reflex's retinas (``LANE_CHUNK``),
# a pass of 32 maps holding 96 lanes. Passes of 32 // n_slices maps (as many lanes as the darkness
# reflex's) ran 1.4x slower at batch 64 (4.3x the darkness reflex's cost against 3.1x, one run, paired
# calls; docs/measurements.md); our reading: the slices' mixing and the motor stage run on one lane a
# map, and 10 lanes fill the vector units badly.
LANES_PER_MAP = 1


@jax.jit
def _reflex_coverage(coverage, config):
    k = coverage.shape[-3]
    return over_lanes(_command_lanes, tuple(coverage[..., i, :, :] for i in range(k)), config,
                      lanes_per_sheet=LANES_PER_MAP)


def _map_lanes(height, config):
    return _stages(_map_coverage(height, config), config)[1]


@jax.jit
def _reflex_map(height_map, config):
    """``reflex_height``'s program: each pass of lanes reads its own maps as coverage (``_map_coverage``),
    so that the batch's ``K`` coverage maps are never held at once (at 65,536 maps on an H100 the
    coverage of the whole batch, padded and laid out in lanes, asked for 31 GiB more than the card had,
    where one map a lane is a fifteenth of it)."""
    return over_lanes(_map_lanes, (height_map,), config, lanes_per_sheet=LANES_PER_MAP)


_coverage_of_map = jax.jit(coverage_of_map)


def _check(height, rank: int = 2, what: str = "a height map is an array (..., H, W)") -> jnp.ndarray:
    if not hasattr(height, "shape") or not hasattr(height, "dtype"):
        height = jnp.asarray(height)
    if height.ndim < rank or min(height.shape[height.ndim - rank:], default=1) < 1:
        raise ValueError(f"{what} with H, W >= 1; got shape {tuple(height.shape)}")
    if not (jnp.issubdtype(height.dtype, jnp.floating) or jnp.issubdtype(height.dtype, jnp.integer)):
        raise TypeError(f"{what} of numbers; got dtype {height.dtype}")
    return jnp.asarray(height, jnp.float32)


def _config(config) -> HeightConfig:
    if isinstance(config, ReflexConfig):
        return HeightConfig(reflex=config)
    if not isinstance(config, HeightConfig):
        raise TypeError(f"config is a HeightConfig or a ReflexConfig, got {type(config).__name__}")
    return config


def _check_coverage(coverage, config: HeightConfig) -> jnp.ndarray:
    k = len(coverage_levels(config))
    coverage = _check(coverage, 3, f"coverage is an array (..., {k}, H, W), one map per coverage_levels height,")
    if coverage.shape[-3] != k:
        raise ValueError(f"coverage holds one map per height of coverage_levels(config) {coverage_levels(config)}: "
                         f"(..., {k}, H, W); got shape {tuple(coverage.shape)}")
    return coverage


def reflex_height(height_map, config: HeightConfig | ReflexConfig = HeightConfig()) -> HeightCommand:
    """The grasp reflex on a mean-height map: one command, with its grasp height, per map.

    A sibling of ``tectum.reflex`` (which keeps the darkness retina and ``GraspCommand``). The map is
    read as coverage by the two-level model (``coverage_of_map``, module docstring), then
    ``reflex_coverage``. Where the coverage is known (a depth camera's pixels, ``tectum.sim.camera.coverage``;
    a scene's bodies, ``tectum.sim.heights.coverage``), ``reflex_coverage`` reads it exactly.

    Args:
      height_map: ``(..., H, W)`` mean surface height of each square above the table, cm (= retina
        units); non-finite squares are unknown.
      config: ``HeightConfig`` (a ``ReflexConfig`` is taken with the default slices).
    Returns:
      ``HeightCommand`` with the map's leading shape: ``x, y, theta, width`` as ``GraspCommand``'s, and
      ``z``, the fingertips' height when the fingers close (cm). ``valid`` is False where nothing is
      graspable (flat objects too low to hold from above included). Differentiable in the height map;
      ``jax.jit``-compiled.
    Raises:
      ValueError, TypeError: at trace time, for a map of the wrong rank or dtype, or a wrong config.
    """
    config = _config(config)
    return run_bucketed(lambda h: _reflex_map(h, config), (_check(height_map),), 2)


def reflex_coverage(coverage, config: HeightConfig | ReflexConfig = HeightConfig()) -> HeightCommand:
    """The grasp reflex on per-level coverage: one command, with its grasp height, per scene.

    Args:
      coverage: ``(..., K, H, W)``: the fraction of each square's area covered by something taller
        than each of the ``K`` heights ``coverage_levels(config)`` (cm; ascending), in [0, 1]
        (clipped); non-finite: unknown. On prisms standing on the table and taller than every level,
        each map is the darkness retina, and so are the lowest slice's sheets.
      config: as ``reflex_height``'s.
    Returns:
      ``HeightCommand`` as ``reflex_height``'s. Differentiable in the coverage; ``jax.jit``-compiled.
    Raises:
      ValueError, TypeError: at trace time, for an input of the wrong shape or dtype, or a wrong config.
    """
    config = _config(config)
    return run_bucketed(lambda c: _reflex_coverage(c, config), (_check_coverage(coverage, config),), 3)


@jax.jit
def _height_sheets(coverage, config):
    def one(cov):
        (grip, obstacle, c, weight), cmd = _stages(tuple(cov[..., None]), config)
        squeeze = lambda t: jnp.stack(t)[..., 0]
        return HeightSheets(squeeze(grip), squeeze(obstacle),
                            jnp.stack(c).transpose(3, 0, 1, 2),
                            weight[:, 0], jax.tree_util.tree_map(lambda v: v[0], cmd))
    batch = coverage.shape[:-3]
    out = jax.vmap(one)(coverage.reshape((-1,) + coverage.shape[-3:]))
    return jax.tree_util.tree_map(lambda v: v.reshape(batch + v.shape[1:]), out)


def height_sheets(height_map=None, config: HeightConfig | ReflexConfig = HeightConfig(), *,
                  coverage=None) -> HeightSheets:
    """The slices' sheets, class c firing per slice, the slice weights and the command (for plots), of
    a mean-height map ``(..., H, W)`` or (keyword) of ``coverage`` ``(..., K, H, W)``: give one."""
    config = _config(config)
    if (height_map is None) == (coverage is None):
        raise ValueError("give a height map or coverage, not both")
    if coverage is None:
        coverage = _coverage_of_map(_check(height_map), config)
    return _height_sheets(_check_coverage(coverage, config), config)
