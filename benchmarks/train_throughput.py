"""Training env steps/s of the baselines (Brax PPO / SAC through `c2net_jax.training.loop`), compile apart.

For every (env, algo) it builds the training program of a preset, compiles one training epoch
ahead of time (`lower().compile()`, timed as compile), then times `--epochs` epochs of about
`--epoch-steps` env steps each (evaluations excluded; SAC's replay prefill is timed on its own).
The preset's hyperparameters are kept; only `num_timesteps` / `num_evals` are set so that an epoch
has the requested size, so the figure is the preset's steady training speed.

`--seeds 1 4` also times 4 training seeds in one program (`train_loop.stack_seeds`, as `c2net
train --seeds` runs them), the figure counting every seed's env steps: what a small-batch preset
gains from training seeds side by side on one device.

    python benchmarks/train_throughput.py --envs hopper walker2d --algos ppo sac --preset smoke
    python benchmarks/train_throughput.py --envs humanoid --algos ppo --preset paper --epoch-steps 2000000
    python benchmarks/train_throughput.py --envs hopper --algos sac --preset sb3 --epoch-steps 4000 --seeds 1 4
    python benchmarks/train_throughput.py --envs humanoid --algos sac --preset sb3 --epoch-steps 4000 \
      --set num_envs=32 grad_updates_per_step=32   (the preset with `c2net train` key=value options)

Writes benchmarks/results/train_throughput_<preset>_<device>.json (or --out).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import device_name, print_table, results_path, write_results  # noqa: E402


NOTE = "training epochs only (no evaluation); best of the timed epochs; env steps of all seeds"


def preset_kwargs(
  env: str, algo: str, preset: str, epoch_steps: int, epochs: int, overrides: dict | None = None
) -> dict:
  """The preset's Brax keyword arguments (with `overrides`, as `c2net train key=value`) with `epochs`
  training epochs of about `epoch_steps` env steps (the other hyperparameters kept)."""
  from c2net_jax.training import train
  import envs

  config = train.TrainConfig(env=env, algo=algo, preset=preset, overrides=overrides or {})
  base = config.brax_kwargs()
  return {
    **base,
    "episode_length": base.get("episode_length") or envs.spec(env).episode_length,
    "num_evals": epochs + 1,
    "num_timesteps": epoch_steps * epochs + base.get("min_replay_size", 0),
  }


def measure(
  env: str,
  algo: str,
  preset: str,
  epoch_steps: int,
  epochs: int,
  seeds: int = 1,
  overrides: dict | None = None,
) -> dict:
  from c2net_jax.training import loop as train_loop
  import envs

  kwargs = preset_kwargs(env, algo, preset, epoch_steps, epochs, overrides)
  environment = envs.make(env)
  t0 = time.perf_counter()
  programs = [
    train_loop.make_program(environment, algo, {**kwargs, "seed": kwargs.get("seed", 0) + s})
    for s in range(seeds)
  ]
  build_s = time.perf_counter() - t0
  program = programs[0] if seeds == 1 else train_loop.stack_seeds(programs)
  state = jax.block_until_ready(program.init())
  t0 = time.perf_counter()
  state = jax.block_until_ready(program.start(state))
  start_s = time.perf_counter() - t0  # SAC: compile + replay prefill; PPO: nothing
  t0 = time.perf_counter()
  epoch = program.epoch.lower(state).compile()
  compile_s = time.perf_counter() - t0
  times = []
  for _ in range(epochs):
    t0 = time.perf_counter()
    state, metrics = epoch(state)
    jax.block_until_ready((state, metrics))
    times.append(time.perf_counter() - t0)
  best = min(times)
  steps = program.env_steps_per_epoch * seeds
  return {
    "env": env,
    "algo": algo,
    "preset": preset,
    "seeds": seeds,
    "overrides": overrides or {},
    "num_envs": kwargs["num_envs"],
    "env_steps_per_epoch": steps,
    "epochs": epochs,
    "build_s": build_s,
    "start_s": start_s,
    "compile_s": compile_s,
    "epoch_s": times,
    "env_steps_per_s": steps / best,
    "env_steps_per_s_mean": steps * len(times) / sum(times),
  }


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--envs", nargs="+", default=["hopper", "walker2d", "humanoid"])
  p.add_argument("--algos", nargs="+", default=["ppo", "sac"])
  p.add_argument("--preset", default="smoke")
  p.add_argument(
    "--epoch-steps", type=int, default=20_000, help="env steps per timed epoch (approximately)"
  )
  p.add_argument(
    "--sac-epoch-steps",
    type=int,
    default=None,
    help="env steps per timed SAC epoch (default: --epoch-steps; SAC's many gradient updates per "
    "env step make its epochs far slower than PPO's)",
  )
  p.add_argument("--epochs", type=int, default=3)
  p.add_argument(
    "--seeds",
    type=int,
    nargs="+",
    default=[1],
    help="training seeds per program, vmapped (each count timed on its own, e.g. 1 4)",
  )
  p.add_argument(
    "--set",
    nargs="+",
    default=[],
    metavar="KEY=VALUE",
    help="training options over the preset's, as `c2net train key=value` takes them",
  )
  p.add_argument("--out", default=None)
  args = p.parse_args()
  from c2net_jax.cli.common import setup_jax
  from c2net_jax.cli.common import parse_overrides

  try:
    overrides = parse_overrides(args.set)
  except ValueError as e:
    p.error(str(e))

  setup_jax()
  device = device_name()
  out = results_path(args.out, f"train_throughput_{args.preset}_{device.replace(' ', '_')}")
  out.parent.mkdir(parents=True, exist_ok=True)
  rows = []
  for env in args.envs:
    for algo in args.algos:
      for seeds in args.seeds:
        try:
          steps = (
            args.sac_epoch_steps if algo == "sac" and args.sac_epoch_steps else args.epoch_steps
          )
          r = measure(env, algo, args.preset, steps, args.epochs, seeds, overrides)
        except ValueError as e:  # e.g. no preset for this (env, algo)
          print(f"{env}/{algo}: skipped ({e})", flush=True)
          break
        except jax.errors.JaxRuntimeError as e:
          # Out of device memory: record it and skip the larger seed counts, which need more.
          if "RESOURCE_EXHAUSTED" not in str(e):
            raise
          error = str(e).splitlines()[0][:200]
          rows.append(
            {"env": env, "algo": algo, "preset": args.preset, "seeds": seeds, "error": error}
          )
          print(f"{env}/{algo} ({seeds} seed(s)): out of memory ({error})", flush=True)
          write_results(out, rows, preset=args.preset, note=NOTE)
          break
        rows.append(r)
        print(
          f"{env}/{algo} ({args.preset}, {r['num_envs']} envs, {seeds} seed(s)): "
          f"{r['env_steps_per_s']:,.0f} env steps/s (compile {r['compile_s']:.1f} s, "
          f"start {r['start_s']:.1f} s)",
          flush=True,
        )
        write_results(
          out,
          rows,
          preset=args.preset,
          note=NOTE,
        )
  print_table(
    rows,
    "env=env; algo=algo; envs=num_envs; seeds=seeds; env steps/s=env_steps_per_s:,.0f; "
    "compile s=compile_s:.1f",
  )
  print(f"device: {device}; written {out}")


if __name__ == "__main__":
  main()
