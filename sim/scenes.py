"""Seeded scene families for grasp trials, convex decomposition, and scenes from meshes.

A scene is a few rigid prisms seen from above (CONVENTIONS.md): simple counter-clockwise polygons in
retina units (1 unit = 1 cm), pairwise at least ``CLEARANCE`` apart, every vertex at least ``MARGIN``
from the retina's edges so that the hand (5 cm fingers, 1 cm palm) can reach all round an object.

Families (issue 2's list, plus benchmark-like shapes):

  bar          rectangles 1.5-4 wide, 6-16 long
  ellipse      thin ellipses, minor axis 1.5-3, major 6-16, as 24-40-gons
  pointed_bar  width 2-4, squared off at one end, pointed at the other
  L, T         arm widths 1.5-3, arms 4-10 long
  cross        two crossing bars, arm widths 1.5-3, arms 2-5 beyond the crossing
  small_blob   smooth blobs of diameter 2-4
  lobed_blob   a blob of diameter 8-12 with a tongue 2-3.5 wide sticking out 3-6
  lumpy        irregular lumpy blocks 10-18 long, 2-4 wide, wobbly outlines
  too_wide     convex discs, squares and hexagons 8-14 across (no part narrower than 7 > the opening 5)
  two, three   2 or 3 objects from the single graspable families

Each generator ``f(rng, shape) -> list[np.ndarray]`` returns placed polygons: random position,
random continuous angle. ``perturb`` (``tectum.sim.sensors``) turns any scene's clean retina into one
as a camera gives it: noise, blur, a grey table, light gradients, shadows, dead pixels.

Scenes with heights (stacked bodies, flat and tall objects, height maps) are ``tectum.sim.heights``,
which builds on this module (no re-export here: that would be an import cycle).
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

import numpy as np

from tectum.raster import check_polygon, polygon_area, rasterise

from .sensors import LEVELS, MODELS, perturb, sweep  # the camera's sensor models, for any scene

__all__ = ["Scene", "FAMILIES", "GRASPABLE", "MARGIN", "CLEARANCE", "make_scene", "generate",
           "convex_pieces", "polygon_distance", "from_mesh", "perturb", "sweep", "LEVELS", "MODELS"]

MARGIN = 7.0  # retina units kept free at every edge: finger length 5 + palm 1 + 1 of slack
CLEARANCE = 2.0  # least gap between two objects of a scene, retina units
_PLACE_TRIES = 200


class Scene(NamedTuple):
    """polygons: CCW ``[n, 2]`` float64 vertices in retina units; retina: ``[H, W]`` darkness from
    ``tectum.rasterise``; family: the generator's name."""
    polygons: list
    retina: np.ndarray
    family: str


# --- shapes in their own frame (centred near the origin, long axis along x) -----------------------

def _rect(length, width):
    a, b = length / 2.0, width / 2.0
    return np.array([[-a, -b], [a, -b], [a, b], [-a, b]])


def _bar(rng):
    return [_rect(rng.uniform(6, 16), rng.uniform(1.5, 4))]


def _ellipse(rng):
    n = int(rng.integers(24, 41))
    a, b = rng.uniform(6, 16) / 2, rng.uniform(1.5, 3) / 2
    phi = 2 * np.pi * np.arange(n) / n
    return [np.stack([a * np.cos(phi), b * np.sin(phi)], 1)]


def _pointed_bar(rng):
    length, w = rng.uniform(7, 16), rng.uniform(2, 4)
    tip = rng.uniform(1.5, 4)  # length of the pointed end
    a, h = length / 2, w / 2
    return [np.array([[-a, -h], [a - tip, -h], [a, 0.0], [a - tip, h], [-a, h]])]


def _L(rng):
    w1, w2 = rng.uniform(1.5, 3, size=2)
    a, b = rng.uniform(4, 10, size=2)
    a, b = max(a, w2 + 2), max(b, w1 + 2)
    p = np.array([[0, 0], [a, 0], [a, w1], [w2, w1], [w2, b], [0, b]], float)
    return [p - p.mean(0)]


