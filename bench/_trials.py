"""Grasp trials for the benchmarks: models built in worker processes, and the MJX batch sharded over
every local device.

This wraps ``sim.trials`` (its protocol, model and outcome are untouched; the steps of
``sim.grasp_trials`` are called in the same order) so that:

* ``run`` builds each trial's model as ``sim.grasp_trials`` does, with the object's boxes cut along
  that trial's grip (``sim.world.object_boxes(..., grip=theta)``: one box a finger, within MJX's
  contact budget), in worker processes (~80 ms a scene on the CPU).
* ``run(..., engine="mjx", devices=...)`` shards the batch over a 1-D ``jax.sharding.Mesh``: each
  device runs ``sim.trials``' own batched program on its slice (``shard_map``), so a trial's numbers
  are the unsharded run's. The batch is padded with copies of its last trial to a multiple of the
  device count; the padding is dropped from the result.

Multi-host: the same code runs under ``jax.distributed.initialize()`` on every host; pass
``devices=jax.devices()`` (all hosts' devices, the mesh spans them) and feed each process the full
command batch (every process builds the same global arrays; ``jax.make_array_from_process_local_data``
would let each host build only its part).
"""
from __future__ import annotations

import functools
import multiprocessing as mp
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from tectum.sim import scenes as sim_scenes
from tectum.sim import trials as st
from tectum.sim.trials import TrialConfig, TrialResult

__all__ = ["build", "run", "generate", "mesh", "sharded_call"]


def _build_one(args):
    polys, cfg, theta = args
    return st._build([polys], cfg, np.array([[0.0, 0.0, theta, 0.0]]))[0]


def _pool(workers):
    return mp.get_context("spawn").Pool(workers)  # no fork of a process whose JAX runtime is up


def generate(family, n, seed, block=64):
    """``n`` scenes of ``family``: ``sim.scenes.generate`` in blocks of ``block`` with seeds
    ``seed * 100003 + block index`` (the same sets as before models were built here)."""
    return [s for k in range(0, n, block)
            for s in sim_scenes.generate(family, min(block, n - k), seed=seed * 100003 + k // block)]


def build(objects, thetas, cfg=TrialConfig(), workers=1):
    """One MuJoCo model per trial, its objects' boxes cut along the grip angle ``thetas[i]`` (radians;
    a non-finite angle, an unattempted command, cuts along 0)."""
    jobs = [(o, cfg, float(t) if np.isfinite(t) else 0.0) for o, t in zip(objects, thetas)]
    if workers > 1 and len(jobs) > 8:
        with _pool(workers) as pool:
            return pool.map(_build_one, jobs, chunksize=16)
    return [_build_one(j) for j in jobs]


def mesh(devices=None) -> Mesh:
    """A 1-D mesh ``("trials",)`` over ``devices`` (default: every local device)."""
    devices = jax.local_devices() if devices is None else list(devices)
    return Mesh(np.array(devices), ("trials",))


@functools.lru_cache(maxsize=None)
def _sharded_program(cfg, m):
    program = st._mjx_program(cfg)
    spec = P("trials")
    return jax.jit(jax.shard_map(program, mesh=m, in_specs=(P(), P(), spec, spec, spec),
                                 out_specs=spec, check_vma=False))


def sharded_call(models, qpos, ctrl, cfg, m):
    """``(program, args, n)``: the sharded MJX program for mesh ``m`` and its arguments, the batch
    padded with copies of its last trial to a multiple of the device count (``n`` real trials)."""
    n = len(models)
    k = m.devices.size
    idx = np.concatenate([np.arange(n), np.full((-n) % k, n - 1, int)])
    sh, rep = NamedSharding(m, P("trials")), NamedSharding(m, P())
    put = lambda a: jax.device_put(jnp.asarray(a, jnp.float32), sh)
    fields = {f: put(np.stack([getattr(models[i], f) for i in idx])) for f in st._BATCHED}
    base = jax.device_put(st._base_model(cfg), rep)
    pairs = jax.device_put(jnp.asarray(st._hand_box_pairs(models[0], cfg)), rep)
    return _sharded_program(cfg, m), (base, pairs, fields, put(qpos[idx]), put(ctrl[idx])), n


def _run_mjx_sharded(models, qpos, ctrl, cfg, m):
    program, args, n = sharded_call(models, qpos, ctrl, cfg, m)
    return tuple(np.asarray(o)[:n] for o in program(*args))


def run(objects, commands, cfg=TrialConfig(), engine="mjx", devices=None, skip_unattempted=True, workers=1):
    """``sim.grasp_trials``, with models built in ``workers`` processes and MJX sharded.

    Args:
      objects: one list of polygons per trial.
      commands: ``[n, 4]`` or a ``GraspCommand`` with leaves ``[n]``.
      engine: ``"mjx"`` or ``"native"``.
      devices: for MJX, shard over these (default: every local device; one device runs unsharded,
        exactly ``sim.trials``' program).
      skip_unattempted: trials whose command is not attempted (invalid, non-finite, out of range) are
        not simulated; they fail, as ``sim.grasp_trials`` would have them (it parks the hand off the
        table). Their ``lift`` is 0 and ``stable`` True.
    Returns:
      ``TrialResult``.
    """
    objects = st._check_objects(objects, cfg)
    n = len(objects)
    if isinstance(commands, tuple) and hasattr(commands, "theta"):
        commands = jax.tree_util.tree_map(np.asarray, commands)
    cmd, attempted = st._commands(commands, n, cfg)
    sel = np.flatnonzero(attempted) if skip_unattempted else np.arange(n)
    out = _empty(n, cfg)
    if len(sel) == 0:
        return out._replace(attempted=attempted)
    sub_models = build([objects[i] for i in sel], cmd[sel, 2], cfg, workers)
    qpos = np.stack([st._initial_qpos(m, cmd[i], cfg) for m, i in zip(sub_models, sel)])
    ctrl = np.stack([st._controls(cmd[i], cfg) for i in sel])
    if engine == "native":
        raw = st._run_native(sub_models, qpos, ctrl, cfg)
    elif engine == "mjx":
        m = mesh(devices)
        raw = (st._run_mjx(sub_models, qpos, ctrl, cfg) if m.devices.size == 1
               else _run_mjx_sharded(sub_models, qpos, ctrl, cfg, m))
    else:
        raise ValueError(f"engine must be 'mjx' or 'native', got {engine!r}")
    res = st._outcome([objects[i] for i in sel], qpos, *raw, attempted[sel], cfg)
    merged = {}
    for f in TrialResult._fields:
        full = np.array(getattr(out, f))
        full[sel] = getattr(res, f)
        merged[f] = full
    merged["attempted"] = attempted
    return TrialResult(**merged)


def _empty(n, cfg):
    return TrialResult(success=np.zeros(n, bool), lift=np.zeros(n), stable=np.ones(n, bool),
                       attempted=np.zeros(n, bool), held=np.zeros(n, int), object_pose=np.zeros((n, 7)),
                       gap=np.zeros(n), blocked=np.zeros(n, bool), overflow=np.zeros(n, bool),
                       finite=np.ones(n, bool))
