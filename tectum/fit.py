"""Fit: the hand of a motor command fitted to the object by negative information, at sub-square precision.

Paper (the passage on negative information near its end): "The scheme must be further enlarged to
incorporate 'negative' sorts of information ... Also, negative information could be used to allow
picking up an object with the fingertips when it is shaped so that a full hand grip is impossible."

The motor stage's weighted averages say where the object is and at what angle to take it; this stage
says how far in the palm may go and how wide the fingers may open. It reads the retina in the frame of
the commanded hand (an efference copy of the command, read by fields of the hand's own shape, as the
detectors read the retina) and runs a small winner-take-all over the hand poses of a neighbourhood
of the command:

  stand-off   the palm moved along the approach by ``ds`` in ``STAND_OFFS``: forward when the
              average stands it back off a short part, backward when the fingertips would land on the
              body beyond a knob (a fingertip grasp: the palm stands off the object);
  centring    the slot moved sideways by ``dt`` in ``SIDE_SHIFTS`` (up to 1.5 squares);
  opening     the gap ``w`` in ``OPENINGS`` (up to the maximum opening).

Each pose is sound when its fingers and palm lie on (nearly) empty retina and its slot holds object
reaching into its inner half, by CONVENTIONS.md's reading as fractions of each part's area (fingers
and palm at most 6% covered, slot at least 20%, inner half at least 4%; the fit holds fingers and palm
to 5%, a margin for the picture's edge error): the fit is judged as the project judges a grasp on
the true shape, so a wide opening on a small object is not sound. Among the sound poses of the
highest grade (below) the winner has the largest

  score = inner + slot - MARGIN_COST (darkness within ``MARGIN`` inside the fingers and the palm)
          - BRUSH_COST (darkness under the fingers and the palm) + OPEN_GAIN w - MOVE_COST (|ds| + |dt|)
          - STRADDLE_COST min(darkness under the left finger, under the right one),

and - PALM_GAP_COST (darkness under the palm or within ``PALM_GAP`` before it, across its width),
so the hand takes as much of the object as deep as it can (a full-hand grasp wherever one exists: the
inner half fills only when the palm is near the object, a fingertip grasp holds little there: this is
the bias toward full-hand grasps), keeps its fingers clear of the object's edges and, where it cannot,
at least one finger (an object under both is wider than the opening there, and blocks the descent in
physics), stands its palm back off the object (below), opens as far as the neighbourhood allows, and
moves no further from the averaged command than it must. No sound pose: the command is not valid (the
object is declined).

The palm stand-off. The palm row of the class a cells is the first piece of the paper's "negative
information" (our choice where the paper is silent, ``tectum.detectors``: darkness where the palm
would land suppresses the cell); here the same information places the palm. The palm plate comes
down as low as the fingertips, so object under it stops the descent, however little of its area it
covers: the 5% that soundness allows it is for the picture's edge error, not a place to put the palm.
And the sub-square picture (a half-plane edge a square) cuts a sharp tip short, so a tip the picture
shows just before the palm may lie under it. So darkness on the palm plate stood forward by
``PALM_GAP`` (the palm and the strip before it, across the palm's width) costs ``PALM_GAP_COST`` a
square, much more than the slot's gain: a pose that would come down on object, or on object just
before it, stands back (or aside) to the nearest sound pose whose palm is clear; one with object
there is taken only where no such pose is. Where the palm was clear and no object lay within
``PALM_GAP`` of it the pose does not move; a full-hand grasp mostly had its object nearer, and now
stands back by one or two stand-off steps (0.25-0.5). Measured (docs/measurements.md): on the height
families (native trials, n = 64, seed 0) 12 of the 18 failures were the palm plate on a pointed tip
covering 0.5-2.1% of its area (3 of them read clear by the picture even with no palm allowance); a
strip of 0.25 held 10 of the 12, 0.375 and 0.5 all 12. The darkness reflex and the height reflex
(``tectum.height``, which fits on the chosen slice's coverage) stand back alike.

Sub-square precision. A boundary square's darkness proportion says how much of it the object covers;
its neighbours say on which side. Each square is read as a half-plane edge: its normal is the
darkness gradient of the 3 x 3 neighbourhood (Sobel), its offset the one that covers exactly the
square's proportion (closed form below). The hand's parts are integrated over that sub-square picture
at ``1 / SAMPLES`` spacing, so a finger that clears the object's edge inside a partly covered square is
not charged with the square's darkness, and a tight fit (an object a few tenths under the maximum
opening) is judged at the precision of the edge, not of the square. Squares that are full, empty or
have no gradient (an isolated partial square) keep their plain darkness. What lies beyond the retina,
or on squares it did not see (``seen``), is unknown, not empty (CONVENTIONS.md): the picture carries
the seen mask as a fourth channel, the fingers and the palm together may reach at most
``tectum.hand.UNSEEN_TOL`` onto unknown ground, and the slot finds no object there.

Under sensor noise (``noise``, the adaptation's estimate ``tectum.adapt.noise_level``) the inner half
must hold ``INNER_FRAC + INNER_NOISE noise`` of its area and the fingers and the palm at most
``FINGER_FRAC - FINGER_NOISE noise``: a pose is judged on more than the noise could give (issue 14;
0 noise: the thresholds above).

Full hand before fingertips, clean before costly. Each sound pose has a grade (``poses``): ``FULL``
where it is a full-hand grasp (the slot's inner half, by the palm, holds object on ``FULL_FRAC`` of
its area; else a fingertip grasp), plus ``CLEAN`` where its costs take at most ``1 - CLEAN_RATIO``
of what it holds and neither finger reads more than ``CLEAR_FINGER`` squares of object (a finger
on the object's edge, however little of it, blocks the descent). A neighbourhood's winner is its pose
of highest grade, then score (``best_pose``).
In physics (native trials on the training splits) clean full-hand poses held 154 / 158, the others
much less (a tight part's end taken at the fingertips, or a pose whose score the object under both
fingers has cut, lands on the object): so fingertips are taken only where "a full hand grip is
impossible" (the paper), and a costly pose only where no clean one is found.

Candidates (``candidates``, ``choose``): the averaged command first, it turned by each of
``TURNS[1:]`` about its slot centre, then each orientation's winning region's command (``regional``:
when negative information vetoes the chosen region, the next regions of the selection answer,
strongest first), then those turned by each of ``REGION_TURNS``. A lane stops at its first clean
full-hand pose; else the best (grade, then score) of all answers, and with no sound pose the command
is not valid. The later candidates are fitted a group at a time (``GROUP``), only where a lane of the
pass still needs them, on those fits alone where they are few (``TIERS``). Measurements: docs/measurements.md,
bench/results/real_failure_modes.md.

Offset of a half-plane edge: for a unit square and unit normal ``n``, ``a = max(|n_x|, |n_y|)``,
``b = min``, the area beyond ``n . u > tau`` (``u`` from the square's centre) is
``(a + b - 2 tau)^2 / (8 a b)`` near the corner (``p <= b / 2a``) and ``1/2 - tau / a`` in between, so
``tau(p) = (a + b) / 2 - sqrt(2 a b p)`` or ``a (1/2 - p)`` for ``p <= 1/2``, and ``-tau(1 - p)`` above.

Everything is a fixed set of shifted sums of one sampled frame image (a summed-area table): the pose
grid is static, ``|STAND_OFFS| |SIDE_SHIFTS| |OPENINGS|`` poses, each a few table look-ups.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from tectum._numerics import safe_div
from tectum.hand import UNSEEN_TOL, clear, clear_each
from tectum.select import awkwardness, pool


__all__ = ["edge_ramps", "sub_square", "fit", "best_pose", "turned", "regional", "candidates", "choose", "poses", "frame", "pose_grid", "STAND_OFFS",
           "SIDE_SHIFTS", "OPENINGS_FRACTION", "PALM_GAP", "PALM_GAP_COST", "SAMPLES", "GRAD_EPS", "PART_EPS", "FULL_FRAC",
           "CLEAN_RATIO", "CLEAR_FINGER", "FULL", "CLEAN"]

SAMPLES = 8  # frame-image samples per unit length (the edge model is resolved to 1/8 square)
STAND_OFFS = tuple(0.25 * k for k in range(-4, 11))  # palm moved along the approach: -1 .. +2.5
SIDE_SHIFTS = tuple(0.25 * k for k in range(-6, 7))  # slot moved along the left normal: -1.5 .. +1.5
OPENINGS_FRACTION = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0)  # of the maximum opening
# CONVENTIONS.md's reading of a sound grasp, as fractions of each part's area; the fingers and the palm
# with a margin under its 6%: the sub-square picture's edges err by a few hundredths of a square, and at
# 6% four of 66 rgb_train commands put a finger 0.31-0.33 squares on the true shape (0.30 allowed) and
# four of 14 ungraspable objects were issued (docs/measurements.md).
FINGER_FRAC = 0.05  # a finger covers at most this much of its area with object
PALM_FRAC = 0.05  # the palm likewise
SLOT_FRAC = 0.20  # the slot holds object on at least this much of its area
INNER_FRAC = 0.04  # the slot's inner half on at least this much of its area
# A full-hand grasp: the slot's inner half (by the palm) holds object on at least this much of its
# area; a sound pose with less is a fingertip grasp, taken only where no candidate has a full-hand one
# (the paper: fingertips "when it is shaped so that a full hand grip is impossible"). Calibrated on
# the training splits' trials (fit's reading at each sound pose tried, native MuJoCo): rgb_train
# inner half >= 20% held 82 / 83, under 20% 31 / 67 (a tight part's end taken at the fingertips: the
# hand lands on it as it widens); urdf_train 105 / 109 and 52 / 57 (real_failure_modes.md).
FULL_FRAC = 0.20
# A clean pose: its costs (margins, brushes, object under both fingers, the move) take at most
# 1 - CLEAN_RATIO of what it holds (``score >= CLEAN_RATIO (inner + slot)``). Calibrated likewise, held
# of the sound poses tried on rgb_train / urdf_train: clean full-hand 37 / 37 and 117 / 121, clean
# fingertip 6 / 8 and 47 / 48, other full-hand 69 / 83 and 17 / 27, other fingertip 24 / 46 and 5 / 8.
# A pose's grade (``poses``) orders them so: FULL for a full-hand grasp plus CLEAN for a clean one. The
# candidates are searched until a clean full-hand pose is found; else the best found answers
# (``choose``).
CLEAN_RATIO = 0.9
# ... and neither finger reads more than CLEAR_FINGER squares of object: in physics a finger that comes
# down on the object's edge blocks the descent, however little of its area it covers. urdf_train, all
# 718 objects (native, seed 0): of the issued sound poses, by the true shape's object under the more
# covered finger, under 0.005 squares held 497 / 499, 0.005-0.02 45 / 47, 0.02-0.05 64 / 68, 0.05-0.1
# 46 / 58, 0.1-0.2 14 / 21, 0.2-0.3 4 / 8, and the fit's picture read 0.03-0.09 under a finger of the
# failed ones. Asking a clean pose to read clear (the search goes on to a candidate that is): held
# 0.942 -> 0.956 of the 712 graspable at 0.01 (0.0 0.955, 0.02 0.955, 0.04 0.949; docs/measurements.md).
CLEAR_FINGER = 0.01
FULL, CLEAN = 1, 2
# After the first candidates most lanes have their pose, and a lane searching on needs many: the
# candidates are fitted a group of ``GROUP`` at a time (``choose``), and a group's fits that
# at most a tier's share of the pass's lanes (``TIERS``, by backend: counts of fits, as fractions of
# the pass's lanes) still need are fitted alone (gathered), so a lane searching on does not make the
# whole pass pay for its search, nor pay one narrow fit a candidate. On the CPU a pass is 32 lanes
# (``tectum.reflex.LANE_CHUNK``): tiers of 8 and 32 fits (docs/measurements.md). Elsewhere a pass
# holds thousands of lanes (``tectum.reflex.LANE_CELLS``): tiers of 1/16 .. 1 of the pass's lanes (one
# H100, batch 16,384 of the family mix: 2.74x ``fit=False`` against 4.28x with one candidate a group
# and a tier of 1/4, small_blob alone 1.43x against 4.25x; at 65,536 3.08x against 4.72x, 15.6 GB at
# the peak; the same commands; docs/measurements.md).
GROUP = 8
TIERS = {"cpu": (0.25, 1.0)}
TIERS_OTHER = (0.0625, 0.125, 0.25, 0.5, 1.0)
MARGIN = 0.25  # strip inside each finger's face and the palm whose darkness costs MARGIN_COST
MARGIN_COST = 4.0
BRUSH_COST = 20.0  # per square of darkness under a finger or the palm (a sound pose allows a little)
OPEN_GAIN = 0.25  # per unit of opening: open as far as the neighbourhood allows
MOVE_COST = 0.25  # per unit moved from the command
GRAD_EPS = 1e-6
# squares within this of empty or full keep their plain darkness: the adaptation leaves residues of
# 1e-34 .. 1e-17 that float32 and float64 round differently, and a ramp drawn for such a square puts
# darkness 0.5 on its border (the ramp is 1 / SAMPLES wide)
PART_EPS = 1e-6
# Straddling: object under both fingers at once is wider than the opening within the fingers' span.
# CONVENTIONS' 6% allows it, but the hand, open to its width, cannot come down round it: on rgb_train
# every sound pose that failed in native trials had object under both fingers (36 of 36; each landed
# on the object in the descent, the object 0.1-0.8 past each face on the true shape), poses with one
# finger over the object held (11 of 11: the hand pushes it aside), poses with both held 47 of 83, by
# contact softness (MJX disagreed with native on 8 of them). So the lesser of the two fingers'
# darkness costs STRADDLE_COST a square: the fit prefers a pose that leaves one finger clear. A cost,
# not a veto: the 1 cm retina reads slivers of a few millimetres poorly, and a veto (tried: both
# fingers 0.125 deep) declined 5 sound rgb_train objects for 2 more held. docs/measurements.md.
SCORE_STEP = 1e-3  # poses' scores are compared on this grid (``poses``)
STRADDLE_COST = 100.0  # per square of object under the less covered finger (100 and 400 chose alike)
# The palm stand-off (module docstring): darkness on the palm plate moved forward by PALM_GAP (the palm,
# -fw <= s <= PALM_GAP, across its width) costs PALM_GAP_COST a square, so the palm stands back from a
# tip the picture may cut short. On the sample grid (1/8). Of the 12 pointed tips the palm landed on
# (height families, n = 64, seed 0, native; docs/measurements.md) 0.25 held 10, 0.375 and 0.5 held 12;
# 0.375 moved fewer commands of the 2-D families past half a square (28 of 144, against 63 at 0.5).
PALM_GAP = 0.375
PALM_GAP_COST = 100.0  # per square: above the slot's gain of one a square, as STRADDLE_COST
# The averaged command turned about its slot centre, radians, in the order tried: the averaged angle of
# cells 45 degrees apart lies up to ~25 degrees off a tight part's axis (docs/measurements.md).
TURNS = tuple(math.radians(d) for d in (0, -8, 8, -16, 16, -24, 24))
# Each region's command turned about its slot centre, radians, tried after every region's own command,
# each turn over all regions strongest first: 4 of rgb_train's graspable objects whose sound poses lie
# 4-20 degrees off a region's command were declined. -+8/16 found 2 of them, -+4..24 every 4 all 4,
# these 6 all 4 with half the candidates (docs/measurements.md).
REGION_TURNS = tuple(math.radians(d) for d in (-4, 4, -12, 12, -20, 20))
# Evidence under sensor noise (issue 14): the thresholds move by these per unit of the adaptation's noise
# estimate ``noise`` (``tectum.adapt.noise_level``), so that a pose is sound on more than the noise
# could give: the inner half must hold INNER_FRAC + INNER_NOISE noise of its area, a finger and the palm
# at most FINGER_FRAC - FINGER_NOISE noise (never below MIN_FRAC). 0 noise: the thresholds above.
# The estimate reads about half the sensor's deviation on a white table (its noise clipped at 0): at
# noise 0.1 the inner half asks 8% instead of 4%, a finger 4.5% instead of 5%. Screened on rgb_train (64)
# and urdf_train (128), seed 0: inner 0.5 / 0.75 / 1.0 and fingers 0.1 / 0.19 / 0.3 (docs/measurements.md).
INNER_NOISE = 0.75
FINGER_NOISE = 0.1
MIN_FRAC = 0.01


def _on_grid(v: float) -> float:
    """``v`` rounded down to the frame image's sample grid (``1 / SAMPLES``)."""
    return math.floor(v * SAMPLES + 1e-9) / SAMPLES


