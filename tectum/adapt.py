"""The retina's own adaptation: what the tectum is sent is local contrast against the table, not light.

The paper's reflex reads its input as "the proportion of that square which is dark" and assumes "that
all objects are darker than the surround": a white, evenly lit table and a noiseless sensor. A camera
gives none of that (issue 14: sensor noise 0.1, a defocus of one square, a table of darkness 0.1 or a
light gradient each take most commands from sound to withheld or unsound). In an animal the retina
adapts before the tectum sees anything: ganglion cells have a centre and an antagonistic surround
(Kuffler 1953, J. Neurophysiol. 16:37), their gain follows the local mean light so that they signal
Weber contrast, not luminance (light adaptation: Shapley & Enroth-Cugell 1984, Prog. Retinal Res.
3:263), and a contrast gain control sets how much of the signal counts (divisive normalisation,
Carandini & Heeger 2012, Nat. Rev. Neurosci. 13:51). This stage models those, in this order,
on one retina ``[H, W, *lanes]`` (trailing lane axes are independent retinas):

  1. Surround: the local table level ``b``. The surround is large (``config.surround`` squares each
     way: larger than any object the hand can hold) and robust: the centre field's mean (3 x 3) is
     taken, then its minimum over the surround window and the maximum of that again (a morphological
     opening, the "rolling ball" background estimate of Sternberg 1983, IEEE Computer 16:22). An object
     narrower than the window leaves no trace in ``b``; a linear light gradient passes through exactly,
     up to the retina's edges (``background``). The opening is a lower envelope, so where the sensor's
     noise is not clipped (a grey table) it is raised by the noise's share to the table's mean
     (``table_level``).
  2. Light adaptation: Weber contrast against the surround. In light ``L = 1 - darkness`` the table
     shines ``1 - b`` and a square ``1 - r``; their Weber contrast ``(L_table - L) / L_table`` is,
     in darkness,
        y = clip((r - b) / (1 - b), 0, 1)
     which maps the table to 0 and a black object to 1 under any grey table or gradient (it inverts
     ``r = c + (1 - c) b`` for a black object of cover ``c``).
  3. Contrast gain control, in the ON and OFF pathways (Schiller 1992, Trends Neurosci. 15:86): a
     soft threshold ``tau`` at both ends of the range,
        y' = y where y >= 2 tau,   2 (y - tau) for tau <= y < 2 tau,   0 below tau
     (continuous, the identity above ``2 tau``), applied to ``y`` (the OFF side: the table to 0) and
     to ``1 - y`` (the ON side: a black object's interior to 1, where the sensor's clipping left
     one-sided noise). ``tau = noise_gain * sigma``, ``sigma`` the sensor noise estimated robustly from
     the centre-surround residual ``y - mean_3x3(y)`` (its median absolute value, scaled to a
     Gaussian's standard deviation). Before it, a square darker (lighter) than all eight neighbours by
     more than ``OUTLIER`` takes their maximum (minimum): a small centre field against its immediate
     surround, which removes dead and stuck pixels and salt-and-pepper noise; on a sheet that shows
     stuck pixels, a square beyond all but one neighbour takes the second largest (smallest), so that
     a stuck pair goes too (``outliers``).
  4. The eye's optics undone. Defocus spreads an edge over ``2 sigma_b`` squares and fills a narrow gap
     between an object and a finger's place with grey, which the hand's footprint check reads as object.
     A retina's centre-surround fields are matched to its own eye's optics and undo part of their blur,
     as a Wiener filter set by the signal-to-noise ratio would (Srinivasan, Laughlin & Dubs 1982, Proc.
     R. Soc. B 216:427; Atick & Redlich 1992, Neural Comput. 4:196). Here the point spread is read from
     the edges themselves, within ``SPREAD_BAND`` squares of the objects so that the table's residual
     noise does not read as blur (``edge_spread``: a straight Gaussian-blurred edge of unit contrast has
     ``sqrt(pi) int y (1 - y) = sigma int |grad y|``; ``blur_sigma``) and, where it exceeds
     ``SIGMA_LOW`` squares, undone by that filter (Wiener 1949; Helstrom 1967, JOSA 57:297), along rows
     and then columns: ``W(w) = G(w) / (G(w)^2 + lambda)``, ``G`` the sampled Gaussian's frequency
     response, ``lambda = WIENER_LAMBDA + WIENER_NOISE sigma^2`` (the noise ``sigma`` of step 3: a
     noisier retina is sharpened less), as a ``2 WIENER_RADIUS + 1``-tap filter of unit sum, then
     clipped to [0, 1] (``deblur``). Tried before it (docs/measurements.md): a sharpening curve on each
     square alone (``Phi(k Phi^-1 y)``, exact for straight edges), which restored less; 30 steps of
     Richardson-Lucy, as robust on the drawn families (better under noise alone) and less on the real
     objects at a blur of one square, at 30 times the filter's cost.
  5. Grey beyond the edges that is left (shadows, haze): a last soft threshold
     ``grey_threshold * ramp(G)``, ``G`` the share of the dark squares that are grey
     (``EDGE_EPS < y < 1 - EDGE_EPS``) with no bright square among their eight neighbours (on the
     Weber contrast, before the thresholds): on an exact retina every part-covered square lies on an
     edge and touches the table (``G`` at most 0.07 on every family), where defocus, shadows and haze
     spread grey over bands two or more squares wide (``G`` 0.2 to 0.6). ``ramp`` rises from 0 at
     ``GREY_LOW`` to 1 at ``GREY_HIGH``.

The fit's picture (``adapt(..., with_outline=True)``; ``tectum.fit``'s negative information) is the
adapted retina with a share ``GREY_KEEP`` of the darkness the grey threshold of step 5 cut given back
(``fit_picture``). The detectors read the thresholded retina, whose grey tails would excite them; the
fit reads areas, and under defocus the tails are the object's own darkness, spilled over its outline
by the optics (a blur moves darkness, it adds none), so cutting all of it leaves the outline thin and
keeping all of it (the deconvolution restores only part of the edge) leaves it fat. At the clean
retina's sound poses (rgb_train, 45 objects, docs/measurements.md) the thresholded picture reads the
fingers within a few hundredths of the truth on average but the slot 1.3-1.5 squares and the inner half
0.75-0.87 under it, and among its ~2,900 poses the fit picks those where the fingers read thinnest
(every object lost at blur 0.5 and 1.0: a finger 0.30-0.46 squares on the true shape, read under
0.25); with a third of the cut kept the fingers read 0.04-0.10 over the truth and the slot and the
inner half still under it: each part errs on the side that declines rather than the side that
collides. (Replaces a clearance that grew the outline by ``0.06 blur |grad y|``: with the graded fit
it lost at blur 1.0.)

The noise estimate ``sigma`` goes on to the fit (``adapt(..., with_outline=True)``): under noise a
pose must be sound on more than the noise could give (``tectum.fit.poses``: the slot's inner half
holds more object, the fingers and the palm less). Why there and not in the picture: at noise 0.1 the
fit's picture reads a part's area with a standard deviation of 0.1 (a finger) to 0.3 squares (the
inner half) at fixed poses and no bias to speak of, so among its ~2,900 poses the fit kept those the
noise favoured; no denoising of the picture screened (3 x 3 median, a sigma filter, total-variation
smoothing, a support gate on the 3 x 3 mean, unthresholded edge squares) helped on both real
training splits (docs/measurements.md).

On an exact retina (white table, exact darkness) the table level is 0, the contrast is the retina,
sigma is 0 (most squares are table, whose residual is exactly 0), the edges' spread reads below
``SIGMA_LOW``, ``G`` lies below ``GREY_LOW`` and no square is an outlier: the stage is the identity
(every step that would round is skipped by a ``where``), and the paper's reflex is unchanged.
``config.adapt = False`` skips the stage (the paper's raw retina).

Cost: every filter is a few shifted slices of an edge-padded sheet: the 3 x 3 means two passes of
three, the surround's minimum and maximum separable and by doubling (``ceil(log2 n) + 1`` slices per
axis for a window of ``n``), so the stage costs a few dozen whole-sheet operations, against the
detectors' hundreds (XLA's cost analysis of a 32-lane pass: the stage 4% of the raw reflex's
flops); the deconvolution is two 11-tap passes, run on every retina (no branch: under ``vmap`` a
``lax.cond`` runs both sides anyway) and kept only where the optics read blurred. The same code
runs on numpy (``xp=numpy``, the serial organisation's float64) and on ``jax.numpy`` (jitted, batched on lanes and differentiable in the retina almost everywhere).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["adapt", "background", "weber", "table_level", "noise_level", "outliers", "greyness",
           "soft_threshold", "edge_spread", "blur_sigma", "deblur", "wiener_taps", "fit_picture",
           "GREY_KEEP", "S0", "SPREAD_BIAS", "SPREAD_BAND", "SPREAD_CORE", "SIGMA_LOW", "SIGMA_HIGH",
           "PSF_RADIUS", "WIENER_RADIUS", "WIENER_FREQS", "WIENER_LAMBDA", "WIENER_NOISE", "EDGE_EPS",
           "GREY_LOW", "GREY_HIGH", "OUTLIER", "STUCK_MIN", "STUCK_JUMP", "MAX_BACKGROUND", "TABLE_BIAS",
           "TABLE_FLOOR_LOW", "TABLE_FLOOR_HIGH", "MAD_TO_SIGMA", "MEDIAN_RANGE", "MEDIAN_STEPS"]

EDGE_EPS = 0.02  # contrast below this is bright (table); above 1 - EDGE_EPS, full object
GREY_LOW, GREY_HIGH = 0.1, 0.2  # greyness G at which the soft threshold starts, and is full
OUTLIER = 0.25  # a square beyond its eight neighbours' range by more than this is pulled back
# a sheet with at least STUCK_MIN squares beyond all eight neighbours by more than STUCK_JUMP has
# stuck pixels (``outliers``): 2 or more on 98% of sheets at 0.5% stuck and on all at 1% (up to 22),
# none on 384 clean, noisy (0.1), blurred, shadowed or grey-table retinas of the families and the real
# training splits (docs/measurements.md)
STUCK_MIN, STUCK_JUMP = 2, 0.5
MAX_BACKGROUND = 0.95  # the table level is capped here: no Weber gain beyond 20
# The opening's depth under a noisy grey table's mean, in noise deviations (``table_level``): flat
# tables of 0.1-0.5 at noise 0.02-0.1 a square, 16 retinas each, read 0.88-0.92 where the sensor does
# not clip (0.71 at a table of 0.1 under noise 0.1, partly clipped; docs/measurements.md)
TABLE_BIAS = 0.9
TABLE_FLOOR_LOW, TABLE_FLOOR_HIGH = 0.1, 0.6  # the raise's gate, in noise deviations of table level
MEDIAN_RANGE, MEDIAN_STEPS = 0.4, 9  # bisection for the noise median: range, steps (to 8e-4)
S0 = math.sqrt(1.0 / 12.0)  # an exact retina's edge spread: one square's box (its standard deviation)
SQRT_PI = math.sqrt(math.pi)
GRAD_FLOOR = 1e-12  # inside the gradient's square root: differentiable where the sheet is flat
# the edge spread of the drawn families' blurred retinas over the blur's true spread (corners and
# curved outlines widen it: 1.25 at a blur of 1 square, docs/measurements.md)
SPREAD_BIAS = 1.25
SPREAD_BAND, SPREAD_CORE = 3, 0.1  # the edge spread is read within this many squares of the objects,
# squares at least half as dark as the darkest and at least this dark (``edge_spread``)
SIGMA_LOW, SIGMA_HIGH = 0.35, 0.45  # blur (squares) below which the optics are taken as exact, and full
PSF_RADIUS = 3  # the modelled point spread's half-width (squares): a sampled Gaussian of 7 taps
WIENER_RADIUS, WIENER_FREQS = 5, 64  # the inverse filter's half-width (squares); frequencies it is designed on
# the filter's regularisation: a floor (its gain is at most 1 / (2 sqrt(lambda)), 3.5), and the noise's
# share (tried: 0.02 + {10, 30, 100} sigma^2 and 0.005 - 0.1 alone; docs/measurements.md)
WIENER_LAMBDA, WIENER_NOISE = 0.02, 100.0
# the share of the grey threshold's cut that the fit's picture keeps (``fit_picture``; screened on
# rgb_train and urdf_train at blur 0.5 / 1.0: 0.25, 0.35, 0.4, 0.5; docs/measurements.md)
GREY_KEEP = 0.35
# median |y - mean_3x3 y| of Gaussian noise of unit deviation: 0.6745 * sqrt(1 - 1/9)
MAD_TO_SIGMA = 1.0 / (0.6745 * math.sqrt(8.0 / 9.0))


def _shifted(x, axis, start, size):
    idx = [slice(None)] * x.ndim
    idx[axis] = slice(start, start + size)
    return x[tuple(idx)]


def _pad(xp, x, r, axes=(0, 1), mode="linear"):
    """``x`` padded by ``r`` on ``axes``: ``"linear"``, continued linearly (odd reflection about the
    edge square, ``x[-d] = 2 x[0] - x[d]``, so a light gradient runs on beyond the retina); ``"edge"``,
    the edge square repeated; ``"mirror"``, mirrored about the edge square (``x[-d] = x[d]``: a
    square's neighbours beyond the edge are never itself). Materialised on JAX (XLA's CPU loops run
    slowly on a pad fused into many slices, as in ``tectum.detectors``)."""
    pad = [(0, 0)] * x.ndim
    for a in axes:
        pad[a] = (r, r)
    if mode == "linear":
        out = xp.pad(x, pad, mode="reflect", reflect_type="odd")
    else:
        out = xp.pad(x, pad, mode="edge" if mode == "edge" else "reflect")
    return jax.lax.optimization_barrier(out) if xp is jnp else out


def _window(xp, x, n, axis, op):
    """``op`` (``minimum``/``maximum``) over windows of ``n`` along ``axis`` of an array padded by
    ``n // 2`` on that axis: ``ceil(log2 n) + 1`` shifted slices (doubling spans, then two that
    overlap to cover ``n``)."""
    size = x.shape[axis] - n + 1
    cur, span = x, 1
    while 2 * span <= n:
        cur = op(_shifted(cur, axis, 0, cur.shape[axis] - span), _shifted(cur, axis, span, cur.shape[axis] - span))
        span *= 2
    if span == n:
        return _shifted(cur, axis, 0, size)
    return op(_shifted(cur, axis, 0, size), _shifted(cur, axis, n - span, size))


def _filter(xp, x, r, op, mode):
    """``op`` over the ``(2r + 1)^2`` square window of every square (separable: rows, then columns),
    the sheet continued beyond its edges as ``_pad`` says."""
    n = 2 * r + 1
    for axis in (0, 1):
        x = _window(xp, _pad(xp, x, r, (axis,), mode), n, axis, op)
    return x


def _mean3(xp, x):
    """The centre field: mean over each square's 3 x 3 neighbourhood, the sheet continued linearly."""
    for axis in (0, 1):
        xp_ = _pad(xp, x, 1, (axis,))
        n = x.shape[axis]
        x = (_shifted(xp_, axis, 0, n) + _shifted(xp_, axis, 1, n) + _shifted(xp_, axis, 2, n)) / 3.0
    return x


