"""The paper's three test scenes (Figs. 4, 5 and 6), rebuilt from its text as polygons.

The figures themselves are not reproduced in the text we have, so each scene follows its caption:
  fig4  "A blob shaped object which has a lobe to the right which (given the feature detectors used)
        is good for grasping."
  fig5  "An object which is squared off at one end and pointed at the other and which is at an angle
        with respect to the coordinates of the input grid", "oriented at about 256 degrees".
  fig6  "A scene consisting of two objects. The hand is capable of grasping either": the upper one
        has a squared-off end, the lower one is a blob; "a squared off end is more appropriate for
        grasping than is a blob, so the upper object is chosen. The approach from the right was
        chosen due to the bias toward smaller arm movement."
Polygons are counter-clockwise, in retina units of the paper's 50 x 50 retina.
"""
from __future__ import annotations

import math

import numpy as np

from tectum.raster import rasterise

__all__ = ["SCENES", "fig4", "fig5", "fig6", "retina"]


def _blob(centre, radius, wobble, n=48, phase=0.0) -> np.ndarray:
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    r = radius * (1 + wobble * np.cos(3 * t + phase) + 0.5 * wobble * np.sin(2 * t + 2 * phase))
    return np.c_[centre[0] + r * np.cos(t), centre[1] + r * np.sin(t)]


def fig4() -> list[np.ndarray]:
    """A blob (about 13 across) with a lobe about 3 wide and 7 long to its right (+x)."""
    cx, cy, rad, half = 20.0, 25.0, 6.5, 1.5
    t0 = math.asin(half / rad)
    t = np.linspace(t0, 2 * math.pi - t0, 40)
    r = rad * (1 + 0.04 * np.cos(3 * t))
    arc = np.c_[cx + r * np.cos(t), cy + r * np.sin(t)]
    x0 = arc[-1, 0]
    tip = cx + rad + 7.0
    lobe = np.array([[x0, cy - half], [tip - 0.6, cy - half], [tip, cy - half + 0.6],
                     [tip, cy + half - 0.6], [tip - 0.6, cy + half]])
    return [np.r_[arc, lobe[1:]]]


def fig5(angle_deg: float = 256.0) -> list[np.ndarray]:
    """A bar 4 wide and 17 long, squared off at the end it points to (``angle_deg``) and pointed at
    the other, centred on the retina."""
    length, half, point = 17.0, 2.0, 4.0
    # Along the axis u: the squared end at +length/2, the point at -length/2 - point.
    local = np.array([[-length / 2, -half], [length / 2, -half], [length / 2, half],
                      [-length / 2, half], [-length / 2 - point, 0.0]])
    a = math.radians(angle_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return [local @ rot.T + np.array([25.0, 25.0])]


def fig6() -> list[np.ndarray]:
    """Upper: a bar 3 wide and 18 long with squared-off ends. Lower: a blob about 4.8 across,
    graspable but a poorer fit for the hand's detectors than a squared-off end."""
    bar = np.array([[12.0, 33.5], [30.0, 33.5], [30.0, 36.5], [12.0, 36.5]])
    return [bar, _blob((22.0, 14.0), 2.4, 0.05)]


SCENES = {"fig4": fig4, "fig5": fig5, "fig6": fig6}


def retina(name: str, shape=(50, 50)) -> np.ndarray:
    """The rasterised retina ``[H, W]`` (float32) of one of ``SCENES``."""
    return rasterise(SCENES[name](), shape).astype(np.float32)
