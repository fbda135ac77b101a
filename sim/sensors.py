"""Seeded sensor models: what a camera over a table does to a clean retina (numpy, no MuJoCo).

A clean retina (CONVENTIONS.md) is the exact share of each square covered by objects, on a perfectly
white, evenly lit table, seen through perfect optics by a noiseless sensor. ``perturb`` models the
departures a roboticist meets with a real camera, in the order light meets them:

  scene    the table is grey (``table``: darkness ``t`` of the bare table), the light falls off across
           the retina (``gradient``: the table's darkness rises linearly by ``g`` from one side to the
           other, along a random direction), each object casts a soft shadow (``shadow``: the table in
           the shadow darkens by ``s``; the shadow is the object's own silhouette moved
           ``shadow_length`` squares along a random direction, soft-edged), and the objects may be
           less than black (``contrast``: their own darkness). A square is the area-weighted mix of
           object and table there:  ``D = contrast * r + (1 - r) * table_darkness``, with
           ``table_darkness = 1 - (1 - t)(1 - g ramp)(1 - s shadow)`` (the three dim the light in turn).
  optics   defocus (``blur``): a Gaussian point spread of standard deviation ``blur`` squares; beyond
           the retina's edge the scene is continued by its edge squares (the camera sees table there).
  sensor   additive Gaussian noise (``noise``: standard deviation, darkness units), then dead pixels
           (``dead``: that share of the squares stuck, half at 0 and half at 1), then clipping to the
           sensor's range [0, 1].

Every level at 0 (the defaults) returns the clean retina unchanged. Each retina of a batch
``[..., H, W]`` gets its own draws from ``rng``; the same seed gives the same retinas.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["perturb", "gaussian_blur", "MODELS", "LEVELS", "sweep"]

MODELS = ("noise", "blur", "table", "gradient", "shadow", "dead")

# The levels a sweep visits (issue 14's "Done means": noise up to 0.1, blur up to one square, grey
# tables and gradients up to 0.3; "all" combines every model at half its top level).
LEVELS = {
    "noise": (0.05, 0.1),
    "blur": (0.5, 1.0),
    "table": (0.1, 0.3),
    "gradient": (0.1, 0.3),
    "shadow": (0.15, 0.3),
    "dead": (0.005, 0.01),
}


def sweep(levels: dict = LEVELS) -> list[tuple[str, float, dict]]:
    """``(model, level, perturb keyword arguments)`` for every model and level, then ``("all", 0.5,
    every model at half its top level)``."""
    out = [(m, lv, {m: lv}) for m, lvs in levels.items() for lv in lvs]
    out.append(("all", 0.5, {m: max(lvs) / 2 for m, lvs in levels.items()}))
    return out


def _kernel1d(sigma: float) -> np.ndarray:
    r = max(1, int(math.ceil(3 * sigma)))
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def gaussian_blur(retina: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur of ``[..., H, W]`` (standard deviation ``sigma`` squares, truncated at
    ``3 sigma``), edge squares continued beyond the retina; ``sigma = 0`` returns a copy."""
    x = np.asarray(retina, np.float64)
    if sigma <= 0:
        return x.copy()
    k = _kernel1d(sigma)
    r = len(k) // 2
    for axis in (-2, -1):
        pad = [(0, 0)] * x.ndim
        pad[axis] = (r, r)
        xp = np.pad(x, pad, mode="edge")
        n = x.shape[axis]
        x = sum(w * np.take(xp, np.arange(i, i + n), axis=axis) for i, w in enumerate(k))
    return x


def _ramp(rng, shape):
    """A linear ramp ``[H, W]`` from 0 to 1 across the retina along a random direction."""
    h, w = shape
    phi = rng.uniform(0, 2 * np.pi)
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    p = xx * math.cos(phi) + yy * math.sin(phi)
    return (p - p.min()) / max(p.max() - p.min(), 1e-12)