def _neighbours(xp, x):
    """``(lo, lo2, hi, hi2)``: the smallest, second smallest, largest and second largest of each
    square's eight neighbours (itself excluded; the sheet mirrored beyond its edges)."""
    h, w = x.shape[:2]
    p = _pad(xp, x, 1, mode="mirror")
    ring = [p[1 + di:1 + di + h, 1 + dj:1 + dj + w] for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]
    lo, hi = xp.minimum(ring[0], ring[1]), xp.maximum(ring[0], ring[1])
    lo2, hi2 = hi, lo
    for v in ring[2:]:
        lo2, hi2 = xp.minimum(lo2, xp.maximum(lo, v)), xp.maximum(hi2, xp.minimum(hi, v))
        lo, hi = xp.minimum(lo, v), xp.maximum(hi, v)
    return lo, lo2, hi, hi2


def background(retina, surround: int, xp=jnp):
    """The local table level ``b [H, W, *lanes]``: the opening (minimum, then maximum, over
    ``(2 surround + 1)^2`` windows) of the 3 x 3 centre mean, capped at ``MAX_BACKGROUND``.

    Beyond the retina the minimum repeats the edge squares (an object near the edge is not mirrored
    into a bright hole) and the maximum continues its input linearly: exact on a linear gradient up
    to the edges (the minimum of a ramp is the ramp moved by the window's half-size, the maximum
    moves it back)."""
    b = _filter(xp, _filter(xp, _mean3(xp, retina), surround, xp.minimum, "edge"), surround, xp.maximum, "linear")
    return xp.clip(b, 0.0, MAX_BACKGROUND)


