"""Stage `report`: the markdown of corrected-vs-uncorrected results: a sweep's summary, a pipeline
run's summary.md, a snapshot sweep's table and the placebo controls' section."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Sequence


POLICY_LABELS = {
  "deterministic": "deterministic (the mode of the policy distribution, tanh of the Gaussian mean)",
  "stochastic": "stochastic (actions sampled from the policy distribution; all arms share the noise)",
}


def table(
  header: str | Sequence[str | None], rows: Iterable[Sequence[Any]], align: str = ""
) -> list[str]:
  """A markdown pipe table as lines: the header (its cells, or one string of them separated by
  " | "), its rule and one line a row. `align`: a letter a column, "l" (the default) or "r"
  (right-aligned). A cell None is left blank (`| |`); any other is written between two spaces (an
  empty string as `|  |`)."""
  if isinstance(header, str):
    header = header.split(" | ")
  align = align or "l" * len(header)
  rule = "|" + "|".join("---:" if a == "r" else "---" for a in align) + "|"
  return [table_row(header), rule, *(table_row(r) for r in rows)]


def table_row(cells: Sequence[Any]) -> str:
  """One line of a markdown pipe table (see `table`)."""
  return "|" + "|".join(" " if c is None else f" {c} " for c in cells) + "|"


def summary_markdown(title: str, sweep: dict[str, Any], extra: dict[str, Any] | None = None) -> str:
  """A plain-language markdown summary of a sweep's held-out result."""
  h = sweep["heldout"]["return"]
  chosen = sweep["chosen"]
  arm = sweep["heldout_arm"]
  mode = sweep.get(
    "policy_mode", "deterministic"
  )  # sweeps from before the option evaluated the mode
  lines = [f"# {title}", "", f"Policy evaluated: {POLICY_LABELS.get(mode, mode)}.", ""]
  if chosen["correction_helps_on_validation"]:
    lines.append(
      f"Chosen on validation seeds: lambda = {chosen['lam']:g}, tau = {chosen['tau']:g}."
    )
  else:
    lines.append(
      "On validation seeds no (lambda, tau) beat the uncorrected policy significantly, so lambda = 0 "
      f"(no correction) is chosen. Shown below for reference: the best validation arm "
      f"(lambda = {arm['lam']:g}, tau = {arm['tau']:g}), not chosen."
    )
  sig = h["paired_p"] < 0.05
  direction = "higher" if h["diff_mean"] > 0 else ("lower" if h["diff_mean"] < 0 else "unchanged")
  lines += [
    "",
    f"Held-out seeds ({h['n']} paired episodes): corrected return {h['treated_mean']:.2f} vs "
    f"{h['baseline_mean']:.2f} uncorrected ({h['pct_change']:+.1f} %, {direction}; paired p = {h['paired_p']:.3g}, "
    f"Welch p = {h['welch_p']:.3g}, Cohen's d = {h['cohens_d']:.3f}; 95 % CI of the difference "
    f"[{h['diff_ci'][0]:.2f}, {h['diff_ci'][1]:.2f}]). "
    + ("The difference is significant." if sig else "The difference is not significant."),
    "",
  ]
  fr = sweep["heldout"]["fall_rate"]
  rows = [
    ("mean return", f"{h['baseline_mean']:.2f}", f"{h['treated_mean']:.2f}"),
    ("return std", f"{h['baseline_std']:.2f}", f"{h['treated_std']:.2f}"),
    ("fall rate", f"{fr['baseline']:.3f}", f"{fr['treated']:.3f}"),
  ]
  for w, c in sweep["heldout"]["windows"].items():
    rows.append(
      (f"return, first {w} steps", f"{c['baseline_mean']:.2f}", f"{c['treated_mean']:.2f}")
    )
  for name, c in sweep["heldout"]["components"].items():
    rows.append((f"component `{name}`", f"{c['baseline_mean']:.2f}", f"{c['treated_mean']:.2f}"))
  sp = sweep["heldout"].get("state_prediction")
  if sp:  # the causal model's linear SCM scored along each arm's own trajectories (NRMSE: 1 = predicting the mean)
    for part, label in (("nrmse_state", "next state"), ("nrmse_reward", "reward")):
      rows.append(
        (
          f"causal model's {label} NRMSE ({sp['edges']} significant edges)",
          f"{sp['baseline'][part]:.3f}",
          f"{sp['treated'][part]:.3f}",
        )
      )
  lines += table(("metric", "uncorrected", "corrected"), rows)
  lines += [
    "",
    f"Policy entropy change implied by the correction: {sweep['heldout']['policy_entropy_change']:+.3f} nats/step.",
    "",
  ]
  gains = sweep["heldout"]["actions"]["mean_gain"]
  lines.append("Mean action gains: " + ", ".join(f"`{k}` {v:.2f}" for k, v in gains.items()))
  if extra:
    lines += ["", *table((None, None), extra.items())]
  return "\n".join(lines) + "\n"


