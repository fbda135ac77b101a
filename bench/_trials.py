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

__all__ = ["run", "generate", "generate_sets"]


def _block(job):
    family, n, seed = job
    return sim_scenes.generate(family, n, seed=seed)


def generate(family, n, seed, block=64, workers=1):
    """``n`` scenes of ``family``: ``sim.scenes.generate`` in blocks of ``block`` with seeds
    ``seed * 100003 + block index`` (the same sets as before models were built here)."""
    return generate_sets([(family, n, seed)], block, workers)


def generate_sets(sets, block=64, workers=1):
    """``generate(family, n, seed)`` of each ``(family, n, seed)`` of ``sets``, concatenated; ``workers >
    1`` draws the blocks in that many spawned processes (the same scenes: each block has its own seed)."""
    jobs = [(f, min(block, m - k), s * 100003 + k // block) for f, m, s in sets for k in range(0, m, block)]
    if workers > 1 and len(jobs) > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:  # no fork of a process whose JAX is up
            return [s for part in pool.map(_block, jobs) for s in part]
    return [s for job in jobs for s in _block(job)]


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
