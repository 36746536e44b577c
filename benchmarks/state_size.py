"""Bytes of a PPO run's loop state, full and portable (`c2net export --state`), per env and preset.

The full state holds every training env's state (MJX data of thousands of envs); the portable one
only what the loop needs besides (params, optimiser state, normaliser, counters, keys), so a run
can travel between machines and be committed. Measured from the shapes (`jax.eval_shape`), nothing
is trained; the portable state's file is this many bytes plus a few hundred of npz headers.

    python benchmarks/state_size.py --envs azureloong_forward humanoid hopper --preset paper

Writes benchmarks/results/state_size_<preset>.json (or --out).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import print_table, write_results  # noqa: E402


def nbytes(tree) -> int:
  import jax
  import numpy as np

  return int(sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


def measure(env: str, preset: str) -> dict:
  import jax

  import envs
  from c2net_jax.training import loop as train_loop
  from c2net_jax.training.train import TrainConfig

  config = TrainConfig(env=env, algo="ppo", preset=preset)
  kwargs = {"episode_length": envs.spec(env).episode_length, **config.brax_kwargs()}
  program = train_loop.make_program(envs.make(env), "ppo", kwargs)
  template = jax.eval_shape(program.init)
  full, portable = nbytes(template), nbytes(train_loop.portable(template))
  return {
    "env": env,
    "preset": preset,
    "num_envs": kwargs["num_envs"],
    "full_mib": full / 2**20,
    "portable_mib": portable / 2**20,
    "env_state_mib": nbytes(template.env_state) / 2**20,
  }


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--envs", nargs="+", default=["azureloong_forward", "humanoid", "hopper"])
  p.add_argument("--preset", default="paper")
  p.add_argument("--out", default=None)
  args = p.parse_args()
  out = Path(args.out or ROOT / "benchmarks" / "results" / f"state_size_{args.preset}.json")
  rows = [measure(env, args.preset) for env in args.envs]
  write_results(out, rows, preset=args.preset, note="bytes from the loop state's shapes")
  print_table(
    rows, "env=env; envs=num_envs:,; full MiB=full_mib:.1f; portable MiB=portable_mib:.2f"
  )
  print(f"written {out}")


if __name__ == "__main__":
  main()
