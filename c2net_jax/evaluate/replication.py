"""Does a result replicate? Across training seeds (the seed is the unit of replication: each seed
trains its own policy and collects, discovers and fits with it) and against the paper's figures.

- `seed_row`: one seed's figures from its sweep with placebo controls; `summarize`: the across-seed
  figures of several, with the verdict sentence ("attributable to the causal weights" only when the
  change's CI over seeds is above zero and the causal arm beats every control with a CI over seeds
  above zero); `across`: a mean with its Student-t CI over seeds (`stats.mean_ci`; none under two).
- `heldout_result`: a sweep's choice and held-out result, as tables read it from a summary.json or
  a sweep.json;
- `verdict`, `verdict_words`: a reported arm's category against the paper's improvement (`PAPER`);
  `controls_verdict`: whether a pipeline run's gain beats its placebo controls, from its own sweep
  or from a separate sweep with controls kept in RUN/controls/.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from c2net_jax.evaluate import stats

# The paper's reported improvements of the corrected policy's return (%).
PAPER = {
  ("hopper", "ppo"): 14.6,
  ("hopper", "sac"): 20.2,
  ("walker2d", "ppo"): 18.5,
  ("walker2d", "sac"): 44.9,
  ("humanoid", "ppo"): 22.3,
  ("humanoid", "sac"): 9.92,
  # its Isaac Gym experiment, which azureloong_forward stands in for
  ("azureloong_forward", "ppo"): 3.6,
}
# The order tables list envs in.
ENV_ORDER = {"hopper": 0, "walker2d": 1, "humanoid": 2}

COLLAPSED = 0.25  # a seed whose uncorrected return is below this fraction (a quarter) of the median


def seed_row(
  seed: int,
  sweep: dict,
  device: str,
  train_device: str | None = None,
  stage_s: dict[str, float] | None = None,
) -> dict:
  """One seed's figures from its sweep stage's sweep.json (a sweep run with controls), the device
  its pipeline ran on (summary.json's) and, where another, the one its policy was trained on
  (trained policies differ between machines). `stage_s`: summary.json's wall seconds per stage (a
  stage resumed after a kill records its last process only; `sweep_resumed` says so of the sweep)."""
  from c2net_jax.evaluate.controls import screen

  sweep = screen(sweep)
  chosen, h = sweep["chosen"], sweep["heldout"]["return"]
  helps = bool(chosen["correction_helps_on_validation"])
  part = sweep["controls"]
  versus = part["causal_vs_control"]
  arm = sweep["heldout_arm"]
  grid = next(g for g in sweep["grid"][1:] if (g["lam"], g["tau"]) == (arm["lam"], arm["tau"]))
  return {
    "seed": seed,
    "device": device,
    **({"train_device": train_device} if train_device and train_device != device else {}),
    "chosen": [chosen["lam"], chosen["tau"]],
    "chosen_on_validation": helps,
    "baseline_return": h["baseline_mean"],
    # lambda = 0 chosen: the corrected policy is the uncorrected one, so the change is 0.
    "chosen_change": h["diff_mean"] if helps else 0.0,
    "chosen_pct": h["pct_change"] if helps else 0.0,
    "helped": helps and h["diff_ci"][0] > 0,
    "reported_arm": [sweep["heldout_arm"]["lam"], sweep["heldout_arm"]["tau"]],
    "reported_change": h["diff_mean"],
    "reported_ci": h["diff_ci"],
    "episodes": h["n"],
    "reported_validation": {"pct_change": grid["val_pct_change"], "paired_p": grid["val_paired_p"]},
    "fall_rate": sweep["heldout"]["fall_rate"],
    "causal_minus_control": {c: v["diff_mean"] for c, v in versus.items()},
    "causal_minus_control_ci": {c: list(v["diff_ci"]) for c, v in versus.items()},
    "controls_chosen": {
      c: [r["chosen"]["lam"], r["chosen"]["tau"]]
      for c, r in part["controls"].items()
      if r["chosen"]["correction_helps_on_validation"]
    },
    "excluded_controls": part.get("excluded", {}),
    "within_seed_verdict": part["verdict"]["sentence"],
    **(
      {}
      if stage_s is None
      else {"stage_s": {k: float(v) for k, v in stage_s.items()}, "sweep_resumed": _resumed(sweep)}
    ),
  }


def _resumed(sweep: dict) -> bool:
  """Whether the sweep reused arm groups an earlier, killed process had finished."""
  timing = sweep.get("timing") or {}
  return any(isinstance(t, dict) and t.get("arms_reused") for t in timing.values())


def across(values: list[float]) -> dict:
  x = np.asarray(values, np.float64)
  lo, hi = stats.mean_ci(x)
  return {"mean": float(x.mean()), "ci": [lo, hi], "n": int(x.size)}


POWER = 0.8  # the minimum detectable effect's power (two-sided, 5 %)


def detectable(values: list[float]) -> float | None:
  """The smallest mean a seed-level t-test over this many seeds with this spread detects with
  `POWER` (two-sided 5 %): (t_0.975 + t_POWER) x the standard error; None under two seeds."""
  from scipy import stats as st

  x = np.asarray(values, np.float64)
  if x.size < 2 or not x.std() > 0:  # no spread (e.g. every seed chose lambda = 0): none to scale
    return None
  se = float(x.std(ddof=1)) / np.sqrt(x.size)
  return float((st.t.ppf(0.975, x.size - 1) + st.t.ppf(POWER, x.size - 1)) * se)


def paper_place(paper_pct: float | None, ci: list[float]) -> str | None:
  """Where the paper's figure lies against the CI over seeds of the change in %."""
  if paper_pct is None or not all(np.isfinite(ci)):
    return None
  return "below" if paper_pct < ci[0] else "above" if paper_pct > ci[1] else "inside"