def _T(rng):
    bar_w, stem_w = rng.uniform(1.5, 3, size=2)
    span, stem = rng.uniform(4, 10, size=2)
    span = max(span, stem_w + 3)
    s, h = stem_w / 2, span / 2
    p = np.array([[-s, 0], [s, 0], [s, stem], [h, stem], [h, stem + bar_w], [-h, stem + bar_w],
                  [-h, stem], [-s, stem]], float)
    return [p - p.mean(0)]


def _cross(rng):
    """Two crossing bars; each of the four arms has its own half-width (1.5-3 full width) and
    sticks out 4-8 beyond the crossing, so the cross is about 10 to 18 across and an arm is long
    enough for the fingers (unequal half-widths keep opposite edges off one line)."""
    r, l, t, b = rng.uniform(0.75, 1.5, size=4)  # right, left, top, bottom arms
    xr, xl = max(t, b) + rng.uniform(4, 8), -max(t, b) - rng.uniform(4, 8)
    yt, yb = max(r, l) + rng.uniform(4, 8), -max(r, l) - rng.uniform(4, 8)
    return [np.array([[b, -r], [xr, -r], [xr, r], [t, r], [t, yt], [-t, yt], [-t, l], [xl, l],
                      [xl, -l], [-b, -l], [-b, yb], [b, yb]], float)]


def _radial(rng, n, amplitude):
    """Smooth random radius factor at ``n`` angles: 1 + low harmonics of total size ``amplitude``."""
    phi = 2 * np.pi * np.arange(n) / n
    k = np.arange(2, 5)
    a = rng.uniform(0, amplitude, size=3) / k
    ph = rng.uniform(0, 2 * np.pi, size=3)
    return phi, 1.0 + (a[None] * np.cos(k[None] * phi[:, None] + ph[None])).sum(1)


def _small_blob(rng):
    phi, r = _radial(rng, 32, 0.25)
    r = r * rng.uniform(1.0, 2.0)
    return [np.stack([r * np.cos(phi), r * np.sin(phi)], 1)]


def _lobed_blob(rng):
    """A blob whose outline is cut where it crosses the band ``|y| < w/2`` on its right, replaced by a
    tongue ``w`` wide that sticks out ``ext`` beyond the blob's outline: 5 to 7, a finger's length or
    more, so the lobe is "good for grasping" as in the paper's Fig. 4."""
    radius = rng.uniform(4, 6)
    w, ext = rng.uniform(2, 3.5), rng.uniform(5, 7)
    phi, r = _radial(rng, 48, 0.15)
    x, y = radius * r * np.cos(phi), radius * r * np.sin(phi)
    keep = ~((x > 0) & (np.abs(y) < w / 2 + 0.3))
    order = np.roll(np.arange(len(phi)), -int(np.argmax(keep & (phi > 0))))
    body = np.stack([x, y], 1)[order][keep[order]]
    tip = max(body[0, 0], body[-1, 0]) + ext
    tongue = [[body[-1, 0], -w / 2], [tip, -w / 2], [tip, w / 2], [body[0, 0], w / 2]]
    return [np.concatenate([body, tongue], 0)]


def _lumpy(rng):
    length, width = rng.uniform(10, 18), rng.uniform(2, 4)
    n = int(length) + 1
    xs = np.linspace(-length / 2, length / 2, n)

    def wobble():
        z = np.convolve(rng.normal(0, 1, n + 2), np.ones(3) / 3, "valid")
        return width / 2 * (1 + 0.2 * np.clip(z, -1.5, 1.5))

    bottom = np.stack([xs, -wobble()], 1)
    top = np.stack([xs, wobble()], 1)[::-1]
    return [np.concatenate([bottom, top], 0)]


def _too_wide(rng):
    size = rng.uniform(8, 14)
    kind = rng.integers(3)
    if kind == 0:
        n = 32
    elif kind == 1:
        return [_rect(size, size)]
    else:
        n = 6
    phi = 2 * np.pi * np.arange(n) / n
    r = size / 2 / math.cos(math.pi / n)  # the polygon's inscribed diameter is ``size``
    return [np.stack([r * np.cos(phi), r * np.sin(phi)], 1)]