def pose_grid(max_opening: float):
    """The static poses ``(stand_offs, side_shifts, openings)``, tuples on the sample grid."""
    openings = tuple(sorted({_on_grid(f * max_opening / 2) * 2 for f in OPENINGS_FRACTION}))
    return STAND_OFFS, SIDE_SHIFTS, openings


def _tau(p, a, b):
    """Offset of the half-plane edge covering ``p <= 1/2`` of the unit square (module docstring)."""
    corner = (a + b) / 2 - jnp.sqrt(jnp.maximum(2 * a * b * p, 0.0))
    middle = a * (0.5 - p)
    return jnp.where(2 * a * p <= b, corner, middle)


def edge_ramps(retina: jax.Array) -> jax.Array:
    """The sub-square picture of a retina ``[H, W]`` as linear ramps ``[H, W, 3]``: inside square
    ``(i, j)`` the darkness at ``u`` (from the square's centre, ``(x, y)``) is
    ``clip(A u_x + B u_y + C, 0, 1)`` with ``(A, B, C) = ramps[i, j]`` (ramp width ``1 / SAMPLES``)."""
    r = jnp.pad(retina, 1)
    h, w = retina.shape
    at = lambda di, dj: r[1 + di:1 + di + h, 1 + dj:1 + dj + w]
    gx = (at(-1, 1) + 2 * at(0, 1) + at(1, 1)) - (at(-1, -1) + 2 * at(0, -1) + at(1, -1))
    gy = (at(1, -1) + 2 * at(1, 0) + at(1, 1)) - (at(-1, -1) + 2 * at(-1, 0) + at(-1, 1))
    norm = jnp.hypot(gx, gy)
    edge = (norm > GRAD_EPS) & (retina > PART_EPS) & (retina < 1 - PART_EPS)
    nx, ny = gx / jnp.where(edge, norm, 1.0), gy / jnp.where(edge, norm, 1.0)
    a, b = jnp.maximum(jnp.abs(nx), jnp.abs(ny)), jnp.minimum(jnp.abs(nx), jnp.abs(ny))
    low = retina <= 0.5
    tau = jnp.where(low, _tau(retina, a, b), -_tau(1.0 - retina, a, b))
    k = float(SAMPLES)
    return jnp.stack([jnp.where(edge, k * nx, 0.0), jnp.where(edge, k * ny, 0.0),
                      jnp.where(edge, 0.5 - k * tau, retina)], -1)


