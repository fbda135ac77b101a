"""tectum: a visual grasp reflex as a parallel neural sheet (after R. L. Didday)."""
from tectum.config import ReflexConfig
from tectum.motor import GraspCommand
from tectum.raster import rasterise

__all__ = ["ReflexConfig", "GraspCommand", "rasterise"]