_SHAPES: dict[str, Callable] = {
    "bar": _bar, "ellipse": _ellipse, "pointed_bar": _pointed_bar, "L": _L, "T": _T, "cross": _cross,
    "small_blob": _small_blob, "lobed_blob": _lobed_blob, "lumpy": _lumpy, "too_wide": _too_wide,
}
GRASPABLE = ("bar", "ellipse", "pointed_bar", "L", "T", "cross", "small_blob", "lobed_blob", "lumpy")


# --- placement --------------------------------------------------------------------------------------

def _segment_distances(p, a, b):
    """Distances ``[n, m]`` from points ``p [n, 2]`` to segments ``a -> b`` (``[m, 2]`` each)."""
    d = b - a
    t = np.clip(((p[:, None] - a[None]) * d[None]).sum(-1) / np.maximum((d * d).sum(-1), 1e-300), 0, 1)
    return np.linalg.norm(p[:, None] - (a[None] + t[..., None] * d[None]), axis=-1)


def _edges_cross(p, q):
    """Whether any edge of polygon ``p`` properly crosses any edge of polygon ``q``."""
    a, b = p, np.roll(p, -1, 0)
    c, d = q, np.roll(q, -1, 0)

    def orient(u, v, w):
        return np.sign((v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1])
                       - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0]))

    o1 = orient(a[:, None], b[:, None], c[None])
    o2 = orient(a[:, None], b[:, None], d[None])
    o3 = orient(c[None], d[None], a[:, None])
    o4 = orient(c[None], d[None], b[:, None])
    return bool(np.any((o1 != o2) & (o3 != o4)))


def _contains(poly, point):
    """Even-odd point-in-polygon test."""
    x, y = point
    a, b = poly, np.roll(poly, -1, 0)
    crosses = (a[:, 1] > y) != (b[:, 1] > y)
    xi = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / np.where(crosses, b[:, 1] - a[:, 1], 1.0)
    return bool(np.sum(crosses & (xi > x)) % 2)


def polygon_distance(p: np.ndarray, q: np.ndarray) -> float:
    """Least distance between two simple polygons ``[n, 2]``, ``[m, 2]`` (0 when they overlap)."""
    if _edges_cross(p, q) or _contains(p, q[0]) or _contains(q, p[0]):
        return 0.0
    return float(min(_segment_distances(p, q, np.roll(q, -1, 0)).min(),
                     _segment_distances(q, p, np.roll(p, -1, 0)).min()))


def _place(rng, shape, polys, others=()):
    """Rotate ``polys`` by a random angle and move them to a random spot inside the margins, at least
    ``CLEARANCE`` from every polygon in ``others``; None when no spot was found."""
    h, w = shape
    t = rng.uniform(0, 2 * np.pi)
    rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    turned = [p @ rot.T for p in polys]
    allv = np.concatenate(turned)
    lo, hi = allv.min(0), allv.max(0)
    room_x = (w - 2 * MARGIN) - (hi[0] - lo[0])
    room_y = (h - 2 * MARGIN) - (hi[1] - lo[1])
    if room_x < 0 or room_y < 0:
        raise ValueError(f"object of extent {hi - lo} does not fit a {shape} retina with margin {MARGIN}")
    for _ in range(_PLACE_TRIES):
        shift = np.array([MARGIN + rng.uniform(0, room_x), MARGIN + rng.uniform(0, room_y)]) - lo
        placed = [p + shift for p in turned]
        if all(polygon_distance(p, o) >= CLEARANCE for p in placed for o in others):
            return placed
    return None


def _single(name):
    def generate_one(rng, shape):
        return _place(rng, shape, _SHAPES[name](rng))
    generate_one.__name__ = name
    return generate_one