@functools.lru_cache(maxsize=None)
def frame(max_opening: float, finger_length: float, finger_width: float):
    """Sample grid of the frame image and the table offsets of every pose's parts."""
    ds, dt, ws = pose_grid(max_opening)
    l, fw, h = finger_length, finger_width, 1.0 / SAMPLES
    s0 = min(ds) - fw
    s1 = max(ds) + l
    t1 = max(dt) + max_opening / 2 + fw
    ns, nt = int(round((s1 - s0) * SAMPLES)), int(round(2 * t1 * SAMPLES))
    s = s0 + (np.arange(ns) + 0.5) * h
    t = -t1 + (np.arange(nt) + 0.5) * h
    row = lambda v: int(round((v - s0) * SAMPLES))
    col = lambda v: int(round((v + t1) * SAMPLES))
    return s, t, row, col


def _frame_image(picture, x, y, theta, s, t):
    """The frame images ``(dark, unseen)``, each ``[Ns, Nt]``, at the sample points
    ``(x, y) + s u + t n`` of the hand frame, from ``picture [H, W, 4]`` (``sub_square``): ``dark`` the sub-square darkness on seen squares (0 elsewhere), ``unseen``
    1 off the retina or on a square not seen."""
    h, w = picture.shape[:2]
    c, sn = jnp.cos(theta), jnp.sin(theta)
    ss, tt = jnp.asarray(s, jnp.float32)[:, None], jnp.asarray(t, jnp.float32)[None, :]
    px = x + ss * c - tt * sn
    py = y + ss * sn + tt * c
    j, i = jnp.floor(px), jnp.floor(py)
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    ii, jj = jnp.clip(i, 0, h - 1).astype(jnp.int32), jnp.clip(j, 0, w - 1).astype(jnp.int32)
    abc = picture[ii, jj]
    val = jnp.clip(abc[..., 0] * (px - j - 0.5) + abc[..., 1] * (py - i - 0.5) + abc[..., 2], 0.0, 1.0)
    ok = inside & (abc[..., 3] > 0.5)
    return jnp.where(ok, val, 0.0), jnp.where(ok, 0.0, 1.0)


