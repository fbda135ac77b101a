"""Pictures of the reflex in the paper's style: small pure functions that draw on a matplotlib ``Axes``.

Every function takes an ``Axes`` first, draws in retina units (CONVENTIONS.md: square ``(i, j)`` covers
``x in [j, j+1)``, ``y in [i, i+1)``, shown with ``origin="lower"`` so angles turn counter-clockwise)
and returns what it drew. Nothing here picks a backend or opens a window: it works under ``Agg``.

  retina            the darkness of each square (paper Figs. 4-6, the scene)
  cells             a ``[K, H, W]`` map as oriented arrows, one per active cell (paper Fig. 2)
  receptive_field   one cell's excitatory ("e") and inhibitory ("i") squares (paper Fig. 3)
  region            the chosen region: each square's share of it, with its c cells as arrows
  hand              palm, two fingers and the slot outline at a command (paper Figs. 1, 4-6)
  excited_c         how many class c cells fire in the chosen region (the paper counts eleven, Fig. 4)
"""
from __future__ import annotations

import math

import numpy as np
from matplotlib import colors as mcolors
from matplotlib.patches import Polygon

from tectum.hand import parts, rect_polygon

__all__ = ["retina", "cells", "receptive_field", "region", "hand", "excited_c", "frame", "CELL_COLOURS"]

CELL_COLOURS = {"a": "tab:red", "b": "tab:blue", "c": "tab:green", "d": "tab:orange", "e": "tab:purple"}
HAND_COLOUR = "tab:orange"
ACTIVE = 0.02  # a cell is drawn (is "active") when it fires above this fraction of the map's maximum


def frame(ax, shape, grid: bool = False):
    """Square axes over a retina of ``shape = (H, W)``: limits ``[0, W] x [0, H]``, equal aspect,
    optional light grid lines on the squares' edges."""
    h, w = shape
    ax.set_xlim(0, w)
    ax.set_ylim(0, h)
    ax.set_aspect("equal")
    if grid:
        ax.set_xticks(np.arange(w + 1), minor=True)
        ax.set_yticks(np.arange(h + 1), minor=True)
        ax.grid(which="minor", color="0.85", lw=0.3)
    return ax


def retina(ax, image, cmap: str = "Greys", alpha: float = 1.0):
    """The retina ``[H, W]`` (darkness 0 = light, 1 = dark) as an image in retina units.

    Returns the ``AxesImage``.
    """
    image = np.asarray(image, np.float32)
    h, w = image.shape
    im = ax.imshow(image, origin="lower", extent=(0, w, 0, h), cmap=cmap, vmin=0.0, vmax=1.0,
                   interpolation="nearest", alpha=alpha)
    frame(ax, (h, w))
    return im


def _arrow_field(sheet, threshold):
    """Active cells of ``sheet [K, H, W]``: positions, unit directions and firing relative to the map's
    maximum, one row per cell above ``threshold`` of that maximum."""
    sheet = np.asarray(sheet, np.float64)
    k = sheet.shape[0]
    top = sheet.max() if sheet.size else 0.0
    if not top > 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    kk, ii, jj = np.nonzero(sheet > threshold * top)
    rel = sheet[kk, ii, jj] / top
    th = 2 * math.pi * kk / k
    pos = np.stack([jj + 0.5, ii + 0.5], 1)
    return pos, np.stack([np.cos(th), np.sin(th)], 1), rel


def cells(ax, sheet, colour: str = "tab:red", threshold: float = ACTIVE, length: float = 0.9,
          width: float = 0.004):
    """A cell map as the paper's Fig. 2 draws it: "cell firing is indicated by a small arrow whose
    orientation corresponds to the orientation of the receptive field of the cell".

    One arrow per active cell (firing above ``threshold`` of the map's maximum), from the centre of its
    square along its orientation ``2 pi k / K``; length (up to ``length`` squares) and opacity grow with
    the firing rate relative to the map's strongest cell.

    Args:
      sheet: ``[K, H, W]`` firing (e.g. ``Sheets.a``, ``.b``, ``.c``).
    Returns:
      the ``Quiver`` (``None`` when no cell fires).
    """
    sheet = np.asarray(sheet)
    frame(ax, sheet.shape[1:])
    pos, u, rel = _arrow_field(sheet, threshold)
    if not len(rel):
        return None
    rgba = np.tile(mcolors.to_rgba(colour), (len(rel), 1))
    rgba[:, 3] = 0.25 + 0.75 * rel
    scale = length * (0.3 + 0.7 * rel)
    return ax.quiver(pos[:, 0], pos[:, 1], u[:, 0] * scale, u[:, 1] * scale, color=rgba,
                     angles="xy", scale_units="xy", scale=1.0, width=width, headwidth=3.5,
                     headlength=4.0, headaxislength=3.5, pivot="tail", zorder=3)