def weber(retina, b, xp=jnp):
    """Step 2's Weber contrast of ``retina`` against the table level ``b`` (both ``[H, W, *lanes]``),
    in darkness: ``clip((r - b) / (1 - b), 0, 1)``."""
    return xp.clip((retina - b) / (1.0 - b), 0.0, 1.0)


def table_level(retina, b, xp=jnp):
    """The table level ``[H, W, *lanes]``: ``background``'s opening ``b`` raised by the noise's share.

    The opening is a lower envelope: on a table whose noise the sensor does not clip (a grey one) it
    lies ``TABLE_BIAS`` noise deviations under the table's mean, so every square read against it is
    darker by that much (at noise 0.05 on a table of 0.15, +0.025 on the edge squares, which the fit
    reads as object under the fingers: rgb_train declined three times as many objects as on a white
    table; docs/measurements.md). The noise is ``sigma0 (1 - b)``, ``sigma0`` the noise estimate of
    the Weber contrast against ``b`` (``noise_level``). Where the table lies at the sensor's floor
    (a white table: its noise clipped at 0, and the opening is its level) there is no bias: the raise
    is off where ``b``, or its mean over the sheet, is under ``TABLE_FLOOR_LOW`` noise deviations, and
    full from ``TABLE_FLOOR_HIGH`` (the mean keeps a white table's own opening, which the window's
    linear continuation lifts to half a deviation near the retina's edges). ``b`` itself where the
    retina reads no noise (an exact retina)."""
    s0 = noise_level(weber(retina, b, xp), xp)
    ramp = lambda level: xp.clip((level / xp.where(s0 > 0, s0, 1.0) - TABLE_FLOOR_LOW)
                                 / (TABLE_FLOOR_HIGH - TABLE_FLOOR_LOW), 0.0, 1.0)
    gate = ramp(b) * ramp(xp.mean(b, axis=(0, 1)))
    return xp.where(s0 > 0, xp.minimum(b + TABLE_BIAS * s0 * (1.0 - b) * gate, MAX_BACKGROUND), b)