def pipeline_summary_markdown(summary: dict[str, Any]) -> str:
  """A finished pipeline run's summary.md from its summary.json: the held-out result, the run's
  facts (device, policy, baseline returns, graph, state weights, stage wall times) and, for a run
  with controls, the controls section."""
  c = summary["config"]
  title = f"C2-Net on {c['env']} ({c['algo']}, {c['preset']})"
  final_eval, final = (
    summary.get("baseline_final_eval_return"),
    summary.get("baseline_final_return"),
  )
  fidelity = summary.get("state_weights", {}).get("fidelity")
  extra = {
    "device": summary["device"],
    **({"policy": str(Path(c["policy"]))} if c.get("policy") else {}),
    **(
      {
        "baseline final eval return (training eval: Brax default, stochastic policy)": (
          f"{final_eval:.2f}"
        )
      }
      if final_eval is not None
      else {}
    ),
    **(
      {"baseline deterministic return (run.json final_return)": f"{final:.2f}"}
      if final is not None
      else {}
    ),
    "graph edges": summary["graph_edges"],
    **(
      {
        "state weights": (
          "distilled head, held-out r2_state {r2_state:.3f}, rel. error {rel_error:.3f}"
        ).format(**fidelity)
      }
      if fidelity is not None
      else {}
    ),
    **{
      f"wall time, {k}": f"{v:.1f} s" for k, v in summary["stage_wall_s"].items() if v is not None
    },
  }
  text = summary_markdown(title, summary, extra)
  if "controls" in summary:
    text += "\n" + controls_markdown(summary)
  return text


def sweep_markdown(title: str, result: dict[str, Any]) -> str:
  """summary.md of a sweep (`c2net sweep`): its held-out result and, when it ran placebo controls,
  their section."""
  text = summary_markdown(title, result)
  if "controls" in result:
    text += "\n" + controls_markdown(result)
  return text


def snapshot_sweep_markdown(title: str, result: dict[str, Any]) -> str:
  """summary.md of a sweep over snapshots (`c2net sweep --snapshots`): the table and each
  snapshot's summary, then each snapshot's controls section when it ran placebo controls."""
  text = snapshots_markdown(title, result)
  for s in result["snapshots"]:
    if "controls" in s:
      text += "\n" + controls_markdown(s, f"Placebo controls, snapshot {s['label']}")
  return text


def choice_cells(chosen: dict[str, Any], arm: dict[str, Any]) -> tuple[str, str]:
  """Table cells of a sweep's choice and reported arm: '(0.5, 2)' or 'lambda = 0 (no gain)', and the arm
  with ' not chosen' when it is the best corrected arm shown in place of a lambda = 0 choice."""
  cell = (
    f"({chosen['lam']:g}, {chosen['tau']:g})"
    if chosen["correction_helps_on_validation"]
    else "lambda = 0 (no gain)"
  )
  return cell, f"({arm['lam']:g}, {arm['tau']:g})" + ("" if arm["is_chosen"] else " not chosen")