def control_slots(rows: list[dict]) -> list[dict[str, float]]:
  """Each row's causal-minus-control figures keyed so that the seeds line up. Where the action
  dimension is too large for every permutation of W's rows, each seed samples its own, so the
  permuted controls of different seeds differ: they are then matched by their order,
  `permuted-sample-<k>` (each an independent random permutation per seed); every other control, and
  the permutations of a small action space (the same on every seed), by name."""
  perms = [[c for c in r["causal_minus_control"] if c.startswith("permuted-")] for r in rows]
  if all(p == perms[0] for p in perms):
    return [r["causal_minus_control"] for r in rows]
  out = []
  for r, p in zip(rows, perms):
    slot = {c: f"permuted-sample-{k}" for k, c in enumerate(p)}
    out.append({slot.get(c, c): v for c, v in r["causal_minus_control"].items()})
  return out


def collapsed(rows: list[dict]) -> list[int]:
  """The seeds whose uncorrected return is below `COLLAPSED` x the median over `rows` (none where a
  row does not record its return)."""
  if not rows or any("baseline_return" not in r for r in rows):
    return []
  median = float(np.median([r["baseline_return"] for r in rows]))
  return [r["seed"] for r in rows if r["baseline_return"] < COLLAPSED * median]


def summarize(rows: list[dict], stopped: list[dict] = (), paper_pct: float | None = None) -> dict:
  """The across-seed figures and the verdict sentence; `stopped` seeds count among the seeds tried
  (the fractions chosen and helped), not in the change or the controls. Each control is compared
  over the seeds where it ran (a control left out as inert on a seed is not in that seed's row); one
  that ran on a single seed has no CI, so it is not beaten. With the paper's figure (`paper_pct`),
  where it lies against the CI of the change in %; `mde_pct`: the minimum detectable effect in %."""
  change = across([r["chosen_change"] for r in rows])
  pct = across([r["chosen_pct"] for r in rows])
  diffs = control_slots(rows)
  names = sorted(set.union(*(set(d) for d in diffs))) if diffs else []
  versus = {c: across([d[c] for d in diffs if c in d]) for c in names}
  n = len(rows)
  tried = n + len(stopped)
  if n < 2:
    sentence = "One seed only: no spread across seeds, no verdict."
  elif not names:
    sentence = "No controls were run."
  else:
    strongest = min(versus, key=lambda c: versus[c]["mean"])
    gap = versus[strongest]
    beaten = [c for c in names if versus[c]["ci"][0] > 0]
    if change["ci"][0] > 0 and len(beaten) == len(names):
      sentence = (
        f"Attributable to the causal weights: across {n} training seeds the change is above zero and "
        f"the causal arm beats every one of {len(names)} controls (strongest: {strongest}, causal "
        f"minus control {gap['mean']:+.2f} [{ci_text(gap['ci'])}])."
      )
    else:
      parts = []
      if change["ci"][0] <= 0:
        parts.append(
          f"the mean change over {n} training seeds, {change['mean']:+.2f} "
          f"[{ci_text(change['ci'])}], is not above zero"
        )
      matched = [c for c in names if c not in beaten]
      if matched:
        parts.append(
          f"{len(matched)} of {len(names)} controls are not beaten across seeds (strongest: "
          f"{strongest}, causal minus control {gap['mean']:+.2f} [{ci_text(gap['ci'])}])"
        )
      sentence = "Not attributable to the causal weights: " + "; ".join(parts) + "."
  if stopped:
    reasons = "; ".join(f"seed {r['seed']}: {_short(r['error'])}" for r in stopped)
    sentence += (
      f" {len(stopped)} of {count_text(tried, 'seed')} stopped before the sweep ({reasons})."
    )
  failed = collapsed(rows)
  if failed:
    median = float(np.median([r["baseline_return"] for r in rows]))
    returns = ", ".join(f"{r['baseline_return']:.1f}" for r in rows if r["seed"] in failed)
    sentence += (
      f" {seeds_text(failed).capitalize()} {collapsed_text(failed)} (uncorrected return {returns}, below a "
      f"quarter of the median over the seeds, {median:.1f})."
    )
  return {
    "seeds": [r["seed"] for r in rows],
    "stopped": [r["seed"] for r in stopped],
    "collapsed": failed,
    "change": change,
    "pct_change": pct,
    "fraction_helped": sum(r["helped"] for r in rows) / tried,
    "fraction_chosen": sum(r["chosen_on_validation"] for r in rows) / tried,
    "causal_minus_control": versus,
    "mde_pct": detectable([r["chosen_pct"] for r in rows]),
    "power": POWER,
    "paper_pct": paper_pct,
    "paper_vs_ci": paper_place(paper_pct, pct["ci"]),
    "sentence": sentence,
  }