def _shift(r, dx, dy):
    """``r`` moved by ``(dx, dy)`` squares (bilinear, zero where it comes from beyond the retina)."""
    h, w = r.shape
    out = np.zeros_like(r)
    x0, y0 = math.floor(dx), math.floor(dy)
    fx, fy = dx - x0, dy - y0
    for oy, wy in ((y0, 1 - fy), (y0 + 1, fy)):
        for ox, wx in ((x0, 1 - fx), (x0 + 1, fx)):
            if wx * wy == 0:
                continue
            src = r[max(0, -oy):h - max(0, oy), max(0, -ox):w - max(0, ox)]
            out[max(0, oy):max(0, oy) + src.shape[0], max(0, ox):max(0, ox) + src.shape[1]] += wx * wy * src
    return out


def _one(r, rng, noise, blur, table, gradient, shadow, dead, contrast, shadow_length):
    table_light = np.full(r.shape, 1.0 - table)
    if gradient:
        table_light *= 1.0 - gradient * _ramp(rng, r.shape)
    if shadow:
        phi = rng.uniform(0, 2 * np.pi)
        cast = _shift(r, shadow_length * math.cos(phi), shadow_length * math.sin(phi))
        cast = np.clip(gaussian_blur(cast, 0.5), 0.0, 1.0)
        table_light *= 1.0 - shadow * cast
    d = contrast * r + (1.0 - r) * (1.0 - table_light)
    d = gaussian_blur(d, blur)
    if noise:
        d = d + rng.normal(0.0, noise, r.shape)
    if dead:
        stuck = rng.random(r.shape) < dead
        d = np.where(stuck, (rng.random(r.shape) < 0.5).astype(np.float64), d)
    return np.clip(d, 0.0, 1.0)


def perturb(retina, rng: np.random.Generator, *, noise: float = 0.0, blur: float = 0.0, table: float = 0.0,
            gradient: float = 0.0, shadow: float = 0.0, dead: float = 0.0, contrast: float = 1.0,
            shadow_length: float = 2.0) -> np.ndarray:
    """A clean retina as a camera would give it (module docstring: the models and their order).

    Args:
      retina: ``[..., H, W]`` clean darkness in [0, 1] (any scene family, the real objects' too).
      rng: ``numpy.random.Generator``; each retina of the batch draws its own directions and noise.
      noise: standard deviation of additive Gaussian sensor noise (darkness units).
      blur: defocus, the standard deviation of a Gaussian point spread, in squares.
      table: darkness of the bare table (0 white, 1 black).
      gradient: rise of the table's darkness across the retina, from 0 on one side to ``gradient``.
      shadow: darkening of the table in the objects' own shadows.
      dead: share of squares stuck at 0 or 1 (half each).
      contrast: darkness of the objects themselves (1: black).
      shadow_length: how far (squares) a shadow falls from its object.
    Returns:
      ``[..., H, W]`` float32 darkness in [0, 1].
    Raises:
      ValueError: a level outside its range, or a retina that is not ``(..., H, W)`` in [0, 1].
    """
    r = np.asarray(retina, np.float64)
    if r.ndim < 2 or not np.all(np.isfinite(r)) or r.min(initial=0) < 0 or r.max(initial=0) > 1:
        raise ValueError("perturb takes clean retinas (..., H, W) of finite darkness in [0, 1]")
    for name, v, hi in (("noise", noise, math.inf), ("blur", blur, math.inf), ("table", table, 1.0),
                        ("gradient", gradient, 1.0), ("shadow", shadow, 1.0), ("dead", dead, 1.0),
                        ("contrast", contrast, 1.0), ("shadow_length", shadow_length, math.inf)):
        if not 0 <= v <= hi:
            raise ValueError(f"{name} must lie in [0, {hi}], got {v}")
    flat = r.reshape((-1,) + r.shape[-2:])
    out = np.stack([_one(x, rng, noise, blur, table, gradient, shadow, dead, contrast, shadow_length)
                    for x in flat])
    return out.reshape(r.shape).astype(np.float32)