def _prefix_sums(v, xp):
    """``cumsum(cumsum(v, 0), 1)`` of ``v [Ns, Nt, C]``; under JAX as two products with triangular
    ones (XLA's CPU cumsum is a quadratic reduce-window: 26 ms against 6 ms for 32 frame images)."""
    if xp is np:
        return np.cumsum(np.cumsum(v, 0), 1)
    down = jnp.tril(jnp.ones((v.shape[0], v.shape[0]), v.dtype))
    across = jnp.triu(jnp.ones((v.shape[1], v.shape[1]), v.dtype))
    hi = jax.lax.Precision.HIGHEST  # float32 products: a GPU's default (TF32, 10-bit mantissa) would
    # leave errors of ~1e-3 of a table's total, and the parts' areas are differences of such totals
    return jnp.einsum("skc,kt->stc", jnp.tensordot(down, v, 1, precision=hi), across, precision=hi)


def poses(dark, unseen, hand, xp=jnp, noise=0.0):
    """``(scores, grades)``: the score of every pose of the static grid, ``[n_w, n_s, n_t]`` (``pose_grid``'s
    openings, stand-offs, side shifts), ``-inf`` where the pose is not sound (module docstring), and its
    grade (int32): ``FULL`` if it is a full-hand grasp (the slot's inner half, by the palm, holds
    object on at least ``FULL_FRAC`` of its area; else a fingertip grasp), plus ``CLEAN`` if it is
    clean (its score at least ``CLEAN_RATIO`` of its slot's and inner half's darkness, and at most
    ``CLEAR_FINGER`` squares of object under either finger); from the frame
    images ``dark``, ``unseen`` ``[Ns, Nt]`` (``frame``'s sample grid). ``xp``: ``jax.numpy`` for the sheets,
    ``numpy`` for the serial organisation (``tectum.serial``): one reading of the poses for both.

    A pose is sound when each finger holds at most ``FINGER_FRAC`` of its area dark and the palm
    ``PALM_FRAC``, the fingers and the palm together reach at most ``tectum.hand.UNSEEN_TOL`` squares
    onto unseen ones (what the retina does not show is unknown, not empty: CONVENTIONS.md), and the
    slot holds object on ``SLOT_FRAC`` of its area, its inner half on ``INNER_FRAC`` (unseen squares
    hold no object). Object under both fingers at once (wider than the opening within the fingers'
    span, where the hand cannot come down round it) costs ``STRADDLE_COST`` a square of the lesser, and
    object on the palm or within ``PALM_GAP`` before it ``PALM_GAP_COST`` a square (the palm stand-off).
    ``noise`` (a scalar, the adaptation's estimate of the sensor noise) tightens the finger, palm and
    inner-half thresholds by ``FINGER_NOISE noise`` and ``INNER_NOISE noise`` (module constants)."""
    l, fw, w_max = hand.finger_length, hand.finger_width, hand.max_opening
    ds, dt, ws = pose_grid(w_max)
    _, _, row, col = frame(float(w_max), float(l), float(fw))
    area = (1.0 / SAMPLES) ** 2
    sat = xp.pad(_prefix_sums(xp.stack([dark, unseen], -1), xp), ((1, 0), (1, 0), (0, 0))) * area
    step = SAMPLES // 4  # STAND_OFFS and SIDE_SHIFTS are 1/4 apart
    n_s, n_t = len(ds), len(dt)
    # Every part is a rectangle of the hand frame: its edges along the slot are static, its edges across
    # it move with the opening and the side shift. A band of the table (its rows at a part's far edge
    # less those at its near edge, for every stand-off: ``[n_s, Nt + 1]``) read at the part's two column
    # edges (static strided slices, one an opening, each over the side shifts: ``[n_s, n_w, n_t]``) gives its area at
    # every pose: each band and each edge read once and shared by the parts that have them (the slot's
    # edges are the fingers' inner ones), every pose of the grid in a few whole-grid operations.
    rows = lambda s_a: sat[row(ds[0] + s_a):][:step * (n_s - 1) + 1:step]  # [n_s, Nt + 1, 2]
    hw = np.asarray(ws, np.float64) / 2
    bands, edges = {}, {}

    def edge(s_a, s_b, ch, t):  # the band (s_a, s_b) of channel ch read at column edge t: [n_s, n_w, n_t]
        key = (s_a, s_b, ch, tuple(np.round(t, 9)))
        if key not in edges:
            if (s_a, s_b, ch) not in bands:
                bands[s_a, s_b, ch] = rows(s_b)[..., ch] - rows(s_a)[..., ch]
            v, span = bands[s_a, s_b, ch], step * (n_t - 1) + 1
            edges[key] = xp.stack([v[:, c:c + span:step] for c in (col(dt[0] + u) for u in t)], 1)
        return edges[key]

    rect = lambda s_a, s_b, t_a, t_b, ch=0: edge(s_a, s_b, ch, t_b) - edge(s_a, s_b, ch, t_a)
    m = MARGIN
    slot, inner = rect(0.0, l, -hw, hw), rect(0.0, l / 2, -hw, hw)
    left, right, palm = rect(0.0, l, hw, hw + fw), rect(0.0, l, -hw - fw, -hw), rect(-fw, 0.0, -hw - fw, hw + fw)
    unseen_parts = (rect(0.0, l, hw, hw + fw, 1) + rect(0.0, l, -hw - fw, -hw, 1)
                    + rect(-fw, 0.0, -hw - fw, hw + fw, 1))
    margin = rect(0.0, l, hw - m, hw) + rect(0.0, l, -hw, -hw + m) + rect(0.0, m, -hw + m, hw - m)
    palm_zone = rect(-fw, PALM_GAP, -hw - fw, hw + fw)  # the palm stood forward by PALM_GAP: the stand-off

    table = lambda v: np.asarray(v, np.float64) if xp is np else jnp.asarray(v, jnp.float32)
    per_w = lambda v: table(np.asarray(v, np.float64)[None, :, None])  # a constant of each opening
    w = per_w(ws)
    finger_frac = xp.maximum(FINGER_FRAC - FINGER_NOISE * noise, MIN_FRAC)
    palm_frac = xp.maximum(PALM_FRAC - FINGER_NOISE * noise, MIN_FRAC)
    inner_frac = INNER_FRAC + INNER_NOISE * noise
    move = table(np.abs(np.asarray(ds))[:, None, None] + np.abs(np.asarray(dt))[None, None, :])
    ok = ((left <= finger_frac * l * fw) & (right <= finger_frac * l * fw)
          & (palm <= palm_frac * fw * per_w(np.asarray(ws) + 2 * fw)) & (unseen_parts <= UNSEEN_TOL)
          & (slot >= per_w(SLOT_FRAC * l * np.asarray(ws))) & (inner >= inner_frac * l / 2 * w))
    full = ok & (inner >= per_w(FULL_FRAC * l / 2 * np.asarray(ws)))
    score = (inner + slot - MARGIN_COST * margin - BRUSH_COST * (left + right + palm + unseen_parts)
             + per_w(OPEN_GAIN * np.asarray(ws)) - MOVE_COST * move - STRADDLE_COST * xp.minimum(left, right)
             - PALM_GAP_COST * palm_zone)
    # on the score's grid of SCORE_STEP: poses whose scores tie in exact arithmetic tie in float32
    # too, in the sheets and in the serial lists alike (the first in grid order wins), rather than
    # rounding (sums in another order) choosing between them
    score = xp.round(score / SCORE_STEP) * SCORE_STEP
    grade = FULL * full.astype(xp.int32) + CLEAN * (ok & (score >= CLEAN_RATIO * (inner + slot))
                                                  & (xp.maximum(left, right) <= CLEAR_FINGER)).astype(xp.int32)
    order = lambda v: xp.moveaxis(v, 1, 0)  # [n_w, n_s, n_t]
    return order(xp.where(ok, score, -xp.inf)), order(grade)


