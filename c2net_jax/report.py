"""Stage `report`: plots and markdown of corrected-vs-uncorrected results (matplotlib, Agg backend)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from c2net_jax import storage  # noqa: E402
from c2net_jax.graph import CausalGraph  # noqa: E402


def _save(fig, path: str | Path) -> Path:
  buf = io.BytesIO()
  fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
  plt.close(fig)
  return storage.atomic_write_bytes(path, buf.getvalue())


def plot_reward_curves(sweep: dict[str, Any], path: str | Path, title: str = "") -> Path:
  """Per-step mean reward (over envs) with a 95% band, uncorrected vs the reported corrected arm."""
  mean = np.asarray(sweep["curves"]["curve_reward_mean"], float)  # JSON keeps nan/inf as strings
  std = np.asarray(sweep["curves"]["curve_reward_std"], float)
  n = sweep["heldout"]["return"]["n"]
  fig, ax = plt.subplots(figsize=(7, 3.5))
  arm = sweep["heldout_arm"]
  for k, label in enumerate(
    ("uncorrected", f"corrected (lambda={arm['lam']:g}, tau={arm['tau']:g})")
  ):
    t = np.arange(mean.shape[1])
    half = 1.96 * std[k] / np.sqrt(n)
    ax.plot(t, mean[k], label=label)
    ax.fill_between(t, mean[k] - half, mean[k] + half, alpha=0.25)
  ax.set_xlabel("step")
  ax.set_ylabel("reward per step (fallen envs count 0)")
  ax.set_title(title or "reward over time, held-out seeds")
  ax.legend()
  return _save(fig, path)


def plot_bars(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
  """Raw-vs-corrected mean return with 95% CIs, one pair of bars per (env, algo) row."""
  fig, ax = plt.subplots(figsize=(max(4, 1.6 * len(rows)), 3.5))
  x = np.arange(len(rows))
  for off, key, label in ((-0.2, "baseline", "uncorrected"), (0.2, "treated", "corrected")):
    means = [r["return"][f"{key}_mean"] for r in rows]
    cis = np.asarray([r["return"][f"{key}_ci"] for r in rows], float)
    err = np.abs(cis.T - np.asarray(means)[None])
    ax.bar(x + off, means, width=0.4, yerr=err, capsize=3, label=label)
  ax.set_xticks(x, [r["label"] for r in rows])
  ax.set_ylabel("episode return")
  ax.legend()
  return _save(fig, path)


def plot_heatmap(
  grid: Sequence[dict[str, Any]], path: str | Path, key: str = "val_pct_change"
) -> Path:
  """% change of validation return over the lambda x tau grid (arm 0, lambda = 0, is the reference)."""
  cells = [g for g in grid if g["lam"] > 0]
  lams = sorted({g["lam"] for g in cells})
  taus = sorted({g["tau"] for g in cells})
  z = np.full((len(lams), len(taus)), np.nan)
  for g in cells:
    z[lams.index(g["lam"]), taus.index(g["tau"])] = g[key]
  fig, ax = plt.subplots(figsize=(1.2 * len(taus) + 2, 0.8 * len(lams) + 1.5))
  lim = np.nanmax(np.abs(z)) or 1.0
  im = ax.imshow(z, cmap="RdBu", vmin=-lim, vmax=lim, aspect="auto")
  for i in range(len(lams)):
    for j in range(len(taus)):
      ax.text(j, i, f"{z[i, j]:+.1f}%", ha="center", va="center", fontsize=8)
  ax.set_xticks(range(len(taus)), [f"{t:g}" for t in taus])
  ax.set_yticks(range(len(lams)), [f"{lam:g}" for lam in lams])
  ax.set_xlabel("tau")
  ax.set_ylabel("lambda")
  ax.set_title("return change vs lambda = 0 (validation seeds)")
  fig.colorbar(im, ax=ax)
  return _save(fig, path)


def plot_forward(sweep: dict[str, Any], path: str | Path, dt: float = 1.0) -> Path:
  """Cumulative forward (or progress) reward over time, mean over envs."""
  fwd = np.asarray(sweep["curves"]["curve_forward"], float)
  fig, ax = plt.subplots(figsize=(7, 3.5))
  t = np.arange(fwd.shape[1]) * dt
  ax.plot(t, fwd[0], label="uncorrected")
  ax.plot(t, fwd[1], label="corrected")
  ax.set_xlabel("time (s)" if dt != 1.0 else "step")
  ax.set_ylabel("cumulative forward reward")
  ax.legend()
  return _save(fig, path)


def plot_fall_hist(sweep: dict[str, Any], path: str | Path, num_steps: int) -> Path:
  """Histogram of the step at which episodes terminated early (falls)."""
  fig, ax = plt.subplots(figsize=(6, 3.2))
  bins = np.linspace(0, num_steps, 21)
  for key, label in (("baseline", "uncorrected"), ("treated", "corrected")):
    ax.hist(
      sweep["fall_steps"][key],
      bins=bins,
      alpha=0.55,
      label=f"{label} ({len(sweep['fall_steps'][key])} falls)",
    )
  ax.set_xlabel("fall step")
  ax.set_ylabel("episodes")
  ax.legend()
  return _save(fig, path)


POLICY_LABELS = {
  "deterministic": "deterministic (the mode of the policy distribution, tanh of the Gaussian mean)",
  "stochastic": "stochastic (actions sampled from the policy distribution; all arms share the noise)",
}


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
  lines += [
    "| metric | uncorrected | corrected |",
    "|---|---|---|",
    f"| mean return | {h['baseline_mean']:.2f} | {h['treated_mean']:.2f} |",
    f"| return std | {h['baseline_std']:.2f} | {h['treated_std']:.2f} |",
    f"| fall rate | {fr['baseline']:.3f} | {fr['treated']:.3f} |",
  ]
  for w, c in sweep["heldout"]["windows"].items():
    lines.append(
      f"| return, first {w} steps | {c['baseline_mean']:.2f} | {c['treated_mean']:.2f} |"
    )
  for name, c in sweep["heldout"]["components"].items():
    lines.append(f"| component `{name}` | {c['baseline_mean']:.2f} | {c['treated_mean']:.2f} |")
  sp = sweep["heldout"].get("state_prediction")
  if sp:  # the causal model's linear SCM scored along each arm's own trajectories (NRMSE: 1 = predicting the mean)
    for part, label in (("nrmse_state", "next state"), ("nrmse_reward", "reward")):
      lines.append(
        f"| causal model's {label} NRMSE ({sp['edges']} significant edges) | {sp['baseline'][part]:.3f} | "
        f"{sp['treated'][part]:.3f} |"
      )
  lines += [
    "",
    f"Policy entropy change implied by the correction: {sweep['heldout']['policy_entropy_change']:+.3f} nats/step.",
    "",
  ]
  gains = sweep["heldout"]["actions"]["mean_gain"]
  lines.append("Mean action gains: " + ", ".join(f"`{k}` {v:.2f}" for k, v in gains.items()))
  if extra:
    lines += ["", "| | |", "|---|---|"] + [f"| {k} | {v} |" for k, v in extra.items()]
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
    from c2net_jax.evaluate import controls

    text += "\n" + controls.markdown(summary)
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
    "| snapshot | step | chosen (lambda, tau) | reported arm | episodes | uncorrected | corrected | change | "
    "95 % CI of diff | paired p | falls unc. / corr. |",
    "|---|---|---|---|---|---|---|---|---|---|---|",
  ]
  for s in result["snapshots"]:
    h, fr = s["heldout"]["return"], s["heldout"]["fall_rate"]
    chosen, arm = choice_cells(s["chosen"], s["heldout_arm"])
    lines.append(
      f"| {s['label']} | {s.get('step', '')} | {chosen} | {arm} | {h['n']} | {h['baseline_mean']:.2f} | "
      f"{h['treated_mean']:.2f} | {h['pct_change']:+.1f} % | [{h['diff_ci'][0]:.2f}, {h['diff_ci'][1]:.2f}] | "
      f"{h['paired_p']:.3g} | {fr['baseline']:.3f} / {fr['treated']:.3f} |"
    )
  for s in result["snapshots"]:
    section = summary_markdown(
      f"Snapshot {s['label']}" + (f" (step {s['step']})" if "step" in s else ""), s
    )
    lines += ["", "#" + section]  # its title one level down
  return "\n".join(lines) + "\n"


def draw_graph(
  graph: CausalGraph, path_png: str | Path, max_edges: int = 150, title: str | None = None
) -> Path:
  """A bipartite drawing (inputs left, outputs right) of the strongest `max_edges` kept edges.

  States are blue, actions orange, rewards green; line width and opacity follow the score. Only
  variables touched by a drawn edge are shown, so humanoid-sized graphs stay legible. Uses
  matplotlib's Agg backend (no display, no graphviz binary) and writes atomically.
  """
  edges = graph.edges()[:max_edges]
  ins = sorted({graph.input_names.index(e[0]) for e in edges})
  outs = sorted({graph.output_names.index(e[1]) for e in edges})
  rows = max(len(ins), len(outs), 1)
  fig, ax = plt.subplots(figsize=(9, max(3.0, 0.28 * rows + 1.2)))
  y_in = {j: 1 - (k + 0.5) / max(len(ins), 1) for k, j in enumerate(ins)}
  y_out = {i: 1 - (k + 0.5) / max(len(outs), 1) for k, i in enumerate(outs)}
  for src, dst, s, _ in edges:
    j, i = graph.input_names.index(src), graph.output_names.index(dst)
    ax.plot(
      [0.3, 0.7],
      [y_in[j], y_out[i]],
      color="0.25",
      lw=0.4 + 2.6 * s,
      alpha=0.25 + 0.65 * s,
      solid_capstyle="round",
      zorder=1,
    )
  font = 8 if rows < 40 else 6
  for j, y in y_in.items():
    color = "#9ecae1" if j < graph.n_state else "#fdae6b"
    ax.scatter([0.3], [y], s=40, color=color, edgecolors="k", linewidths=0.5, zorder=2)
    ax.text(0.28, y, graph.input_names[j], ha="right", va="center", fontsize=font)
  for i, y in y_out.items():
    color = "#9ecae1" if i < graph.n_state else "#a1d99b"
    ax.scatter([0.7], [y], s=40, marker="s", color=color, edgecolors="k", linewidths=0.5, zorder=2)
    ax.text(0.72, y, graph.output_names[i], ha="left", va="center", fontsize=font)
  shown = (
    f"{len(edges)} of {graph.num_edges} edges"
    if graph.num_edges > len(edges)
    else f"{graph.num_edges} edges"
  )
  meta = graph.meta
  ax.set_title(
    title
    or f"{meta.get('env', 'causal graph')}: {meta.get('test', '')} "
    f"(alpha={meta.get('alpha', '')}, threshold={meta.get('threshold', '')}), {shown}",
    fontsize=10,
    pad=18,
  )
  for x, label in ((0.3, "inputs  s_t, a_t"), (0.7, "outputs  s_t+1, r_t")):
    ax.annotate(
      label,
      xy=(x, 1.0),
      xycoords="axes fraction",
      xytext=(0, 6),
      textcoords="offset points",
      ha="center",
      fontsize=9,
    )
  ax.set_xlim(0, 1)
  ax.set_ylim(-0.02, 1.02)
  ax.axis("off")
  if not edges:
    ax.text(0.5, 0.5, "no edges kept", ha="center", va="center")
  buf = io.BytesIO()
  fig.savefig(buf, format="png", dpi=min(110, 2400 / fig.get_figheight()), bbox_inches="tight")
  plt.close(fig)
  return storage.atomic_write_bytes(path_png, buf.getvalue())
