"""The paper's experiment on trained baselines, as one table: Hopper / Walker2d / Humanoid x PPO / SAC.

Each row is a `c2net pipeline --policy BASELINE_DIR` run on a committed compact baseline
(`experiments/results/baselines/<env>-<algo>-<preset>/`): the baseline's deterministic return against
the quality bar, its return in Gymnasium's own env (hopper, walker2d), the (lambda, tau) chosen on
validation seeds, the held-out change with its 95 % CI, paired p, Cohen's d, fall rates, which reward
components moved, the paper's figure and a verdict. `verdict` is the rule's category:
  not deployed   lambda = 0 was chosen on validation seeds: the method corrects nothing
  confirmed      a (lambda, tau) was chosen, the held-out CI of the change is above 0 and the change is
                 at least half the paper's
  direction only chosen and a held-out CI above 0, but less than half the paper's change
  reversed       chosen, and its held-out CI is below 0 (the deployed correction hurts)
  not confirmed  chosen, and its held-out CI spans 0
and `verdict_words`, which the tables show, says the same in words; where nothing is deployed,
"no setting chosen (lambda = 0); best validation arm -X % held out" (the arm the row reports). The bar column says "meets" / "below" where the baseline's 95 % CI over its
episodes is above / below the bar, and "mean meets, CI spans" / "mean below, CI spans" where the CI
holds it; the Gymnasium return is marked where it is below the bar. Placebo controls are read through
`c2net_jax.evaluate.controls.screen`, so an inert control recorded before that rule is named as left out, not
as the strongest. The CIs are over episodes of one trained policy (within-policy), not over training seeds. Where
`experiments/seed_replication.py` has tabulated several training seeds of a row's baseline (SEEDS_DIR/
<env>-<algo>-<preset>/seeds.json, `--seeds-dir`), a second table gives the mean change across seeds
with its CI over seeds and that script's verdict sentence. Where `experiments/weighting_sweeps.py` has
swept a row's run under the other weightings of W (PIPELINE_DIR/weightings/), a third table gives each
weighting's choice, held-out change and verdict on the same episodes.

    python experiments/paper_table.py runs/pipeline-hopper-ppo-sb3 ... --out experiments/results/paper

Writes OUT/table.json and OUT/README.md; rows already in OUT/table.json are kept unless rerun.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from c2net_jax import storage  # noqa: E402
from c2net_jax.evaluate import stats  # noqa: E402
from c2net_jax.evaluate.replication import (  # noqa: E402
  PAPER,
  ci_text,
  controls_verdict,
  heldout_result,
)
from c2net_jax.report.markdown import choice_cells, table  # noqa: E402

# The quality bar a baseline must reach here (deterministic, >= 64 episodes of 1000 steps), and the
# table's row order.
BAR = {"hopper": 2500.0, "walker2d": 3000.0, "humanoid": 4500.0}
ORDER = [
  ("hopper", "ppo"),
  ("hopper", "sac"),
  ("walker2d", "ppo"),
  ("walker2d", "sac"),
  ("humanoid", "ppo"),
  ("humanoid", "sac"),
]


def preset_budget(env: str, algo: str, preset: str) -> int:
  """The env steps a baseline of that preset trains (a row trained for fewer says so)."""
  from c2net_jax.training.train import TrainConfig

  return TrainConfig(env=env, algo=algo, preset=preset).brax_kwargs()["num_timesteps"]


def bar_label(mean: float, ci: list[float] | None, bar: float) -> str:
  """The baseline against its bar (`stats.versus_target`) in the table's words."""
  side, reaches = stats.versus_target(mean, ci, bar)
  words = {"above": "meets", "below": "below"}
  return words.get(side) or f"mean {'meets' if reaches else 'below'}, CI spans"


def _weightings(pipeline_dir: Path, summary: dict, paper_pct: float | None) -> dict:
  """The pipeline's own weighting and those `experiments/weighting_sweeps.py` swept on the same
  policy, NCM and episodes (PIPELINE_DIR/weightings/<weighting>/sweep.json), in WEIGHTINGS order."""
  from c2net_jax.evaluate.correct import WEIGHTINGS

  own = summary["config"]["eval"]["weighting"]
  found = {}
  for w in WEIGHTINGS:
    path = pipeline_dir / "weightings" / w / "sweep.json"
    if w == own:
      found[w] = heldout_result(summary, paper_pct)
    elif path.is_file():
      found[w] = heldout_result(storage.read_json(path), paper_pct)
  return found