def fit(picture: jax.Array, command, config, noise=0.0):
    """The best sound pose of the neighbourhood of ``command`` at its angle (module docstring).

    Args:
      picture: ``sub_square(retina, seen)``, ``[H, W, 4]``.
      command: ``x, y, theta`` scalars (a ``GraspCommand``; its width is not read).
      config: ``ReflexConfig`` (the hand).
      noise: scalar, the adaptation's sensor-noise estimate (``poses``).
    Returns:
      ``(x, y, width, ok, grade, score)`` scalars: the fitted palm centre and opening, whether any pose
      of the neighbourhood is sound, and the winner's grade and score (``best_pose``; the angle is the
      command's).
    """
    ds, dt, ws = pose_grid(config.max_opening)
    s, t, _, _ = frame(float(config.max_opening), float(config.finger_length), float(config.finger_width))
    dark, unseen = _frame_image(picture, command.x, command.y, command.theta, s, t)
    best, ok, grade, score = best_pose(*poses(dark, unseen, config.hand, noise=noise))
    n_s, n_t = len(ds), len(dt)
    wi, si, ti = best // (n_s * n_t), (best // n_t) % n_s, best % n_t
    d_s, d_t = jnp.asarray(ds, jnp.float32)[si], jnp.asarray(dt, jnp.float32)[ti]
    c, sn = jnp.cos(command.theta), jnp.sin(command.theta)
    x = command.x + d_s * c - d_t * sn
    y = command.y + d_s * sn + d_t * c
    return x, y, jnp.asarray(ws, jnp.float32)[wi], ok, grade, score