def seeds_text(seeds: list[int]) -> str:
  """'seed 2', 'seeds 1 and 2', 'seeds 0, 1 and 3'."""
  if len(seeds) == 1:
    return f"seed {seeds[0]}"
  return "seeds " + ", ".join(map(str, seeds[:-1])) + f" and {seeds[-1]}"


def count_text(n: int, noun: str) -> str:
  """'1 seed', '3 seeds'."""
  return f"{n} {noun}{'' if n == 1 else 's'}"


def _short(error: str) -> str:
  """An error's first clause (the CLI's messages go on with details in parentheses or after ':')."""
  return error.split(" (")[0].split(": ")[0]


def ci_text(ci: list[float], spec: str = ".2f") -> str:
  """A CI as 'lo, hi', or 'n/a' where there is none (one seed: NaN, "nan" once in JSON)."""
  lo, hi = (float("nan") if v is None else float(v) for v in ci)
  return f"{lo:{spec}}, {hi:{spec}}" if np.isfinite(lo) and np.isfinite(hi) else "n/a"


def collapsed_text(seeds: list[int]) -> str:
  return "is a collapsed policy" if len(seeds) == 1 else "are collapsed policies"


def heldout_result(result: dict, paper_pct: float | None = None) -> dict:
  """A sweep's choice and held-out result, from a summary.json or a sweep.json: the chosen setting,
  the reported arm, its return statistics and fall rates, and its verdict against the paper's
  improvement `paper_pct`."""
  return {
    "chosen": result["chosen"],
    "heldout_arm": result["heldout_arm"],
    "heldout": result["heldout"]["return"],
    "fall_rate": result["heldout"]["fall_rate"],
    "verdict": verdict(result, paper_pct),
    "verdict_words": verdict_words(result, paper_pct),
  }


def verdict(summary: dict, paper_pct: float | None) -> str:
  """The rule's category of the reported arm (see the module docstring)."""
  lo, hi = summary["heldout"]["return"]["diff_ci"]
  if not summary["chosen"]["correction_helps_on_validation"]:
    return "not deployed"
  if lo > 0:
    pct = summary["heldout"]["return"]["pct_change"]
    return "confirmed" if paper_pct is None or pct >= paper_pct / 2 else "direction only"
  return "reversed" if hi < 0 else "not confirmed"


def verdict_words(summary: dict, paper_pct: float | None) -> str:
  """What happened, in the tables' words: the category of a chosen setting, or that none was chosen."""
  h = summary["heldout"]["return"]
  category = verdict(summary, paper_pct)
  if category == "not deployed":
    return f"no setting chosen (lambda = 0); best validation arm {h['pct_change']:+.1f} % held out"
  if category == "reversed":
    return "reversed (the chosen setting loses held out)"
  if category == "not confirmed":
    return "not confirmed (the chosen setting's held-out CI spans 0)"
  return category


def controls_verdict(pipeline_dir: str | Path, summary: dict) -> dict | None:
  """The placebo controls' verdict: the pipeline's own (`--controls`), or that of a separate
  `c2net sweep --controls` on the same policy and NCM written to PIPELINE_DIR/controls/ (its episodes
  and the causal arm's result in that call are recorded beside the verdict)."""
  from c2net_jax import storage
  from c2net_jax.evaluate.controls import screen

  if summary.get("controls"):
    part = screen(summary)["controls"]
    return {
      **part["verdict"],
      "episodes": summary["heldout"]["return"]["n"],
      "excluded": part.get("excluded", {}),
    }
  path = Path(pipeline_dir) / "controls" / "sweep.json"
  if not path.is_file():
    return None
  sweep = screen(storage.read_json(path))
  h = sweep["heldout"]["return"]
  return {
    **sweep["controls"]["verdict"],
    "excluded": sweep["controls"].get("excluded", {}),
    "episodes": h["n"],
    "causal_pct_change": h["pct_change"],
    "causal_diff_ci": h["diff_ci"],
    "sweep": str(path),
  }
