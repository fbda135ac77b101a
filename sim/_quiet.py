"""Importing ``mujoco.mjx`` without its notice that an optional backend is absent.

``mujoco/mjx/warp/__init__.py`` (mujoco-mjx 3.17) tries ``import warp`` at import time and, when the
optional Warp backend is not installed, prints ``Failed to import warp: No module named 'warp'`` and
``Failed to import mujoco_warp: No module named 'warp'`` to stdout: on every import, for a backend we
never ask for (``mjx.put_model(impl="jax")``). ``import_mjx`` drops exactly those two lines; anything
else printed meanwhile, a broken Warp install's message among it, still reaches stdout, and an error
still raises.
"""
from __future__ import annotations

import contextlib
import io
import re
import sys

__all__ = ["import_mjx", "WARP_ABSENT"]

WARP_ABSENT = re.compile(r"^Failed to import (warp|mujoco_warp): No module named '(warp|mujoco_warp)'\s*$")


def import_mjx():
    """``mujoco.mjx``, imported with the "Warp is not installed" notices filtered out of stdout."""
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            from mujoco import mjx
    finally:
        sys.stdout.write("".join(line for line in buf.getvalue().splitlines(keepends=True)
                                 if not WARP_ABSENT.match(line)))
    return mjx
