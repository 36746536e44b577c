"""Does the correction help under-converged policies more? (the paper: gains were largest there.)

For each finished pipeline run, `sweep_dir.resweep` (what `c2net sweep --snapshots` runs) evaluates the baseline's under-converged
snapshots (10 %, 25 %, 50 % of its training budget) and its final policy in one compiled call, with
the run's own NCM, eval settings and lambda x tau grid (from its summary.json). Every snapshot's
(lambda, tau) is chosen on its own validation seeds and reported on held-out seeds. Writes
RESULTS/<run name>/ (sweep.json, summary.md, figures) and RESULTS/table.md (every run swept there).

  python experiments/snapshot_sweeps.py runs/smoke-mjx/hopper-ppo runs/smoke-mjx/walker2d-ppo \
      --results experiments/results/snapshots/cpu-smoke-mjx [--snapshots 0.1,0.25,0.5,latest] [--eval-envs N] \
      [--controls]

`--controls`: every snapshot's placebo controls in the same call (as `c2net sweep --controls`); the
table then says per snapshot whether its gain beats every control.

Resumable: a run whose RESULTS/<name>/sweep.json exists is not swept again (delete it to redo).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _controls_cell(snapshot: dict) -> str:
  """Whether the snapshot's gain is attributable: yes, no (the strongest control), no gain chosen, or
  not run."""
  controls = snapshot.get("controls")
  if not controls:
    return "not run"
  v = controls["verdict"]
  if v["attributable"]:
    return "yes"
  if not snapshot["chosen"]["correction_helps_on_validation"]:
    return "no gain chosen"
  return f"no ({v['strongest_control']})"


def table(results: Path) -> str:
  """Every run swept into `results` so far, one row per snapshot."""
  from c2net_jax import storage
  from c2net_jax.report.markdown import choice_cells, table
  from c2net_jax.evaluate.replication import ENV_ORDER

  names = sorted(
    (d.name for d in results.iterdir() if (d / "sweep.json").exists()),
    key=lambda n: (ENV_ORDER.get(n.split("-")[0], len(ENV_ORDER)), n),
  )
  lines = [
    "# Correction of under-converged snapshots vs the final policy",
    "",
    "Each run's NCM (fitted on its final policy's data), eval settings and grid; each snapshot's (lambda, tau) "
    "chosen on its own validation seeds, reported on held-out seeds (`experiments/snapshot_sweeps.py`). "
    "`lambda = 0 (no gain)`: no setting beat the uncorrected snapshot on validation (paired p < 0.05); the row "
    "then shows its best corrected arm, not chosen. Last column (`--controls`): whether the chosen gain beats every "
    "placebo control on the same episodes (within-policy 95 % CIs; the strongest control named), `no gain chosen` "
    "when lambda = 0 was chosen.",
    "",
  ]
  cells = []
  for name in names:
    result = storage.read_json(results / name / "sweep.json")
    for s in result["snapshots"]:
      h, fr = s["heldout"]["return"], s["heldout"]["fall_rate"]
      sp = s["heldout"].get("state_prediction")
      nrmse = (
        f"{sp['baseline']['nrmse_state']:.3f} / {sp['treated']['nrmse_state']:.3f}" if sp else "n/a"
      )
      chosen, arm = choice_cells(s["chosen"], s["heldout_arm"])
      cells.append(
        (
          name,
          s["label"],
          s["step"],
          chosen,
          arm,
          h["n"],
          f"{h['baseline_mean']:.1f}",
          f"{h['treated_mean']:.1f}",
          f"{h['pct_change']:+.1f} %",
          f"{h['paired_p']:.2g}",
          f"{fr['baseline']:.3f} / {fr['treated']:.3f}",
          nrmse,
          _controls_cell(s),
        )
      )
  lines += table(
    "run | snapshot | step | chosen (lambda, tau) | reported arm | episodes | uncorrected | corrected | "
    "change | paired p | falls unc. / corr. | next-state NRMSE unc. / corr. | beats every placebo control",
    cells,
  )
  return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("runs", nargs="+", type=Path, help="finished `c2net pipeline` run directories")
  p.add_argument("--results", type=Path, default=ROOT / "experiments" / "results" / "snapshots")
  p.add_argument("--snapshots", default="0.1,0.25,0.5,latest")
  p.add_argument(
    "--eval-envs", type=int, default=None, help="parallel envs per arm (default: the run's)"
  )
  p.add_argument(
    "--controls", action="store_true", help="sweep every snapshot's placebo controls too"
  )
  args = p.parse_args(argv)
  from c2net_jax import storage
  from c2net_jax.cli.common import setup_jax
  from c2net_jax.evaluate import sweep_dir

  setup_jax()
  snapshots = [s.strip() for s in args.snapshots.split(",") if s.strip()]
  for run in args.runs:
    if not (run / "summary.json").exists():
      p.exit(2, f"{p.prog}: error: {run} is not a finished pipeline run (no summary.json)\n")
    out = args.results / run.name
    if not (out / "sweep.json").exists():
      summary = sweep_dir.resweep(
        run,
        out,
        snapshots=snapshots,
        controls=args.controls,
        num_envs=args.eval_envs,
        progress_fn=sweep_dir.print_progress,
      )
      print(summary.read_text())
    storage.write_text(args.results / "table.md", table(args.results))  # after every run
  print((args.results / "table.md").read_text())


if __name__ == "__main__":
  main()
