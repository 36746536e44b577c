"""Keeps XLA:CPU from deadlocking in batched LAPACK calls (MJX's constraint solve) on small CPUs.

jaxlib 0.10's CPU LAPACK kernels (Cholesky, triangular solve, ...) split a batched call over XLA's
intra-op thread pool (`jax::ParallelBatchMap`) and block until the pieces finish. The kernel itself
runs on a worker of that pool, so when XLA's default, concurrency-optimized schedule runs as many
independent batched LAPACK calls at once as the pool has workers, every worker waits for pieces that
no free worker can run: the process sits at 0 % CPU forever. gdb shows every `tf_XLAEigen` worker in
`CustomCallThunk` -> `CholeskyFactorization` -> `ParallelBatchMap` -> `BlockingCounter::Wait`.

On a 2-core machine, independent batched Cholesky factorizations in one jitted function and a
rollout stepping two batches of MJX envs side by side hung this way; with
`--xla_cpu_enable_concurrency_optimized_scheduler=false` (XLA's memory-oriented schedule) every case
finished and MJX env throughput stayed within run-to-run noise (`benchmarks/cpu_lapack_deadlock.py`
and `benchmarks/results/cpu_lapack_deadlock_cpu2.json`, `env_throughput_mjx_cpu_scheduler_ab.json`).
The flag is read once, when JAX creates its first backend, so `configure()` runs on import of
`envs` (which `c2net_jax` imports first), before any array exists. It is a schedule, not a lock: XLA
may still run independent calls side by side, but it avoided every case measured. It leaves GPU
compilation alone (it is an XLA:CPU option).

jaxlib 0.10.2, 0.11.2 and 0.12.1 all know the flag (checked in their libjax_common.so; XLA stops at
start-up on a flag it does not know, so if a later release drops it, opt out as below).

Opt out with `C2NET_XLA_CPU_SCHEDULER=default`, or by naming the flag yourself in `XLA_FLAGS`.
"""

from __future__ import annotations

import os

FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
_NAME = FLAG.split("=")[0]
OPT_OUT = "C2NET_XLA_CPU_SCHEDULER"


def configure() -> bool:
  """Appends FLAG to $XLA_FLAGS unless the user set that flag or opted out; True when it is in effect.

  Has no effect on a JAX backend that already exists (XLA parses its flags once, at that point).
  """
  flags = os.environ.get("XLA_FLAGS", "")
  if _NAME in flags:
    return FLAG in flags.split()
  if os.environ.get(OPT_OUT, "").lower() == "default":
    return False
  os.environ["XLA_FLAGS"] = f"{flags} {FLAG}".strip()
  return True