def noise_level(contrast, xp=jnp):
    """Robust sensor-noise estimate ``[*lanes]``: the median absolute centre-surround residual
    ``|y - mean_3x3 y|`` over the sheet, scaled to the standard deviation of Gaussian noise.

    The median is found by bisection on ``[0, MEDIAN_RANGE]`` (``MEDIAN_STEPS`` counts of the
    residuals above a level; a sort of every sheet cost the reflex as much again on the CPU) and
    reported as the bracket's lower end: exactly 0 when at most half the squares have a residual,
    as on an exact retina that is mostly table."""
    resid = xp.abs(contrast - _mean3(xp, contrast))
    half = 0.5 * resid.shape[0] * resid.shape[1]
    lo = xp.zeros(resid.shape[2:], resid.dtype)
    hi = lo + MEDIAN_RANGE
    for _ in range(MEDIAN_STEPS):
        mid = (lo + hi) / 2
        above = xp.sum(resid > mid, axis=(0, 1)) >= half
        lo, hi = xp.where(above, mid, lo), xp.where(above, hi, mid)
    return MAD_TO_SIGMA * lo


def outliers(y, lo, lo2, hi, hi2, xp=jnp):
    """``y [H, W, *lanes]`` with its stuck squares pulled back into their neighbours' range
    (``_neighbours``' bounds): a square beyond all eight neighbours by more than ``OUTLIER`` takes
    their maximum (minimum); and on a sheet with stuck pixels (at least ``STUCK_MIN`` squares beyond
    all eight neighbours by more than ``STUCK_JUMP``: Gaussian noise of 0.1 gives none) a square
    beyond all but one of them, their second largest (smallest), so that two stuck squares side by
    side go too. At 1% of the squares stuck (half at 1) 22% of empty 50 x 50 sheets have such a pair,
    which the sheets read as a small object and the hand grasps: an empty table, in physics
    (docs/measurements.md). An exact retina has no such square, and the stage is its identity."""
    stuck = xp.sum((y > hi + STUCK_JUMP) | (y < lo - STUCK_JUMP), axis=(0, 1)) >= STUCK_MIN
    top, bottom = xp.where(stuck, hi2, hi), xp.where(stuck, lo2, lo)
    return xp.where(y > top + OUTLIER, top, xp.where(y < bottom - OUTLIER, bottom, y))


