"""The grasp methods a roboticist would put beside the reflex, each ``f(retina [n, H, W], key) ->
GraspCommand`` (leaves ``[n]``), batched and jitted.

  reflex            ``tectum.reflex``: select one region, average within it, veto through the footprint.
  centre_of_gravity Pitts and McCulloch's "feature centre of gravity", the paper's foil: the firing-
                    weighted average of ALL class c excitation over the whole retina (the same c, d, e
                    maps and averaging rules as ``tectum.motor``, membership 1 everywhere), no
                    selection, no awkwardness bias, no veto.
  principal_axis    centroid and second moments of the retina's darkness; fingers along the major axis
                    (they close across the minor one), slot centred on the centroid, of the two
                    approach directions the one nearer the start pose; width = maximum opening.
  random_on_object  slot centre on a random dark square (drawn in proportion to its darkness, uniform
                    within it), uniform random theta, width = maximum opening.
  exhaustive        every pose on a fine grid (``EXHAUSTIVE_STEP`` squares, ``EXHAUSTIVE_ANGLES``
                    directions, ``EXHAUSTIVE_WIDTHS``) scored by the geometric soundness test; the
                    expensive yardstick. See ``exhaustive``.

``METHODS`` maps names to these functions; ``compute(name, ...)`` measures FLOPs per grasp (XLA's cost
analysis of the compiled one-scene program) and wall time per grasp.
"""
from __future__ import annotations

import functools
import math
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import tectum
from tectum import GraspCommand, ReflexConfig
from tectum.concurrence import concurrence, openings
from tectum.detectors import tongue_and_bound
from tectum.hand import FINGER_TOL, INNER_MIN, PALM_TOL, SLOT_MIN, sound

__all__ = ["METHODS", "reflex", "centre_of_gravity", "principal_axis", "random_on_object", "exhaustive",
           "exhaustive_one", "compute", "EXHAUSTIVE_STEP", "EXHAUSTIVE_ANGLES", "EXHAUSTIVE_WIDTHS"]

_EPS = 1e-12


def _safe_div(num, den):
    ok = den > _EPS
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def _wrap(theta):
    return jnp.arctan2(jnp.sin(theta), jnp.cos(theta))


def _awkwardness(x, y, theta, shape, config):
    """The reflex's awkwardness cost (``tectum.select``): turning half a circle costs ``bias_turn``,
    reaching across the retina ``bias_reach``."""
    h, w = shape
    x0, y0, t0 = config.resolved_start_pose(shape)
    return (config.bias_turn * (1 - jnp.cos(theta - t0)) / 2
            + config.bias_reach * jnp.hypot(x - x0, y - y0) / max(h, w))


def _batched(one):
    """Lift ``one(retina [H, W], key, config)`` over a batch ``[n, H, W]`` with one key per scene."""
    @jax.jit
    def run(retina, key, config):
        keys = jax.random.split(key, retina.shape[0])
        return jax.vmap(one, in_axes=(0, 0, None))(retina, keys, config)
    return run


# --- the reflex ---------------------------------------------------------------------------------------

def reflex(retina, key=None, config: ReflexConfig = ReflexConfig()) -> GraspCommand:
    """``tectum.reflex``; ``key`` is unused (the reflex is deterministic)."""
    return tectum.reflex(retina, config)


# --- Pitts-McCulloch feature centre of gravity --------------------------------------------------------

def _centre_of_gravity_one(retina, key, config):
    a, b = tongue_and_bound(retina, config)
    d, e, c = concurrence(a, b, config)
    k, h, w = c.shape
    th = jnp.arange(k) * (2 * jnp.pi / k)
    cos, sin = jnp.cos(th)[:, None, None], jnp.sin(th)[:, None, None]
    o = jnp.asarray(openings(config), jnp.float32)[:, None, None, None]
    o_left = _safe_div(jnp.sum(d * o, 0), jnp.sum(d, 0))
    o_right = _safe_div(jnp.sum(e * o, 0), jnp.sum(e, 0))
    shift = o_left - o_right
    gx = (jnp.arange(w) + 0.5)[None, None, :] - shift * sin
    gy = (jnp.arange(h) + 0.5)[None, :, None] + shift * cos
    held = 2 * (o_left + o_right) - config.max_opening
    total = jnp.sum(c)
    mean = lambda v: _safe_div(jnp.sum(c * v), total)
    theta = jnp.arctan2(mean(sin), mean(cos))
    x = mean(gx) - config.finger_length / 2 * jnp.cos(theta)
    y = mean(gy) - config.finger_length / 2 * jnp.sin(theta)
    width = jnp.minimum(jnp.clip(mean(held), 0.0, None) + 2 * config.clearance, config.max_opening)
    valid = total > config.min_strength
    return GraspCommand(x, y, theta, width, total, valid)