def best_pose(scores, grades, xp=jnp):
    """``(index, sound, grade, score)``: the flat index of the winning pose of ``poses``' ``scores``
    and ``grades`` (``[n_w, n_s, n_t]``): the highest grade among the sound poses, then the highest
    score (the first maximum in (opening, stand-off, shift) order); whether it is sound, its grade and
    its score. ``xp``: ``jax.numpy`` or ``numpy``."""
    scores, grades = scores.reshape(-1), grades.reshape(-1)
    top = xp.max(xp.where(xp.isfinite(scores), grades, -1))
    best = xp.argmax(xp.where(grades == top, scores, -xp.inf))
    return best, xp.isfinite(scores[best]), grades[best], scores[best]


def turned(command, turn, finger_length: float, xp=jnp):
    """``command`` with its angle turned by ``turn`` radians (a Python float, or a traced scalar under
    ``jax.numpy``) about its slot centre
    (``finger_length / 2`` ahead of the palm: the hand turns about the part it holds, not about its
    palm), the angle wrapped to [-pi, pi] (unchanged for ``turn == 0``); ``xp``: ``jax.numpy`` or
    ``numpy``."""
    if isinstance(turn, (int, float)) and turn == 0:
        return command
    half = finger_length / 2
    theta = command.theta + turn
    theta = theta - 2 * np.pi * xp.round(theta / (2 * np.pi))
    cx, cy = command.x + half * xp.cos(command.theta), command.y + half * xp.sin(command.theta)
    return command._replace(x=cx - half * xp.cos(theta), y=cy - half * xp.sin(theta), theta=theta)


def sub_square(retina: jax.Array, seen=None) -> jax.Array:
    """The picture the fit reads, ``[H, W, 4]``: ``edge_ramps(retina)`` and the squares the retina saw
    (``seen [H, W]`` bool, default all) as a fourth channel (1 seen, 0 not)."""
    mask = jnp.ones(retina.shape, jnp.float32) if seen is None else jnp.asarray(seen, jnp.float32)
    return jnp.concatenate([edge_ramps(retina), mask[..., None]], -1)


def _fit_lanes(pictures, command, config, noise):
    """``fit`` on ``pictures [lanes, H, W, 4]``, ``command`` leaves and ``noise`` ``[lanes]``."""
    return jax.vmap(fit, in_axes=(0, 0, None, 0))(pictures, command, config, noise)


