"""A depth camera over the table: MuJoCo renders a depth image, which is back-projected and resampled
onto the retina's grid as coverage (``coverage``: ``tectum.height.reflex_coverage``'s input) or as a
height map (``height_map``: ``tectum.reflex_height``'s).

The camera (``Camera``): a pinhole looking straight down from ``height`` cm above the table's centre
(``(table_size / 2, table_size / 2)``), vertical field of view ``fovy`` degrees, ``size x size`` pixels
(default 3 m, 12 degrees, 256 x 256: the 50 cm patch fills 79% of the image, about 0.25 cm a pixel at
the table, some 16 pixels a retina square; high and narrow, so that a tall object hides little of the
table beyond it: a 14 cm object 15 cm off the axis hides a 0.7 cm strip, 1.6 cm from 1.5 m at 24
degrees, where the reflex fed the camera agreed with the exact map on 40 of 48 scenes against 44).
Rendered headless through EGL (``tectum.sim`` sets ``MUJOCO_GL``, as for ``sim.render``), by MuJoCo's
free camera (elevation -90 degrees, azimuth 90: image rows run along -y, columns along +x); MuJoCo's
depth buffer is the distance along the optical axis, so a pixel's height above the table is
``height - depth``.

Back-projection: pixel ``(r, c)`` at depth ``d`` sees the point ``x = cx + (c + 0.5 - W/2) d / f``,
``y = cy - (r + 0.5 - H/2) d / f`` (``f = (H/2) / tan(fovy/2)`` pixels), at that height. Resampling:
each pixel stands for its footprint, the square of side ``d / f`` about its point, split among the
squares it overlaps; pixels on walls weigh nothing (a vertical wall has no area seen from above); where
a tall object hides the table beyond its far edge, the gap between neighbouring pixels' footprints is
given to the deeper pixel (``_footprints``). A square's height is the mean height over the area of it
the pixels cover (as the height map of ``tectum.sim.heights`` is a mean over area), its coverage at a
level the part of that area above the level. A square no pixel sees (hidden behind a tall object, or
lost) is NaN: unknown, which the height reflex treats as neither empty nor graspable. What lies
outside the picture is unknown too.

Sensor model (``noise``): Gaussian depth noise of ``sigma`` cm per pixel, and each pixel missing
(no return) with probability ``dropout``, before back-projection.

The scene: by default the bodies as they are, each convex piece of a polygon a prism mesh
(``depth_image(world_of="prisms")``); ``world_of="trial"`` renders the trial world's boxes instead
(``sim.world``: a polygon as up to 8 boxes, 2-4% of area off on curved outlines and up to 0.65 of a
square at a hexagon's corners), with the hand moved out of sight.
"""
from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from . import scenes, world
from .trials import TrialConfig

__all__ = ["Camera", "depth_image", "back_project", "walls", "height_map", "coverage", "observe", "observe_coverage",
           "STEEP"]


@dataclasses.dataclass(frozen=True)
class Camera:
    """height: cm above the table; fovy: vertical field of view, degrees; size: pixels a side;
    sigma: depth noise, cm (std. dev. per pixel); dropout: probability that a pixel is missing."""
    height: float = 300.0
    fovy: float = 12.0
    size: int = 256
    sigma: float = 0.0
    dropout: float = 0.0

    @property
    def focal(self) -> float:
        """Focal length in pixels."""
        return (self.size / 2) / math.tan(math.radians(self.fovy) / 2)


def _trial_model(bodies, cfg):
    polys = [np.asarray(b.polygon, float) for b in bodies]
    levels = [(b.base, b.top) for b in bodies]
    cfg = cfg.replace(supports=max(cfg.supports, len(bodies) - 1))
    model = world.build(polys, cfg, None, levels)
    data = mujoco.MjData(model)
    data.qpos[:3] = [-10.0, -10.0, 5.0]  # the hand far out of sight
    return model, data


def _prism_model(bodies):
    """The bodies as exact prisms: each convex piece of each polygon (``scenes.convex_pieces``) a mesh
    of its base and top outlines, on the table plane."""
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05])
    for i, b in enumerate(bodies):
        for k, piece in enumerate(scenes.convex_pieces(b.polygon)):
            ring = np.concatenate([np.c_[piece, np.full(len(piece), z)] for z in (b.base, b.top)]) * world.CM
            spec.add_mesh(name=f"body{i}_{k}", uservert=ring.ravel().tolist())
            spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"body{i}_{k}")
    model = spec.compile()
    return model, mujoco.MjData(model)


WORLDS = ("prisms", "trial")


