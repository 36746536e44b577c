"""Peak host memory of stacking several training seeds' initial states (`c2net train --seeds`).

`loop_program.stack_seeds` fills one preallocated stack seed by seed, in place; stacking every seed's
finished state at once (`jnp.stack` over all of them) holds the per-seed states and the stack
together. Each way runs in a fresh process (peak resident memory is per process), on the CPU, for a
SAC preset whose replay buffer dominates the state:

    python benchmarks/stack_memory.py --env hopper --preset sb3 --seeds 8

Writes benchmarks/results/stack_memory_cpu.json (or --out): per way, the peak resident memory above
its level after one seed's state was built, next to the stack's size.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def _peak_gb() -> float:
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kilobytes on Linux


def measure(env_name: str, preset: str, seeds: int, way: str) -> dict:
  """One way of stacking, in this process."""
  import jax
  import jax.numpy as jnp

  import envs
  from c2net_jax.training import loop as train_loop
  from train_throughput import preset_kwargs

  kwargs = preset_kwargs(env_name, "sac", preset, 1000, 1)
  env = envs.make(env_name)
  programs = [train_loop.make_program(env, "sac", {**kwargs, "seed": s}) for s in range(seeds)]
  one = jax.block_until_ready(programs[0].init())
  seed_gb = sum(x.nbytes for x in jax.tree.leaves(one)) / 1e9
  del one
  before = _peak_gb()
  if way == "all_at_once":
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), *(p.init() for p in programs))
  else:
    stacked = train_loop.stack_seeds(programs).init()
  jax.block_until_ready(stacked)
  return {
    "way": way,
    "seed_state_gb": seed_gb,
    "stack_gb": seed_gb * seeds,
    "peak_above_one_seed_gb": _peak_gb() - before,
  }


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--env", default="hopper")
  p.add_argument("--preset", default="sb3")
  p.add_argument("--seeds", type=int, default=8)
  p.add_argument(
    "--out", type=Path, default=ROOT / "benchmarks" / "results" / "stack_memory_cpu.json"
  )
  p.add_argument("--way", choices=["all_at_once", "stack_seeds"], help=argparse.SUPPRESS)
  args = p.parse_args()
  if args.seeds < 2:
    p.error("--seeds must be at least 2")
  if args.way:  # the child process: one way, its row on stdout
    from c2net_jax.cli.common import setup_jax

    setup_jax()
    print(json.dumps(measure(args.env, args.preset, args.seeds, args.way)))
    return
  rows = []
  for way in ("all_at_once", "stack_seeds"):
    cmd = [sys.executable, __file__, "--env", args.env, "--preset", args.preset]
    cmd += ["--seeds", str(args.seeds), "--way", way]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    row = json.loads(out.strip().splitlines()[-1])
    rows.append({"env": args.env, "algo": "sac", "preset": args.preset, "seeds": args.seeds, **row})
    print(
      f"{way}: peak +{row['peak_above_one_seed_gb']:.2f} GB for a {row['stack_gb']:.2f} GB stack",
      flush=True,
    )
  from _timing import write_results

  write_results(args.out, rows, note="peak resident memory (ru_maxrss), one process per way")
  print(f"written {args.out}")


if __name__ == "__main__":
  main()
