"""From a top-down picture to a retina: luminance, Otsu's levels, polarity, exact area averaging, and
which squares the picture covered.

The steps (``load_retina``), each a public function so that other stages can be put between them:
  1. ``read_picture``: read with Pillow (PNG, JPEG, TIFF, anything it opens; of an animated picture the
     first frame, said in ``Picture.notes``). The luminance ``Y = 0.2126 R + 0.7152 G + 0.0722 B`` of
     the stored (sRGB) values is kept as integer codes (``uint8``, or ``uint16`` for 16-bit and 32-bit
     grey pictures), never as a float picture: a few bytes a pixel (module ``MEMORY`` below).
     Transparent pixels count as surround.
  2. ``levels``: Otsu's threshold (``otsu_threshold``: the level that maximises the between-class
     variance of the luminance histogram, Otsu 1979) splits the pixels in two classes. The class that
     covers most of the picture's border is the surround (a camera frames objects with table around
     them): if the border is mostly dark, the objects are light (``polarity="light"``). The choice is
     doubtful, and said so in ``Levels.warnings``, when neither class holds at least ``BORDER_SURE`` of
     the border or the two classes are poorly separated (Otsu's effectiveness, between-class over total
     variance, below ``SEPARATION_SURE``). Darkness is then 0 on the surround's side of the threshold
     and, on the objects' side, rises linearly from the surround's mean level (0) to the objects' mean
     level (1), clipped; so a pixel of a blurred edge keeps its share of object. A cut-out picture
     (its border mostly transparent) needs no threshold: its opaque pixels are the objects. A picture whose two
     class means differ by less than ``MIN_CONTRAST`` is empty.
  3. ``to_retina``: the picture is placed centred in a square (nothing is cropped, squares stay
     square: the retina measures sizes, CONVENTIONS.md) and area-averaged exactly onto
     ``size x size`` squares (pixels split by area where a square's edge cuts them), row block by row
     block; the padding is never materialised. ``seen`` marks the squares that the picture covers
     whole: what lies outside a picture is unknown, not empty (CONVENTIONS.md), and the reflex keeps
     the hand off unseen squares (``tectum.reflex(..., seen=...)``).
  4. the retina is flipped so that the picture's top row is the retina's last row: shown with
     ``origin="lower"`` the retina looks like the picture, and ``y`` points up the picture.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

__all__ = ["Picture", "Levels", "ImageRetina", "read_picture", "otsu_threshold", "levels", "to_retina",
           "load_retina", "area_weights", "MIN_CONTRAST", "BORDER_SURE", "SEPARATION_SURE"]

MIN_CONTRAST = 0.1  # the two classes' mean luminances must differ by this much (luminance in [0, 1])
BORDER_SURE = 0.75  # the surround class should hold at least this share of the border pixels
SEPARATION_SURE = 0.6  # Otsu's effectiveness (between-class / total variance) below this is doubtful
PREVIEW = 1024  # longest side of the picture kept for drawing
_ROWS = 512  # picture rows per block of the area average
_LUMA = (0.2126, 0.7152, 0.0722, 0.0)  # Rec. 709 luminance weights, as Pillow's conversion matrix

# MEMORY: bytes a pixel held at the peak, measured with tracemalloc (numpy) on a 4000 x 4000 RGB PNG
# (tests/test_image.py::test_memory_per_pixel asserts below 12): Pillow's decoded RGB (3) and grey (1)
# images, the uint8 codes (1), the alpha where there is one (1); the float32 darkness exists only one
# block of ``_ROWS`` rows at a time.


class Picture(NamedTuple):
    """A picture read for the retina.

    codes: ``[h, w]`` luminance as integers, ``uint8`` or ``uint16``; luminance = ``codes / top``.
    top: the code of full luminance (255 or 65535).
    alpha: ``[h, w]`` ``uint8`` opacity (0 transparent, 255 opaque), or None when the picture is opaque.
    preview: ``[h', w', 3]`` ``uint8`` RGB, at most ``PREVIEW`` pixels a side, for drawing.
    notes: what the reader chose that a user should know (the frame of an animated picture).
    """
    codes: np.ndarray
    top: int
    alpha: Optional[np.ndarray]
    preview: np.ndarray
    notes: tuple


class Levels(NamedTuple):
    """How luminance became darkness (``levels``).

    lut: ``[top + 1]`` float32: the darkness in [0, 1] of each luminance code.
    polarity: ``"dark"`` (dark objects on a light surround), ``"light"``, or ``"opaque"`` (a picture
      whose border is transparent: its opaque pixels are the objects, darkness is the opacity).
    threshold: Otsu's threshold, luminance in [0, 1]; surround: the surround class's mean luminance;
    objects: the objects class's mean luminance.
    reason: why this polarity, in words. warnings: doubts, in words (empty when sure).
    """
    lut: np.ndarray
    polarity: str
    threshold: float
    surround: float
    objects: float
    reason: str
    warnings: tuple


class ImageRetina(NamedTuple):
    """retina: ``[size, size]`` float32 darkness. seen: ``[size, size]`` bool, the squares the picture
    covers whole. scale: picture pixels per retina unit. pad: pixels added on the left and top of the
    picture to centre it in the square; a retina point ``(x, y)`` is picture pixel
    ``(x * scale - pad[0], (size - y) * scale - pad[1])`` (column, row from the top). shape: the
    picture's ``(h, w)`` in pixels. levels: the ``Levels`` used. picture: the ``Picture`` read."""
    retina: np.ndarray
    seen: np.ndarray
    scale: float
    pad: tuple
    shape: tuple
    levels: Levels
    picture: Picture


