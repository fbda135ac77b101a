"""What the command line and the benchmark programs share for reporting: one progress bar and results
JSON written atomically. (``bench`` is not installed, so this lives in ``tectum``; the reflex never
imports it.)
"""
from __future__ import annotations

import json
import math
import os
import sys
import tempfile

import numpy as np

__all__ = ["Progress", "write_json", "plain"]


class Progress:
    """A progress bar on stderr (``tqdm``): ``update(k, label)`` advances it by ``k`` steps and may
    change its label; ``step(label)`` is ``update(1, label)``; ``close()`` ends the line. Also a context
    manager. Off a terminal it redraws at most every ``log_interval`` seconds (a log stays readable)."""

    def __init__(self, total: int, label: str = "", unit: str = "it", log_interval: float = 10.0):
        from tqdm import tqdm

        tty = sys.stderr.isatty()
        self._bar = tqdm(total=max(int(total), 1), desc=label, unit=unit, file=sys.stderr, dynamic_ncols=tty,
                         mininterval=0.1 if tty else log_interval, leave=True)

    def update(self, k: int = 1, label: str | None = None) -> None:
        if label is not None:
            self._bar.set_description_str(label, refresh=False)
        self._bar.update(k)
        if k == 0:
            self._bar.refresh()

    def step(self, label: str | None = None) -> None:
        self.update(1, label)

    def close(self) -> None:
        self._bar.close()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def plain(o):
    """``o`` with numpy scalars and arrays as Python numbers and lists, dict keys as strings, and
    non-finite floats as ``None`` (JSON has no NaN)."""
    if isinstance(o, dict):
        return {str(k): plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return plain(o.tolist())
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    return o


def write_json(path, obj, indent: int = 1) -> None:
    """Write ``plain(obj)`` to ``path`` atomically: into a temporary file beside it, then
    ``os.replace``, so a crash mid-write leaves the previous file whole. Creates the folder; a falsy
    ``path`` writes nothing."""
    if not path:
        return
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=os.path.basename(path) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(plain(obj), fh, indent=indent)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