def regional(c, slot_x, slot_y, held, config):
    """Each orientation's winning region: the firing-weighted moments of the region that wins the
    winner-take-all among the regions centred on cells of orientation ``k`` (``tectum.select``'s
    pooled, biased firing; the first maximum in (row, column) order), one per orientation, strongest
    region first. The motor stage's averages (``tectum.motor``) over a hard region instead of the
    chosen one: when negative information vetoes the chosen region's hand, the next region answers
    (the paper's selection, with the vetoed regions inhibited).

    Args:
      c: ``[K, H, W, *lanes]`` class c firing; slot_x, slot_y: each cell's slot centre, held: the
        object's width it reads (``tectum.motor``), all ``[K, H, W, *lanes]`` (at most one lane axis).
    Returns:
      ``(total, cos, sin, x, y, held)``: each ``[K, *lanes]``, the regions' summed firing and the
      weighted means of the cells' unit vectors, slot centres and widths, strongest region first.
    """
    if c.ndim == 4:
        return jax.vmap(lambda *m: regional(*m, config), in_axes=-1, out_axes=-1)(c, slot_x, slot_y, held)
    k, h, w = c.shape
    regions = pool(c * awkwardness((h, w), config), config).reshape(k, h * w)
    top, at = jnp.max(regions, 1), jnp.argmax(regions, 1)  # [K]
    half, ho = config.region_size // 2, config.region_orients // 2
    near = np.arange(k) if config.region_orients == k else np.arange(-ho, ho + 1)
    ks = (np.arange(k)[:, None] + near[None, :]) % k  # [K_region, orientations of its region]
    box = jnp.arange(2 * half + 1)
    ii = (at // w)[:, None, None, None] + box[None, None, :, None]  # padded rows of each region's box
    jj = (at % w)[:, None, None, None] + box[None, None, None, :]
    read = lambda m: jnp.pad(m, ((0, 0), (half, half), (half, half)))[ks[:, :, None, None], ii, jj]
    weight = read(c)  # [K_region, orientations, box, box]; zero beyond the retina
    th = 2 * np.pi * ks / k
    cos, sin = (jnp.asarray(v, jnp.float32)[:, :, None, None] for v in (np.cos(th), np.sin(th)))
    total = jnp.sum(weight, (1, 2, 3))
    mean = lambda v: safe_div(jnp.sum(weight * v, (1, 2, 3)), total)
    order = jnp.argsort(-top, stable=True)
    return tuple(v[order] for v in (total, mean(cos), mean(sin), mean(read(slot_x)), mean(read(slot_y)), mean(read(held))))


def candidates(averaged, others, finger_length: float, xp=jnp):
    """The commands the fit tries, in order: the averaged command, it turned by each of ``TURNS[1:]``
    about its slot centre, then each of ``others()`` (each orientation's winning region's command,
    strongest first: ``regional``), which is called only when the turned commands have been tried,
    then, for each of ``REGION_TURNS`` in turn, each of them turned by it about its slot centre."""
    yield averaged
    for turn in TURNS[1:]:
        yield turned(averaged, turn, finger_length, xp)
    regions = list(others())
    yield from regions
    for turn in REGION_TURNS:
        for command in regions:
            yield turned(command, turn, finger_length, xp)


def choose(averaged, best, others, retina, config, seen=None, test=None, noise=None):
    """The first of ``candidates(averaged, others)`` whose fitted pose is a clean full-hand grasp, else
    the fitted candidate of highest (grade, score) (the earliest of equals), else not valid (module
    docstring). ``averaged``, ``best``: ``GraspCommand`` with leaves ``[*lanes]``; ``others``: a
    callable giving each orientation's winning region's command, leaves ``[n_orient, *lanes]``,
    strongest first (``regional``); ``retina``, ``seen``: ``[H, W, *lanes]`` (at most one lane axis);
    ``noise``: ``[*lanes]``, the adaptation's sensor-noise estimate (default 0: ``poses``).

    The candidates are one ``lax.scan`` over groups of ``GROUP`` (the fit traced once for the averaged
    command and once a tier, not once a candidate); a group is fitted only where some lane still lacks a
    clean full-hand pose (a ``lax.cond`` on the whole pass of lanes: on the drawn families the averaged
    command almost always gives one, and the pass skips the rest; under ``vmap`` both branches run, with
    the same result), on the needed fits alone where they are at most a tier's count (``TIERS``, by
    backend), and read in the candidates' order, so that the answer is the one of fitting them one by
    one; the regional commands are computed likewise only where a lane still needs them. One retina (no
    lane axis) is one lane.

    With ``config.fit`` off, or with a ``test`` of its own (the height reflex's), the bare command meets
    the footprint veto instead: the averaged command if ``test`` (default ``tectum.hand.clear``) passes
    there, else the strongest cell's (``best``), else not valid."""
    if test is not None or not config.fit:
        cands = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), averaged, best)
        ok = clear_each(retina, cands, config, seen, test or clear)
        ok_avg, ok_best = averaged.valid & ok[0], best.valid & ok[1]
        out = jax.tree_util.tree_map(lambda v: jnp.where(ok_avg, v[0], jnp.where(ok_best, v[1], v[0])), cands)
        return out._replace(valid=ok_avg | ok_best)
    if retina.ndim not in (2, 3):
        raise ValueError(f"the motor stage takes [H, W] or [H, W, lanes] retinas, got {retina.shape}")
    if seen is None:
        seen = jnp.ones(retina.shape, bool)
    # from a lane input, not a constant (shard_map: see lane_zeros below)
    noise = jnp.zeros_like(averaged.x, jnp.float32) if noise is None else jnp.asarray(noise, jnp.float32)
    if retina.ndim == 2:  # one retina: one lane
        one = lambda t: jax.tree_util.tree_map(lambda v: v[None], t)
        regions = lambda: jax.tree_util.tree_map(lambda v: v[:, None], others())  # [n_orient, 1]
        out = choose(one(averaged), one(best), regions, retina[..., None], config,
                     seen[..., None], noise=noise[None])
        return jax.tree_util.tree_map(lambda v: v[0], out)
    pictures = jax.vmap(sub_square, in_axes=(2, 2))(retina, seen)
    # The candidates in order (``candidates``): index i < n_turn is the averaged command turned by
    # TURNS[i] (TURNS[0] = 0: the averaged command itself), n_turn + t n_reg + r the r-th region's
    # command turned by ((0,) + REGION_TURNS)[t], the regions computed only where some lane still needs
    # them. The averaged command is fitted on every lane, then the others a group at a time (``GROUP``:
    # the turns, then the regional ones), all in one scan (not one fit a candidate):
    # each group's candidates are fitted together on the lanes that still lack a clean full-hand pose
    # and read in order, so a lane's answer is the one the candidates give one by one (the first clean
    # full-hand pose, else the best of all), and a lane searching on pays a few wide fits, not one
    # narrow fit a candidate.
    turns = jnp.asarray(TURNS, jnp.float32)
    region_turns = jnp.asarray((0.0,) + REGION_TURNS, jnp.float32)
    n_turn = len(TURNS)
    shape = jax.eval_shape(others)
    n_reg = shape.x.shape[0]
    size = GROUP
    chunk = lambda idx: [idx[k:k + size] for k in range(0, len(idx), size)]
    groups = chunk(list(range(1, n_turn))) + chunk(list(range(n_turn, n_turn + n_reg * len(region_turns))))
    groups = np.array([g + [-1] * (size - len(g)) for g in groups], np.int32)  # [n_groups, size]; -1: none
    lanes = retina.shape[-1]
    # zeros shaped from a lane input, not constants: under shard_map the carry and both branches of
    # a cond must vary over the same mesh axes (tests/test_sharding.py, tests/test_distributed.py)
    lane_zeros = lambda s: jnp.broadcast_to(jnp.zeros_like(averaged.x, s.dtype), s.shape)
    regs = jax.tree_util.tree_map(lane_zeros, shape)
    grade0 = jnp.full_like(averaged.x, -1, jnp.int32)
    score0 = jnp.full_like(averaged.x, -jnp.inf)
    tiers = sorted({max(int(lanes * f), 1) for f in TIERS.get(jax.default_backend(), TIERS_OTHER)})
    tiers = [t for t in tiers if t < size * lanes]
    flat = lambda t: jax.tree_util.tree_map(lambda v: v.reshape(-1), t)  # [size, lanes] -> [size lanes]
    # a fit's answer where it was not fitted (not sound, so never taken): leaves of any shape
    unfitted = lambda c: (c.x, c.y, c.width, jnp.zeros_like(c.valid), jnp.full_like(c.x, -1, jnp.int32),
                          jnp.full_like(c.x, -jnp.inf))

    def fit_needed(c, need):
        """The fit of the candidates ``c`` (leaves ``[size, lanes]``) where ``need`` (``[size, lanes]``):
        where at most a tier's count of them do, on those alone (gathered, fitted, scattered back; the
        others' results are not read), else on all; ``(x, y, width, ok, grade, score)``, each
        ``[size, lanes]``."""
        need_f = need.reshape(-1)
        lane = jnp.tile(jnp.arange(lanes), size)  # each fit's lane

        def gathered(n):
            def run(c):
                c, at = flat(c), jnp.argsort(~need_f, stable=True)[:n]  # the needed fits first
                sub = _fit_lanes(pictures[lane[at]], jax.tree_util.tree_map(lambda v: v[at], c), config, noise[lane[at]])
                return tuple(a.at[at].set(b).reshape(size, lanes) for a, b in zip(unfitted(c), sub))
            return run

        # every fit: each slot of the group over the pass's own pictures (no copy of them a slot)
        run = lambda c: jax.vmap(lambda s: _fit_lanes(pictures, s, config, noise))(c)
        for n in reversed(tiers):  # the smallest tier that holds them
            run = (lambda n, wider: lambda c: jax.lax.cond(jnp.sum(need_f) <= n, gathered(n), wider, c))(n, run)
        return run(c)

    def candidate(i, regs):  # the i-th candidate (a traced index; -1: none), leaves [lanes]
        by_turn = jax.tree_util.tree_map(  # exactly the averaged command at index 0
            lambda a, b: jnp.where(i == 0, a, b), averaged,
            turned(averaged, turns[jnp.clip(i, 0, n_turn - 1)], config.finger_length))
        k = jnp.maximum(i - n_turn, 0)  # the regional candidates' count
        r, t = k % n_reg, k // n_reg
        region = jax.tree_util.tree_map(lambda v: v[r], regs)
        by_region = jax.tree_util.tree_map(  # exactly the region's command while t == 0
            lambda a, b: jnp.where(t == 0, a, b), region, turned(region, region_turns[t], config.finger_length))
        cand = jax.tree_util.tree_map(lambda a, b: jnp.where(i < n_turn, a, b), by_turn, by_region)
        return cand._replace(valid=cand.valid & (i >= 0))

    def step(carry, group):
        out, grade, score, regs = carry  # the best pose so far: grade -1 where none is sound
        need = grade < FULL + CLEAN  # a lane stops at its first clean full-hand pose
        regs = jax.lax.cond(jnp.any(group == n_turn) & jnp.any(need & averaged.valid),  # the first regional group
                            lambda r: others(), lambda r: r, regs)
        cands = jax.vmap(candidate, in_axes=(0, None))(group, regs)  # leaves [size, lanes]
        wanted = need[None] & cands.valid
        x, y, width, ok_c, grade_c, score_c = jax.lax.cond(
            jnp.any(wanted), lambda c: fit_needed(c, wanted), unfitted, cands)
        for j in range(size):  # in the candidates' order, as one by one
            need = grade < FULL + CLEAN
            take = need & wanted[j] & ok_c[j] & ((grade_c[j] > grade) | ((grade_c[j] == grade) & (score_c[j] > score)))
            cand = jax.tree_util.tree_map(lambda v: v[j], cands)._replace(x=x[j], y=y[j], width=width[j])
            out = jax.tree_util.tree_map(lambda a, b: jnp.where(take, b, a), out, cand)
            grade, score = jnp.where(take, grade_c[j], grade), jnp.where(take, score_c[j], score)
        return (out, grade, score, regs), None

    # the averaged command on every lane (almost every lane's answer: no gathering), then the groups
    x, y, width, ok, grade, score = _fit_lanes(pictures, averaged, config, noise)
    ok = averaged.valid & ok
    first = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, b, a), averaged, averaged._replace(x=x, y=y, width=width))
    carry = (first, jnp.where(ok, grade, grade0), jnp.where(ok, score, score0), regs)
    (out, grade, _, _), _ = jax.lax.scan(step, carry, jnp.asarray(groups))
    return out._replace(valid=grade >= 0)
