"""Batch axes split over devices with JAX's own sharding: a one-axis device mesh (`ENV_AXIS`) and
the constraints that place a per-env (or per-sample) axis on it.

Every sharded function here is the same program as the one-device one, partitioned by XLA (GSPMD):
a mean over a sharded batch axis becomes a cross-device reduction, so gradients of a loss averaged
over a sharded minibatch are averaged over devices without a hand-written `pmean`. With `mesh=None`
nothing is constrained and the program is exactly the one-device one.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

ENV_AXIS = "envs"


def env_mesh(devices: int | None = None) -> Mesh:
  """A one-axis mesh (`ENV_AXIS`) of the first `devices` devices (None: all of them): this
  process's, or every process's in a multi-process run (`c2net_jax.distributed`)."""
  local = jax.local_devices() if jax.process_count() == 1 else jax.devices()
  n = len(local) if devices is None else devices
  if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= len(local):
    raise ValueError(
      f"devices must be an integer in [1, {len(local)}] (local devices), got {devices!r}"
    )
  return Mesh(np.asarray(local[:n]), (ENV_AXIS,))


def mesh_for(devices: int) -> Mesh | None:
  """The mesh of a `--devices` option: None for 1 (the one-device program), all local devices for
  0, else the first `devices`. A multi-process run always spans every process's devices."""
  if isinstance(devices, bool) or not isinstance(devices, int) or devices < 0:
    raise ValueError(f"devices must be an integer >= 0 (0: all local devices), got {devices!r}")
  if jax.process_count() > 1:
    return env_mesh()
  return None if devices == 1 else env_mesh(devices or None)


def check_split(n: int, mesh: Mesh | None, what: str) -> None:
  """ValueError unless `n` (a count of `what`) splits evenly over the mesh's devices."""
  if mesh is not None and n % mesh.size:
    raise ValueError(
      f"{n} {what} do not split evenly over {mesh.size} devices; choose a multiple of {mesh.size}"
    )


def shard_axis(mesh: Mesh | None, tree: Any, axis: int) -> Any:
  """Inside jit: every leaf of `tree` constrained to be split over `mesh` along `axis`; leaves
  without that axis, and everything when `mesh` is None, are left as they are."""
  if mesh is None:
    return tree

  def constrain(x):
    if x.ndim <= axis:
      return x
    spec = PartitionSpec(*([None] * axis + [ENV_AXIS]))
    return jax.lax.with_sharding_constraint(x, NamedSharding(mesh, spec))

  return jax.tree.map(constrain, tree)


def replicated(mesh: Mesh) -> NamedSharding:
  """Every device holds the whole array."""
  return NamedSharding(mesh, PartitionSpec())


def leading_axis_shardings(mesh: Mesh, tree: Any, size: int) -> Any:
  """Shardings for `tree` (arrays or shape structs): leaves whose leading axis has length `size`
  are split over the mesh along it, the others replicated."""
  split = NamedSharding(mesh, PartitionSpec(ENV_AXIS))
  return jax.tree.map(lambda x: split if x.ndim and x.shape[0] == size else replicated(mesh), tree)
