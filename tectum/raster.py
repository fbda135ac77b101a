"""Exact rasterisation of polygons onto the retina.

A retina square ``(i, j)`` covers ``x in [j, j+1)``, ``y in [i, i+1)`` (CONVENTIONS.md); its value is
the area of the square covered by the objects' polygons, i.e. the proportion of the square that is dark
(the paper: "an array which for each square has a number corresponding to the proportion of that square
which is dark").

The area is computed in closed form, not by sampling. For a counter-clockwise polygon ``P`` the area of
``P`` within the quadrant ``{x <= c, y <= r}`` is, by Green's theorem,

    A(c, r) = - sum over edges of  integral  1[x <= c] * min(y, r) dx,

and each edge's integral is that of a clipped linear function, done exactly. The area inside a square
is then the second difference of ``A`` at its corners. This is numpy, float64, vectorised over edges and
grid lines; it also builds the detectors' area-weighted kernels (``tectum.hand``).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["rasterise", "check_polygon", "polygon_area", "clip_to_box"]

_PAIRS = 1 << 18  # edge pairs tested at once (check_polygon)
_ROUND_OFF = 1e-9  # areas (in squares) below this are float64 cancellation, not coverage


def polygon_area(vertices: np.ndarray) -> float:
    """Signed area of a polygon ``[n, 2]`` (positive when counter-clockwise)."""
    v = np.asarray(vertices, dtype=np.float64)
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _orient(a, b, c):
    """Sign of the turn ``a -> b -> c`` for arrays of points ``[..., 2]``: +1 left, -1 right, 0 where
    the cross product is within ``1e-9`` of the longer leg's squared L1 length (collinear)."""
    ab, ac = b - a, c - a
    cross = ab[..., 0] * ac[..., 1] - ab[..., 1] * ac[..., 0]
    scale = np.maximum(np.maximum(np.abs(ab).sum(-1), np.abs(ac).sum(-1)), 1e-300)
    return np.where(np.abs(cross) <= 1e-9 * scale * scale, 0.0, np.sign(cross))


def _on_segment(a, b, c):
    """``c`` lies in the bounding box of segment ``ab`` (within ``1e-9``), for arrays ``[..., 2]``."""
    lo, hi = np.minimum(a, b) - 1e-9, np.maximum(a, b) + 1e-9
    return np.all((lo <= c) & (c <= hi), -1)


def _segments_cross(p1, p2, q1, q2) -> np.ndarray:
    """``[...]`` bool: the closed segments ``p1 p2`` and ``q1 q2`` touch or cross (points ``[..., 2]``,
    broadcast): they straddle each other, or an end of one lies on the other."""
    o1, o2, o3, o4 = _orient(p1, p2, q1), _orient(p1, p2, q2), _orient(q1, q2, p1), _orient(q1, q2, p2)
    return (((o1 != o2) & (o3 != o4)) | ((o1 == 0) & _on_segment(p1, p2, q1)) | ((o2 == 0) & _on_segment(p1, p2, q2))
            | ((o3 == 0) & _on_segment(q1, q2, p1)) | ((o4 == 0) & _on_segment(q1, q2, p2)))


def check_polygon(vertices) -> np.ndarray:
    """Return ``vertices`` as a float64 ``[n, 2]`` array, or raise ``ValueError``.

    A polygon must have at least three finite vertices, be counter-clockwise (positive area) and be
    simple (no two non-adjacent edges touch; every pair tested at once, the first in (a, b) order named).
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3:
        raise ValueError(f"a polygon is an [n >= 3, 2] array of (x, y) vertices, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("polygon has non-finite vertices")
    area = polygon_area(v)
    if area <= 0:
        raise ValueError(f"polygon must be counter-clockwise with positive area, signed area is {area:.4g}")
    n = len(v)
    a, b = np.triu_indices(n, 2)  # edges a and b (edge k runs from vertex k to k + 1), not adjacent
    keep = ~((a == 0) & (b == n - 1))
    a, b = a[keep], b[keep]
    nxt = np.roll(v, -1, 0)
    for k in range(0, len(a), _PAIRS):  # in blocks: a polygon of thousands of vertices has millions of pairs
        i, j = a[k:k + _PAIRS], b[k:k + _PAIRS]
        hit = np.flatnonzero(_segments_cross(v[i], nxt[i], v[j], nxt[j]))
        if hit.size:
            raise ValueError(f"polygon is not simple: edges {i[hit[0]]} and {j[hit[0]]} intersect")
    return v


def _mean_min0(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean over s in [0, 1] of min(a + (b - a) s, 0), elementwise."""
    both_neg = (a <= 0) & (b <= 0)
    mixed = (a < 0) != (b < 0)
    m = np.minimum(a, b)
    d = np.abs(b - a)
    safe = np.where(mixed & (d > 0), d, 1.0)
    return np.where(both_neg, 0.5 * (a + b), np.where(mixed, -m * m / (2.0 * safe), 0.0))


