"""Placebo controls for finished pipeline runs that were swept without them.

For each finished pipeline run, `sweep_dir.resweep(run, RUN/controls, controls=True)` sweeps its final
policy again with the run's own NCM, eval settings, seed and lambda x tau grid, and beside the causal
weights the placebo weightings (permuted W, -W, random W with W's spread; with the run's transitions
still in place, also the regression and random-graph controls), each choosing its own setting on
validation seeds. `experiments/paper_table.py` reads RUN/controls/sweep.json for the row's controls
column. `--envs` sets the paired episodes per arm (default: the run's), `--arm-chunk` runs the arms in
groups kept under RUN/controls/arms/ as they finish, so a killed sweep resumes where it stopped.

  python experiments/controls_sweeps.py experiments/results/paper/azureloong_forward-ppo-paper --envs 1024 --arm-chunk 16

Resumable: a run whose RUN/controls/sweep.json exists is not swept again (delete it to redo).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> None:
  from c2net_jax.cli.common import setup_jax
  from c2net_jax.evaluate import sweep_dir

  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("runs", nargs="+", type=Path, help="finished `c2net pipeline` run directories")
  p.add_argument(
    "--envs", type=int, default=None, help="paired episodes per arm (default: the run's)"
  )
  p.add_argument(
    "--arm-chunk", type=int, default=None, help="arms per resumable group (default: all)"
  )
  args = p.parse_args(argv)
  for flag, value in (("--envs", args.envs), ("--arm-chunk", args.arm_chunk)):
    if value is not None and value < (2 if flag == "--envs" else 1):
      raise SystemExit(
        f"error: {flag} must be at least {2 if flag == '--envs' else 1}, got {value}"
      )
  for run in args.runs:
    if not (run / "summary.json").exists():
      p.error(f"{run} is not a finished pipeline run (no summary.json)")
  setup_jax()
  for run in args.runs:
    out = run / "controls"
    if (out / "sweep.json").exists():
      continue
    print(f"{run}: controls", flush=True)
    sweep_dir.resweep(
      run,
      out,
      controls=True,
      num_envs=args.envs,
      arm_chunk=args.arm_chunk,
      progress_fn=sweep_dir.print_progress,
    )


if __name__ == "__main__":
  main()
