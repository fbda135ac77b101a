"""The folder tectum caches in: JAX's persistent compilation cache.

Every compiled program (the reflex for each retina shape, the MJX trial programs) is written to
``JAX_CACHE`` the first time and read back by later processes, so the second ``tectum grasp`` starts in
a second or two rather than recompiling (6-12 s on a 2-core CPU), and MJX's 15-25 s trial programs
compile once per batch shape. It is the only folder tectum writes outside the paths it is given:
``$TECTUM_JAX_CACHE`` if set, else ``~/.cache/tectum-jax`` (``$XDG_CACHE_HOME/tectum-jax`` where
that is set). Delete it at any time; JAX rebuilds it.
"""
from __future__ import annotations

import os

__all__ = ["jax_cache_dir", "use_compilation_cache", "MIN_COMPILE_SECONDS"]

MIN_COMPILE_SECONDS = 1.0  # programs that compile faster than this are not worth a file


def jax_cache_dir() -> str:
    """The persistent compilation cache folder (module docstring)."""
    if os.environ.get("TECTUM_JAX_CACHE"):
        return os.path.expanduser(os.environ["TECTUM_JAX_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    return os.path.join(base, "tectum-jax")


def use_compilation_cache(path: str | None = None) -> str:
    """Point JAX's persistent compilation cache at ``path`` (default ``jax_cache_dir()``); returns it."""
    import jax

    path = path or jax_cache_dir()
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return path