def _several(count):
    def generate_many(rng, shape):
        while True:
            polys: list = []
            for _ in range(count):
                placed = _place(rng, shape, _SHAPES[GRASPABLE[rng.integers(len(GRASPABLE))]](rng), polys)
                if placed is None:
                    break
                polys += placed
            else:
                return polys
    return generate_many


FAMILIES: dict[str, Callable] = {**{name: _single(name) for name in _SHAPES},
                                 "two": _several(2), "three": _several(3)}


def make_scene(family: str, rng: np.random.Generator, shape=(50, 50)) -> Scene:
    """One scene of ``family`` drawn with ``rng`` on a retina of ``shape = (H, W)``."""
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; choose from {sorted(FAMILIES)}")
    polys = [check_polygon(p) for p in FAMILIES[family](rng, shape)]
    return Scene(polys, rasterise(polys, shape), family)


def generate(family: str, n: int, seed: int = 0, shape=(50, 50)) -> list[Scene]:
    """``n`` scenes of ``family``; the same ``seed`` gives the same scenes."""
    rng = np.random.default_rng(seed)
    return [make_scene(family, rng, shape) for _ in range(n)]


# --- convex decomposition ---------------------------------------------------------------------------

def _cross2(o, a, b):
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _drop_collinear(v, eps=1e-9):
    keep = [i for i in range(len(v)) if abs(_cross2(v[i - 1], v[i], v[(i + 1) % len(v)])) > eps]
    return v[keep]


def _ear_clip(v):
    """Triangles (index triples into ``v``) of a simple CCW polygon."""
    idx = list(range(len(v)))
    tris = []
    while len(idx) > 3:
        n = len(idx)
        for k in range(n):
            i, j, l = idx[k - 1], idx[k], idx[(k + 1) % n]
            if _cross2(v[i], v[j], v[l]) <= 1e-12:
                continue
            inside = any(_cross2(v[i], v[j], v[m]) >= 0 and _cross2(v[j], v[l], v[m]) >= 0
                         and _cross2(v[l], v[i], v[m]) >= 0 for m in idx if m not in (i, j, l))
            if not inside:
                tris.append([i, j, l])
                idx.pop(k)
                break
        else:
            raise ValueError("ear clipping found no ear: polygon is not simple")
    tris.append(idx)
    return tris


def _is_convex(v, piece):
    n = len(piece)
    return all(_cross2(v[piece[k - 1]], v[piece[k]], v[piece[(k + 1) % n]]) >= -1e-12 for k in range(n))


def _merge(a, b):
    """Join two CCW index cycles along a shared edge, or None if they share none."""
    for k in range(len(a)):
        i, j = a[k], a[(k + 1) % len(a)]
        for m in range(len(b)):
            if b[m] == j and b[(m + 1) % len(b)] == i:
                rest_b = [b[(m + 1 + s) % len(b)] for s in range(1, len(b) - 1)]
                return a[:k + 1] + rest_b + a[k + 1:]
    return None


def convex_pieces(polygon) -> list[np.ndarray]:
    """Split a simple CCW polygon ``[n, 2]`` into convex CCW pieces: ear clipping, then the
    Hertel-Mehlhorn merge (drop a diagonal whenever both pieces stay convex without it), which gives
    at most four times the fewest pieces. A convex polygon comes back whole."""
    v = _drop_collinear(check_polygon(polygon))
    if _is_convex(v, list(range(len(v)))):
        return [v]
    pieces = _ear_clip(v)
    merged = True
    while merged:
        merged = False
        for a in range(len(pieces)):
            for b in range(a + 1, len(pieces)):
                joined = _merge(pieces[a], pieces[b])
                if joined is not None and _is_convex(v, joined):
                    pieces[a] = joined
                    pieces.pop(b)
                    merged = True
                    break
            if merged:
                break
    return [_drop_collinear(v[p]) for p in pieces]


# --- scenes from meshes -----------------------------------------------------------------------------

_MESH_SUB = 8  # silhouette sampling points per retina unit


