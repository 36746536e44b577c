"""Our training loop (`c2net_jax.training.loop`) against Brax's own `ppo.train` / `sac.train`: the same
env, hyperparameters (a preset's) and device, in one process, one after the other.

Both report `training/sps` after every epoch (env steps of the epoch / its training wall time,
evaluations excluded); the figure is the best epoch after the first (which compiles). The ratio
ours / Brax's is what the loop's exact-resume design costs (target >= 0.95).

    python benchmarks/train_vs_brax.py --envs hopper --algos ppo --preset paper --epoch-steps 2000000

Writes benchmarks/results/train_vs_brax_<preset>_<device>.json (or --out).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import device_name, print_table, results_path, write_results  # noqa: E402
from train_throughput import preset_kwargs  # noqa: E402


def ours(env: str, algo: str, kwargs: dict) -> list[float]:
  """training/sps of every epoch of our loop."""
  import envs
  from c2net_jax.training import loop as train_loop

  sps: list[float] = []
  program = train_loop.make_program(envs.make(env), algo, kwargs)
  train_loop.run(program, on_eval=lambda step, m: sps.append(float(m.get("training/sps", 0.0))))
  return [s for s in sps if s > 0]


def brax(env: str, algo: str, kwargs: dict) -> list[float]:
  """training/sps of every epoch of Brax's own trainer (its compatibility shim installed)."""
  import envs
  from c2net_jax import compat

  compat.install()
  if algo == "ppo":
    from brax.training.agents.ppo import train as trainer
  else:
    from brax.training.agents.sac import train as trainer
  sps: list[float] = []
  trainer.train(
    environment=envs.make(env),
    progress_fn=lambda step, m: sps.append(float(m.get("training/sps", 0.0))),
    **kwargs,
  )
  return [s for s in sps if s > 0]


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--envs", nargs="+", default=["hopper"])
  p.add_argument("--algos", nargs="+", default=["ppo"])
  p.add_argument("--preset", default="smoke")
  p.add_argument("--epoch-steps", type=int, default=200_000)
  p.add_argument("--epochs", type=int, default=3)
  p.add_argument("--out", default=None)
  args = p.parse_args()
  from c2net_jax.cli.common import setup_jax

  setup_jax()
  device = device_name()
  out = results_path(args.out, f"train_vs_brax_{args.preset}_{device.replace(' ', '_')}")
  rows = []
  for env in args.envs:
    for algo in args.algos:
      kwargs = preset_kwargs(env, algo, args.preset, args.epoch_steps, args.epochs)
      t0 = time.perf_counter()
      a = ours(env, algo, kwargs)
      t1 = time.perf_counter()
      b = brax(env, algo, kwargs)
      t2 = time.perf_counter()
      best_a, best_b = max(a[1:] or a), max(b[1:] or b)
      rows.append(
        {
          "env": env,
          "algo": algo,
          "preset": args.preset,
          "num_envs": kwargs["num_envs"],
          "num_timesteps": kwargs["num_timesteps"],
          "ours_sps": a,
          "brax_sps": b,
          "ours_best_sps": best_a,
          "brax_best_sps": best_b,
          "ratio": best_a / best_b,
          "ours_wall_s": t1 - t0,
          "brax_wall_s": t2 - t1,
        }
      )
      print(
        f"{env}/{algo}: ours {best_a:,.0f} vs Brax {best_b:,.0f} env steps/s ({best_a / best_b:.3f}x)",
        flush=True,
      )
      write_results(out, rows, preset=args.preset, note="training/sps, best epoch after the first")
  print_table(
    rows,
    "env=env; algo=algo; ours sps=ours_best_sps:,.0f; Brax sps=brax_best_sps:,.0f; ratio=ratio:.3f",
  )
  print(f"device: {device}; written {out}")


if __name__ == "__main__":
  main()