_cog = _batched(_centre_of_gravity_one)


def centre_of_gravity(retina, key=None, config: ReflexConfig = ReflexConfig()) -> GraspCommand:
    """Pitts-McCulloch feature centre of gravity: ``tectum.motor``'s averages over every class c cell
    of the retina (uniform membership), unbiased, without selection or veto. ``key`` is unused."""
    return _cog(jnp.asarray(retina, jnp.float32), _key(key), config)


# --- principal axis -------------------------------------------------------------------------------------

def _principal_axis_one(retina, key, config):
    h, w = retina.shape
    xs = (jnp.arange(w) + 0.5)[None, :]
    ys = (jnp.arange(h) + 0.5)[:, None]
    m = jnp.sum(retina)
    cx, cy = _safe_div(jnp.sum(retina * xs), m), _safe_div(jnp.sum(retina * ys), m)
    sxx = _safe_div(jnp.sum(retina * (xs - cx) ** 2), m)
    syy = _safe_div(jnp.sum(retina * (ys - cy) ** 2), m)
    sxy = _safe_div(jnp.sum(retina * (xs - cx) * (ys - cy)), m)
    major = 0.5 * jnp.arctan2(2 * sxy, sxx - syy)
    half_l = config.finger_length / 2
    thetas = jnp.stack([major, major + jnp.pi])
    px, py = cx - half_l * jnp.cos(thetas), cy - half_l * jnp.sin(thetas)
    pick = jnp.argmin(_awkwardness(px, py, thetas, (h, w), config))
    width = jnp.asarray(config.max_opening, jnp.float32)
    return GraspCommand(px[pick], py[pick], _wrap(thetas[pick]), width, m, m > 0)


_pa = _batched(_principal_axis_one)


def principal_axis(retina, key=None, config: ReflexConfig = ReflexConfig()) -> GraspCommand:
    """Centroid and second moments of darkness: fingers along the major axis, slot centred on the
    centroid, the approach of the two nearer the start pose (the reflex's awkwardness cost), width the
    maximum opening. ``key`` is unused."""
    return _pa(jnp.asarray(retina, jnp.float32), _key(key), config)


# --- random grasps on the object ---------------------------------------------------------------------

def _random_one(retina, key, config):
    h, w = retina.shape
    k_cell, k_jit, k_theta = jax.random.split(key, 3)
    flat = retina.ravel()
    cell = jax.random.categorical(k_cell, jnp.log(jnp.clip(flat, 0.0, None) + 1e-30))
    i, j = cell // w, cell % w
    jx, jy = jax.random.uniform(k_jit, (2,))
    theta = jax.random.uniform(k_theta, (), minval=-jnp.pi, maxval=jnp.pi)
    half_l = config.finger_length / 2
    x = j + jx - half_l * jnp.cos(theta)
    y = i + jy - half_l * jnp.sin(theta)
    m = jnp.sum(flat)
    return GraspCommand(x, y, theta, jnp.asarray(config.max_opening, jnp.float32), m, m > 0)


_rand = _batched(_random_one)


def random_on_object(retina, key=None, config: ReflexConfig = ReflexConfig()) -> GraspCommand:
    """Slot centre on a dark square drawn in proportion to its darkness (uniform within the square),
    uniform theta, width the maximum opening."""
    return _rand(jnp.asarray(retina, jnp.float32), _key(key), config)


def _key(key):
    if key is None:
        return jax.random.PRNGKey(0)
    if isinstance(key, (int, np.integer)):
        return jax.random.PRNGKey(int(key))
    return key


# --- exhaustive search ---------------------------------------------------------------------------------

