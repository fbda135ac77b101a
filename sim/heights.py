"""Scenes with heights: rigid prisms standing on the table or on one another, and their height maps.

A body is a prism: a CCW polygon (retina units = cm) extruded from ``base`` to ``top`` (cm above the
table). A body with ``base > 0`` rests on the body ``support`` (its index), whose top is its base and
whose polygon holds its polygon. The height map of a scene is the mean surface height over each square:
``sum_b coverage_b * (top_b - base_b)`` (exact: a stacked body's column adds to its support's), what
``tectum.height`` reads, and what a depth camera averaged onto the grid gives (``tectum.sim.camera``).

Families (seeded, like ``tectum.sim.scenes``; every one also has a darkness retina, for the comparison):

  prisms    the single graspable families of ``scenes``, 4-10 cm tall (every object as tall as the
            fingers or taller): the height reflex must agree with the darkness reflex here
  stacked   a narrow block (1.5-3.5 wide, 3-7 long, 3-6 tall) standing on a wide one (too wide for the
            hand, 8-14 across, 1.5-4 tall): only the top is graspable, the silhouette is the base's
  mixed     a low wide object (too wide, 1.5-3 tall) beside a tall graspable one (5-10 tall)
  tall      the single graspable families, 6-14 cm tall (taller than the fingers' 4 cm)
  flat      the single graspable families' shapes, 0.3-1.2 cm tall: too low to hold from above (the
            height reflex must decline them; their silhouettes are graspable)

Real objects: ``from_objects`` takes anything with ``polygons`` and ``height`` (the real-object loader
``tectum.sim.objects.RealObject``: its resting pose's silhouette and true height) and stands it on the
table.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

from tectum.raster import check_polygon, rasterise

from . import scenes

__all__ = ["Body", "HeightScene", "HEIGHT_FAMILIES", "height_map", "make_height_scene", "generate_heights",
           "from_objects", "SOUND_FAMILIES", "covered", "coverage", "true_sheets", "sound"]


class Body(NamedTuple):
    """A prism: ``polygon`` CCW ``[n, 2]`` (cm), from ``base`` to ``top`` (cm above the table),
    resting on body ``support`` (-1: the table)."""
    polygon: np.ndarray
    base: float
    top: float
    support: int = -1


class HeightScene(NamedTuple):
    """bodies: list of ``Body``; height: ``[H, W]`` mean surface height (cm); retina: ``[H, W]``
    darkness (the silhouette seen from above); family: the generator's name."""
    bodies: list
    height: np.ndarray
    retina: np.ndarray
    family: str


def height_map(bodies: Sequence[Body], shape=(50, 50)) -> np.ndarray:
    """Mean surface height ``[H, W]`` of each square (cm), exact by polygon areas."""
    out = np.zeros(shape)
    for b in bodies:
        out += rasterise([b.polygon], shape) * (b.top - b.base)
    return out.astype(np.float32)


def _scene(bodies, family, shape):
    bodies = [b._replace(polygon=check_polygon(b.polygon)) for b in bodies]
    ground = [b.polygon for b in bodies if b.support < 0]
    return HeightScene(bodies, height_map(bodies, shape), rasterise(ground, shape), family)


def _standing(rng, shape, family, lo, hi):
    polys = scenes.FAMILIES[family](rng, shape)
    top = rng.uniform(lo, hi)
    return [Body(p, 0.0, top) for p in polys]


def _inside_convex(outer, points, margin):
    """Every point at least ``margin`` inside the convex CCW polygon ``outer``."""
    a, b = outer, np.roll(outer, -1, 0)
    e = b - a
    n = np.stack([-e[:, 1], e[:, 0]], 1) / np.linalg.norm(e, axis=1, keepdims=True)  # inward normals
    return bool(np.all(np.einsum("pkd,kd->pk", points[:, None] - a[None], n) >= margin))