def greyness(contrast, lo, xp=jnp):
    """``G [*lanes]``: the share of the dark squares (contrast above ``EDGE_EPS``) that are grey and
    touch no bright square (module docstring); ``lo`` is the minimum over each square's eight
    neighbours (``_neighbours``)."""
    dark = contrast > EDGE_EPS
    grey = dark & (contrast < 1.0 - EDGE_EPS) & (lo > EDGE_EPS)
    return xp.sum(grey, axis=(0, 1)) / xp.maximum(xp.sum(dark, axis=(0, 1)), 1)


def soft_threshold(y, tau, xp=jnp):
    """``y`` where ``y >= 2 tau``, ``2 (y - tau)`` between ``tau`` and ``2 tau``, 0 below (``tau
    [*lanes]`` broadcast over the sheet); ``tau = 0`` is the identity on ``y >= 0``."""
    return xp.where(y >= 2 * tau, y, xp.clip(2 * (y - tau), 0.0, None))


def edge_spread(y, xp=jnp):
    """``s [*lanes]``: how far the edges of ``y [H, W, *lanes]`` spread, in squares,
    ``sqrt(pi) sum y (1 - y) / sum |grad y|`` (central differences, the sheet's edge squares repeated)
    over the objects' neighbourhood: the squares within ``SPREAD_BAND`` of one at least half as dark as
    the darkest and at least ``SPREAD_CORE`` (a bare table has no edges: 0).

    For a straight edge of unit contrast blurred to ``Phi(x / s)`` the line integral of ``y (1 - y)``
    across it is ``s / sqrt(pi)`` and that of ``|grad y|`` is 1, so the ratio is ``s`` whatever the
    edges' length; an exact retina's edge is one square's box, ``s`` about ``S0``. The neighbourhood
    keeps the table's residual noise out of both sums: over the whole sheet, sensor noise alone read
    as a blur of 0.3-0.55 squares (noise 0.03-0.1 a square: the Wiener filter then sharpened a sharp
    retina, and small_blob lost more commands at noise 0.03 than at 0.1), within it 0.1-0.2, while
    a real blur reads as before (docs/measurements.md)."""
    core = (y >= xp.maximum(0.5 * xp.max(y, axis=(0, 1)), SPREAD_CORE)).astype(y.dtype)
    near = _filter(xp, core, SPREAD_BAND, xp.maximum, "edge")
    p = _pad(xp, y, 1, mode="edge")
    h, w = y.shape[:2]
    gx = (p[1:h + 1, 2:w + 2] - p[1:h + 1, 0:w]) / 2
    gy = (p[2:h + 2, 1:w + 1] - p[0:h, 1:w + 1]) / 2
    g = xp.sqrt(gx * gx + gy * gy + GRAD_FLOOR) - math.sqrt(GRAD_FLOOR)
    return SQRT_PI * xp.sum(near * y * (1 - y), axis=(0, 1)) / xp.maximum(xp.sum(near * g, axis=(0, 1)), 1e-6)


