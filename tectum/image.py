"""From a top-down picture to a retina: darkness, levels, padding to a square, exact area averaging.

The steps (``load_retina``):
  1. read with Pillow (PNG, JPEG, anything it opens); transparent pixels count as surround;
  2. luminance ``Y = 0.2126 R + 0.7152 G + 0.0722 B`` of the stored (sRGB) values in [0, 1]; darkness is
     ``1 - Y`` (dark objects on a light surround) or ``Y`` with ``invert`` (light objects on dark);
  3. levels: the surround's darkness (the median of the picture's border pixels) maps to 0 and the
     objects' (the 99.5th percentile) to 1, linearly, clipped to [0, 1]; pixels within ``NOISE`` of the
     surround count as surround, so paper grain, JPEG ringing and mild shading do not read as objects;
  4. the picture is padded with surround to a square (centred; nothing is cropped, so every object
     stays in view and squares stay square: the retina measures sizes, CONVENTIONS.md);
  5. exact area averaging to ``size x size`` squares: each retina square is the mean darkness over the
     part of the picture it covers, pixels split by area where a square's edge cuts them (any
     size, divisible or not);
  6. flipped so that the picture's top row is the retina's last row: shown with ``origin="lower"`` the
     retina looks like the picture, and ``y`` points up the picture.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["ImageRetina", "load_retina", "darkness", "pad_square", "area_resample", "NOISE", "MIN_CONTRAST"]

NOISE = 0.1  # darkness (after levels) within which a pixel is taken for the surround
MIN_CONTRAST = 0.1  # objects must be at least this much darker than the surround (luminance units)


class ImageRetina(NamedTuple):
    """retina: ``[size, size]`` float32 darkness. scale: picture pixels per retina unit. pad: pixels
    added on the left and top before resampling; a retina point ``(x, y)`` is picture pixel
    ``(x * scale - pad[0], (size - y) * scale - pad[1])`` (column, row from the top). picture: the
    ``[h, w, 3]`` RGB picture in [0, 1], transparency composited onto the surround."""
    retina: np.ndarray
    scale: float
    pad: tuple[int, int]
    picture: np.ndarray


def darkness(rgb: np.ndarray, invert: bool = False) -> np.ndarray:
    """``[h, w]`` raw darkness in [0, 1] of an ``[h, w, 3]`` float picture in [0, 1]."""
    y = rgb[..., 0] * 0.2126 + rgb[..., 1] * 0.7152 + rgb[..., 2] * 0.0722
    return y if invert else 1.0 - y


def _levels(d: np.ndarray) -> np.ndarray:
    border = np.concatenate([d[0], d[-1], d[:, 0], d[:, -1]])
    surround = float(np.median(border))
    objects = float(np.percentile(d, 99.5))
    if objects - surround < MIN_CONTRAST:
        raise ValueError(f"empty image: nothing is darker than the surround by {MIN_CONTRAST:g} "
                         f"(surround {surround:.2f}, darkest {objects:.2f}); try --invert?")
    out = np.clip((d - surround) / (objects - surround), 0.0, 1.0)
    return np.where(out < NOISE, 0.0, out)


def pad_square(d: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
    """Pad ``[h, w]`` with zeros (surround) to a centred square; returns it and the (left, top) pad."""
    h, w = d.shape
    n = max(h, w)
    top, left = (n - h) // 2, (n - w) // 2
    out = np.zeros((n, n), d.dtype)
    out[top:top + h, left:left + w] = d
    return out, (left, top)


def _area_weights(n: int, size: int) -> np.ndarray:
    """``[size, n]``: the share of output square ``i`` (of ``size``) that input pixel ``p`` (of ``n``)
    covers; rows sum to one."""
    edges = np.arange(size + 1) * (n / size)
    lo = np.maximum(edges[:-1, None], np.arange(n)[None])
    hi = np.minimum(edges[1:, None], np.arange(n)[None] + 1)
    return np.clip(hi - lo, 0.0, None) * (size / n)


def area_resample(d: np.ndarray, size: int) -> np.ndarray:
    """Exact area average of a square ``[n, n]`` picture onto ``[size, size]`` squares."""
    n = d.shape[0]
    wy, wx = _area_weights(n, size), _area_weights(d.shape[1], size)
    return wy @ d @ wx.T


def load_retina(path, size: int = 50, invert: bool = False) -> ImageRetina:
    """Read a top-down picture and make a ``size x size`` retina of it (module docstring: the steps).

    Raises:
      ValueError: the file cannot be read as a picture, or it holds nothing darker than its surround.
    """
    from PIL import Image, UnidentifiedImageError

    if size < 1:
        raise ValueError(f"--size must be at least 1, got {size}")
    try:
        with Image.open(path) as im:
            im.load()
            rgba = np.asarray(im.convert("RGBA"), np.float64) / 255.0
    except FileNotFoundError:
        raise ValueError(f"no such file: {path}") from None
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise ValueError(f"cannot read {path} as a picture ({type(e).__name__}: {e})") from None
    if rgba.shape[0] < 1 or rgba.shape[1] < 1:
        raise ValueError(f"empty image: {path} has no pixels")
    surround = np.zeros(3) if invert else np.ones(3)
    rgb = rgba[..., :3] * rgba[..., 3:] + surround * (1 - rgba[..., 3:])
    d = _levels(darkness(rgb, invert))
    sq, pad = pad_square(d)
    r = area_resample(sq, size)[::-1].astype(np.float32)
    return ImageRetina(np.clip(r, 0.0, 1.0), sq.shape[0] / size, pad, rgb)
