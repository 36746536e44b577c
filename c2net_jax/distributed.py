"""Several processes (hosts, or processes of one host) running one sweep together.

Set, for every process, before the command starts:

  C2NET_COORDINATOR=host:port   the address of process 0 (any free port)
  C2NET_NUM_PROCESSES=N         how many processes take part
  C2NET_PROCESS_ID=i            this process's index, 0 .. N-1

or `C2NET_DISTRIBUTED=auto` under a cluster manager JAX detects itself (SLURM, ...). `initialize`
then calls `jax.distributed.initialize`, and every process's devices join one mesh
(`mesh.env_mesh` spans all processes' devices): each process steps its share of the envs,
results are gathered to every process (`gather`) and process 0 alone writes them (`is_writer`).
On CPUs, cross-process collectives use gloo. Multi-process runs apply to `c2net evaluate` and
`c2net sweep`; the pipeline runs within one process (over all its local devices).
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np

ENV = ("C2NET_COORDINATOR", "C2NET_NUM_PROCESSES", "C2NET_PROCESS_ID")


def requested() -> bool:
  """Whether the environment asks for a multi-process run."""
  return bool(os.environ.get("C2NET_DISTRIBUTED") == "auto" or os.environ.get(ENV[0]))


def initialize() -> bool:
  """`jax.distributed.initialize` from the environment variables above, once, before any
  computation; False (and nothing done) when none is set. A partial or malformed set is a
  ValueError naming what is missing."""
  if not requested():
    return False
  if jax.distributed.is_initialized():
    return True
  jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU devices only
  if os.environ.get("C2NET_DISTRIBUTED") == "auto" and not os.environ.get(ENV[0]):
    jax.distributed.initialize()
    return True
  missing = [k for k in ENV if not os.environ.get(k)]
  if missing:
    raise ValueError(f"a multi-process run needs {', '.join(ENV)}; missing: {', '.join(missing)}")
  try:
    n, i = int(os.environ[ENV[1]]), int(os.environ[ENV[2]])
  except ValueError:
    raise ValueError(f"{ENV[1]} and {ENV[2]} must be integers") from None
  if not 0 <= i < n:
    raise ValueError(f"{ENV[2]}={i} must lie in [0, {ENV[1]}={n})")
  jax.distributed.initialize(coordinator_address=os.environ[ENV[0]], num_processes=n, process_id=i)
  return True


def is_writer() -> bool:
  """True for the one process that writes results (process 0)."""
  return jax.process_index() == 0


def gather(tree: Any) -> Any:
  """Host numpy copies of `tree`'s arrays, gathered from every process when they are split over
  several (each process then holds the whole result)."""
  if jax.process_count() == 1:
    return jax.device_get(tree)
  from jax.experimental import multihost_utils

  def one(x):
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
      return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(jax.device_get(x))

  return jax.tree.map(one, tree)