EXHAUSTIVE_STEP = 0.5  # squares between neighbouring palm positions
EXHAUSTIVE_ANGLES = 72  # approach directions, every 5 degrees
EXHAUSTIVE_WIDTHS = (2.0, 3.0, 4.0, 5.0)  # finger openings tried
_SAMPLE = 0.25  # squares between the screening samples (1/16 square of area each)
_TOP_PER_ANGLE = 4  # screened candidates kept per angle ...
_VERIFY = 8  # ... of which the best are checked with the exact test
_CLOSENESS = 0.5  # weight of nearness to the start pose in the score
_BRUSH = 20.0  # cost per square of darkness under a finger or the palm (sound allows 0.25)
_MARGIN = 0.5  # squares of slot next to each finger and the palm whose darkness does not count


def _multiple(v, q):
    return abs(v / q - round(v / q)) < 1e-9


def exhaustive_grid(shape, config):
    """(pose radius Rp, sample radius R, poses per axis P, first pose boundary index k0)."""
    h, w = shape
    rp = math.ceil(math.hypot(h, w) / 2 / EXHAUSTIVE_STEP) * EXHAUSTIVE_STEP
    reach = max(config.finger_length, max(EXHAUSTIVE_WIDTHS) / 2 + config.finger_width, config.finger_width)
    r = rp + math.ceil(reach / EXHAUSTIVE_STEP) * EXHAUSTIVE_STEP
    p = int(round(2 * rp / EXHAUSTIVE_STEP)) + 1
    return rp, r, p, int(round((r - rp) / _SAMPLE))


def _frame_image(retina, phi, r):
    """Darkness ``[N, N]`` at the midpoints of a grid of ``_SAMPLE`` cells in the frame of angle ``phi``
    centred on the retina's centre: entry ``[i, k]`` at ``s = -r + (i + 1/2) _SAMPLE`` along ``phi``,
    ``t = -r + (k + 1/2) _SAMPLE`` along its left normal."""
    h, w = retina.shape
    n = int(round(2 * r / _SAMPLE))
    g = -r + (jnp.arange(n) + 0.5) * _SAMPLE
    s, t = g[:, None], g[None, :]
    c, sn = jnp.cos(phi), jnp.sin(phi)
    px = w / 2 + s * c - t * sn
    py = h / 2 + s * sn + t * c
    i, j = jnp.floor(py).astype(jnp.int32), jnp.floor(px).astype(jnp.int32)
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    return jnp.where(inside, retina[jnp.clip(i, 0, h - 1), jnp.clip(j, 0, w - 1)], 0.0)


def _screen(image, phi, shape, config):
    """Soundness and score of every pose at angle ``phi`` from its frame image, by summed-area tables.

    Returns ``(score [n_widths, P, P], s_pose [P], t_pose [P])`` with ``-inf`` where a pose fails the
    screen (the same thresholds as ``tectum.hand.sound``, on the ``_SAMPLE`` quadrature)."""
    rp, r, p, k0 = exhaustive_grid(shape, config)
    step = int(round(EXHAUSTIVE_STEP / _SAMPLE))
    l, fw = config.finger_length, config.finger_width
    cs = jnp.pad(jnp.cumsum(image, 0), ((1, 0), (0, 0)))
    area = _SAMPLE * _SAMPLE

    def along(a, b):  # [P, N]: sums over s in [s_p + a, s_p + b] for every pose row
        ia, ib = k0 + int(round(a / _SAMPLE)), k0 + int(round(b / _SAMPLE))
        hi = jax.lax.slice(cs, (ib, 0), (ib + step * (p - 1) + 1, cs.shape[1]), (step, 1))
        lo = jax.lax.slice(cs, (ia, 0), (ia + step * (p - 1) + 1, cs.shape[1]), (step, 1))
        return jnp.pad(jnp.cumsum(hi - lo, 1), ((0, 0), (1, 0)))

    def across(ct, a, b):  # [P, P]: then over t in [t_p + a, t_p + b]
        ia, ib = k0 + int(round(a / _SAMPLE)), k0 + int(round(b / _SAMPLE))
        hi = jax.lax.slice(ct, (0, ib), (ct.shape[0], ib + step * (p - 1) + 1), (1, step))
        lo = jax.lax.slice(ct, (0, ia), (ct.shape[0], ia + step * (p - 1) + 1), (1, step))
        return (hi - lo) * area

    full, half, palm_rows = along(0.0, l), along(0.0, l / 2), along(-fw, 0.0)
    base_rows = along(0.0, _MARGIN)
    poses = -rp + EXHAUSTIVE_STEP * jnp.arange(p)
    sp, tp = poses[:, None], poses[None, :]
    c, sn = jnp.cos(phi), jnp.sin(phi)
    x = shape[1] / 2 + sp * c - tp * sn
    y = shape[0] / 2 + sp * sn + tp * c
    near = jnp.exp(-_awkwardness(x, y, phi, shape, config))
    scores = []
    for width in EXHAUSTIVE_WIDTHS:
        hw = width / 2
        slot, inner = across(full, -hw, hw), across(half, -hw, hw)
        left, right = across(full, hw, hw + fw), across(full, -hw - fw, -hw)
        palm = across(palm_rows, -hw - fw, hw + fw)
        ok = ((left <= FINGER_TOL) & (right <= FINGER_TOL) & (palm <= PALM_TOL) & (slot >= SLOT_MIN)
              & (inner >= INNER_MIN))
        margin = (across(full, hw - _MARGIN, hw) + across(full, -hw, -hw + _MARGIN)
                  + across(base_rows, -hw, hw))
        score = slot + inner - margin - _BRUSH * (left + right + palm) + _CLOSENESS * near
        scores.append(jnp.where(ok, score, -jnp.inf))
    return jnp.stack(scores), poses


