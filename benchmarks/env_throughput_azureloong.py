"""Env steps/s of azureloong_forward at several batch sizes, as PPO would step it; compile time apart.

Unlike the generic `env_throughput.py`, the env runs inside Brax's training wrappers (episode limit
and auto-reset): with random actions the humanoid falls within a second, and without resets the
rest of the rollout would be a contact-free free fall, which is cheaper than real training steps.
Writes JSON with `jax.devices()[0].device_kind` to benchmarks/results/.

  python benchmarks/env_throughput_azureloong.py --envs 1 64 1024            # CPU
  python benchmarks/env_throughput_azureloong.py --envs 1024 4096 8192       # GPU
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp


def measure(name: str, num_envs: int, steps: int, repeats: int, action_scale: float) -> dict:
  """Compiles `steps` wrapped env steps as one `lax.scan` and times the best of `repeats` runs."""
  import envs
  from brax.envs.wrappers import training

  env = envs.make(name)
  wrapped = training.wrap(env, episode_length=env.spec.episode_length)

  def run(key):
    k_reset, k_run = jax.random.split(key)
    state = wrapped.reset(jax.random.split(k_reset, num_envs))

    def body(state, k):
      action = action_scale * jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
      state = wrapped.step(state, action)
      return state, (state.reward.mean(), state.done.mean())

    state, (rewards, dones) = jax.lax.scan(body, state, jax.random.split(k_run, steps))
    return rewards.sum(), dones.mean()

  fn = jax.jit(run)
  key = jax.random.PRNGKey(0)
  t0 = time.perf_counter()
  compiled = fn.lower(key).compile()
  compile_s = time.perf_counter() - t0
  _, done_rate = jax.block_until_ready(compiled(key))  # warm-up
  best = float("inf")
  for r in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(jax.random.PRNGKey(r + 1)))
    best = min(best, time.perf_counter() - t0)
  return {"env": name, "num_envs": num_envs, "steps": steps, "compile_s": round(compile_s, 2),
          "run_s": round(best, 4), "env_steps_per_s": round(num_envs * steps / best, 1),
          "physics_steps_per_s": round(num_envs * steps * env.config.n_substeps / best, 1),
          "done_rate": float(done_rate)}


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--env", default="azureloong_forward")
  p.add_argument("--envs", nargs="+", type=int, default=[1, 64, 1024], help="batch sizes (parallel envs)")
  p.add_argument("--steps", type=int, default=50, help="env steps per timed run (one jitted scan)")
  p.add_argument("--repeats", type=int, default=2)
  p.add_argument("--action-scale", type=float, default=0.3, help="actions uniform in +-this (of the [-1, 1] range)")
  p.add_argument("--out", default=None, help="JSON path (default benchmarks/results/env_throughput_azureloong_<device>.json)")
  p.add_argument("--cache", default=None, help="JAX persistent compilation cache directory")
  args = p.parse_args()
  from c2net_jax.cli.common import setup_jax
  setup_jax(args.cache)
  import c2net_jax  # noqa: F401  (JAX compatibility shim)

  device = jax.devices()[0]
  rows = []
  for n in args.envs:
    row = measure(args.env, n, args.steps, args.repeats, args.action_scale)
    rows.append(row)
    print(f"{args.env} {n:6d} envs  {row['env_steps_per_s']:12,.0f} env steps/s  "
          f"(compile {row['compile_s']:.1f} s, done rate {row['done_rate']:.3f})", flush=True)
  kind = device.device_kind
  out = Path(args.out or Path(__file__).parent / "results" / f"env_throughput_azureloong_{kind.replace(' ', '_')}.json")
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text(json.dumps({"device_kind": kind, "platform": device.platform, "host": platform.platform(),
                             "cpu_count": os.cpu_count(), "jax": jax.__version__, "env": args.env,
                             "steps": args.steps, "action_scale": args.action_scale, "rows": rows}, indent=2) + "\n")
  print("\n| envs | env steps/s | physics steps/s | compile s |\n|---|---|---|---|")
  for r in rows:
    print(f"| {r['num_envs']} | {r['env_steps_per_s']:,.0f} | {r['physics_steps_per_s']:,.0f} | {r['compile_s']:.1f} |")
  print(f"\ndevice: {kind}; written {out}")


if __name__ == "__main__":
  main()
