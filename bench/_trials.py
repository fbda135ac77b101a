"""Grasp trials for the benchmarks: the scene sets they share, and ``run``, which is
``tectum.sim.trials.grasp_trials`` with models built in worker processes and the MJX batch sharded
over every local device (both now options of the staged API: ``prepare(..., workers=)``,
``run(..., devices=)``; a trial's numbers are the unsharded run's).

Several processes (``bench.distributed``, docs/multi-gpu.md): every process calls ``run`` together with
its own part of the trials and ``devices=jax.devices()`` (every process's); each gets back its own
trials' results (``tectum.sim.trials.mjx_program``).
"""
from __future__ import annotations

import jax
import numpy as np

from tectum.sim import scenes as sim_scenes
from tectum.sim import trials as st
from tectum.sim.trials import TrialConfig, TrialResult

__all__ = ["run", "generate"]


def generate(family, n, seed, block=64):
    """``n`` scenes of ``family``: ``sim.scenes.generate`` in blocks of ``block`` with seeds
    ``seed * 100003 + block index`` (the same sets as before models were built here)."""
    return [s for k in range(0, n, block)
            for s in sim_scenes.generate(family, min(block, n - k), seed=seed * 100003 + k // block)]


def run(objects, commands, cfg=TrialConfig(), engine="mjx", devices=None, workers=1, batch=None) -> TrialResult:
    """``tectum.sim.trials.grasp_trials`` with models built in ``workers`` processes and MJX sharded over
    ``devices`` (default: every local device). Declined commands are not attempted (``prepare``).

    Args:
      objects: one list of polygons per trial.
      commands: ``[n, 4]`` or a ``GraspCommand`` with leaves ``[n]``.
      engine: ``"mjx"`` or ``"native"``.
      batch: as ``tectum.sim.trials.run``.
    Returns:
      ``TrialResult``.
    """
    if isinstance(commands, tuple) and hasattr(commands, "theta"):
        commands = jax.tree_util.tree_map(np.asarray, commands)
    devices = jax.local_devices() if devices is None else list(devices)
    return st.grasp_trials(objects, commands, cfg, engine, devices=devices, workers=workers, batch=batch)