def exhaustive_one(retina, config: ReflexConfig = ReflexConfig()) -> GraspCommand:
    """Exhaustive search on one retina ``[H, W]``: every pose of the grid, the best sound one.

    Grid: palm positions every ``EXHAUSTIVE_STEP`` squares over the disc that holds the retina (on axes
    turned with each angle: for angle ``phi`` the palm is at ``centre + s u + t n`` with ``s, t``
    multiples of the step), ``EXHAUSTIVE_ANGLES`` approach directions, ``EXHAUSTIVE_WIDTHS`` openings:
    72 x 4 x 143^2 = 5.9 million poses on the paper's 50 x 50 retina.

    Scoring: each pose's dark area under the slot, its inner half, both fingers and the palm, from
    summed-area tables of the retina sampled every ``_SAMPLE`` squares in the pose's own frame (the hand's
    parts are rectangles in that frame, with edges on the sample grid, so every pose costs a few table
    look-ups). A pose passes the screen under ``tectum.hand.sound``'s thresholds; its score is
    ``slot + inner - margin - 20 (left + right + palm) + 0.5 exp(-awkwardness)``: more object held and
    deeper, not counting the ``_MARGIN`` strips of slot along each finger and the palm (so the object
    sits clear of the hand: a finger that brushes it in the retina lands on it in the trial), a heavy
    cost for any darkness under the fingers or palm, then nearness to the start pose as the reflex's
    bias measures it. The best
    ``_TOP_PER_ANGLE`` poses per angle compete; the ``_VERIFY`` best are checked with the exact
    ``tectum.hand.sound`` and the best that passes is the command. ``valid`` is False when none passes.
    Angles a quarter turn apart share one sampled image (a 90 degree rotation of the sample grid).
    """
    shape = retina.shape
    if not (_multiple(config.finger_length / 2, _SAMPLE) and _multiple(config.finger_width, _SAMPLE)
            and all(_multiple(w / 2, _SAMPLE) and w <= config.max_opening for w in EXHAUSTIVE_WIDTHS)):
        raise ValueError("exhaustive search needs hand sizes on its sample grid and widths <= max_opening")
    rp, r, p, _ = exhaustive_grid(shape, config)
    if EXHAUSTIVE_ANGLES % 4:
        raise ValueError("EXHAUSTIVE_ANGLES must be a multiple of 4")
    quarter = EXHAUSTIVE_ANGLES // 4
    base = jnp.arange(quarter) * (2 * jnp.pi / EXHAUSTIVE_ANGLES)
    images = jax.vmap(lambda phi: _frame_image(retina, phi, r))(base)  # [q, N, N]
    # the frame of phi + pi/2 has s' = t, t' = -s: image'[i, k] = image[N - 1 - k, i]
    rotated = [images]
    for _ in range(3):
        rotated.append(jnp.flip(jnp.swapaxes(rotated[-1], 1, 2), 2))
    images = jnp.concatenate(rotated)  # [4q, N, N], angle order: quarter-turn blocks
    phis = jnp.concatenate([base + k * jnp.pi / 2 for k in range(4)])
    scores, poses = jax.vmap(lambda im, phi: _screen(im, phi, shape, config)[0])(images, phis), \
        -rp + EXHAUSTIVE_STEP * jnp.arange(p)
    n_a, n_w = scores.shape[:2]
    flat = scores.reshape(n_a, -1)
    top, idx = jax.lax.top_k(flat, _TOP_PER_ANGLE)  # [A, T]
    best, pick = jax.lax.top_k(top.ravel(), _VERIFY)
    a = pick // _TOP_PER_ANGLE
    cell = idx.ravel()[pick]
    wi, si, ti = cell // (p * p), (cell // p) % p, cell % p
    phi = phis[a]
    s, t = poses[si], poses[ti]
    x = shape[1] / 2 + s * jnp.cos(phi) - t * jnp.sin(phi)
    y = shape[0] / 2 + s * jnp.sin(phi) + t * jnp.cos(phi)
    width = jnp.asarray(EXHAUSTIVE_WIDTHS, jnp.float32)[wi]
    theta = _wrap(phi)
    cands = GraspCommand(x, y, theta, width, best, jnp.isfinite(best))
    exact = jax.vmap(lambda cmd: sound(retina, cmd, config.hand))(cands)
    ok = exact & jnp.isfinite(best)
    choice = jnp.argmax(jnp.where(ok, best, -jnp.inf))
    out = jax.tree_util.tree_map(lambda v: v[choice], cands)
    return out._replace(strength=jnp.where(ok[choice], out.strength, 0.0), valid=ok[choice])


