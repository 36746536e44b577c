"""Corrected vs uncorrected for hopper, walker2d and humanoid with PPO and SAC baselines.

Runs `c2net pipeline --preset smoke` for every (env, algo) into RUNS/<env>-<algo> (resumable: a
rerun skips finished stages), then copies each summary (JSON, markdown, figures) into
RESULTS/<label>/<env>-<algo>/ and writes RESULTS/<label>/table.{json,md}: the baseline's final eval
return, the (lambda, tau) chosen on validation seeds, and held-out statistics of the reported arm
(the chosen one, or the best corrected arm when lambda = 0 was chosen, marked as not chosen).

  python experiments/smoke_matrix.py                                  # CPU smoke, label cpu-smoke
  python experiments/smoke_matrix.py --eval-envs 4096 --label gpu-4096 # re-evaluates the same runs
  python experiments/smoke_matrix.py --envs humanoid --set ncm.hidden=32  # a PipelineConfig override

A run of a subset of (env, algo) replaces only those rows of an existing table; the table is re-read
and rewritten under a lock after every run, so subsets may run at the same time into one label (the
GPU host runs hopper/walker2d and humanoid side by side). `--set` values are parsed as JSON where they
parse (numbers, lists), else kept as strings; they are recorded per row.

With `--eval-envs`, only the sweep and report stages rerun (their keys include the eval config); a
runs directory carried without its transitions (`stages/collect-*/transitions.npz`) still works
once discovery and fitting are done.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from c2net_jax.evaluate.replication import ENV_ORDER  # noqa: E402

FIGURES = (
  "causal_graph.png",
  "raw_vs_corrected.png",
  "reward_curves.png",
  "lambda_tau_heatmap.png",
)


def row(env: str, algo: str, summary: dict) -> dict:
  h, arm = summary["heldout"], summary["heldout_arm"]
  r = h["return"]
  return {
    "env": env,
    "algo": algo,
    "device": summary["device"],
    "baseline_final_eval_return": summary["baseline_final_eval_return"],
    "graph_edges": summary["graph_edges"],
    "chosen": summary["chosen"],
    "reported_arm": arm,
    "n_episodes": r["n"],
    "baseline_mean": r["baseline_mean"],
    "treated_mean": r["treated_mean"],
    "pct_change": r["pct_change"],
    "diff_ci": r["diff_ci"],
    "paired_p": r["paired_p"],
    "welch_p": r["welch_p"],
    "cohens_d": r["cohens_d"],
    "variance_change_pct": r["variance_change_pct"],
    "fall_rate": h["fall_rate"],
    "policy_entropy_change": h["policy_entropy_change"],
    "windows": {
      w: {"pct_change": v["pct_change"], "paired_p": v["paired_p"]} for w, v in h["windows"].items()
    },
    "state_prediction": h.get("state_prediction"),
    "stage_wall_s": summary["stage_wall_s"],
  }


def _order(r: dict) -> tuple:
  return ENV_ORDER.get(r["env"], len(ENV_ORDER)), r["env"], r["algo"]


def _p(p: float) -> str:
  """A p-value; float64 underflows to 0 below ~1e-308, which is shown as such, not as 'p = 0'."""
  return "< 1e-300" if p == 0 else f"{p:.3g}"


def markdown(rows: list[dict], label: str) -> str:
  from c2net_jax.report.markdown import choice_cells, table

  lines = [
    f"# Corrected vs uncorrected ({label})",
    "",
    "Held-out seeds; the (lambda, tau) was chosen on validation seeds. When no setting beat lambda = 0 "
    "there (paired p < 0.05), lambda = 0 is the choice and the row shows the best corrected arm, "
    "marked `not chosen`. The baseline's training eval return is Brax's default evaluation (stochastic "
    "policy, `deterministic_eval=False`, full 1000-step episodes); every other column evaluates the "
    "policy named by the row's `policy_mode` (deterministic, its mean action, unless the row says "
    "`policy_mode=stochastic`: sampled actions, the noise shared by all arms) over the window (500 steps "
    "in the smoke preset), which for an under-trained walker can be far lower (walker2d PPO smoke: 235 "
    "stochastic vs 56 deterministic, measured with Brax's Evaluator). The last column scores the causal "
    "model's state prediction along each arm's own episodes: the linear SCM of the NCM's significant edges "
    "(Table 1's measure), next-state NRMSE, 1 = no better than the mean.",
    "",
  ]
  cells = []
  for r in sorted(rows, key=_order):
    sp = r.get("state_prediction")
    nrmse = (
      f"{sp['baseline']['nrmse_state']:.3f} / {sp['treated']['nrmse_state']:.3f}" if sp else "n/a"
    )
    chosen, arm = choice_cells(r["chosen"], r["reported_arm"])
    lo, hi = r["diff_ci"]
    over = ", ".join(f"{k}={v}" for k, v in (r.get("overrides") or {}).items())
    cells.append(
      (
        f"{r['env']}{f' ({over})' if over else ''}",
        r["algo"],
        r["device"],
        f"{r['baseline_final_eval_return']:.1f}",
        chosen,
        arm,
        r["n_episodes"],
        f"{r['baseline_mean']:.1f}",
        f"{r['treated_mean']:.1f}",
        f"{r['pct_change']:+.2f} %",
        f"[{lo:.2f}, {hi:.2f}]",
        _p(r["paired_p"]),
        _p(r["welch_p"]),
        f"{r['cohens_d']:+.3f}",
        f"{r['fall_rate']['baseline']:.3f} / {r['fall_rate']['treated']:.3f}",
        nrmse,
      )
    )
  lines += table(
    "env | algo | device | training eval return (stochastic) | chosen (lambda, tau) | reported arm | "
    "episodes | uncorrected | corrected | change | 95 % CI of diff | paired p | Welch p | Cohen's d | "
    "falls unc. / corr. | causal model's next-state NRMSE unc. / corr.",
    cells,
  )
  return "\n".join(lines) + "\n"


def merge_row(out_dir: Path, new: dict, label: str) -> list[dict]:
  """Replaces the (env, algo) row of out_dir/table.{json,md} with `new`, re-reading the table under a
  lock, so that matrices of other (env, algo) subsets writing the same label keep their rows."""
  from c2net_jax import storage

  with storage.locked(out_dir, "matrix merging its row", wait=math.inf):
    table = out_dir / "table.json"
    rows = storage.read_json(table) if table.exists() else []
    rows = sorted(
      [r for r in rows if (r["env"], r["algo"]) != (new["env"], new["algo"])] + [new], key=_order
    )
    storage.write_json(table, rows)  # after every run: a killed matrix keeps what finished
    storage.write_text(out_dir / "table.md", markdown(rows, label))
  return rows


def parse_overrides(items: list[str]) -> dict:
  """["ncm.hidden=32", "sweep.lams=[0.5,1]"] -> {"ncm.hidden": 32, "sweep.lams": (0.5, 1)}; a bad item is a ValueError."""
  import json

  out = {}
  for item in items:
    key, sep, value = item.partition("=")
    if not sep or not key:
      raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
    try:
      parsed = json.loads(value)
    except json.JSONDecodeError:
      parsed = value
    out[key] = tuple(parsed) if isinstance(parsed, list) else parsed
  return out


def main(argv: list[str] | None = None) -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--envs", nargs="+", default=["hopper", "walker2d", "humanoid"])
  p.add_argument("--algos", nargs="+", default=["ppo", "sac"])
  p.add_argument("--runs", type=Path, default=ROOT / "runs" / "smoke")
  p.add_argument("--results", type=Path, default=ROOT / "experiments" / "results" / "smoke")
  p.add_argument("--label", default="cpu-smoke")
  p.add_argument(
    "--eval-envs",
    type=int,
    default=None,
    help="parallel envs per arm (default: the smoke preset's)",
  )
  p.add_argument(
    "--set",
    dest="overrides",
    action="append",
    default=[],
    metavar="KEY=VALUE",
    help="a PipelineConfig field for every run of this call (repeatable)",
  )
  args = p.parse_args(argv)
  try:
    extra = parse_overrides(args.overrides)
  except ValueError as e:
    p.exit(2, f"{p.prog}: error: {e}\n")
  from c2net_jax.cli.common import setup_jax

  setup_jax()
  from c2net_jax.pipeline import PipelineConfig, run_pipeline

  if {"env", "algo", "preset"} & set(extra):
    p.exit(2, f"{p.prog}: error: --set cannot change env, algo or preset (use --envs / --algos)\n")
  try:  # unknown fields fail before anything runs
    PipelineConfig.for_preset(args.envs[0], args.algos[0], "smoke", **extra)
  except ValueError as e:
    p.exit(2, f"{p.prog}: error: --set: {e}\n")

  out_dir = args.results / args.label
  for env in args.envs:
    for algo in args.algos:
      overrides = {**({"eval.num_envs": args.eval_envs} if args.eval_envs else {}), **extra}
      config = PipelineConfig.for_preset(env, algo, "smoke", **overrides)
      t0 = time.perf_counter()
      progress = lambda stage, event, info: (
        print(f"[{env}/{algo}] {stage} {event}", flush=True) if event != "progress" else None
      )  # noqa: E731
      summary = run_pipeline(config, args.runs / f"{env}-{algo}", progress_fn=progress, force=True)
      print(f"[{env}/{algo}] done in {time.perf_counter() - t0:.0f} s", flush=True)
      dest = out_dir / f"{env}-{algo}"
      dest.mkdir(parents=True, exist_ok=True)
      for name in ("summary.json", "summary.md", *FIGURES):
        src = args.runs / f"{env}-{algo}" / name
        if src.exists():
          shutil.copyfile(src, dest / name)
      rows = merge_row(out_dir, {**row(env, algo, summary), "overrides": extra}, args.label)
  print(markdown(rows, args.label))


if __name__ == "__main__":
  main()