def row(pipeline_dir: Path) -> dict:
  summary = storage.read_json(pipeline_dir / "summary.json")
  policy = summary["config"].get("policy")
  if not policy:
    raise ValueError(
      f"{pipeline_dir} did not correct a committed baseline (run it with --policy DIR)"
    )
  base = storage.read_json(Path(policy) / "baseline.json")
  h = summary["heldout"]
  comps = {
    k: {"baseline": v["baseline_mean"], "treated": v["treated_mean"], "pct_change": v["pct_change"]}
    for k, v in h["components"].items()
  }
  env, algo = base["env"], base["algo"]
  final = base["final_return"]
  return {
    "env": env,
    "algo": algo,
    "preset": base["preset"],
    "baseline_dir": policy,
    "pipeline_dir": str(pipeline_dir),
    "num_timesteps": base["num_timesteps"],
    "preset_num_timesteps": preset_budget(env, algo, base["preset"]),
    "baseline_return": final["return_mean"],
    "baseline_return_std": final["return_std"],
    "baseline_episodes": final["episodes"],
    "baseline_fall_rate": final["fall_rate"],
    "baseline_ci": final.get("return_ci95"),
    "bar": BAR.get(env),
    "meets_bar": BAR.get(env) is not None and final["return_mean"] >= BAR[env],
    "bar_label": bar_label(final["return_mean"], final.get("return_ci95"), BAR[env])
    if env in BAR
    else None,
    "gymnasium_return": (base.get("gymnasium_return") or {}).get("return_mean"),
    **heldout_result(summary, PAPER.get((env, algo))),
    "episodes": h["return"]["n"],
    "num_steps": summary["config"]["eval"]["num_steps"] or 1000,
    "components": comps,
    "paper_pct": PAPER.get((env, algo)),
    "controls": controls_verdict(pipeline_dir, summary),
    "weighting": summary["config"]["eval"]["weighting"],
    "weightings": _weightings(pipeline_dir, summary, PAPER.get((env, algo))),
    "device": summary["device"],
    "packages": summary.get("packages"),
  }


def across_seeds(seeds_dir: Path, env: str, algo: str, preset: str) -> dict | None:
  """`seed_replication.py`'s across-seed summary of this baseline's training seeds, if tabulated."""
  path = seeds_dir / f"{env}-{algo}-{preset}" / "seeds.json"
  if not path.is_file():
    return None
  s = storage.read_json(path)
  failed = s["summary"].get("collapsed", [])
  return {
    **s["summary"],
    "helped_collapsed": sum(r["helped"] for r in s["rows"] if r["seed"] in failed),
    "path": str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path),
  }


def _bar(r: dict) -> str:
  """The row's bar label (rows tabulated before it was recorded: from the mean)."""
  return r.get("bar_label") or ("meets" if r["meets_bar"] else "below")


def _words(v: dict) -> str:
  """A row's or weighting's verdict words (rows tabulated before they were recorded: the category)."""
  return v.get("verdict_words") or v["verdict"]


def _controls(v: dict | None) -> str:
  return "not run" if not v else ("yes" if v["attributable"] else "no")


def _key(r: dict) -> tuple[str, str, str]:
  """A row's identity: one row per committed baseline (env, algo, preset)."""
  return r["env"], r["algo"], r["preset"]


def _name(r: dict) -> str:
  return "/".join(_key(r))


def _order(r: dict) -> tuple:
  """ORDER's rows first, then other envs by name; within an (env, algo), presets by name."""
  pair = (r["env"], r["algo"])
  return (ORDER.index(pair) if pair in ORDER else len(ORDER), *_key(r))


def _pct(x: float | None) -> str:
  return "-" if x is None else f"{x:+.1f} %"


