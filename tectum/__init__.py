"""tectum: a visual grasp reflex as a parallel neural sheet (after R. L. Didday, "Thoughts about a
visual guided grasp reflex").

Public face: ``ReflexConfig``, ``Hand``, ``GraspCommand``, ``reflex``, ``sheets``, ``validate``,
``rasterise``; the reflex on height maps ``reflex_height`` (``HeightConfig``, ``HeightCommand``, the
submodule ``height``); and the submodules ``serial`` (the paper's own serial organisation), ``hand`` (the hand's geometry and
the soundness test) and ``paper`` (the paper's scenes). ``tectum.plot`` (matplotlib drawings) and
``tectum.image`` (pictures to retinas) are imported on demand. The stage modules
(``detectors``, ``concurrence``, ``select``, ``motor``) hold the readable forms of the stages;
``tectum._lanes`` (their fast lane forms) and ``tectum._numerics`` are internal, with no stability
guarantee. ``tectum.sim`` (MuJoCo trials) is imported only when asked for.

The names load on first use (PEP 562), so ``import tectum`` alone, and the ``tectum`` command's
``--help`` and ``--version``, do not import JAX.
"""
import importlib
import sys
import types

__version__ = "0.1.0"

_NAMES = {"ReflexConfig": "tectum.config", "Hand": "tectum.hand", "GraspCommand": "tectum.motor", "rasterise": "tectum.raster",
          "Sheets": "tectum.reflex", "reflex": "tectum.reflex", "sheets": "tectum.reflex",
          "validate": "tectum.reflex", "HeightConfig": "tectum.height", "HeightCommand": "tectum.height",
          "reflex_height": "tectum.height"}
_SUBMODULES = ("hand", "height", "paper", "serial")

__all__ = ["ReflexConfig", "Hand", "GraspCommand", "Sheets", "reflex", "sheets", "validate", "rasterise",
           "HeightConfig", "HeightCommand", "reflex_height", "hand", "height", "paper", "serial", "__version__"]


def __getattr__(name):
    if name in _NAMES:
        value = getattr(importlib.import_module(_NAMES[name]), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"tectum.{name}")
    else:
        raise AttributeError(f"module 'tectum' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


class _Package(types.ModuleType):
    """Keeps ``tectum.reflex`` the function: importing the submodule ``tectum.reflex`` would otherwise
    bind the module to that name (the eager ``from tectum.reflex import reflex`` used to rebind it)."""

    def __setattr__(self, name, value):
        if isinstance(value, types.ModuleType) and name in _NAMES:
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
