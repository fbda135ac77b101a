"""The grasp reflex in the paper's own serial organisation: lists of active cells, no sheets.

Paper: "The implementation is for a serial computer, thus where layers of parallel operating cell
types would exist in animals, this implementation simply maintains lists of the location, orientation
and level of excitation of active 'cells'." and "In the current, serial implementation, a list is
created with an element for each class a cell which has a non-zero level of excitation, and similarly
for class b."

This module computes the same reflex as ``tectum.reflex`` (same kernels, same stencils, same bias,
regions, softmax, motor command and veto; see those modules for the science) but organised as the
paper's program was. Every stage reads and writes *lists* of records ``(i, j, k, excitation)``: the
location (row ``i``, column ``j``), orientation index ``k`` and firing of one active cell, as numpy
structured arrays (``CELL``; d and e cells also carry their finger opening). The stages:

  a, b  The dark squares are listed (``retina > 0``). A cell can fire only if its excitatory field
        covers one of them, so its candidates are the dark squares moved back by each offset of the
        excitatory kernel's support (``tectum.detectors.kernels``). Each candidate's firing is the
        dot product of the kernels with its local retina patch; cells with zero firing are dropped.
  d, e  For every a cell and opening ``o_j`` the b cells under each finger's middle are looked up in
        the b list (sorted keys, binary search) and read with the bilinear weights of the parallel
        shift stencils.
  c     ``mean_j d * mean_j e`` on the same a cell, kept where non-zero.
  select  The awkwardness bias per c cell; each c cell adds its biased firing to the regions that
        hold it, which lists the non-empty regions. The softmax runs over all ``K H W`` regions: the
        empty ones each contribute ``exp(-P_max / scale)`` and are counted, not enumerated.
  motor  Firing-weighted means over the c list with its membership, then the fit of the hand by
        negative information (a numpy transcription of ``tectum.fit``: the sub-square picture of the
        partly dark squares only, the frame image at the command, the pose winner-take-all), the
        averaged command first and the region's most excited cell if the average has no sound pose.

The retina's own adaptation (``tectum.adapt``, on by default) runs first, on numpy in float64: the
same code as the parallel stage's, so serial and parallel read the same adapted retina (and the fit the same
picture of it, ``tectum.adapt.fit_picture``).

Dense maps. Nothing here has the shape of the retina except the retina itself: the only whole-retina
operations are the retina's adaptation, the finiteness check and listing the dark squares (a boolean
``[H, W]`` and the index list). There is no convolution, no padded copy, no ``[K, H, W]`` array; patches are gathered with
clipped indices. Cost and memory scale with the number of active cells, not the retina's area;
``tests/test_serial.py`` checks this with ``tracemalloc`` on a large, mostly empty retina.

All arithmetic is float64; the parallel sheets are float32, so the two agree to float32 rounding,
except where a threshold (the footprint veto, a tie in the fallback's argmax) falls within it.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from tectum import fit as _fit
from tectum._numerics import EPS, RANGE_TOL, openings
from tectum.adapt import adapt
from tectum.config import ReflexConfig
from tectum.detectors import kernels
from tectum.hand import FINGER_TOL, HAND, INNER_MIN, PALM_TOL, SLOT_MIN, UNSEEN_TOL, Hand, as_hand
from tectum.motor import GraspCommand

__all__ = ["edge_ramps", "fit", "CELL", "FINGER_CELL", "REGION", "SerialSheets", "reflex", "sheets", "footprint", "sound"]

CELL = np.dtype([("i", np.int64), ("j", np.int64), ("k", np.int64), ("excitation", np.float64)])
FINGER_CELL = np.dtype(CELL.descr + [("opening", np.int64)])
REGION = np.dtype(CELL.descr + [("winner", np.float64)])

_SUB = 8  # as tectum.hand.footprint: quadrature points per unit length


class SerialSheets(NamedTuple):
    """The lists of one serial reflex, each a structured array sorted by ``(k, i, j)``.

    retina: ``[H, W]`` float64, the adapted retina the lists read (``tectum.adapt``).
    a, b: ``CELL`` lists of the class a and b cells with non-zero firing.
    d, e: ``FINGER_CELL`` lists (``opening`` indexes ``tectum.concurrence.openings``).
    c: ``CELL`` list of non-zero palm cells.
    regions: ``REGION`` list of the non-empty regions: pooled biased c firing and softmax weight.
    zero_regions: how many of the ``K H W`` regions are empty.
    zero_winner: the softmax weight of each empty region.
    membership: ``[len(c)]`` each c cell's share of the chosen region.
    command: the ``GraspCommand`` (Python floats and a bool).
    """
    retina: np.ndarray
    a: np.ndarray
    b: np.ndarray
    d: np.ndarray
    e: np.ndarray
    c: np.ndarray
    regions: np.ndarray
    zero_regions: int
    zero_winner: float
    membership: np.ndarray
    command: GraspCommand


def _cells(i, j, k, v, dtype=CELL, **extra) -> np.ndarray:
    out = np.empty(len(v), dtype)
    out["i"], out["j"], out["k"], out["excitation"] = i, j, k, v
    for name, val in extra.items():
        out[name] = val
    return out


def _gather(retina, i, j):
    """``retina[i, j]`` for index arrays, zero beyond the retina."""
    h, w = retina.shape
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    return np.where(inside, retina[np.clip(i, 0, h - 1), np.clip(j, 0, w - 1)], 0.0)


def _candidates(dark, support, shape):
    """Cells whose field (offsets ``support [n, 2]``) covers a dark square: unique sorted (i, j)."""
    h, w = shape
    cells = (dark[:, None, :] - support[None, :, :]).reshape(-1, 2)
    cells = cells[(cells[:, 0] >= 0) & (cells[:, 0] < h) & (cells[:, 1] >= 0) & (cells[:, 1] < w)]
    keys = np.unique(cells[:, 0] * w + cells[:, 1])
    return keys // w, keys % w


def _detector_lists(retina, config):
    """Class a and b lists (``CELL``): local dot products of the area kernels at candidate cells."""
    kern = kernels(config).astype(np.float64)  # [K, 4, S, S]
    r = kern.shape[-1] // 2
    g = float(config.inhibition)
    w, l = config.max_opening, config.finger_length
    dark = np.argwhere(retina > 0)
    offs = np.arange(-r, r + 1)
    a_out, b_out = [], []
    for k in range(config.n_orient):
        for excite, inhibit, norm, out in ((0, 1, w * l, a_out), (2, 3, w * l / 2, b_out)):
            support = np.argwhere(kern[k, excite] != 0) - r
            ci, cj = _candidates(dark, support, retina.shape)
            patch = _gather(retina, ci[:, None, None] + offs[None, :, None], cj[:, None, None] + offs[None, None, :])
            e_in = np.einsum("nab,ab->n", patch, kern[k, excite])
            i_in = np.einsum("nab,ab->n", patch, kern[k, inhibit])
            fire = e_in / norm * np.exp(-g * i_in)
            keep = fire > 0
            out.append(_cells(ci[keep], cj[keep], k, fire[keep]))
    return np.concatenate(a_out), np.concatenate(b_out)


def _read(b_keys, b_vals, ti, tj, shape):
    """Firing of the b cells at ``(ti, tj)`` from one orientation's sorted list; zero where absent."""
    h, w = shape
    if len(b_keys) == 0:
        return np.zeros(len(ti))
    key = ti * w + tj
    pos = np.minimum(np.searchsorted(b_keys, key), len(b_keys) - 1)
    found = (ti >= 0) & (ti < h) & (tj >= 0) & (tj < w) & (b_keys[pos] == key)
    return np.where(found, b_vals[pos], 0.0)