def _stacked(rng, shape):
    while True:
        (base,) = scenes.FAMILIES["too_wide"](rng, shape)
        width, length = rng.uniform(1.5, 3.5), rng.uniform(3, 7)
        t = rng.uniform(0, 2 * math.pi)
        u, v = np.array([math.cos(t), math.sin(t)]), np.array([-math.sin(t), math.cos(t)])
        centre = base.mean(0) + rng.uniform(-2, 2, size=2)
        top = np.array([centre + s * length / 2 * u + q * width / 2 * v
                        for s, q in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        if _inside_convex(base, top, 0.5):
            b_top = rng.uniform(1.5, 4.0)
            return [Body(base, 0.0, b_top), Body(top, b_top, b_top + rng.uniform(3, 6), support=0)]


def _mixed(rng, shape):
    while True:
        (low,) = scenes.FAMILIES["too_wide"](rng, shape)
        name = scenes.GRASPABLE[rng.integers(len(scenes.GRASPABLE))]
        placed = _place_beside(rng, shape, name, low)
        if placed is not None:
            return [Body(low, 0.0, rng.uniform(1.5, 3.0))] + [Body(p, 0.0, rng.uniform(5, 10)) for p in placed]


def _place_beside(rng, shape, name, other):
    """A ``name`` object placed ``scenes.CLEARANCE`` or more from ``other`` (None: no room found)."""
    for _ in range(20):
        single = scenes.FAMILIES[name](rng, shape)
        if all(scenes.polygon_distance(p, other) >= scenes.CLEARANCE for p in single):
            return single
    return None


def _single_of(lo, hi):
    def generate(rng, shape):
        name = scenes.GRASPABLE[rng.integers(len(scenes.GRASPABLE))]
        return _standing(rng, shape, name, lo, hi)
    return generate


HEIGHT_FAMILIES = {
    "prisms": _single_of(4.0, 10.0),
    "stacked": _stacked,
    "mixed": _mixed,
    "tall": _single_of(6.0, 14.0),
    "flat": _single_of(0.3, 1.2),
}
SOUND_FAMILIES = ("prisms", "stacked", "mixed", "tall")  # families where a sound grasp from above exists


def make_height_scene(family: str, rng: np.random.Generator, shape=(50, 50)) -> HeightScene:
    """One scene of height family ``family`` drawn with ``rng``."""
    if family not in HEIGHT_FAMILIES:
        raise ValueError(f"unknown height family {family!r}; choose from {sorted(HEIGHT_FAMILIES)}")
    return _scene(HEIGHT_FAMILIES[family](rng, shape), family, shape)


def generate_heights(family: str, n: int, seed: int = 0, shape=(50, 50)) -> list[HeightScene]:
    """``n`` scenes of height family ``family``; the same ``seed`` gives the same scenes."""
    rng = np.random.default_rng(seed)
    return [make_height_scene(family, rng, shape) for _ in range(n)]


def from_objects(objects, shape=(50, 50), family: str = "real") -> HeightScene:
    """A scene of objects standing on the table, each with ``polygons`` (CCW, cm) and ``height`` (cm),
    e.g. ``tectum.sim.objects.RealObject`` (its resting silhouette and true height)."""
    bodies = [Body(np.asarray(p, float), 0.0, float(o.height)) for o in objects for p in o.polygons]
    return _scene(bodies, family, shape)


def covered(bodies: Sequence[Body], level: float, shape=(50, 50)) -> np.ndarray:
    """``[H, W]``: the area of each square covered by a body reaching above ``level`` (cm), exact by
    polygon areas. A body holds the bodies that rest on it: what reaches above ``level`` is, in each
    stack, the lowest body that does (their polygons overlap, so the others are not rasterised with it)."""
    up = [b.top > level for b in bodies]
    polys = [b.polygon for b, u in zip(bodies, up) if u and not (b.support >= 0 and up[b.support])]
    return np.clip(rasterise(polys, shape), 0.0, 1.0) if polys else np.zeros(shape)


def coverage(bodies: Sequence[Body], config=None, shape=(50, 50)) -> np.ndarray:
    """``[K, H, W]`` float32: ``covered`` at each height of ``tectum.height.coverage_levels(config)``
    (default ``HeightConfig()``): the exact input of ``tectum.height.reflex_coverage``."""
    from tectum.height import HeightConfig, coverage_levels

    levels = coverage_levels(HeightConfig() if config is None else config)
    return np.stack([covered(bodies, z, shape) for z in levels]).astype(np.float32)


def true_sheets(bodies: Sequence[Body], z: float, grip: float, shape=(50, 50)):
    """``(grip, obstacle)`` ``[H, W]`` of a grasp with fingertips at ``z``, exact by polygon areas (not
    read from a height map): ``covered`` above ``z + grip`` (something to hold) and above ``z`` (where
    no finger or palm may go)."""
    return covered(bodies, z + grip, shape), covered(bodies, z, shape)


def sound(scene: HeightScene, command, config=None) -> bool:
    """Whether a ``tectum.HeightCommand`` is sound in 3-D on the scene's true bodies: valid, finite,
    ``z >= 0``, and CONVENTIONS.md's reading on the true shapes at its ``z`` (exact areas,
    ``tectum.sim.objects.sound_on_shape``, not the retina's squares, as the darkness reflex's fitted
    commands are judged): fingers and palm on the union of the bodies taller than ``z``, the slot and
    its inner half on the union of those reaching ``grip`` above ``z``. (Judged on that union alone
    the slot reads at least as much, the fingers the same; on the other alone the fingers read at most
    as much: both verdicts together are exactly that reading.)"""
    import shapely

    from tectum.height import HeightConfig

    from .objects import sound_on_shape

    config = HeightConfig() if config is None else config
    z = float(command.z)
    if not (bool(command.valid) and math.isfinite(z) and z >= 0):
        return False
    hand = config.reflex.hand
    row = np.array([[float(command.x), float(command.y), float(command.theta), float(command.width)]])

    def verdict(above):
        geom = shapely.union_all([shapely.Polygon(b.polygon) for b in scene.bodies if b.top > above])
        return bool(sound_on_shape(geom, row, retina_shape=scene.height.shape, max_opening=hand.max_opening,
                                   finger_length=hand.finger_length, finger_width=hand.finger_width).sound[0])
    return verdict(z) and verdict(z + config.grip)
