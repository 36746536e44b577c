"""The correction under each weighting of the causal weights, on finished pipeline runs.

The pipeline sweeps one weighting (`effect`, c = W m, unless it was run with another). For each
finished pipeline run, `sweep_dir.resweep(run, out, weighting=W)` (what `c2net sweep --weighting W`
runs) re-evaluates its final policy under every other weighting (`aligned`: sign(a) W m; `gain`:
a W m, the first-order effect of each dimension's log-gain on the predicted return) with the run's
own NCM, eval settings, seed and lambda x tau grid, so the three see the same episodes. Each weighting chooses its (lambda, tau) on validation seeds and is
reported on held-out seeds. Writes RUN/weightings/<weighting>/ (sweep.json, summary.md, figures),
which `experiments/paper_table.py` tabulates beside the run's own sweep.

  python experiments/weighting_sweeps.py experiments/results/paper/hopper-ppo-sb3 ... [--weightings aligned,gain]

Resumable: a weighting whose sweep.json exists is not swept again (delete it to redo).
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
  args = p.parse_args(argv)
  wanted = args.weightings.split(",") if args.weightings else None
  if wanted and (bad := sorted(set(wanted) - set(WEIGHTINGS))):
    raise SystemExit(f"error: unknown weighting {bad[0]!r} (one of {', '.join(WEIGHTINGS)})")
  setup_jax()
  for run in args.runs:
    if not (run / "summary.json").exists():
      raise SystemExit(f"error: {run} is not a finished pipeline run (no summary.json)")
    own = storage.read_json(run / "summary.json")["config"]["eval"]["weighting"]
    for weighting in [w for w in wanted or WEIGHTINGS if w != own]:
      out = run / "weightings" / weighting
      if (out / "sweep.json").exists():
        continue
      print(f"{run}: weighting {weighting}", flush=True)
      sweep_dir.resweep(run, out, weighting=weighting, progress_fn=sweep_dir.print_progress)


if __name__ == "__main__":
  main()