def _quadrant_area(v: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """A[r, c]: area of CCW polygon ``v`` within ``{x <= xs[c], y <= ys[r]}``."""
    p0, p1 = v, np.roll(v, -1, axis=0)
    keep = p0[:, 0] != p1[:, 0]  # vertical edges add nothing to  y dx
    p0, p1 = p0[keep], p1[keep]
    sign = np.where(p1[:, 0] > p0[:, 0], 1.0, -1.0)
    left = np.where(p1[:, 0] > p0[:, 0], 0, 1)
    lo = np.where(left[:, None] == 0, p0, p1)  # endpoint with the smaller x
    hi = np.where(left[:, None] == 0, p1, p0)
    slope = (hi[:, 1] - lo[:, 1]) / (hi[:, 0] - lo[:, 0])
    xc = np.clip(xs[None, :], lo[:, :1], hi[:, :1])  # [E, C]
    length = xc - lo[:, :1]
    yc = lo[:, 1:2] + length * slope[:, None]
    a = lo[:, 1][:, None, None] - ys[None, None, :]  # [E, 1, R]
    b = yc[:, :, None] - ys[None, None, :]  # [E, C, R]
    integral = length[:, :, None] * (ys[None, None, :] + _mean_min0(np.broadcast_to(a, b.shape), b))
    return -np.einsum("e,ecr->rc", sign, integral)


def clip_to_box(v: np.ndarray, x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """Polygon ``v [n, 2]`` (CCW) clipped to the box ``[x0, x1] x [y0, y1]`` (Sutherland-Hodgman): the
    same area inside the box, vertices within it. For a non-convex polygon the result may run along the
    box's edges both ways (zero-width bridges), which adds no area. ``[0, 2]`` if nothing is inside."""
    for axis, bound, keep_below in ((0, x0, False), (0, x1, True), (1, y0, False), (1, y1, True)):
        if len(v) == 0:
            break
        inside = v[:, axis] <= bound if keep_below else v[:, axis] >= bound
        if inside.all():
            continue
        nxt = np.roll(v, -1, axis=0)
        nxt_in = np.roll(inside, -1)
        out = []
        for p, q, p_in, q_in in zip(v, nxt, inside, nxt_in):
            if p_in:
                out.append(p)
            if p_in != q_in:
                t = (bound - p[axis]) / (q[axis] - p[axis])
                cut = p + t * (q - p)
                cut[axis] = bound  # exactly on the edge, whatever the rounding of t
                out.append(cut)
        v = np.array(out, dtype=np.float64).reshape(-1, 2)
    return v


def rasterise(polygons: Sequence, shape: tuple[int, int] = (50, 50), origin=(0.0, 0.0),
              cell: float = 1.0, check: bool = True) -> np.ndarray:
    """Area of each retina square covered by ``polygons``.

    Args:
      polygons: a sequence of polygons, each ``[n, 2]`` vertices ``(x, y)`` in retina units,
        counter-clockwise (a single ``[n, 2]`` array is taken as one polygon).
      shape: ``(H, W)`` of the retina.
      origin, cell: the grid's lower-left corner and square size, in the polygons' units (the
        defaults are the retina itself; the hand's kernels use a finer or shifted grid).
      check: validate every polygon (``check_polygon``); kernels built internally skip it.

    Returns:
      float64 ``[H, W]`` in [0, 1]: covered proportion of each square.

    Raises:
      ValueError: a bad polygon, or polygons that overlap (coverage above one somewhere).

    Polygons are clipped to the grid before their areas are taken, so vertices far beyond it (1e12)
    cost no precision.
    """
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        polygons = [polygons]
    h, w = shape
    xs = origin[0] + cell * np.arange(w + 1, dtype=np.float64)
    ys = origin[1] + cell * np.arange(h + 1, dtype=np.float64)
    total = np.zeros((h, w))
    for poly in polygons:
        v = check_polygon(poly) if check else np.asarray(poly, dtype=np.float64)
        # Clip to the grid (a square's margin) first: the corner differences of the quadrant areas
        # cancel catastrophically for vertices far away (1e8 gave overlaps, 1e12 an empty retina).
        v = clip_to_box(v, xs[0] - cell, xs[-1] + cell, ys[0] - cell, ys[-1] + cell)
        if len(v) < 3:
            continue
        q = _quadrant_area(v, xs, ys)
        total += (q[1:, 1:] - q[1:, :-1] - q[:-1, 1:] + q[:-1, :-1]) / (cell * cell)
    if np.any(total > 1.0 + 1e-6):
        i, j = np.unravel_index(np.argmax(total), total.shape)
        raise ValueError(f"polygons overlap: square ({i}, {j}) is covered {total[i, j]:.3f} times")
    # Cancellation in the corner differences leaves ~1e-15 on squares the polygons never touch.
    total[np.abs(total) < _ROUND_OFF] = 0.0
    return np.clip(total, 0.0, 1.0)
