"""Env steps/s of every registered env (or those named) at several batch sizes, compile time apart.

Random actions in a jitted `lax.scan` over `vmap(env.step)`, as in the reference figures of Brax's
own envs. Writes JSON (with the device name) and prints a table.

  python benchmarks/env_throughput.py [--envs hopper walker2d] [--batch 1 64 1024] [--steps 100]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp


def measure(name: str, batch: int, steps: int, repeats: int = 2) -> dict:
  import envs
  env = envs.make(name)

  def run(key):
    state = jax.vmap(env.reset)(jax.random.split(key, batch))

    def step(state, k):
      action = jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0)
      state = jax.vmap(env.step)(state, action)
      return state, state.reward.mean()

    state, rewards = jax.lax.scan(step, state, jax.random.split(key, steps))
    return rewards.sum()

  fn = jax.jit(run)
  key = jax.random.PRNGKey(0)
  t0 = time.perf_counter()
  compiled = fn.lower(key).compile()
  compile_s = time.perf_counter() - t0
  jax.block_until_ready(compiled(key))  # warm-up
  best = float("inf")
  for r in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(jax.random.PRNGKey(r + 1)))
    best = min(best, time.perf_counter() - t0)
  return {"env": name, "num_envs": batch, "steps": steps, "compile_s": compile_s, "run_s": best,
          "env_steps_per_s": batch * steps / best}


def main() -> None:
  import envs
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--envs", nargs="*", default=None, help="env names (default: all registered)")
  p.add_argument("--batch", nargs="*", type=int, default=[1, 64, 1024])
  p.add_argument("--steps", type=int, default=100)
  p.add_argument("--out", default=None, help="JSON path (default benchmarks/results/env_throughput_<device>.json)")
  p.add_argument("--cache", default=None, help="JAX persistent compilation cache directory")
  args = p.parse_args()
  if args.cache:
    jax.config.update("jax_compilation_cache_dir", args.cache)
  import c2net_jax  # noqa: F401
  names = args.envs or list(envs.names())
  device = jax.devices()[0].device_kind
  rows = []
  for name in names:
    for batch in args.batch:
      row = measure(name, batch, args.steps)
      rows.append(row)
      print(f"{name:24s} {batch:6d} envs  {row['env_steps_per_s']:12,.0f} steps/s  (compile {row['compile_s']:.1f} s)", flush=True)
  out = Path(args.out or Path(__file__).parent / "results" / f"env_throughput_{device.replace(' ', '_')}.json")
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text(json.dumps({"device": device, "platform": platform.platform(), "jax": jax.__version__,
                             "cpu_count": __import__("os").cpu_count(), "rows": rows}, indent=2) + "\n")
  print(f"\n| env | envs | env steps/s | compile s |\n|---|---|---|---|")
  for r in rows:
    print(f"| {r['env']} | {r['num_envs']} | {r['env_steps_per_s']:,.0f} | {r['compile_s']:.1f} |")
  print(f"\ndevice: {device}; written {out}")


if __name__ == "__main__":
  main()