def blur_sigma(y, xp=jnp):
    """The optics' point spread ``[*lanes]`` (standard deviation, squares) read from the edges: the
    edge spread less an exact retina's (``S0``, in quadrature), over ``SPREAD_BIAS``; 0 below
    ``SIGMA_LOW``, full from ``SIGMA_HIGH`` (exact retinas read up to 0.30: a 2-wide bar with
    half-covered edge squares, tests/test_reflex.py)."""
    s = edge_spread(y, xp)
    sigma = xp.sqrt(xp.maximum(s * s - S0 * S0, 0.0)) / SPREAD_BIAS
    gate = xp.clip((sigma - SIGMA_LOW) / (SIGMA_HIGH - SIGMA_LOW), 0.0, 1.0)
    return xp.where(sigma > SIGMA_LOW, gate * sigma, 0.0)


def wiener_taps(sigma, noise, xp=jnp):
    """The inverse filter ``[2 WIENER_RADIUS + 1, *lanes]`` (unit sum) of a Gaussian point spread of
    ``sigma [*lanes]`` squares (sampled on ``2 PSF_RADIUS + 1`` taps, unit sum) at a noise level
    ``noise [*lanes]``: the Wiener response ``G / (G^2 + lambda)`` on ``WIENER_FREQS`` frequencies,
    back to taps by its cosine series (the response is real and even)."""
    sig = xp.maximum(sigma, 1e-3)
    g = xp.stack([xp.exp(-0.5 * (i / sig) ** 2) for i in range(-PSF_RADIUS, PSF_RADIUS + 1)])
    g = g / xp.sum(g, axis=0)
    w = (2 * np.pi / WIENER_FREQS) * np.arange(WIENER_FREQS).reshape((-1,) + (1,) * (g.ndim - 1))
    G = g[PSF_RADIUS] + sum(2 * g[PSF_RADIUS + i] * np.cos(i * w) for i in range(1, PSF_RADIUS + 1))
    W = G / (G * G + WIENER_LAMBDA + WIENER_NOISE * noise * noise)
    h = xp.stack([xp.mean(W * np.cos(j * w), axis=0) for j in range(-WIENER_RADIUS, WIENER_RADIUS + 1)])
    return h / xp.sum(h, axis=0)


