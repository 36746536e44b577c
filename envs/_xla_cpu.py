"""Keeps XLA:CPU from deadlocking in batched LAPACK calls (MJX's constraint solve) on small CPUs.

jaxlib 0.10's CPU LAPACK kernels (Cholesky, triangular solve, ...) split a batched call over XLA's
intra-op thread pool (`jax::ParallelBatchMap`) and block until the pieces finish. The kernel itself
runs on a worker of that pool, so when XLA's default, concurrency-optimized schedule runs as many
independent batched LAPACK calls at once as the pool has workers, every worker waits for pieces that
no free worker can run: the process sits at 0 % CPU forever. gdb shows every `tf_XLAEigen` worker in
`CustomCallThunk` -> `CholeskyFactorization` -> `ParallelBatchMap` -> `BlockingCounter::Wait`.

Measured on a 2-core machine (jax 0.10.2, `benchmarks/cpu_lapack_deadlock.py`, results in
benchmarks/results/cpu_lapack_deadlock_cpu2.json): two or three independent Cholesky factorizations of
1,792 7x7 matrices in one jitted function hung, as did two of 4,096 7x7 or 512 18x18 ones, and a
rollout that steps two batches of 896 MJX walker2d envs side by side hung before its first call
returned (killed after 420 s). With `--xla_cpu_enable_concurrency_optimized_scheduler=false` (XLA's
memory-oriented schedule) every case finished (the walker2d one in 146 s), and MJX env steps/s at 512
envs changed by 0.88x to 1.12x (hopper, walker2d, humanoid; two alternating runs each: run-to-run
noise; benchmarks/results/env_throughput_mjx_cpu_scheduler_ab.json). The flag is read once, when JAX
creates its first backend, so `configure()` runs on import of `envs` (which `c2net_jax` imports
first), before any array exists. It is a schedule, not a lock: XLA may still run independent calls
side by side, but it avoided every case measured here. It leaves GPU compilation alone (it is an XLA:CPU option).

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
