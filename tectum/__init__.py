"""tectum: a visual grasp reflex as a parallel neural sheet (after R. L. Didday, "Thoughts about a
visual guided grasp reflex").

Public face: ``ReflexConfig``, ``Hand``, ``GraspCommand``, ``reflex``, ``sheets``, ``validate``,
``rasterise``; the reflex on height maps ``reflex_height`` (``HeightConfig``, ``HeightCommand``, module
``height``); and the submodules ``serial`` (the paper's own serial organisation), ``hand`` (the hand's
geometry and the soundness test) and ``paper`` (the paper's scenes). ``tectum.plot`` (matplotlib
drawings) and ``tectum.image`` (pictures to retinas) are imported on demand. The stage modules
(``detectors``, ``concurrence``, ``select``, ``motor``) hold the readable forms of the stages;
``tectum._lanes`` (their fast lane forms) and ``tectum._numerics`` are internal, with no stability
guarantee. ``tectum.sim`` (MuJoCo trials) is imported only when asked for.
"""
from tectum import hand, height, paper, serial
from tectum.config import ReflexConfig
from tectum.hand import Hand
from tectum.height import HeightCommand, HeightConfig, reflex_height
from tectum.motor import GraspCommand
from tectum.raster import rasterise
from tectum.reflex import Sheets, reflex, sheets, validate

__all__ = ["ReflexConfig", "Hand", "GraspCommand", "Sheets", "reflex", "sheets", "validate", "rasterise",
           "HeightConfig", "HeightCommand", "reflex_height", "hand", "height", "paper", "serial"]