def markdown(rows: list[dict]) -> str:
  lines = [
    "# C2-Net on trained baselines (Brax-MJX versions of the Gym-v4 tasks)",
    "",
    "Each row corrects one committed baseline (`experiments/results/baselines/<env>-<algo>-<preset>/`) with "
    "`c2net pipeline --policy DIR --preset PRESET`, the row's preset: collect 20k transitions, discover the "
    "graph (Fisher-z), fit the GNN-NCM, sweep lambda x tau (`sb3`: 7 arms; `paper`: 10 arms) on validation "
    "seeds and report the chosen arm on held-out seeds, paired episodes of 1000 steps (the episodes column). "
    "Regenerate with `python experiments/paper_table.py PIPELINE_DIR... --out experiments/results/paper`.",
    "",
    "Returns are deterministic (the mode of the policy). The CI and p-value are over episodes of one trained "
    "policy (within-policy; reset noise 0.005 makes those episodes alike), not over training seeds. "
    "Bar: *meets* / *below* where the baseline's 95 % CI over its episodes is above / below the bar, *mean "
    "meets, CI spans* / *mean below, CI spans* where the CI holds the bar. Verdict: where lambda = 0 was "
    "chosen no correction is deployed, and the verdict says so with the best validation arm's held-out "
    "change; where a setting was chosen, *confirmed* when its held-out CI is above 0 and the change is at "
    "least half the paper's, *direction only* when the CI is above 0 but the change less than half the "
    "paper's, *reversed* when the CI is below 0, *not confirmed* when it spans 0.",
    "",
  ]
  cells = []
  for r in rows:
    h, fr = r["heldout"], r["fall_rate"]
    chosen, arm = choice_cells(r["chosen"], r["heldout_arm"])
    bar = f"{r['baseline_return']:.0f}" + (f" ({_bar(r)} {r['bar']:.0f})" if r["bar"] else "")
    gym = (
      "-"
      if r["gymnasium_return"] is None
      else f"{r['gymnasium_return']:.0f}"
      + (" (below the bar)" if r["bar"] and r["gymnasium_return"] < r["bar"] else "")
    )
    cells.append(
      (
        r["env"],
        r["algo"],
        r["preset"],
        bar,
        gym,
        chosen,
        arm,
        r["episodes"],
        f"{h['baseline_mean']:.1f} -> {h['treated_mean']:.1f}",
        f"{h['pct_change']:+.1f} % [{h['diff_ci'][0]:.1f}, {h['diff_ci'][1]:.1f}]",
        f"{h['paired_p']:.2g}",
        f"{h['cohens_d']:.2f}",
        f"{fr['baseline']:.2f} / {fr['treated']:.2f}",
        _pct(r["paper_pct"]),
        _words(r),
        _controls(r.get("controls")),
      )
    )
  lines += table(
    (
      "env",
      "algo",
      "preset",
      "baseline return (bar)",
      "Gymnasium return",
      "chosen (lambda, tau)",
      "reported arm",
      "episodes",
      "uncorrected -> corrected",
      "change [95 % CI of diff]",
      "paired p",
      "d",
      "falls unc. / corr.",
      "paper",
      "verdict",
      "beats every placebo control",
    ),
    cells,
  )
  short = [r for r in rows if r["num_timesteps"] < r.get("preset_num_timesteps", 0)]
  if short:
    lines += [""] + [
      f"- {_name(r)}: trained {r['num_timesteps']:,} env steps, fewer than the "
      f"`{r['preset']}` preset's {r['preset_num_timesteps']:,}."
      for r in short
    ]
  missing = [f"{e}/{a}" for e, a in ORDER if not any((r["env"], r["algo"]) == (e, a) for r in rows)]
  if missing:
    lines += ["", "Not yet run: " + ", ".join(missing) + "."]
  lines += [
    "",
    "## Placebo controls",
    "",
    "Permuted W, -W, random W with W's spread and, where the transitions were given, weights from a "
    "least-squares regression on W's graph and from an NCM fitted on a random graph of the same edge "
    "counts; each chooses its own setting on validation seeds, in the same compiled call as the causal "
    "arms (`c2net pipeline --controls`, or a separate sweep of the same policy and NCM kept in "
    "PIPELINE_DIR/controls/: `c2net sweep --controls --data`, or `experiments/weighting_sweeps.py "
    "PIPELINE_DIR --controls` with the run's own seeds and grid):",
    "",
  ]
  for r in rows:
    c = r.get("controls")
    if not c:
      lines.append(f"- {_name(r)}: not run.")
      continue
    where = f" ({c['episodes']} paired episodes per arm" + (
      f"; the causal arm gave {c['causal_pct_change']:+.1f} % there)"
      if "causal_pct_change" in c
      else ")"
    )
    lines.append(f"- {_name(r)}{where}: {c['sentence']}")
  weighted = [r for r in rows if len(r.get("weightings", {})) > 1]
  if weighted:
    lines += [
      "",
      "## Weightings",
      "",
      "The same policy, NCM, grid and episodes under each weighting of the causal weights "
      "(`experiments/weighting_sweeps.py`): *effect* c = W m (the paper's reading), *aligned* "
      "sign(a) W m (a dimension is up-weighted only when its action pushes the reward up), *gain* a W m "
      "(the first-order effect of each dimension's log-gain on the predicted return, positive by "
      "construction where the NCM is right). Each chooses its own setting on validation seeds and is "
      "reported on held-out seeds, with the verdict rule above.",
      "",
    ]
    cells = []
    for r in weighted:
      for w, v in r["weightings"].items():
        h, fr = v["heldout"], v["fall_rate"]
        chosen, arm = choice_cells(v["chosen"], v["heldout_arm"])
        own = " (the table's)" if w == r["weighting"] else ""
        change = f"{h['pct_change']:+.1f} % [{h['diff_ci'][0]:.1f}, {h['diff_ci'][1]:.1f}]"
        falls = f"{fr['baseline']:.2f} / {fr['treated']:.2f}"
        cells.append((*_key(r), f"{w}{own}", chosen, arm, change, falls, _words(v)))
    header = ("env", "algo", "preset", "weighting", "chosen (lambda, tau)", "reported arm")
    lines += table((*header, "change [95 % CI of diff]", "falls unc. / corr.", "verdict"), cells)
  seeded = [r for r in rows if r.get("seeds")]
  if seeded:
    lines += [
      "",
      "## Across training seeds",
      "",
      "Each seed's own trained baseline corrected by its own pipeline (collection and NCM with that seed; "
      "`experiments/seed_replication.py`, fewer paired episodes per arm than the table above). The CI is "
      "Student-t over seeds; the change is 0 for a seed where lambda = 0 was chosen.",
      "",
    ]
    cells = []
    for r in seeded:
      v = r["seeds"]
      c, pct = v["change"], v["pct_change"]
      change = f"{c['mean']:+.1f} [{ci_text(c['ci'], '.1f')}] ({pct['mean']:+.1f} %)"
      helped = f"{v['fraction_helped']:.0%}" + (
        f" ({v['helped_collapsed']} of them collapsed)" if v.get("helped_collapsed") else ""
      )
      verdict_seeds = f"{v['sentence']} (`{v['path']}`)"
      cells.append((*_key(r), len(v["seeds"]), change, helped, verdict_seeds))
    header = ("env", "algo", "preset", "seeds", "mean change [95 % CI over seeds]", "seeds helped")
    lines += table((*header, "verdict across seeds"), cells)
  lines += [
    "",
    "## Reward components (held-out, reported arm)",
    "",
  ]
  cells = [
    (
      *_key(r),
      name,
      f"{c['baseline']:.1f}",
      f"{c['treated']:.1f}",
      f"{c['pct_change']:+.1f} %",
    )
    for r in rows
    for name, c in r["components"].items()
  ]
  lines += table(
    ("env", "algo", "preset", "component", "uncorrected", "corrected", "change"), cells
  )
  return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument(
    "pipelines", nargs="+", type=Path, help="`c2net pipeline --policy` output directories"
  )
  parser.add_argument("--out", type=Path, default=ROOT / "experiments" / "results" / "paper")
  parser.add_argument(
    "--seeds-dir",
    type=Path,
    default=ROOT / "experiments" / "results" / "seeds",
    help="where seed_replication.py wrote its tables (<env>-<algo>-<preset>/seeds.json)",
  )
  args = parser.parse_args(argv)
  table = args.out / "table.json"
  rows = {_key(r): r for r in (storage.read_json(table)["rows"] if table.is_file() else [])}
  for d in args.pipelines:
    r = row(d)
    rows[_key(r)] = r
  ordered = sorted(rows.values(), key=_order)
  for r in ordered:
    r["seeds"] = across_seeds(args.seeds_dir, r["env"], r["algo"], r["preset"])
  storage.write_json(table, {"rows": ordered})
  storage.write_text(args.out / "README.md", markdown(ordered))
  print((args.out / "README.md").read_text())
  return 0


if __name__ == "__main__":
  sys.exit(main())
