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

Several processes (hosts, or one process a GPU; ``bench.distributed``): every process calls ``run``
together (SPMD) with its own part of the trials and ``devices=jax.devices()`` (every process's);
``tectum.shard.global_batch`` pads each part to one common length and assembles the global arrays with
``jax.make_array_from_process_local_data``, and each process gets back its own trials' results
(``tectum.shard.local_rows``). No model crosses a host.
"""
from __future__ import annotations

import functools
import multiprocessing as mp
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from tectum.shard import global_batch, local_rows
from tectum.sim import scenes as sim_scenes
from tectum.sim import trials as st
from tectum.sim.trials import TrialConfig, TrialResult

__all__ = ["build", "prepared", "run", "generate", "mesh", "sharded_call"]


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


def prepared(objects, commands, cfg=TrialConfig(), workers=1):
    """``(models, qpos [n, nq], ctrl [n, steps, 6])`` of every trial, as ``sim.grasp_trials`` steps
    them (an unattempted command's hand parked off the table), for programs that time the stepping."""
    objects = st._check_objects(objects, cfg)
    if isinstance(commands, tuple) and hasattr(commands, "theta"):
        commands = jax.tree_util.tree_map(np.asarray, commands)
    cmd, _ = st._commands(commands, len(objects), cfg)
    models = build(objects, cmd[:, 2], cfg, workers)
    qpos = np.stack([st._initial_qpos(m, c, cfg) for m, c in zip(models, cmd)])
    return models, qpos, np.stack([st._controls(c, cfg) for c in cmd])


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
    """``(program, args, n)``: the sharded MJX program for mesh ``m`` and its arguments, this
    process's ``n`` trials padded with copies of its last trial (``tectum.shard.global_batch``; with
    several processes every one calls this together). Read the results with ``local_rows(out, n)``."""
    sh, rep = NamedSharding(m, P("trials")), NamedSharding(m, P())
    f32 = lambda a: np.asarray(a, np.float32)
    local = ({f: f32(np.stack([getattr(x, f) for x in models])) for f in st._BATCHED}, f32(qpos), f32(ctrl))
    (fields, q, c), n = global_batch(local, sh, fill="edge")
    host = lambda a: jax.device_put(np.asarray(a), rep)  # from the host: no device-to-device copy across hosts
    base = jax.tree_util.tree_map(host, st._base_model(cfg))
    pairs = host(st._hand_box_pairs(models[0], cfg))
    return _sharded_program(cfg, m), (base, pairs, fields, q, c), n


def _run_mjx_sharded(models, qpos, ctrl, cfg, m):
    program, args, n = sharded_call(models, qpos, ctrl, cfg, m)
    return local_rows(tuple(program(*args)), n)


def run(objects, commands, cfg=TrialConfig(), engine="mjx", devices=None, skip_unattempted=True, workers=1):
    """``sim.grasp_trials``, with models built in ``workers`` processes and MJX sharded.

    Args:
      objects: one list of polygons per trial.
      commands: ``[n, 4]`` or a ``GraspCommand`` with leaves ``[n]``.
      engine: ``"mjx"`` or ``"native"``.
      devices: for MJX, shard over these (default: every local device; one device runs unsharded,
        exactly ``sim.trials``' program; ``jax.devices()`` in a multi-process run, where every process
        calls ``run`` together with its own trials, at least one each).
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
    forced = False
    m = mesh(devices) if engine == "mjx" else None
    if m is not None and len({d.process_index for d in m.devices.flat}) > 1:
        if n == 0:
            raise ValueError(f"process {jax.process_index()} has no trials: every process needs one")
        forced = len(sel) == 0
        if forced:  # every process joins the sharded program: one unattempted trial, result dropped
            sel = np.arange(1)
    if len(sel) == 0:
        return out._replace(attempted=attempted)
    sub_models = build([objects[i] for i in sel], cmd[sel, 2], cfg, workers)
    qpos = np.stack([st._initial_qpos(m, cmd[i], cfg) for m, i in zip(sub_models, sel)])
    ctrl = np.stack([st._controls(cmd[i], cfg) for i in sel])
    if engine == "native":
        raw = st._run_native(sub_models, qpos, ctrl, cfg)
    elif engine == "mjx":
        raw = (st._run_mjx(sub_models, qpos, ctrl, cfg) if m.devices.size == 1
               else _run_mjx_sharded(sub_models, qpos, ctrl, cfg, m))
    else:
        raise ValueError(f"engine must be 'mjx' or 'native', got {engine!r}")
    if forced:
        return out._replace(attempted=attempted)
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
