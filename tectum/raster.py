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

_ROUND_OFF = 1e-9  # areas (in squares) below this are float64 cancellation, not coverage


def polygon_area(vertices: np.ndarray) -> float:
    """Signed area of a polygon ``[n, 2]`` (positive when counter-clockwise)."""
    v = np.asarray(vertices, dtype=np.float64)
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _segments_cross(p1, p2, q1, q2) -> bool:
    """True when closed segments p1p2 and q1q2 touch or cross."""
    def orient(a, b, c):
        cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        scale = max(abs(b[0] - a[0]) + abs(b[1] - a[1]), abs(c[0] - a[0]) + abs(c[1] - a[1]), 1e-300)
        return 0.0 if abs(cross) <= 1e-9 * scale * scale else np.sign(cross)

    def on_seg(a, b, c):
        return min(a[0], b[0]) - 1e-9 <= c[0] <= max(a[0], b[0]) + 1e-9 and \
            min(a[1], b[1]) - 1e-9 <= c[1] <= max(a[1], b[1]) + 1e-9

    o1, o2, o3, o4 = orient(p1, p2, q1), orient(p1, p2, q2), orient(q1, q2, p1), orient(q1, q2, p2)
    if o1 != o2 and o3 != o4:
        return True
    return bool((o1 == 0 and on_seg(p1, p2, q1)) or (o2 == 0 and on_seg(p1, p2, q2))
                or (o3 == 0 and on_seg(q1, q2, p1)) or (o4 == 0 and on_seg(q1, q2, p2)))


def check_polygon(vertices) -> np.ndarray:
    """Return ``vertices`` as a float64 ``[n, 2]`` array, or raise ``ValueError``.

    A polygon must have at least three finite vertices, be counter-clockwise (positive area) and be
    simple (no two non-adjacent edges touch).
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
    for a in range(n):
        for b in range(a + 2, n):
            if a == 0 and b == n - 1:
                continue
            if _segments_cross(v[a], v[(a + 1) % n], v[b], v[(b + 1) % n]):
                raise ValueError(f"polygon is not simple: edges {a} and {b} intersect")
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
