"""The reflex on a batch sharded over devices, on one host or several: a 1-D mesh over the batch axis.

Every retina's command depends on that retina alone, so the batch splits over devices with no
communication: ``reflex_sharded`` pads the batch to a multiple of the device count, places it with
``NamedSharding(Mesh(devices, ("batch",)), PartitionSpec("batch"))`` and runs the reflex on each
device's shard under ``shard_map``; commands come back sharded the same way (and equal, within float32
rounding, to the unsharded ``tectum.reflex``).

Several processes (hosts, or one process a GPU), with JAX's own distributed runtime: every process calls
``jax.distributed.initialize(coordinator_address, num_processes, process_id)`` before any other JAX
call (on Slurm, Open MPI or a TPU pod ``jax.distributed.initialize()`` reads them from the environment),
then calls ``reflex_local(local_retinas)`` with its own part of the batch, all processes together
(SPMD). ``global_batch`` pads each process's part to one common length (the counts are exchanged
with ``multihost_utils.process_allgather``) and assembles the global array over every process's devices
with ``jax.make_array_from_process_local_data``; ``local_rows`` reads this process's rows back as numpy.
No retina crosses a host. The same two helpers shard the MJX trials (``bench._trials``).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from tectum.config import ReflexConfig
from tectum.motor import GraspCommand
from tectum.reflex import batched_reflex, check_retina

__all__ = ["batch_sharding", "reflex_sharded", "reflex_program", "reflex_local", "global_batch", "local_rows",
           "all_rows"]

try:
    _shard_map = jax.shard_map
except AttributeError:  # older JAX
    from jax.experimental.shard_map import shard_map as _shard_map


def batch_sharding(devices=None, axis: str = "batch") -> NamedSharding:
    """``NamedSharding`` splitting axis 0 over a 1-D mesh of ``devices`` (default: all local devices;
    ``jax.devices()`` for every process's)."""
    devices = list(jax.local_devices() if devices is None else devices)
    return NamedSharding(Mesh(np.array(devices), (axis,)), PartitionSpec(axis))


@functools.lru_cache(maxsize=None)
def _program(mesh: Mesh):
    spec = PartitionSpec(*mesh.axis_names)
    return jax.jit(_shard_map(batched_reflex, mesh=mesh, in_specs=(spec, PartitionSpec()),
                              out_specs=spec))


def reflex_program(sharding: NamedSharding):
    """The jitted sharded reflex ``(retina [N, H, W] placed with sharding, config) -> GraspCommand``,
    N a multiple of the mesh size (for benchmarks, which time it apart from padding and placement)."""
    return _program(sharding.mesh)


def reflex_sharded(retina: jax.Array, config: ReflexConfig = ReflexConfig(), devices=None) -> GraspCommand:
    """``tectum.reflex`` on ``retina [N, H, W]`` split over ``devices`` along the batch axis.

    Args:
      retina: ``[N, H, W]`` (any N; padded with empty retinas to a multiple of the device count).
      config: ``ReflexConfig`` (replicated).
      devices: devices of the 1-D mesh (default: all local devices). In a multi-process run use
        ``reflex_local``.
    Returns:
      ``GraspCommand`` with leaves ``[N]``, sharded over the mesh.
    """
    retina = check_retina(retina)
    if retina.ndim != 3:
        raise ValueError(f"reflex_sharded takes a batch [N, H, W], got shape {tuple(retina.shape)}")
    sharding = batch_sharding(devices)
    n, n_dev = retina.shape[0], sharding.mesh.size
    padded = -(-n // n_dev) * n_dev
    if padded != n:
        retina = jnp.concatenate([retina, jnp.zeros((padded - n,) + retina.shape[1:], retina.dtype)])
    out = _program(sharding.mesh)(jax.device_put(retina, sharding), config)
    return jax.tree_util.tree_map(lambda v: v[:n], out) if padded != n else out


def _local_devices(sharding: NamedSharding) -> list:
    return [d for d in sharding.mesh.devices.flat if d.process_index == jax.process_index()]


def global_batch(local, sharding: NamedSharding, fill: str = "zeros"):
    """This process's part of a batch as (its slice of) one global batch over ``sharding``'s mesh.

    Every process of a multi-process run calls it together (it exchanges the counts), each with its own
    ``local`` pytree of arrays ``[n_p, ...]`` (the same ``n_p`` across leaves; ``n_p`` may differ between
    processes). Each process's part is padded to one common length ``L`` (a multiple of its devices in
    the mesh) with zeros (``fill="zeros"``) or copies of its last row (``fill="edge"``, for inputs where
    zeros mean nothing, such as a model's masses); process ``p``'s rows are global rows
    ``[p L, p L + n_p)``. On a mesh of this process's devices alone this is padding and placement (no
    exchange).

    Args:
      local: pytree of numpy arrays ``[n_p, ...]``.
      sharding: ``batch_sharding(devices)``; the mesh must hold the same number of devices of every
        process (``jax.devices()`` does).
      fill: ``"zeros"`` or ``"edge"``.
    Returns:
      ``(global pytree with leaves [P L, ...], n_p)``.
    Raises:
      ValueError: leaves of different lengths, a bad ``fill``, ``fill="edge"`` with no rows, or a mesh
        with none of this process's devices.
    """
    leaves, tree = jax.tree_util.tree_flatten(local)
    leaves = [np.asarray(a) for a in leaves]
    sizes = {a.shape[0] for a in leaves}
    if len(sizes) != 1:
        raise ValueError(f"every leaf of a batch needs the same length, got {sorted(sizes)}")
    if fill not in ("zeros", "edge"):
        raise ValueError(f"fill must be 'zeros' or 'edge', got {fill!r}")
    n_local = sizes.pop()
    if fill == "edge" and n_local == 0:
        raise ValueError("fill='edge' needs at least one row in every process")
    k = len(_local_devices(sharding))
    if k == 0:
        raise ValueError(f"the mesh holds none of process {jax.process_index()}'s devices")
    spans = len({d.process_index for d in sharding.mesh.devices.flat}) > 1
    n_max = int(np.max(multihost_utils.process_allgather(np.int64(n_local)))) if spans else n_local
    length = max(-(-n_max // k), 1) * k
    def pad(a):
        extra = length - n_local
        if extra == 0:
            return a
        filler = np.repeat(a[-1:], extra, 0) if fill == "edge" else np.zeros((extra,) + a.shape[1:], a.dtype)
        return np.concatenate([a, filler])
    glob = [jax.make_array_from_process_local_data(sharding, pad(a)) for a in leaves]
    return jax.tree_util.tree_unflatten(tree, glob), n_local


def local_rows(out, n_local: int):
    """This process's first ``n_local`` rows of a batch-sharded pytree ``out`` (from a program fed by
    ``global_batch``), as numpy: the rows its own devices hold, in order."""
    def rows(a):
        shards = sorted(a.addressable_shards, key=lambda s: s.index[0].start or 0)
        return np.concatenate([np.asarray(s.data) for s in shards])[:n_local]
    return jax.tree_util.tree_map(rows, out)


def all_rows(local):
    """Every process's rows of a batch, in process order, on every process (SPMD: all call it).

    Args:
      local: pytree of numpy arrays ``[n_p, ...]`` (this process's rows; ``n_p`` may differ).
    Returns:
      the pytree with leaves ``[sum_p n_p, ...]``: process 0's rows, then process 1's, ...
    """
    if jax.process_count() == 1:
        return jax.tree_util.tree_map(np.asarray, local)
    leaves, tree = jax.tree_util.tree_flatten(jax.tree_util.tree_map(np.asarray, local))
    n_local = leaves[0].shape[0] if leaves else 0
    counts = np.asarray(multihost_utils.process_allgather(np.int64(n_local))).reshape(-1)
    length = max(int(counts.max()), 1)
    padded = [np.concatenate([a, np.zeros((length - n_local,) + a.shape[1:], a.dtype)]) for a in leaves]
    stacked = multihost_utils.process_allgather(padded)  # leaves [P, length, ...]
    out = [np.concatenate([np.asarray(a)[p, :c] for p, c in enumerate(counts)]) for a in stacked]
    return jax.tree_util.tree_unflatten(tree, out)


def reflex_local(local_retina, config: ReflexConfig = ReflexConfig(), devices=None) -> GraspCommand:
    """The reflex on this process's part of a batch spread over every process's devices (SPMD: every
    process calls it together, each with its own retinas; ``jax.distributed.initialize`` first).

    Args:
      local_retina: ``[n_p, H, W]`` darkness proportions (the same H, W in every process; ``n_p`` may
        differ, and may be 0).
      config: ``ReflexConfig`` (the same in every process).
      devices: the mesh's devices (default ``jax.devices()``: every process's).
    Returns:
      ``GraspCommand`` of numpy arrays ``[n_p]``: this process's commands, equal (within float32
      rounding) to ``tectum.reflex(local_retina)``.
    """
    retina = np.asarray(check_retina(local_retina))
    if retina.ndim != 3:
        raise ValueError(f"reflex_local takes a batch [n, H, W], got shape {retina.shape}")
    sharding = batch_sharding(jax.devices() if devices is None else devices)
    glob, n_local = global_batch(retina, sharding)
    return local_rows(_program(sharding.mesh)(glob, config), n_local)
