"""The reflex on a batch sharded over devices: a 1-D mesh over the batch axis.

Every retina's command depends on that retina alone, so the batch splits over devices with no
communication: ``reflex_sharded`` pads the batch to a multiple of the device count, places it with
``NamedSharding(Mesh(devices, ("batch",)), PartitionSpec("batch"))`` and runs the reflex on each
device's shard under ``shard_map``; commands come back sharded the same way (and equal, within float32
rounding, to the unsharded ``tectum.reflex``).

Multi-host: the same code runs across hosts. Start every process with
``jax.distributed.initialize(coordinator_address, num_processes, process_id)`` (on managed clusters,
``jax.distributed.initialize()`` reads them from the environment), then pass ``devices=jax.devices()``
(all processes' devices, not ``jax.local_devices()``). Each process builds its own slice of the batch
and assembles the global array with
``jax.make_array_from_process_local_data(batch_sharding(jax.devices()), local_retinas)``; call
``reflex_sharded`` on that array in every process (SPMD), and read each process's commands from
``[s.data for s in cmd.x.addressable_shards]``. Nothing else changes: no retina crosses a host.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from tectum.config import ReflexConfig
from tectum.motor import GraspCommand
from tectum.reflex import batched_reflex, check_retina

__all__ = ["batch_sharding", "reflex_sharded"]

try:
    _shard_map = jax.shard_map
except AttributeError:  # older JAX
    from jax.experimental.shard_map import shard_map as _shard_map


def batch_sharding(devices=None) -> NamedSharding:
    """``NamedSharding`` of a ``[N, H, W]`` batch over ``devices`` (default: all local devices)."""
    devices = list(jax.local_devices() if devices is None else devices)
    return NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))


@functools.lru_cache(maxsize=None)
def _program(mesh: Mesh):
    spec = PartitionSpec("batch")
    return jax.jit(_shard_map(batched_reflex, mesh=mesh, in_specs=(spec, PartitionSpec()),
                              out_specs=spec))


def reflex_sharded(retina: jax.Array, config: ReflexConfig = ReflexConfig(), devices=None) -> GraspCommand:
    """``tectum.reflex`` on ``retina [N, H, W]`` split over ``devices`` along the batch axis.

    Args:
      retina: ``[N, H, W]`` (any N; padded with empty retinas to a multiple of the device count).
      config: ``ReflexConfig`` (replicated).
      devices: devices of the 1-D mesh (default: all local devices).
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
