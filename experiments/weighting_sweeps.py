"""Finished pipeline runs swept again: under the other weightings of the causal weights, or with
placebo controls.

The pipeline sweeps one weighting (`effect`, c = W m, unless it was run with another). For each
finished pipeline run, `sweep_dir.resweep(run, out, weighting=W)` (what `c2net sweep --weighting W`
runs) re-evaluates its final policy under every other weighting (`aligned`: sign(a) W m; `gain`:
a W m, the first-order effect of each dimension's log-gain on the predicted return) with the run's
own NCM, eval settings, seed and lambda x tau grid, so the three see the same episodes. Each weighting chooses its (lambda, tau) on validation seeds and is
reported on held-out seeds. Writes RUN/weightings/<weighting>/ (sweep.json, summary.md, figures),
which `experiments/paper_table.py` tabulates beside the run's own sweep.

With `--controls`, each run is swept instead with its own weighting and, beside it, the placebo
weightings (permuted W, -W, random W with W's spread; with the run's transitions still in place, also
the regression and random-graph controls), each choosing its own setting on validation seeds, into
RUN/controls/, which the paper table reads for the row's controls column (for a run swept without
them). `--envs` sets the paired episodes per arm (default: the run's); `--arm-chunk` runs the arms in
groups kept under OUT/arms/ as they finish, so a killed sweep resumes where it stopped.

  python experiments/weighting_sweeps.py experiments/results/paper/hopper-ppo-sb3 ... [--weightings aligned,gain]
  python experiments/weighting_sweeps.py experiments/results/paper/azureloong_forward-ppo-paper --controls --envs 1024 --arm-chunk 16

Resumable: a sweep whose sweep.json exists is not run again (delete it to redo).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> None:
  from c2net_jax import storage
  from c2net_jax.cli.common import setup_jax
  from c2net_jax.evaluate import sweep_dir
  from c2net_jax.evaluate.correct import WEIGHTINGS

  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("runs", nargs="+", type=Path, help="finished `c2net pipeline` run directories")
  p.add_argument(
    "--weightings",
    default=None,
    help="comma-separated weightings to sweep (default: every one the run's own sweep did not use)",
  )
  p.add_argument("--controls", action="store_true", help="placebo controls into RUN/controls/")
  p.add_argument(
    "--envs", type=int, default=None, help="paired episodes per arm (default: the run's)"
  )
  p.add_argument(
    "--arm-chunk", type=int, default=None, help="arms per resumable group (default: all)"
  )
  args = p.parse_args(argv)
  wanted = args.weightings.split(",") if args.weightings else None
  if wanted and (bad := sorted(set(wanted) - set(WEIGHTINGS))):
    p.exit(2, f"{p.prog}: error: unknown weighting {bad[0]!r} (one of {', '.join(WEIGHTINGS)})\n")
  if wanted and args.controls:
    p.exit(2, f"{p.prog}: error: --controls sweeps the run's own weighting; drop --weightings\n")
  for flag, value, low in (("--envs", args.envs, 2), ("--arm-chunk", args.arm_chunk, 1)):
    if value is not None and value < low:
      p.exit(2, f"{p.prog}: error: {flag} must be at least {low}, got {value}\n")
  options = dict(controls=args.controls, num_envs=args.envs, arm_chunk=args.arm_chunk)
  options["progress_fn"] = sweep_dir.print_progress
  for run in args.runs:
    if not (run / "summary.json").exists():
      p.exit(2, f"{p.prog}: error: {run} is not a finished pipeline run (no summary.json)\n")
  setup_jax()
  for run in args.runs:
    own = storage.read_json(run / "summary.json")["config"]["eval"]["weighting"]
    others = [(w, run / "weightings" / w) for w in wanted or WEIGHTINGS if w != own]
    sweeps = [(None, run / "controls")] if args.controls else others
    for weighting, out in sweeps:
      if (out / "sweep.json").exists():
        continue
      print(f"{run}: {'controls' if args.controls else f'weighting {weighting}'}", flush=True)
      sweep_dir.resweep(run, out, weighting=weighting, **options)


if __name__ == "__main__":
  main()
