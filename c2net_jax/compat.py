"""Compatibility with JAX releases that removed APIs Brax 0.14.2 still calls.

Brax 0.14.2 (the newest release) places its training state with `jax.device_put_replicated` and
`jax.device_put_sharded`, both removed in JAX 0.10.0, so `ppo.train` and `sac.train` fail with an
AttributeError. Brax's main branch already uses `jax.device_put` with a `NamedSharding`; this module
supplies the two functions through that documented drop-in replacement, only when they are missing.
Delete it once a Brax release no longer calls them.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

_AXIS = "replica"


def _mesh(devices: Sequence[jax.Device]) -> Mesh:
  return Mesh(np.asarray(list(devices)), (_AXIS,))


def device_put_replicated(x: Any, devices: Sequence[jax.Device]) -> Any:
  """Stacks `x` along a new leading axis, one copy per device, sharded over `devices`."""
  devices = list(devices)
  sharding = NamedSharding(_mesh(devices), PartitionSpec(_AXIS))

  def put(leaf):
    leaf = np.asarray(leaf) if not isinstance(leaf, jax.Array) else leaf
    stacked = jax.numpy.broadcast_to(leaf[None], (len(devices),) + tuple(leaf.shape))
    return jax.device_put(stacked, sharding)

  return jax.tree.map(put, x)


def device_put_sharded(shards: Sequence[Any], devices: Sequence[jax.Device]) -> Any:
  """Stacks `shards` (one pytree per device) along a new leading axis, sharded over `devices`."""
  devices = list(devices)
  if len(shards) != len(devices):
    raise ValueError(f"device_put_sharded: {len(shards)} shards for {len(devices)} devices")
  sharding = NamedSharding(_mesh(devices), PartitionSpec(_AXIS))
  return jax.tree.map(lambda *leaves: jax.device_put(jax.numpy.stack(leaves), sharding), *shards)


def install() -> list[str]:
  """Adds the missing functions to the `jax` namespace; returns the names added (idempotent)."""
  added = []
  for name, fn in (
    ("device_put_replicated", device_put_replicated),
    ("device_put_sharded", device_put_sharded),
  ):
    if not hasattr(jax, name):
      setattr(jax, name, fn)
      added.append(name)
  return added
