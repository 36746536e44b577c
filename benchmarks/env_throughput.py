"""Env steps/s of every registered env (or those named) at several batch sizes, compile time apart.

Random actions in one jitted `lax.scan` over `vmap(env.step)`, as in the reference figures of Brax's
own envs. With `--auto-reset` the env runs inside Brax's training wrappers (episode limit and
auto-reset), as PPO steps it: a humanoid under random actions falls within a second, and without
resets the rest of the rollout would be a contact-free free fall, cheaper than real training steps.
Writes JSON (with the device name) and prints a table.

  python benchmarks/env_throughput.py [--envs hopper walker2d] [--batch 1 64 1024] [--steps 100] [--peer]
  python benchmarks/env_throughput.py --envs humanoid --batch 1024 4096 8192 --parallel-compile 8  # GPU
  python benchmarks/env_throughput.py --envs hopper hopper@model=gymnasium  # an env option; ratio_vs_default
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import add_parallel_compile_argument, best_of, compile_all  # noqa: E402
from _timing import device_name, print_table, write_results  # noqa: E402


PEER = "brax:"  # `--peer`: rows named brax:ENV time Brax's env of that name (backend mjx)
OPTION = "@"  # ENV@key=value[,key=value]: our env with those options (rows get ratio_vs_default)


def _parse(name: str) -> tuple[str, dict]:
  base, _, opts = name.partition(OPTION)
  overrides = dict(kv.split("=", 1) for kv in opts.split(",")) if opts else {}
  return base, overrides


def build(name: str, batch: int, steps: int, auto_reset: bool = False, action_scale: float = 1.0):
  """(jitted run(key) -> (mean reward sum, done rate), env) for `batch` envs and `steps` steps."""
  import envs

  if name.startswith(PEER):  # Brax's own env on MJX, the reference our wrappers must keep up with
    from brax import envs as brax_envs

    env = brax_envs.get_environment(name[len(PEER) :], backend="mjx")
    episode_length = 1000
  else:
    base, overrides = _parse(name)
    env = envs.make(base, **overrides)
    episode_length = env.spec.episode_length
  if auto_reset:
    from brax.envs.wrappers import training

    stepper = training.wrap(env, episode_length=episode_length)
    reset, step_fn = stepper.reset, stepper.step
  else:
    reset, step_fn = jax.vmap(env.reset), jax.vmap(env.step)

  def run(key):
    k_reset, k_run = jax.random.split(key)
    state = reset(jax.random.split(k_reset, batch))

    def body(state, k):
      action = action_scale * jax.random.uniform(
        k, (batch, env.action_size), minval=-1.0, maxval=1.0
      )
      state = step_fn(state, action)
      return state, (state.reward.mean(), state.done.mean())

    state, (rewards, dones) = jax.lax.scan(body, state, jax.random.split(k_run, steps))
    return rewards.sum(), dones.mean()

  return jax.jit(run), env


def measure_all(
  cases: list[tuple[str, int]],
  steps: int,
  repeats: int = 2,
  auto_reset: bool = False,
  action_scale: float = 1.0,
  parallel_compile: int = 1,
) -> list[dict]:
  """One row per (env, batch): compile seconds, best run seconds, env (and physics) steps/s."""
  built = [build(name, batch, steps, auto_reset, action_scale) for name, batch in cases]
  key = jax.random.PRNGKey(0)
  compiled = compile_all([(fn, (key,)) for fn, _ in built], parallel_compile)
  rows = []
  for (name, batch), (_, env), (fn, compile_s) in zip(cases, built, compiled):
    best, (_, done_rate) = best_of(fn, lambda r: (jax.random.PRNGKey(r),), repeats)
    row = {
      "env": name,
      "num_envs": batch,
      "steps": steps,
      "compile_s": round(compile_s, 2),
      "run_s": round(best, 4),
      "env_steps_per_s": round(batch * steps / best, 1),
      "done_rate": float(done_rate),
    }
    substeps = getattr(getattr(env, "config", None), "n_substeps", None)
    if substeps:
      row["physics_steps_per_s"] = round(batch * steps * substeps / best, 1)
    peer = next((r for r in rows if r["env"] == PEER + name and r["num_envs"] == batch), None)
    if peer is not None:
      row["ratio_vs_brax"] = round(row["env_steps_per_s"] / peer["env_steps_per_s"], 3)
    default = next(
      (
        r for r in rows if OPTION in name and r["env"] == _parse(name)[0] and r["num_envs"] == batch
      ),
      None,
    )
    if default is not None:
      row["ratio_vs_default"] = round(row["env_steps_per_s"] / default["env_steps_per_s"], 3)
    rows.append(row)
    print(
      f"{name:24s} {batch:6d} envs  {row['env_steps_per_s']:12,.0f} steps/s  "
      f"(compile {compile_s:.1f} s, done rate {row['done_rate']:.3f})",
      flush=True,
    )
  return rows


def main(
  argv: list[str] | None = None,
  default_envs: list[str] | None = None,
  defaults: dict | None = None,
  out_stem: str = "env_throughput",
) -> None:
  import envs

  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument(
    "--envs", nargs="*", default=default_envs, help="env names (default: all registered)"
  )
  p.add_argument("--batch", nargs="*", type=int, default=[1, 64, 1024])
  p.add_argument("--steps", type=int, default=100)
  p.add_argument("--repeats", type=int, default=2)
  p.add_argument(
    "--auto-reset", action="store_true", help="step through Brax's training wrappers (auto-reset)"
  )
  p.add_argument(
    "--action-scale",
    type=float,
    default=1.0,
    help="actions uniform in +-this (of the [-1, 1] range)",
  )
  add_parallel_compile_argument(p)
  p.add_argument(
    "--peer",
    action="store_true",
    help="also time Brax's own env (backend mjx) for every env Brax has, in the same run (rows brax:ENV, ratio_vs_brax)",
  )
  p.add_argument(
    "--out", default=None, help=f"JSON path (default benchmarks/results/{out_stem}_<device>.json)"
  )
  p.add_argument("--cache", default=None, help="JAX persistent compilation cache directory")
  p.set_defaults(**(defaults or {}))
  args = p.parse_args(argv)
  from c2net_jax.cli.common import setup_jax

  if args.cache:
    setup_jax(args.cache)
  import c2net_jax  # noqa: F401  (JAX compatibility shim)

  names = args.envs or list(envs.names())
  device = device_name()
  if args.peer:
    from brax import envs as brax_envs

    names = [
      PEER + n for n in names if OPTION not in n and n in brax_envs._envs
    ] + names  # peers first: each row of ours gets its ratio
  rows = measure_all(
    [(n, b) for n in names for b in args.batch],
    args.steps,
    args.repeats,
    args.auto_reset,
    args.action_scale,
    args.parallel_compile,
  )
  out = Path(
    args.out or Path(__file__).parent / "results" / f"{out_stem}_{device.replace(' ', '_')}.json"
  )
  write_results(
    out,
    rows,
    platform=jax.devices()[0].platform,
    host=platform.platform(),
    cpu_count=os.cpu_count(),
    steps=args.steps,
    auto_reset=args.auto_reset,
    action_scale=args.action_scale,
    parallel_compile=args.parallel_compile,
  )
  print_table(
    rows,
    "env=env; envs=num_envs; env steps/s=env_steps_per_s:,.0f; "
    "x Brax=ratio_vs_brax:.3f; x default=ratio_vs_default:.3f; "
    "compile s=compile_s:.1f",
  )
  print(f"\ndevice: {device}; written {out}")


if __name__ == "__main__":
  main()