def deblur(y, sigma, noise, xp=jnp):
    """``y [H, W, *lanes]`` restored from a Gaussian point spread of ``sigma [*lanes]`` squares at a
    noise level ``noise [*lanes]``: ``wiener_taps`` along rows, then columns (the sheet's edge squares
    continued beyond it: the camera's view beyond the retina is table), clipped to [0, 1]; ``y``
    itself where ``sigma`` is 0."""
    h = wiener_taps(sigma, noise, xp)
    f = y
    for axis in (0, 1):
        p = _pad(xp, f, WIENER_RADIUS, (axis,), "edge")
        n = f.shape[axis]
        f = sum(h[i] * _shifted(p, axis, i, n) for i in range(2 * WIENER_RADIUS + 1))
    return xp.where(sigma > 0, xp.clip(f, 0.0, 1.0), y)


def fit_picture(adapted, deblurred, xp=jnp):
    """The picture the fit reads (``tectum.fit``'s negative information), ``[H, W, *lanes]``: the
    adapted retina ``adapted`` with ``GREY_KEEP`` of what the grey threshold cut from ``deblurred``
    (the retina before it) given back, ``adapted + GREY_KEEP (deblurred - adapted)``: the identity
    where the threshold cut nothing (an exact retina). Why: module docstring."""
    return adapted + GREY_KEEP * (deblurred - adapted)


