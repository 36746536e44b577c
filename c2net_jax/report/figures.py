"""Stage `report`: figures of corrected-vs-uncorrected results and of the causal graph (matplotlib,
Agg backend)."""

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