@functools.partial(jax.jit, static_argnames=("chunk",))
def _exhaustive(retina, config, chunk):
    return jax.lax.map(lambda r: exhaustive_one(r, config), retina, batch_size=chunk)


def exhaustive(retina, key=None, config: ReflexConfig = ReflexConfig(), chunk: int = 4) -> GraspCommand:
    """``exhaustive_one`` over a batch ``[n, H, W]``, ``chunk`` scenes at a time (memory: ~40 MB of
    intermediates per scene on the 50 x 50 retina). ``key`` is unused."""
    return _exhaustive(jnp.asarray(retina, jnp.float32), config, chunk)


METHODS: dict[str, Callable] = {
    "reflex": reflex,
    "centre_of_gravity": centre_of_gravity,
    "principal_axis": principal_axis,
    "random_on_object": random_on_object,
    "exhaustive": exhaustive,
}

_ONE = {
    "reflex": lambda r, key, config: tectum.reflex(r[None], config),
    "centre_of_gravity": lambda r, key, config: _centre_of_gravity_one(r, key, config),
    "principal_axis": lambda r, key, config: _principal_axis_one(r, key, config),
    "random_on_object": lambda r, key, config: _random_one(r, key, config),
    "exhaustive": lambda r, key, config: exhaustive_one(r, config),
}


def flops_per_grasp(name: str, shape=(50, 50), config: ReflexConfig = ReflexConfig()):
    """FLOPs of one grasp: XLA's cost analysis of the compiled one-scene program (None where the
    backend gives none). Gathers and table look-ups count as memory traffic, not FLOPs, so
    ``bytes_per_grasp`` is reported beside it."""
    f = jax.jit(functools.partial(_ONE[name], config=config))
    compiled = f.lower(jnp.zeros(shape, jnp.float32), jax.random.PRNGKey(0)).compile()
    cost = compiled.cost_analysis()
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    if not cost:
        return None, None
    return float(cost.get("flops", float("nan"))), float(cost.get("bytes accessed", float("nan")))


def compute(name: str, retina, key=None, config: ReflexConfig = ReflexConfig(), repeats: int = 1):
    """Compute per grasp for method ``name`` on ``retina [n, H, W]``: a dict with ``flops_per_grasp``,
    ``bytes_per_grasp``, ``compile_s`` (first call) and ``seconds_per_grasp`` (best of ``repeats`` timed
    calls after it), and the commands of the last call."""
    f = METHODS[name]
    retina = jnp.asarray(retina, jnp.float32)
    t0 = time.perf_counter()
    jax.block_until_ready(f(retina, key, config=config))
    compile_s = time.perf_counter() - t0
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        cmd = jax.block_until_ready(f(retina, key, config=config))
        best = min(best, time.perf_counter() - t0)
    flops, nbytes = flops_per_grasp(name, retina.shape[-2:], config)
    return dict(flops_per_grasp=flops, bytes_per_grasp=nbytes, compile_s=compile_s,
                seconds_per_grasp=best / retina.shape[0]), cmd