def read_picture(path) -> Picture:
    """Read a picture file as luminance codes (module docstring, step 1).

    Raises:
      ValueError: no such file, not a picture Pillow can read, or no pixels.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            frames = getattr(im, "n_frames", 1)
            im.seek(0)
            im.load()
            return _picture(im, frames)
    except FileNotFoundError:
        raise ValueError(f"no such file: {path}") from None
    except (UnidentifiedImageError, OSError, SyntaxError, EOFError) as e:
        raise ValueError(f"cannot read {path} as a picture ({type(e).__name__}: {e})") from None


def _picture(im, frames):
    from PIL import Image

    if im.width < 1 or im.height < 1:
        raise ValueError("empty image: the picture has no pixels")
    notes = (f"animated picture: frame 1 of {frames} used",) if frames > 1 else ()
    if im.mode in ("I;16", "I;16L", "I;16B", "I;16N", "I", "F"):
        raw = np.asarray(im)
        codes, top = _grey16(raw)
        preview = Image.fromarray((codes >> 8).astype(np.uint8)).convert("RGB")
        alpha = None
    else:
        if im.mode not in ("RGB", "RGBA"):
            im = im.convert("RGBA" if im.has_transparency_data else "RGB")
        alpha = None
        if im.mode == "RGBA":
            a = im.getchannel("A")
            alpha = np.asarray(a)
            im = im.convert("RGB")
            if alpha.min() == 255:
                alpha = None
        codes, top = np.asarray(im.convert("L", matrix=_LUMA)), 255
        preview = im
    k = max(preview.width, preview.height) / PREVIEW
    if k > 1:
        preview = preview.resize((max(1, round(preview.width / k)), max(1, round(preview.height / k))),
                                 Image.Resampling.BILINEAR, reducing_gap=2.0)
    return Picture(codes, top, alpha, np.asarray(preview.convert("RGB")), notes)


def _grey16(raw):
    """Integer codes ``uint16`` of a 16-bit (``I;16``), 32-bit integer (``I``) or float (``F``) grey
    picture: 16-bit and 32-bit integers whose values fit in 16 bits are taken as 16-bit levels; wider
    integers and floats are scaled by their range (floats in [0, 1] taken as they are)."""
    if raw.dtype.kind == "f":
        lo, hi = (0.0, 1.0) if raw.min() >= 0 and raw.max() <= 1 else (float(raw.min()), float(raw.max()))
        scaled = (raw - lo) * (65535.0 / max(hi - lo, 1e-30))
        return np.clip(np.rint(scaled), 0, 65535).astype(np.uint16), 65535
    if raw.min() >= 0 and raw.max() <= 65535:
        return raw.astype(np.uint16, copy=False), 65535
    lo, hi = int(raw.min()), int(raw.max())
    return ((raw.astype(np.float64) - lo) * (65535.0 / max(hi - lo, 1))).astype(np.uint16), 65535


def otsu_threshold(hist: np.ndarray) -> tuple[int, float]:
    """Otsu's threshold of a histogram ``[n_bins]`` (counts of codes ``0 .. n_bins - 1``).

    Returns ``(t, effectiveness)``: the classes are codes ``<= t`` and ``> t``, with ``t`` the first
    code that maximises the between-class variance ``w0 w1 (mu0 - mu1)^2``; ``effectiveness`` is that
    variance over the total variance, in [0, 1] (1: two spikes). A histogram with a single occupied
    code gives ``t`` at that code and effectiveness 0.
    """
    p = np.asarray(hist, np.float64)
    p = p / max(p.sum(), 1e-300)
    levels_ = np.arange(len(p), dtype=np.float64)
    w0 = np.cumsum(p)
    m0 = np.cumsum(p * levels_)
    mt = m0[-1]
    w1 = 1.0 - w0
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mt * w0 - m0) ** 2 / (w0 * w1)
    between = np.where((w0 > 1e-12) & (w1 > 1e-12), between, 0.0)
    t = int(np.argmax(between))
    total = float(np.sum(p * (levels_ - mt) ** 2))
    return t, float(between[t] / total) if total > 0 else 0.0


def _border(codes):
    return np.concatenate([codes[0], codes[-1], codes[1:-1, 0], codes[1:-1, -1]])


def levels(picture: Picture, polarity: str = "auto") -> Levels:
    """Darkness of each luminance code (module docstring, step 2).

    Args:
      picture: a ``Picture``.
      polarity: ``"auto"`` (from the border), ``"dark"`` (dark objects) or ``"light"`` (light objects).
    Raises:
      ValueError: an unknown polarity, or an empty picture (no two classes ``MIN_CONTRAST`` apart).
    """
    if polarity not in ("auto", "dark", "light"):
        raise ValueError(f"polarity must be 'auto', 'dark' or 'light', got {polarity!r}")
    codes, top = picture.codes, picture.top
    opaque = None if picture.alpha is None else picture.alpha >= 128
    hist = np.zeros(top + 1, np.int64)
    for r0 in range(0, codes.shape[0], _ROWS):  # by blocks: bincount widens its input to int64
        block = codes[r0:r0 + _ROWS] if opaque is None else codes[r0:r0 + _ROWS][opaque[r0:r0 + _ROWS]]
        hist += np.bincount(block.ravel(), minlength=top + 1)
    if hist.sum() == 0:
        raise ValueError("empty image: every pixel is transparent")
    t, effectiveness = otsu_threshold(hist)
    v = np.arange(top + 1, dtype=np.float64)
    lo_n, hi_n = hist[:t + 1].sum(), hist[t + 1:].sum()
    mean_lo = float((hist[:t + 1] * v[:t + 1]).sum() / max(lo_n, 1)) / top
    mean_hi = float((hist[t + 1:] * v[t + 1:]).sum() / max(hi_n, 1)) / top
    if opaque is not None:
        see_through = float(np.mean(~_border(opaque)))
        if polarity == "auto" and see_through >= BORDER_SURE:
            lut = np.ones(top + 1, np.float32)  # darkness is the opacity: to_retina multiplies by alpha
            return Levels(lut, "opaque", (t + 0.5) / top, mean_lo, mean_hi,
                          f"{see_through:.0%} of the border is transparent: the opaque pixels are the objects", ())
    if lo_n == 0 or hi_n == 0 or mean_hi - mean_lo < MIN_CONTRAST:
        raise ValueError(f"empty image: no two levels of luminance differ by {MIN_CONTRAST:g} (Otsu's "
                         f"classes at {mean_lo:.2f} and {mean_hi:.2f})")
    border = _border(codes)
    if opaque is not None:
        border = border[_border(opaque)]
    light_border = float(np.mean(border > t)) if border.size else 1.0
    warnings = []
    if polarity == "auto":
        polarity = "dark" if light_border >= 0.5 else "light"
        share = max(light_border, 1 - light_border)
        reason = (f"{share:.0%} of the border is on the {'light' if polarity == 'dark' else 'dark'} side of "
                  f"Otsu's threshold: taken for the surround")
        if share < BORDER_SURE:
            warnings.append(f"polarity doubtful: only {share:.0%} of the border is surround-like "
                            f"(objects cut by the picture's edge, or no clear surround); "
                            f"--polarity {'light' if polarity == 'dark' else 'dark'} for the other reading")
    else:
        reason = "as asked"
    if effectiveness < SEPARATION_SURE:
        warnings.append(f"objects and surround poorly separated (Otsu's effectiveness "
                        f"{effectiveness:.2f} < {SEPARATION_SURE}): the retina may hold texture or shading")
    if polarity == "dark":
        surround, objects = mean_hi, mean_lo
        ramp = (surround - v / top) / (surround - objects)
        lut = np.where(v <= t, np.clip(ramp, 0.0, 1.0), 0.0)
    else:
        surround, objects = mean_lo, mean_hi
        ramp = (v / top - surround) / (objects - surround)
        lut = np.where(v > t, np.clip(ramp, 0.0, 1.0), 0.0)
    return Levels(lut.astype(np.float32), polarity, (t + 0.5) / top, surround, objects, reason, tuple(warnings))


def area_weights(n: int, size: int) -> np.ndarray:
    """``[size, n]`` float32: the share of output square ``i`` (of ``size``, spanning ``n`` input pixels
    in all) that input pixel ``p`` covers; rows sum to one."""
    edges = np.arange(size + 1) * (n / size)
    lo = np.maximum(edges[:-1, None], np.arange(n)[None])
    hi = np.minimum(edges[1:, None], np.arange(n)[None] + 1)
    return (np.clip(hi - lo, 0.0, None) * (size / n)).astype(np.float32)


def to_retina(picture: Picture, lv: Levels, size: int = 50):
    """``(retina [size, size] float32, seen [size, size] bool, scale, (left, top) pad)`` of a picture
    with levels ``lv`` (module docstring, steps 3 and 4)."""
    if size < 1:
        raise ValueError(f"--size must be at least 1, got {size}")
    h, w = picture.codes.shape
    n = max(h, w)
    top, left = (n - h) // 2, (n - w) // 2
    wy = area_weights(n, size)[:, top:top + h]
    wx = area_weights(n, size)[:, left:left + w]
    out = np.zeros((size, w), np.float64)
    scale_a = np.float32(1.0 / 255.0)
    for r0 in range(0, h, _ROWS):
        block = lv.lut[picture.codes[r0:r0 + _ROWS]]
        if picture.alpha is not None:
            block *= picture.alpha[r0:r0 + _ROWS] * scale_a
        out += wy[:, r0:r0 + _ROWS].astype(np.float64) @ block
    retina = out @ wx.T.astype(np.float64)
    covered = np.outer(wy.sum(1, dtype=np.float64), wx.sum(1, dtype=np.float64))
    seen = covered >= 1.0 - 1e-6
    return (np.clip(retina[::-1], 0.0, 1.0).astype(np.float32), seen[::-1].copy(), n / size, (left, top))


def load_retina(path, size: int = 50, polarity: str = "auto") -> ImageRetina:
    """Read a top-down picture and make a ``size x size`` retina of it (module docstring: the steps).

    Raises:
      ValueError: the file cannot be read as a picture, it holds nothing that stands out from its
        surround, or a bad ``size`` / ``polarity``.
    """
    if size < 1:
        raise ValueError(f"--size must be at least 1, got {size}")
    pic = read_picture(path)
    lv = levels(pic, polarity)
    retina, seen, scale, pad = to_retina(pic, lv, size)
    return ImageRetina(retina, seen, scale, pad, pic.codes.shape, lv, pic)
