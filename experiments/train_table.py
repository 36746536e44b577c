"""The baseline-training table: final eval return against Brax's reference, training env steps/s.

Reads finished `c2net train` run directories (run.json, metrics.jsonl, config.json) and writes
OUT/train_table.{json,md}; rows of runs already in the table and not given again are kept, so runs
finished in different GPU jobs accumulate (a row is replaced by the same run directory name,
env, algo, preset and seed).

  python experiments/train_table.py runs/train-hopper-ppo-paper runs/train-humanoid-ppo-paper \
      --out experiments/results/train

Columns:
- final eval return: Brax's evaluator at the last epoch (stochastic policy unless the run set
  `deterministic_eval`), mean over `num_eval_envs` full episodes, as Brax's notebook reports it;
- reference: the return of Brax's published training runs (hopper PPO 2500, humanoid
  PPO 6000); "within 15 %" is final >= 0.85 x reference, said of the 95 % CI of the final mean
  (Student-t from Brax's `eval/episode_reward_std` over `num_eval_envs` episodes): "yes" / "no"
  where the CI is above / below 0.85 x reference, "mean within, CI spans" / "mean short, CI
  spans" where it holds it. Other envs/algos have no reference here;
- steady env steps/s: the median of `training/sps` over epochs after the first (the first epoch's
  figure includes compiling the training step, so it is shown apart as `first-epoch steps/s`);
- episode length: Brax's `eval/avg_episode_length` (1000 = no falls);
- forward velocity (AzureLoong): the mean base speed along +x over the eval episodes, from the env's
  `forward_distance` reward component (w_forward * dx per step) divided by w_forward, the episode's
  steps and the control step dt (walking: > 0.3 m/s).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from c2net_jax import storage  # noqa: E402
from c2net_jax.evaluate import stats  # noqa: E402
from c2net_jax.report.markdown import table  # noqa: E402

REFERENCE = {("hopper", "ppo"): 2500.0, ("humanoid", "ppo"): 6000.0}


def within_label(mean: float, ci: list[float] | None, target: float) -> str:
  """A final return against `target` (`stats.versus_target`) in the table's words."""
  side, reaches = stats.versus_target(mean, ci, target)
  words = {"above": "yes", "below": "**no**"}
  return words.get(side) or f"mean {'within' if reaches else 'short'}, CI spans"


def forward_velocity(env_name: str, env_overrides: dict, last: dict) -> float | None:
  """Mean +x base speed (m/s) over the last evaluation, for envs with a `forward_distance` component."""
  total = last.get("eval/episode_forward_distance")
  length = last.get("eval/avg_episode_length")
  if total is None or not length or not env_name.startswith("azureloong"):
    return None
  import envs

  env = envs.make(env_name, **env_overrides)
  return float(total) / (env.config.w_forward * float(length) * env.spec.dt)


def row(run_dir: Path) -> dict:
  run = storage.read_json(run_dir / "run.json")
  config = storage.read_json(run_dir / "config.json")
  metrics = storage.read_jsonl(run_dir / "metrics.jsonl")
  epochs = [m for m in metrics if "training/sps" in m]
  last = metrics[-1]
  env_name, algo = run["env"], run["algo"]
  ref = REFERENCE.get((env_name, algo))
  final = float(run["final_eval_return"])
  brax = config.get("brax") or config.get("brax_kwargs") or {}
  std, n = last.get("eval/episode_reward_std"), brax.get("num_eval_envs")
  ci = None if std is None or not n or n < 2 else list(stats.t_interval(final, std, n))
  steady = [m["training/sps"] for m in epochs[1:]]
  return {
    "run": run_dir.name,
    "env": env_name,
    "algo": algo,
    "preset": run["preset"],
    "seed": run["seed"],
    "device": run.get("device"),
    "jax": run.get("jax"),
    "packages": run.get("packages"),
    "final_step": run["final_step"],
    "final_eval_return": final,
    "reference_return": ref,
    "final_eval_ci": ci,
    "within_15pct": None if ref is None else final >= 0.85 * ref,
    "within_15pct_label": None if ref is None else within_label(final, ci, 0.85 * ref),
    "steady_env_steps_per_s": statistics.median(steady) if steady else None,
    "first_epoch_env_steps_per_s": epochs[0]["training/sps"] if epochs else None,
    "training_walltime_s": last.get("training/walltime"),
    "wall_s": run.get("wall_s"),
    "eval_episode_length": last.get("eval/avg_episode_length"),
    "forward_velocity_m_s": forward_velocity(
      env_name, config["train"].get("env_overrides", {}), last
    ),
    "eval_curve": run.get("eval_curve"),
    "brax_config": config.get("brax"),
  }


def _f(x, spec: str) -> str:
  return "" if x is None else format(x, spec)


def markdown(rows: list[dict]) -> str:
  lines = [
    "# Baseline training runs",
    "",
    "Final eval return: Brax's evaluator at the last epoch (stochastic policy, full episodes). "
    "Reference: the return of Brax's published runs; within 15 % means >= 0.85 x "
    'reference, said of the final mean\'s 95 % CI ("CI spans" where the CI holds 0.85 x reference). '
    "Steady env steps/s: median over the epochs after the first (the first includes "
    "compiling). Written by `experiments/train_table.py`.",
    "",
  ]
  cells = []
  for r in rows:
    within = (
      ""
      if r["within_15pct"] is None
      else r.get("within_15pct_label") or ("yes" if r["within_15pct"] else "**no**")
    )
    cells.append(
      (
        r["env"],
        r["algo"],
        r["preset"],
        r["device"],
        f"{r['final_step']:,}",
        f"{r['final_eval_return']:.1f}",
        _f(r["reference_return"], ".0f"),
        within,
        _f(r["eval_episode_length"], ".0f"),
        _f(r["forward_velocity_m_s"], ".2f"),
        _f(r["steady_env_steps_per_s"], ",.0f"),
        _f(r["first_epoch_env_steps_per_s"], ",.0f"),
        _f(r["training_walltime_s"], ".0f"),
        _f(r["wall_s"], ".0f"),
      )
    )
  lines += table(
    "env | algo | preset | device | env steps | final eval return | reference | within 15 % | "
    "episode length | forward m/s | steady env steps/s | first-epoch env steps/s | training s | wall s",
    cells,
  )
  return "\n".join(lines) + "\n"


def _key(r: dict) -> tuple:
  """A row is replaced only by the same run again (directory name, env, algo, preset and seed)."""
  return (r["run"], r["env"], r["algo"], r["preset"], r["seed"])


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("runs", nargs="+", type=Path, help="finished `c2net train` run directories")
  p.add_argument("--out", type=Path, default=ROOT / "experiments" / "results" / "train")
  args = p.parse_args()
  unfinished = [str(d) for d in args.runs if not (d / "run.json").is_file()]
  if unfinished:
    sys.exit(f"error: not a finished run (no run.json): {', '.join(unfinished)}")
  table = args.out / "train_table.json"
  rows = {_key(r): r for r in (storage.read_json(table)["rows"] if table.is_file() else [])}
  for d in args.runs:
    r = row(d)
    rows[_key(r)] = r
  ordered = sorted(rows.values(), key=lambda r: (r["env"], r["algo"], r["preset"], r["run"]))
  storage.write_json(table, {"rows": ordered})
  storage.write_text(args.out / "train_table.md", markdown(ordered))
  print(markdown(ordered))


if __name__ == "__main__":
  main()