def _boundary_loops(mask):
    """Closed CCW outlines ``[n, 2]`` (in mask pixels) of the filled regions of a boolean mask, traced
    along pixel edges with holes ignored, collinear points dropped."""
    h, w = mask.shape
    m = np.pad(mask, 1)
    edges = {}
    # directed pixel edges with the filled pixel on the left (CCW outer boundary)
    for i, j in zip(*np.nonzero(m)):
        x, y = j - 1, i - 1
        if not m[i - 1, j]:
            edges[(x, y)] = (x + 1, y)
        if not m[i + 1, j]:
            edges[(x + 1, y + 1)] = (x, y + 1)
        if not m[i, j - 1]:
            edges[(x, y + 1)] = (x, y)
        if not m[i, j + 1]:
            edges[(x + 1, y)] = (x + 1, y + 1)
    loops = []
    while edges:
        start, nxt = edges.popitem()
        loop = [start]
        while nxt != start:
            loop.append(nxt)
            nxt = edges.pop(nxt)
        p = _drop_collinear(np.array(loop, float))
        if polygon_area(p) > 0:
            loops.append(p)
    return loops


def _resting_mesh(mesh):
    """The mesh resting on the table (z = 0 at its lowest point) on the face of its convex hull nearest
    its centre of mass: the pose that puts the centre of mass lowest, which is always stable (the
    foot of the perpendicular lies inside that face)."""
    import trimesh

    hull = mesh.convex_hull
    com = mesh.center_mass if mesh.is_volume else hull.center_mass
    heights = np.einsum("fi,fi->f", hull.face_normals, hull.triangles[:, 0] - com)
    normal = hull.face_normals[int(np.argmin(heights))]
    rested = mesh.copy()
    rested.apply_transform(trimesh.geometry.align_vectors(normal, [0.0, 0.0, -1.0]))
    rested.apply_translation([0.0, 0.0, -rested.bounds[0, 2]])
    return rested


def from_mesh(mesh, cell_size: float = 1.0, shape=(50, 50)) -> Scene:
    """A scene from a mesh: a stable resting pose on the table, its top-down silhouette as
    polygon(s) centred on the retina.

    Args:
      mesh: a ``trimesh.Trimesh`` or a path trimesh can load.
      cell_size: mesh units per retina square (a mesh in metres with ``cell_size=0.01`` maps 1 cm to a
        square).
      shape: ``(H, W)`` of the retina.
    Returns:
      ``Scene`` of family ``"mesh"``; the silhouette is traced on a ``1/_MESH_SUB`` grid (holes are
      filled: a prism has none).

    The resting pose is the lowest-centre-of-mass one (``_resting_mesh``); trimesh's
    ``compute_stable_poses`` needs networkx, which the project does not depend on.
    """
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh):
        mesh = trimesh.load(mesh, force="mesh")
    rested = _resting_mesh(mesh)
    tris = rested.vertices[rested.faces][:, :, :2] / cell_size
    lo, hi = tris.reshape(-1, 2).min(0), tris.reshape(-1, 2).max(0)
    tris = tris - (lo + hi) / 2
    n = int(np.ceil((hi - lo).max() * _MESH_SUB / 2)) + 2
    g = (np.arange(-n, n) + 0.5) / _MESH_SUB
    px, py = np.meshgrid(g, g)
    mask = np.zeros(px.shape, bool)
    for a, b, c in tris:
        if abs(_cross2(a, b, c)) < 1e-12:
            continue
        s = np.sign(_cross2(a, b, c))
        d1 = s * ((b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0]))
        d2 = s * ((c[0] - b[0]) * (py - b[1]) - (c[1] - b[1]) * (px - b[0]))
        d3 = s * ((a[0] - c[0]) * (py - c[1]) - (a[1] - c[1]) * (px - c[0]))
        mask |= (d1 >= 0) & (d2 >= 0) & (d3 >= 0)
    centre = np.array([shape[1] / 2.0, shape[0] / 2.0])
    polys = [p / _MESH_SUB - n / _MESH_SUB + centre for p in _boundary_loops(mask)]
    return Scene(polys, rasterise(polys, shape), "mesh")