def snapshots_markdown(title: str, result: dict[str, Any]) -> str:
  """A snapshot sweep (`sweep.sweep_snapshots`): one table row per policy, then each one's summary."""
  mode = result.get("policy_mode", "deterministic")
  lines = [
    f"# {title}",
    "",
    f"Policy evaluated: {POLICY_LABELS.get(mode, mode)}.",
    "",
    "Every snapshot's (lambda, tau) was chosen on its own validation seeds and is reported on held-out seeds. "
    "`lambda = 0 (no gain)`: no setting beat the uncorrected snapshot there (paired p < 0.05); the row then "
    "shows its best corrected arm, not chosen.",
    "",
  ]
  rows = []
  for s in result["snapshots"]:
    h, fr = s["heldout"]["return"], s["heldout"]["fall_rate"]
    chosen, arm = choice_cells(s["chosen"], s["heldout_arm"])
    rows.append(
      (
        s["label"],
        s.get("step", ""),
        chosen,
        arm,
        h["n"],
        f"{h['baseline_mean']:.2f}",
        f"{h['treated_mean']:.2f}",
        f"{h['pct_change']:+.1f} %",
        f"[{h['diff_ci'][0]:.2f}, {h['diff_ci'][1]:.2f}]",
        f"{h['paired_p']:.3g}",
        f"{fr['baseline']:.3f} / {fr['treated']:.3f}",
      )
    )
  lines += table(
    (
      "snapshot",
      "step",
      "chosen (lambda, tau)",
      "reported arm",
      "episodes",
      "uncorrected",
      "corrected",
      "change",
      "95 % CI of diff",
      "paired p",
      "falls unc. / corr.",
    ),
    rows,
  )
  for s in result["snapshots"]:
    section = summary_markdown(
      f"Snapshot {s['label']}" + (f" (step {s['step']})" if "step" in s else ""), s
    )
    lines += ["", "#" + section]  # its title one level down
  return "\n".join(lines) + "\n"


def controls_markdown(sweep: dict[str, Any], title: str = "Placebo controls") -> str:
  """The controls section of a summary of `sweep` (as `as_sweep_result` returns it, or one snapshot
  of `sweep_snapshots_with_controls`): one row per weighting, a line per control left out or
  redrawn, then the verdict sentence."""
  lines = [
    f"## {title}",
    "",
    "Each weighting chose its own (lambda, tau) on validation seeds and is reported on held-out seeds, paired "
    "with the uncorrected arm and with the causal arm (same initial states and policy noise; within-policy "
    "95 % CIs).",
    "",
  ]
  result = sweep["controls"]
  weightings = [("causal", sweep, None)] + [
    (k, v, result["causal_vs_control"][k]) for k, v in result["controls"].items()
  ]
  rows = []
  for label, r, vs in weightings:
    h = r["heldout"]["return"]
    chosen, arm = choice_cells(r["chosen"], r["heldout_arm"])
    gap = (
      ""
      if vs is None
      else f"{vs['diff_mean']:+.2f} [{vs['diff_ci'][0]:.2f}, {vs['diff_ci'][1]:.2f}]"
    )
    ci = f"[{h['diff_ci'][0]:.2f}, {h['diff_ci'][1]:.2f}]"
    rows.append((label, chosen, arm, f"{h['pct_change']:+.1f} %", ci, gap))
  for label, why in result.get("excluded", {}).items():
    rows.append((label, f"excluded: {why}", None, None, None, None))
  header = ("weighting", "chosen", "reported arm", "held-out change")
  lines += table((*header, "95 % CI of diff vs uncorrected", "causal minus this"), rows)
  notes = [f"- {label}: {note}" for label, note in result.get("notes", {}).items()]
  lines += ["", *notes, *([""] if notes else []), result["verdict"]["sentence"]]
  return "\n".join(lines) + "\n"