def adapt(retina, config, xp=jnp, with_outline: bool = False):
    """The adapted retina: local object contrast in [0, 1] (module docstring: the model).

    Args:
      retina: ``[H, W, *lanes]`` darkness (finite; any range, a camera's or an exact one).
      config: ``ReflexConfig``: ``adapt`` (static; ``False`` returns ``retina`` itself), ``surround``
        (static, squares), ``noise_gain`` and ``grey_threshold`` (traced gains).
      xp: ``jax.numpy`` (default) or ``numpy`` (the serial organisation).
      with_outline: also return the fit's picture (``fit_picture``; ``retina`` itself with the stage off)
        and the sensor-noise estimate (``noise_level``; 0 with the stage off), which the fit's
        thresholds follow (``tectum.fit.poses``).
    Returns:
      ``[H, W, *lanes]``, table 0, black objects 1; the identity on an exact retina. With
      ``with_outline``, ``(adapted, fit picture, noise)``: the pictures ``[H, W, *lanes]``, both the
      identity on an exact retina, and ``noise [*lanes]``, 0 there.

    Gradients hold the adaptation's state fixed: the table level ``b``, the neighbour bounds and the
    blur estimate are constants to ``jax.grad`` (the noise and grey levels are counts, flat anyway), so
    the derivative is the stage's response to the retina at the scene's adapted gains, as a retina's
    gains are set by the scene before a stimulus is read. (Differentiating through the 25 x 25 opening
    too made XLA compile the reflex's batched gradient for over ten minutes on a 2-core CPU; held
    fixed, about as long as without the stage.)
    """
    if not config.adapt:
        return (retina, retina, xp.zeros_like(retina[0, 0])) if with_outline else retina
    fixed = jax.lax.stop_gradient if xp is jnp else (lambda v: v)
    b = fixed(table_level(retina, background(retina, config.surround, xp), xp))
    y = weber(retina, b, xp)
    lo, lo2, hi, hi2 = (fixed(v) for v in _neighbours(xp, y))
    ramp = xp.clip((greyness(y, lo, xp) - GREY_LOW) / (GREY_HIGH - GREY_LOW), 0.0, 1.0)
    y = outliers(y, lo, lo2, hi, hi2, xp)
    noise = noise_level(y, xp)
    tau = config.noise_gain * noise
    y = xp.where(tau > 0, 1.0 - soft_threshold(1.0 - soft_threshold(y, tau, xp), tau, xp), y)
    blur = fixed(blur_sigma(y, xp))
    deblurred = deblur(y, blur, fixed(noise), xp)
    y = soft_threshold(deblurred, config.grey_threshold * ramp, xp)
    return (y, fit_picture(y, deblurred, xp), fixed(noise)) if with_outline else y
