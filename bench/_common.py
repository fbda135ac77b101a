"""What every benchmark program shares: machine and version facts, the persistent compilation cache;
and, from ``tectum.report``, the progress bar and JSON written atomically (the command line uses them
too)."""
from __future__ import annotations

import json
import os
import platform
import sys
import time

import jax

from tectum.report import Progress, write_json

__all__ = ["machine", "Progress", "write_json", "use_cache", "select_device"]


def use_cache(path=None):
    """Persistent JAX compilation cache (MJX programs take ~20 s to compile on the CPU)."""
    jax.config.update("jax_compilation_cache_dir", path or os.path.expanduser("~/.cache/tectum-jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def select_device(name):
    """``"cpu"``, ``"gpu"`` or None (JAX's default): makes it the default device; returns the devices
    of that platform."""
    if name:
        devs = jax.devices(name)
        jax.config.update("jax_default_device", devs[0])
        return devs
    return jax.devices()


def _version(mod):
    try:
        from importlib.metadata import version
        return version(mod)
    except Exception:
        return None


def machine(devices=None):
    devices = devices or jax.devices()
    cpu = None
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((l.split(":", 1)[1].strip() for l in fh if l.startswith("model name")), None)
    except OSError:
        pass
    return {
        "host": platform.node(),
        "cpu": cpu or platform.processor(),
        "cpu_count": os.cpu_count(),
        "load_average_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "platform": devices[0].platform,
        "device_kind": devices[0].device_kind,
        "device_count": len(devices),
        "python": sys.version.split()[0],
        "versions": {m: _version(m) for m in ("jax", "jaxlib", "numpy", "mujoco", "mujoco-mjx", "tectum")},
        "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
        "git_commit": _git(),
    }


def _git():
    import subprocess
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "") if head.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None