def depth_image(bodies, camera: Camera = Camera(), config: TrialConfig = TrialConfig(),
                world_of: str = "prisms") -> np.ndarray:
    """The depth image ``[size, size]`` (cm along the optical axis) of a scene's ``bodies``
    (``tectum.sim.heights.Body``), noiseless. ``world_of``: ``"prisms"``, the bodies as they are
    (exact prisms); ``"trial"``, as the trial world draws them (``sim.world``: a polygon as up to 8
    boxes, 2-4% of area off on curved outlines and at a hexagon's corners)."""
    if world_of not in WORLDS:
        raise ValueError(f"world_of is one of {WORLDS}, got {world_of!r}")
    model, data = _prism_model(bodies) if world_of == "prisms" else _trial_model(bodies, config)
    model.vis.global_.fovy = camera.fovy
    model.vis.map.znear = 0.01
    mujoco.mj_forward(model, data)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    centre = config.table_size / 2 * world.CM
    cam.lookat[:] = [centre, centre, 0.0]
    cam.distance = camera.height * world.CM
    cam.elevation, cam.azimuth = -90.0, 90.0
    renderer = mujoco.Renderer(model, camera.size, camera.size)
    try:
        renderer.enable_depth_rendering()
        renderer.update_scene(data, camera=cam)
        depth = renderer.render().copy()
    finally:
        renderer.close()
    return depth.astype(np.float64) / world.CM


def back_project(depth, camera: Camera = Camera(), table_size: float = 50.0):
    """``(x, y, z)`` cm, each ``[size, size]``: the table points the pixels see (NaN where missing)."""
    n = camera.size
    f = camera.focal
    c = (np.arange(n) + 0.5 - n / 2) / f
    cx = cy = table_size / 2
    x = cx + c[None, :] * depth
    y = cy - c[:, None] * depth
    return x, y, camera.height - depth


STEEP = 3.0  # a pixel whose 3-D point rises (or falls) this many times faster than it moves across the table


def walls(x, y, z) -> np.ndarray:
    """``[size, size]`` bool: pixels that see a wall, a surface steeper than ``STEEP`` (rise over run)
    toward both of their neighbours along an image axis. A vertical wall has no area seen from
    above: its points lie on the object's outline at every height below the top, so they belong to
    no square's mean height (the top's edge pixel and the table's pixel at the wall's foot are steep
    toward one neighbour only, and are kept)."""
    def steep(axis):
        dz = np.abs(np.diff(z, axis=axis))
        run = np.hypot(np.diff(x, axis=axis), np.diff(y, axis=axis))
        s = dz > STEEP * run  # between pixel k and k + 1 along axis
        pad = [(0, 0), (0, 0)]
        pad[axis] = (1, 0)
        before = np.pad(s, pad)  # between k - 1 and k
        pad[axis] = (0, 1)
        after = np.pad(s, pad)
        return before & after
    with np.errstate(invalid="ignore"):
        return steep(0) | steep(1)


FILL = 1.0  # squares: the widest gap between neighbouring pixels' footprints read as hidden lower surface


def _footprints(depth, u, v, side, ok):
    """Each pixel's footprint on the table plane, ``(u0, u1, v0, v1)`` in squares: the square of side
    ``side`` about its point ``(u, v)``, widened where the table is hidden between it and its neighbour
    along an image axis. Beyond a tall object's far edge the top's last pixel and the next one, on the
    table, are neighbours whose footprints leave a gap (the strip the object hides: 0.7 cm for a 14 cm
    object 15 cm off the axis from 3 m); up to ``FILL`` squares of it are given to the deeper pixel:
    what a vertical wall hides is the surface beyond it (our prior; the scenes' prisms have vertical
    walls). Wider gaps stay unseen. (Moving the deeper footprint's edge onto the nearer one's where
    they overlap as well, and stopping footprints at wall pixels' points, read no better: the mean
    coverage error per scene 1.25 against 1.23 squares, 12 scenes.)"""
    u0, u1, v0, v1 = u - side / 2, u + side / 2, v - side / 2, v + side / 2
    # (upper edge of a, lower edge of b) for neighbours a, b in the order of growing u (columns) and
    # of growing v (rows, from the bottom of the image up).
    for a_hi, b_lo, da, db, pair in (
            (u1[:, :-1], u0[:, 1:], depth[:, :-1], depth[:, 1:], ok[:, :-1] & ok[:, 1:]),
            (v1[1:], v0[:-1], depth[1:], depth[:-1], ok[1:] & ok[:-1])):
        gap = np.where(pair, b_lo - a_hi, 0.0)
        gap = np.where((gap > 0) & (gap <= FILL), gap, 0.0)
        b_deeper = db >= da
        b_lo -= np.where(b_deeper, gap, 0.0)  # views: the footprints' edges in place
        a_hi += np.where(b_deeper, 0.0, gap)
    return u0, u1, v0, v1


