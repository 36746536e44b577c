"""Reproduces XLA:CPU's batched-LAPACK deadlock and checks the flag that `envs._xla_cpu` sets.

Each case runs in a fresh subprocess, once with XLA's default (concurrency-optimized) CPU schedule and
once with `--xla_cpu_enable_concurrency_optimized_scheduler=false`; a case that has not finished within
`--timeout` seconds counts as hung (a deadlocked process sits at 0 % CPU; it is killed).

  python benchmarks/cpu_lapack_deadlock.py                 # Cholesky cases, ~2 min on 2 cores
  python benchmarks/cpu_lapack_deadlock.py --mjx walker2d  # also two batches of 896 MJX envs stepped together

Cases: `chol B N K` = K independent Cholesky factorizations of B NxN matrices in one jitted function,
called 200 times; `mjx ENV B` = two vmapped batches of B envs stepped side by side for 50 steps in one
`lax.scan`, called 3 times. Whether a case hangs depends on the core count (the pool has one worker
per core; it hangs when K concurrent calls occupy every worker). Writes
benchmarks/results/cpu_lapack_deadlock_<device>.json.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# argv: B N K. Also run by tests/test_xla_cpu.py.
CHOLESKY_CASE = """
import sys
import jax, jax.numpy as jnp
b, n, k = (int(v) for v in sys.argv[1:4])
def f(a):
  out = 0.0
  for i in range(k):
    m = a * (1.0 + 0.01 * i)
    out = out + jnp.linalg.cholesky(m @ jnp.swapaxes(m, -1, -2) + n * jnp.eye(n)).sum()
  return out
a = jax.random.normal(jax.random.key(0), (b, n, n))
g = jax.jit(f)
for it in range(200):
  g(a * (1 + it * 1e-3)).block_until_ready()
print("done")
"""

_MJX = """
import sys
sys.path.insert(0, sys.argv[3])
import envs
import jax, jax.numpy as jnp
env, n = envs.make(sys.argv[1]), int(sys.argv[2])
def rollout(keys):
  arms = (jax.vmap(env.reset)(keys), jax.vmap(env.reset)(keys[::-1]))
  def body(c, t):
    act = 0.3 * jnp.sin(t + jnp.arange(env.action_size))
    a, b = (jax.vmap(env.step, in_axes=(0, None))(s, sign * act) for s, sign in zip(c, (1.0, -1.0)))
    return (a, b), a.reward.sum() + b.reward.sum()
  return jax.lax.scan(body, arms, jnp.arange(50.0))[1].sum()
f = jax.jit(rollout)
for i in range(3):
  f(jax.random.split(jax.random.key(i), n)).block_until_ready()
print("done")
"""


def run_case(code: str, args: list[str], flag: bool, timeout: float) -> dict:
  """Runs one case in a subprocess; XLA_FLAGS is set explicitly either way (envs._xla_cpu leaves it)."""
  env = dict(
    os.environ,
    XLA_FLAGS=f"--xla_cpu_enable_concurrency_optimized_scheduler={'false' if flag else 'true'}",
    JAX_PLATFORMS="cpu",
  )
  t0 = time.perf_counter()
  try:
    p = subprocess.run(
      [sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, timeout=timeout
    )
    ok = p.returncode == 0 and "done" in p.stdout
    status = (
      "finished" if ok else f"failed (exit {p.returncode}): {p.stderr.strip().splitlines()[-1:]}"
    )
  except subprocess.TimeoutExpired:
    status = "hung"
  return {"status": status, "wall_s": round(time.perf_counter() - t0, 1)}


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument(
    "--timeout", type=float, default=30.0, help="seconds before a Cholesky case counts as hung"
  )
  ap.add_argument(
    "--mjx",
    nargs="*",
    default=[],
    metavar="ENV",
    help="also the two-batch MJX rollout of these envs",
  )
  ap.add_argument("--mjx-batch", type=int, default=896)
  ap.add_argument(
    "--mjx-timeout", type=float, default=420.0, help="seconds before an MJX case counts as hung"
  )
  ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
  args = ap.parse_args()
  cases = [
    ("chol", CHOLESKY_CASE, [str(v) for v in c], args.timeout)
    for c in ((1792, 7, 1), (1792, 7, 2), (1792, 7, 3), (4096, 7, 2), (512, 18, 2), (256, 7, 2))
  ]
  cases += [("mjx", _MJX, [e, str(args.mjx_batch), str(ROOT)], args.mjx_timeout) for e in args.mjx]
  import jax

  rows = []
  print(f"{'case':<24} {'default schedule':<22} {'flag':<22}")
  for kind, code, cargs, timeout in cases:
    row = {
      "case": " ".join([kind] + cargs[: 3 if kind == "chol" else 2]),
      "default": run_case(code, cargs, False, timeout),
      "flag": run_case(code, cargs, True, timeout),
    }
    rows.append(row)
    print(
      f"{row['case']:<24} {row['default']['status'] + ' ' + str(row['default']['wall_s']) + 's':<22} "
      f"{row['flag']['status'] + ' ' + str(row['flag']['wall_s']) + 's':<22}",
      flush=True,
    )
  from c2net_jax import (
    storage,
  )  # its XLA_FLAGS change does not reach the cases: run_case sets theirs

  out = {
    "device": "cpu",
    "cpu_count": os.cpu_count(),
    "affinity": len(os.sched_getaffinity(0)),
    "jax": jax.__version__,
    "python": platform.python_version(),
    "timeouts_s": [args.timeout, args.mjx_timeout],
    "rows": rows,
  }
  path = storage.write_json(
    args.out / f"cpu_lapack_deadlock_cpu{len(os.sched_getaffinity(0))}.json", out
  )
  print(f"written {path}")


if __name__ == "__main__":
  main()