def receptive_field(ax, kernel, title: str | None = None, labels: bool = True):
    """One cell's receptive field as the paper's Fig. 3 marks it: squares marked "e" excite it,
    squares marked "i" inhibit it.

    Args:
      kernel: ``[2, S, S]``, the excitatory then the inhibitory field (area of each square covered),
        e.g. ``tectum.detectors.kernels(config)[k, 0:2]`` for class a or ``[k, 2:4]`` for class b.
        Entry ``[r + di, r + dj]`` weighs the square ``di`` rows and ``dj`` columns from the cell.
    Returns:
      the ``AxesImage`` of excitation minus inhibition (red excites, blue inhibits); the cell's own
      square is outlined, axes in squares from the cell.
    """
    exc, inh = (np.asarray(k, np.float64) for k in kernel)
    s = exc.shape[-1]
    r = s // 2
    ext = (-r - 0.5, r + 0.5, -r - 0.5, r + 0.5)
    im = ax.imshow(exc - inh, origin="lower", extent=ext, cmap="RdBu_r", vmin=-1, vmax=1,
                   interpolation="nearest")
    if labels:
        for (i, j), v in np.ndenumerate(exc - inh):
            if max(exc[i, j], inh[i, j]) >= 0.5:
                ax.text(j - r, i - r, "e" if v > 0 else "i", ha="center", va="center", fontsize=7)
    ax.add_patch(Polygon([(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)], closed=True,
                         fill=False, ec="k", lw=1.2))
    ax.set_xticks(np.arange(s + 1) - r - 0.5, minor=True)
    ax.set_yticks(np.arange(s + 1) - r - 0.5, minor=True)
    ax.grid(which="minor", color="0.6", lw=0.3)
    ax.tick_params(which="minor", length=0)
    ax.set_aspect("equal")
    if title:
        ax.set_title(title, fontsize=9)
    return im


def region(ax, membership, c=None, colour: str = "tab:green", threshold: float = ACTIVE):
    """The chosen region: each square shaded by its share of the region (the largest membership over
    orientations), outlined where the share passes one half, and the region's own class c cells
    (``c * membership``) drawn as arrows when ``c`` is given.

    Args:
      membership: ``[K, H, W]`` in [0, 1] (``Sheets.membership``).
      c: optional ``[K, H, W]`` class c firing.
    Returns:
      the ``AxesImage`` of the spatial share.
    """
    m = np.asarray(membership, np.float64)
    share = m.max(0)
    h, w = share.shape
    rgba = np.zeros((h, w, 4))
    rgba[..., :3] = mcolors.to_rgb(colour)
    rgba[..., 3] = 0.35 * np.clip(share, 0, 1)
    im = ax.imshow(rgba, origin="lower", extent=(0, w, 0, h), interpolation="nearest", zorder=2)
    if share.max() > 0.5:
        ax.contour(np.arange(w) + 0.5, np.arange(h) + 0.5, share, levels=[0.5], colors=[colour],
                   linewidths=1.0, zorder=2)
    if c is not None:
        cells(ax, np.asarray(c) * m, colour=colour, threshold=threshold)
    frame(ax, (h, w))
    return im


def hand(ax, command, config=None, colour: str = HAND_COLOUR, alpha: float = 0.8, slot: bool = True):
    """The hand at a command, like the paper's Figs. 4-6: palm and both fingers filled, the slot the
    object must occupy outlined, a dot at the palm centre ``(x, y)``.

    Args:
      command: anything with scalar ``x, y, theta, width`` (a ``GraspCommand`` of one retina), retina
        units and radians.
      config: a ``ReflexConfig`` (finger length and width; defaults to the paper's hand).
    Returns:
      list of the patches drawn.
    """
    from tectum.config import ReflexConfig

    config = config or ReflexConfig()
    x, y, theta, width = (float(np.asarray(getattr(command, k))) for k in ("x", "y", "theta", "width"))
    p = parts(width, config.finger_length, config.finger_width)
    drawn = []
    for name in ("palm", "left", "right"):
        poly = Polygon(rect_polygon(theta, (x, y), p[name]), closed=True, fc=colour, ec="k", lw=0.8,
                       alpha=alpha, zorder=4)
        drawn.append(ax.add_patch(poly))
    if slot:
        poly = Polygon(rect_polygon(theta, (x, y), p["slot"]), closed=True, fill=False, ec=colour,
                       lw=1.0, ls="--", zorder=4)
        drawn.append(ax.add_patch(poly))
    ax.plot([x], [y], "o", color="k", ms=3, zorder=5)
    return drawn


def excited_c(c, membership, threshold: float = ACTIVE, share: float = 0.5) -> int:
    """Number of excited class c cells in the chosen region: cells holding more than ``share`` of a
    membership in the region and firing above ``threshold`` of the region's strongest c cell (the
    paper: "eleven different excited class c cells were in the chosen region", Fig. 4).

    Args:
      c, membership: ``[K, H, W]`` (``Sheets.c``, ``Sheets.membership``) of one retina.
    """
    c = np.asarray(c, np.float64)
    inside = np.asarray(membership) > share
    if not inside.any():
        return 0
    top = c[inside].max()
    return int(np.sum(inside & (c > threshold * top))) if top > 0 else 0