def _squares(depth, camera: Camera, shape, table_size: float):
    """The pixels that count, resampled onto the grid: ``(cell, area, z)``, one entry for each part of
    a pixel that is seen, not on a wall, and falls in a square of the grid: that square's flat index,
    the part's area on the table plane (cm^2) and the pixel's height (cm). A pixel's footprint is the
    square of side ``depth / f`` about its point (a surface nearer the camera has more, smaller
    pixels), widened over hidden strips (``_footprints``) and split among the squares it overlaps, so
    that a square's seen area is the area of it that the pixels cover, not a count of the pixel
    centres that fall in it."""
    depth = np.asarray(depth, float)
    x, y, z = back_project(depth, camera, table_size)
    h, w = shape
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & ~walls(x, y, z)
    scale = w / table_size  # squares per cm (square squares: h / table_size alike)
    side = np.where(ok, depth, 0.0) / camera.focal * scale
    u0, u1, v0, v1 = _footprints(np.where(ok, depth, 0.0), np.where(ok, x, 0.0) * scale,
                                 np.where(ok, y, 0.0) * h / table_size, side, ok)
    u0, u1, v0, v1, z = u0[ok], u1[ok], v0[ok], v1[ok], z[ok]
    cells, areas, zs = [], [], []
    for dj in range(3):
        j = np.floor(u0).astype(int) + dj
        fu = np.clip(np.minimum(u1, j + 1) - np.maximum(u0, j), 0.0, None)
        for di in range(3):
            i = np.floor(v0).astype(int) + di
            fv = np.clip(np.minimum(v1, i + 1) - np.maximum(v0, i), 0.0, None)
            keep = (i >= 0) & (i < h) & (j >= 0) & (j < w) & (fu * fv > 0)
            cells.append(i[keep] * w + j[keep])
            areas.append((fu * fv)[keep] / scale ** 2)
            zs.append(z[keep])
    return np.concatenate(cells), np.concatenate(areas), np.concatenate(zs)


def _mean(cell, area, values, shape) -> np.ndarray:
    """Area-weighted mean of ``values`` per square ``[H, W]``; NaN where no pixel counts."""
    n = shape[0] * shape[1]
    total = np.bincount(cell, weights=values * area, minlength=n)
    seen_area = np.bincount(cell, weights=area, minlength=n)
    out = np.full(n, np.nan)
    seen = seen_area > 0
    out[seen] = total[seen] / seen_area[seen]
    return out.reshape(shape)


def height_map(depth, camera: Camera = Camera(), shape=(50, 50), table_size: float = 50.0) -> np.ndarray:
    """The height map ``[H, W]`` (cm) from a depth image: back-projected, then each retina square's
    mean height over the area of it that the camera sees: each pixel weighs its footprint on the
    table plane, ``(depth / f)^2`` (a surface nearer the camera has more, smaller pixels), and pixels
    on walls (``walls``) weigh nothing. NaN (unknown) where no pixel sees the square: occluded behind
    a tall object, missing, or outside the picture. (A square beyond a tall object's far edge may show
    only a sliver of the top, the rest hidden, and then reads the top's height; calling squares seen
    on under half their area unknown instead agreed with the exact map no better: 43 against 44 of
    48 scenes, docs/measurements.md.)"""
    cell, area, z = _squares(depth, camera, shape, table_size)
    return _mean(cell, area, z, shape).astype(np.float32)


def coverage(depth, camera: Camera = Camera(), config=None, shape=(50, 50), table_size: float = 50.0) -> np.ndarray:
    """``tectum.height.reflex_coverage``'s input from a depth image: ``[K, H, W]``, for each height of
    ``tectum.height.coverage_levels(config)`` (default ``HeightConfig()``) the fraction of each
    square's seen area (the pixels and weights of ``height_map``) whose height is above it. NaN where no
    pixel sees the square. Pixels resolve what a square's mean height cannot: how much of it is above
    each level where three levels meet, or where no square shows an object's top whole."""
    from tectum.height import HeightConfig, coverage_levels

    levels = coverage_levels(HeightConfig() if config is None else config)
    cell, area, z = _squares(depth, camera, shape, table_size)
    return np.stack([_mean(cell, area, (z > level).astype(float), shape) for level in levels]).astype(np.float32)


def _depth(scene, camera: Camera, rng, config: TrialConfig) -> np.ndarray:
    depth = depth_image(scene.bodies, camera, config)
    if camera.sigma > 0 or camera.dropout > 0:
        rng = np.random.default_rng(0) if rng is None else rng
        depth = depth + rng.normal(0.0, camera.sigma, depth.shape)
        depth[rng.random(depth.shape) < camera.dropout] = np.nan
    return depth


def observe(scene, camera: Camera = Camera(), rng=None, config: TrialConfig = TrialConfig()) -> np.ndarray:
    """A ``tectum.sim.heights.HeightScene`` seen by ``camera``: its height map ``[H, W]`` (cm, NaN
    unknown), with the camera's noise and dropout drawn from ``rng`` (default: a fixed seed)."""
    return height_map(_depth(scene, camera, rng, config), camera, scene.height.shape, config.table_size)


def observe_coverage(scene, camera: Camera = Camera(), rng=None, config: TrialConfig = TrialConfig(),
                     height_config=None) -> np.ndarray:
    """As ``observe``, the scene's ``coverage`` ``[K, H, W]`` (NaN unknown) at the levels of
    ``height_config`` (``tectum.HeightConfig``; default the default slices)."""
    return coverage(_depth(scene, camera, rng, config), camera, height_config, scene.height.shape, config.table_size)