def _bilinear_taps(off):
    """The shift stencil's non-zero taps ``[(d, weight)]`` along one axis for offset ``off``."""
    d0 = math.floor(off)
    taps = [(d, 1.0 - abs(off - d)) for d in (d0, d0 + 1)]
    return [(d, wt) for d, wt in taps if wt > 0]


def _concurrence_lists(a, b, config, shape):
    """Class d, e (``FINGER_CELL``) and c (``CELL``) lists from the a and b lists."""
    n, m = config.n_orient, config.n_openings
    dist = openings(config) + config.finger_width / 2
    by_k = {}
    for k in range(n):
        sel = b[b["k"] == k]
        by_k[k] = (sel["i"] * shape[1] + sel["j"], sel["excitation"])  # sorted: b is built in key order
    d_out, e_out, c_out = [], [], []
    for k in range(n):
        cells = a[a["k"] == k]
        ai, aj, av = cells["i"], cells["j"], cells["excitation"]
        th = 2 * math.pi * k / n
        nx, ny = -math.sin(th), math.cos(th)
        means = []
        for side, src, out in ((1.0, k, d_out), (-1.0, (k + n // 2) % n, e_out)):
            keys, vals = by_k[src]
            total = np.zeros(len(av))
            for jo in range(m):
                ox, oy = side * dist[jo] * nx, side * dist[jo] * ny
                room = np.zeros(len(av))
                for dy, wy in _bilinear_taps(oy):
                    for dx, wx in _bilinear_taps(ox):
                        room += wy * wx * _read(keys, vals, ai + dy, aj + dx, shape)
                fire = av * room
                keep = fire > 0
                out.append(_cells(ai[keep], aj[keep], k, fire[keep], FINGER_CELL, opening=jo))
                total += fire
            means.append(total / m)
        c = np.sqrt(means[0] * means[1])
        keep = c > 0
        c_out.append(_cells(ai[keep], aj[keep], k, c[keep]))
    return np.concatenate(d_out), np.concatenate(e_out), np.concatenate(c_out)


def _awkwardness(c, config, shape):
    """The multiplicative bias of ``tectum.select.awkwardness`` at each c cell, ``[len(c)]``."""
    h, w = shape
    n, l = config.n_orient, config.finger_length
    if config.start_pose is None:
        x0, y0, t0 = float(w), h / 2.0, math.pi
    else:
        x0, y0, t0 = (float(v) for v in np.asarray(config.start_pose, np.float64))
    th = c["k"] * (2 * math.pi / n)
    px = c["j"] + 0.5 - (l / 2) * np.cos(th)
    py = c["i"] + 0.5 - (l / 2) * np.sin(th)
    reach = np.hypot(px - x0, py - y0) / max(h, w)
    turn = (1 - np.cos(th - t0)) / 2
    return np.exp(-float(config.bias_turn) * turn - float(config.bias_reach) * reach)


def _select(c, config, shape):
    """Regions, soft winner-take-all and membership from the c list.

    Returns ``(regions, zero_regions, zero_winner, membership, strength)`` (see ``SerialSheets``).
    """
    h, w = shape
    n, ro, rs = config.n_orient, config.region_orients, config.region_size
    if len(c) == 0:
        return np.empty(0, REGION), n * h * w, 1.0 / (n * h * w), np.zeros(0), 0.0
    biased = c["excitation"] * _awkwardness(c, config, shape)
    dk = np.arange(n) if ro == n else np.arange(-(ro // 2), ro // 2 + 1)
    ds = np.arange(-(rs // 2), rs // 2 + 1)
    # The regions that hold each c cell: [n_c, ro, rs, rs] centres.
    rk = (c["k"][:, None, None, None] + dk[None, :, None, None]) % n
    ri = c["i"][:, None, None, None] + ds[None, None, :, None]
    rj = c["j"][:, None, None, None] + ds[None, None, None, :]
    rk, ri, rj = (np.broadcast_to(v, (len(c), len(dk), rs, rs)).reshape(len(c), -1) for v in (rk, ri, rj))
    inside = (ri >= 0) & (ri < h) & (rj >= 0) & (rj < w)
    keys = np.where(inside, (rk * h + ri) * w + rj, -1)
    uniq, inverse = np.unique(keys[inside], return_inverse=True)
    pooled = np.bincount(inverse, np.broadcast_to(biased[:, None], keys.shape)[inside], len(uniq))
    top = pooled.max()
    scale = float(config.temperature) * top + 1e-12
    zero_regions = n * h * w - len(uniq)
    expo = np.exp((pooled - top) / scale)
    zero_expo = math.exp(-top / scale)
    total = expo.sum() + zero_regions * zero_expo
    winner = expo / total
    regions = _cells(uniq // w % h, uniq % w, uniq // (h * w), pooled, REGION, winner=winner)
    # Every region holding a c cell holds positive biased firing, so none of them is empty.
    share = np.zeros(keys.shape)
    share[inside] = winner[inverse]
    membership = share.sum(1)
    strength = float(np.sum(winner * pooled))
    return regions, zero_regions, zero_expo / total, membership, strength


def _mean_opening(cells, index, n_c, opening):
    """Per c cell: the firing-weighted mean opening of its d (or e) cells, as ``tectum._numerics.safe_div``."""
    num = np.bincount(index, cells["excitation"] * opening[cells["opening"]], n_c)
    den = np.bincount(index, cells["excitation"], n_c)
    return np.where(den > EPS, num / np.where(den > EPS, den, 1.0), 0.0)


def _command(c, held, gx, gy, weight, strength, config):
    total = float(weight.sum())

    def mean(v):
        return float(np.sum(weight * v)) / total if total > EPS else 0.0

    th = c["k"] * (2 * math.pi / config.n_orient)
    theta = math.atan2(mean(np.sin(th)), mean(np.cos(th)))
    x = mean(gx) - config.finger_length / 2 * math.cos(theta)
    y = mean(gy) - config.finger_length / 2 * math.sin(theta)
    width = min(max(mean(held), 0.0) + 2 * float(config.clearance), config.max_opening)
    return GraspCommand(x, y, theta, width, strength, total > 0)


def _regional(c, held, gx, gy, regions, strength, config):
    """Each orientation's winning region's command, strongest first (``tectum.fit.regional``): per
    orientation the region of largest pooled firing (the first in (row, column) order), its c cells'
    firing-weighted command."""
    n, half, ho = config.n_orient, config.region_size // 2, config.region_orients // 2
    found = []
    for k in range(n):
        mine = regions[regions["k"] == k]  # sorted in (i, j) order
        if len(mine) == 0:
            continue
        r = mine[int(np.argmax(mine["excitation"]))]
        turn = np.abs((c["k"] - k + n // 2) % n - n // 2)
        member = ((turn <= ho) | (config.region_orients == n)) & (np.abs(c["i"] - r["i"]) <= half) \
            & (np.abs(c["j"] - r["j"]) <= half)
        found.append((-float(r["excitation"]), k, _command(c, held, gx, gy, np.where(member, c["excitation"], 0.0),
                                                           strength, config)))
    return [cmd for _, _, cmd in sorted(found, key=lambda v: v[:2])]


def _motor(retina, c, d, e, membership, strength, config, shape, seen=None, regions=None, noise=0.0):
    """The averaged command over the chosen region, vetoed by its footprint, with the fallback to the
    region's most excited cell (``tectum.motor.motor_command``); with the fit, the fallbacks of
    ``tectum.fit.candidates`` (``regions``: the selection's region list; ``noise``: the adaptation's
    sensor-noise estimate, ``tectum.fit.poses``)."""
    if len(c) == 0:
        return GraspCommand(0.0, 0.0, 0.0, 0.0, strength, False)
    h, w = shape
    opening = openings(config)
    c_key = (c["k"] * h + c["i"]) * w + c["j"]  # sorted: c is built in (k, i, j) order

    def index(cells):
        key = (cells["k"] * h + cells["i"]) * w + cells["j"]
        pos = np.searchsorted(c_key, key)
        hit = (pos < len(c_key)) & (c_key[np.minimum(pos, len(c_key) - 1)] == key)
        return cells[hit], pos[hit]

    o_left = _mean_opening(*index(d), len(c), opening)
    o_right = _mean_opening(*index(e), len(c), opening)
    shift = o_left - o_right
    th = c["k"] * (2 * math.pi / config.n_orient)
    gx = c["j"] + 0.5 - shift * np.sin(th)
    gy = c["i"] + 0.5 + shift * np.cos(th)
    held = 2 * (o_left + o_right) - config.max_opening
    region = c["excitation"] * membership
    averaged = _command(c, held, gx, gy, region, strength, config)
    best_w = np.zeros(len(c))
    best = int(np.argmax(region))  # first maximum in (k, i, j) order, as argmax of the dense map
    best_w[best] = region[best]
    fallback = _command(c, held, gx, gy, best_w, strength, config)
    if not config.fit:  # the footprint veto: the averaged command, else the strongest cell's, if sound
        ok_avg = averaged.valid and sound(retina, averaged, config, seen)
        ok_best = fallback.valid and sound(retina, fallback, config, seen)
        out = averaged if ok_avg or not ok_best else fallback
        return out._replace(valid=bool(ok_avg or ok_best))
    ramps = edge_ramps(retina)
    others = lambda: _regional(c, held, gx, gy, regions, strength, config)
    found, rank = averaged._replace(valid=False), None  # as tectum.fit.choose: the best (grade, score)
    for cand in _fit.candidates(averaged, others, config.finger_length, np):  # until a clean full-hand pose
        if cand.valid:
            x, y, width, ok, grade, score = fit(retina, ramps, cand, config, seen, noise)
            if ok and (rank is None or (grade, score) > rank):
                found, rank = cand._replace(x=x, y=y, width=width, valid=True), (grade, score)
            if rank is not None and rank[0] == _fit.FULL + _fit.CLEAN:
                break
    return found


def edge_ramps(retina):
    """``tectum.fit.edge_ramps`` in numpy, as a list: ``(keys, abc)``, the sorted flat indices
    ``i W + j`` of the partly dark squares that have a darkness gradient and their ramps ``[n, 3]``;
    every other square keeps its plain darkness. Only their 3 x 3 neighbourhoods are read."""
    h, w = retina.shape
    part = np.argwhere(retina > _fit.PART_EPS)  # the dark list (less residues: tectum.fit.PART_EPS) ...
    part = part[retina[part[:, 0], part[:, 1]] < 1 - _fit.PART_EPS]  # ... less its full squares
    if len(part) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    i, j = part[:, 0], part[:, 1]
    at = lambda di, dj: _gather(retina, i + di, j + dj)
    gx = (at(-1, 1) + 2 * at(0, 1) + at(1, 1)) - (at(-1, -1) + 2 * at(0, -1) + at(1, -1))
    gy = (at(1, -1) + 2 * at(1, 0) + at(1, 1)) - (at(-1, -1) + 2 * at(-1, 0) + at(-1, 1))
    norm = np.hypot(gx, gy)
    edge = norm > _fit.GRAD_EPS
    i, j, gx, gy, norm = i[edge], j[edge], gx[edge], gy[edge], norm[edge]
    nx, ny, v = gx / norm, gy / norm, retina[i, j]
    a, b = np.maximum(np.abs(nx), np.abs(ny)), np.minimum(np.abs(nx), np.abs(ny))

    def tau(p):
        corner = (a + b) / 2 - np.sqrt(np.maximum(2 * a * b * p, 0.0))
        return np.where(2 * a * p <= b, corner, a * (0.5 - p))

    t = np.where(v <= 0.5, tau(v), -tau(1.0 - v))
    k = float(_fit.SAMPLES)
    return i * w + j, np.stack([k * nx, k * ny, 0.5 - k * t], -1)


def fit(retina, ramps, command, config, seen=None, noise=0.0):
    """``tectum.fit.fit`` in numpy, for one command on ``retina [H, W]`` with its ``edge_ramps`` (and
    the squares ``seen``, default all; the sensor-noise estimate ``noise``): ``(x, y, width, ok, grade,
    score)`` (``tectum.fit.best_pose``). The frame images are built from the list of edge squares; the
    poses are read by ``tectum.fit.poses`` itself."""
    ds, dt, ws = _fit.pose_grid(config.max_opening)
    s, t, _, _ = _fit.frame(float(config.max_opening), float(config.finger_length), float(config.finger_width))
    h, w = retina.shape
    keys, abc = ramps
    c, sn = math.cos(command.theta), math.sin(command.theta)
    px = command.x + s[:, None] * c - t[None, :] * sn
    py = command.y + s[:, None] * sn + t[None, :] * c
    j, i = np.floor(px), np.floor(py)
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    ii, jj = np.clip(i, 0, h - 1).astype(np.int64), np.clip(j, 0, w - 1).astype(np.int64)
    img = retina[ii, jj].astype(np.float64)
    if len(keys):
        pos = np.minimum(np.searchsorted(keys, ii * w + jj), len(keys) - 1)
        hit = keys[pos] == ii * w + jj
        r = abc[pos]
        ramp = np.clip(r[..., 0] * (px - j - 0.5) + r[..., 1] * (py - i - 0.5) + r[..., 2], 0.0, 1.0)
        img = np.where(hit, ramp, img)
    if seen is not None:
        inside = inside & np.asarray(seen, bool)[ii, jj]
    scores, grades = _fit.poses(np.where(inside, img, 0.0), np.where(inside, 0.0, 1.0), config.hand, np, noise)
    best, ok, grade, score = _fit.best_pose(scores, grades, np)
    wi, si, ti = np.unravel_index(int(best), scores.shape)
    x = command.x + ds[si] * c - dt[ti] * sn
    y = command.y + ds[si] * sn + dt[ti] * c
    return float(x), float(y), float(ws[wi]), bool(ok), int(grade), float(score)


class Footprint(NamedTuple):
    """Dark area (retina squares) under each part of the hand, as ``tectum.hand.Footprint``."""
    slot: float
    inner: float
    left: float
    right: float
    palm: float
    unseen: float = 0.0


def footprint(retina: np.ndarray, command, hand: Hand = HAND, seen=None) -> Footprint:
    """``tectum.hand.footprint`` in numpy: the same midpoint quadrature (``_SUB`` points per unit
    along each side of every part), for one command on one retina ``[H, W]`` and a ``Hand`` (or a
    config carrying one), whose squares ``seen`` (bool ``[H, W]``, default all) were seen."""
    hand = as_hand(hand)
    h_, w_ = retina.shape
    max_opening, l, fw = hand.max_opening, hand.finger_length, hand.finger_width
    half = min(max(float(command.width), 0.0), max_opening) / 2.0
    c, s = math.cos(command.theta), math.sin(command.theta)

    def overlap(s0, s1, t0, t1, ns, nt):
        ss = s0 + (s1 - s0) * ((np.arange(ns) + 0.5) / ns)[:, None]
        tt = t0 + (t1 - t0) * ((np.arange(nt) + 0.5) / nt)[None, :]
        px = command.x + ss * c - tt * s
        py = command.y + ss * s + tt * c
        i, j = np.floor(py).astype(np.int64), np.floor(px).astype(np.int64)
        inside = (i >= 0) & (i < h_) & (j >= 0) & (j < w_)
        if seen is not None:
            inside &= seen[np.clip(i, 0, h_ - 1), np.clip(j, 0, w_ - 1)]
        val = np.where(inside, _gather(retina, i, j), 0.0)
        area = abs((s1 - s0) * (t1 - t0))
        return float(np.mean(val)) * area, (1.0 - float(np.mean(inside))) * area

    n_l = int(math.ceil(_SUB * l))
    n_f = int(math.ceil(_SUB * fw))
    n_w = int(math.ceil(_SUB * (max_opening + 2 * fw)))
    left, right, palm = (overlap(0.0, l, half, half + fw, n_l, n_f), overlap(0.0, l, -half - fw, -half, n_l, n_f),
                         overlap(-fw, 0.0, -half - fw, half + fw, n_f, n_w))
    return Footprint(
        slot=overlap(0.0, l, -half, half, n_l, n_w)[0],
        inner=overlap(0.0, l / 2, -half, half, n_l // 2 + 1, n_w)[0],
        left=left[0], right=right[0], palm=palm[0],
        unseen=left[1] + right[1] + palm[1],
    )


def sound(retina: np.ndarray, command, config: ReflexConfig = ReflexConfig(), seen=None) -> bool:
    """``tectum.hand.clear`` in numpy: the hand of ``config`` at ``command`` is geometrically sound
    on the squares ``seen``."""
    if not all(math.isfinite(v) for v in (command.x, command.y, command.theta, command.width)):
        return False
    if not 0 < command.width <= config.max_opening + 1e-4:
        return False
    f = footprint(retina, command, config.hand, seen)
    return (f.left <= FINGER_TOL and f.right <= FINGER_TOL and f.palm <= PALM_TOL and f.unseen <= UNSEEN_TOL
            and f.slot >= SLOT_MIN and f.inner >= INNER_MIN)


def _retina(retina) -> np.ndarray:
    r = np.asarray(retina)
    if r.ndim != 2 or r.shape[0] < 1 or r.shape[1] < 1:
        raise ValueError(f"the serial reflex takes one retina (H, W) with H, W >= 1; got shape {r.shape} "
                         "(loop over a batch)")
    if not (np.issubdtype(r.dtype, np.floating) or np.issubdtype(r.dtype, np.integer) or r.dtype == bool):
        raise TypeError(f"a retina holds darkness proportions (floats); got dtype {r.dtype}")
    return r if np.issubdtype(r.dtype, np.floating) else r.astype(np.float32)


def sheets(retina: np.ndarray, config: ReflexConfig = ReflexConfig(), seen=None) -> SerialSheets:
    """Every list of the serial reflex (see ``SerialSheets``) for one retina ``[H, W]``.

    A retina holding a non-finite value or one outside [0, 1] is treated as ``tectum.reflex`` treats
    it: as empty, with ``valid=False``.
    """
    retina = _retina(retina)
    shape = retina.shape
    if not (np.isfinite(retina).all() and retina.min() >= -RANGE_TOL and retina.max() <= 1 + RANGE_TOL):
        empty_cells, empty_fingers = np.empty(0, CELL), np.empty(0, FINGER_CELL)
        regions, zero_regions, zero_winner, membership, strength = _select(empty_cells, config, shape)
        return SerialSheets(np.zeros(shape), empty_cells, empty_cells, empty_fingers, empty_fingers,
                            empty_cells, regions,
                            zero_regions, zero_winner, membership,
                            GraspCommand(0.0, 0.0, 0.0, 0.0, strength, False))
    edges, noise = retina, 0.0
    if config.adapt:  # no dense float64 copy of the retina when the stage is off
        retina, edges, noise = adapt(retina.astype(np.float64), config, xp=np, with_outline=True)
    a, b = _detector_lists(retina, config)
    d, e, c = _concurrence_lists(a, b, config, shape)
    regions, zero_regions, zero_winner, membership, strength = _select(c, config, shape)
    if seen is not None:  # as tectum.reflex takes it: bool [H, W], the squares the retina saw
        seen = np.broadcast_to(np.asarray(seen, bool), shape)
    cmd = _motor(edges, c, d, e, membership, strength, config, shape, seen, regions, float(noise))
    cmd = cmd._replace(valid=bool(cmd.valid and strength > float(config.min_strength)))
    return SerialSheets(retina, a, b, d, e, c, regions, zero_regions, zero_winner, membership, cmd)


def reflex(retina: np.ndarray, config: ReflexConfig = ReflexConfig(), seen=None) -> GraspCommand:
    """The grasp reflex, serially: one ``GraspCommand`` of Python floats (and a bool ``valid``) for
    one retina ``[H, W]``; the same command as ``tectum.reflex`` to float32 rounding.

    Raises:
      ValueError, TypeError: a retina that is not one ``(H, W)`` array of numbers.
    """
    return sheets(retina, config, seen).command
