"""Table 1 of the paper: how good a world model do each NCM's significant edges make?

For every model (GNN-NCM, attention, MLP-scored) fitted on the training split:

1. Significant edges: the model's `edge_weights` (>= 0) are normalised to [0, 1] per output by dividing
   each output's column by its largest candidate-parent weight (so every output with any weight keeps
   its strongest parent, and the cut is relative to it, not to the scale of a model's weights); an
   edge is kept when its normalised weight exceeds `threshold` (0.1).
2. For each output (every next-state variable and reward component) an ordinary least-squares
   regression with intercept is fitted from its kept parents on the training split (no parent: the
   training mean).
3. Held-out RMSE on the test split (`Transitions.split`, by episode). Outputs have very different
   scales (LunarLander's landing reward is +-100, its leg contacts 0/1), so the table reports the
   normalised RMSE (RMSE / training std of that output), averaged over next-state outputs, over reward
   outputs and over all; raw per-output RMSEs are in the JSON.

Two reference rows frame the numbers: the discovered graph with all its edges, and no edges at all
(predict the mean; normalised RMSE ~ 1).
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from c2net_jax import artifact, identity
from c2net_jax.data import Transitions
from c2net_jax.graph import CausalGraph
from c2net_jax.ncm import FittedNCM, NCMConfig, check_compatible, fit_ncm
from c2net_jax.report.markdown import table

SCM_KIND = "linear_scm"
MODEL_LABELS = {"gnn": "GNN-NCM", "attention": "Attention (Yu et al. 2023)", "mlp": "MLP-scored"}


def normalized_edge_weights(edge_weights: np.ndarray, adjacency: np.ndarray) -> np.ndarray:
  """Edge weights scaled to [0, 1] per output (column / its max over candidate parents; 0 off-graph)."""
  w = np.where(np.asarray(adjacency, bool), np.abs(np.asarray(edge_weights, np.float64)), 0.0)
  top = w.max(axis=0, keepdims=True)
  return np.divide(w, top, out=np.zeros_like(w), where=top > 0)


def significant_adjacency(
  edge_weights: np.ndarray, adjacency: np.ndarray, threshold: float = 0.1
) -> np.ndarray:
  """Bool [n_in, n_out]: edges whose per-output normalised weight exceeds `threshold`."""
  return normalized_edge_weights(edge_weights, adjacency) > threshold


@dataclasses.dataclass(frozen=True)
class LinearSCM:
  """The linear structural model of a set of edges: every output y_i = [s_t+1, r_t]_i is an OLS
  regression (with intercept) on its parents in x = [s_t, a_t], i.e. y = coef[0] + x @ coef[1:] with
  coef zero off the parents. `scale` is each output's training std (its NRMSE divides by it; an
  output of std <= 1e-12 has NRMSE 0). `meta` holds the identity of the env it was fitted on
  (`c2net_jax.identity`; empty in files that predate it)."""

  coef: np.ndarray  # [1 + n_in, n_out]
  scale: np.ndarray  # [n_out]
  n_state: int
  edges: int
  meta: dict[str, Any] = dataclasses.field(default_factory=dict)

  @property
  def identity(self) -> dict[str, str]:
    """{"env", "spec_fingerprint"} of the data it was fitted on ({} where none was recorded)."""
    return identity.record(self.meta)

  def predict(self, x: np.ndarray) -> np.ndarray:
    return self.coef[0] + np.asarray(x, np.float64) @ self.coef[1:]

  def save(self, path: str | os.PathLike) -> Path:
    """One artifact (`artifact.save`) of the four numeric fields as arrays, with the env's identity
    as its meta."""
    arrays = {"coef": self.coef, "scale": self.scale, "n_state": self.n_state, "edges": self.edges}
    return artifact.save(path, arrays, self.identity, kind=SCM_KIND, compress=True)

  @classmethod
  def load(cls, path: str | os.PathLike) -> "LinearSCM":
    def build(a, meta):
      return cls(a["coef"], a["scale"], int(a["n_state"]), int(a["edges"]), identity.record(meta))

    return artifact.read(path, build, "linear SCM", SCM_KIND)

  def output_nrmse(self, sq_error: np.ndarray) -> np.ndarray:
    """[n_out] sqrt(mean squared error) / scale per output; `sq_error` [n_out]."""
    err = np.sqrt(np.asarray(sq_error, np.float64))
    return np.divide(err, self.scale, out=np.zeros_like(err), where=self.scale > 1e-12)

  def nrmse(self, sq_error: np.ndarray) -> dict[str, float]:
    """`output_nrmse` averaged over the state outputs, the reward outputs and all."""
    n = self.output_nrmse(sq_error)
    return {
      "nrmse_state": float(n[: self.n_state].mean()),
      "nrmse_reward": float(n[self.n_state :].mean()),
      "nrmse_all": float(n.mean()),
    }


def fit_linear_scm(train: Transitions, adjacency: np.ndarray, n_state: int) -> LinearSCM:
  """Per-output OLS from the parents in `adjacency` [n_in, n_out] on `train` (step 2 above); it
  records `train`'s env."""
  x, y = train.inputs().astype(np.float64), train.outputs().astype(np.float64)
  coef = np.zeros((1 + x.shape[1], y.shape[1]))
  for i in range(y.shape[1]):
    parents = np.flatnonzero(adjacency[:, i])
    a = np.concatenate([np.ones((len(x), 1)), x[:, parents]], axis=1)
    c, *_ = np.linalg.lstsq(a, y[:, i], rcond=None)
    coef[0, i], coef[1 + parents, i] = c[0], c[1:]
  return LinearSCM(
    coef=coef,
    scale=y.std(0),
    n_state=n_state,
    edges=int(np.sum(adjacency)),
    meta=train.identity,
  )


def significant_scm(fitted: FittedNCM, train: Transitions, threshold: float = 0.1) -> LinearSCM:
  """The linear SCM of a fitted NCM's significant edges (what Table 1 scores), fitted on `train`,
  which must be of the NCM's env (`identity.check`, then the graph's variable names)."""
  identity.check("the dataset", train.identity, "the NCM", fitted.identity)
  check_compatible(train, fitted.graph)
  adj = significant_adjacency(fitted.edge_weights, fitted.graph.adjacency, threshold)
  return fit_linear_scm(train, adj, fitted.graph.n_state)


def linear_rmse(
  train: Transitions, test: Transitions, adjacency: np.ndarray, n_state: int
) -> dict[str, Any]:
  """Held-out RMSE of per-output OLS (with intercept) from the parents in `adjacency`."""
  scm = fit_linear_scm(train, adjacency, n_state)
  mse = np.mean((scm.predict(test.inputs()) - test.outputs().astype(np.float64)) ** 2, axis=0)
  return {
    "rmse": np.sqrt(mse).tolist(),
    "nrmse": scm.output_nrmse(mse).tolist(),
    **scm.nrmse(mse),
    "edges": scm.edges,
  }


def evaluate_models(
  train: Transitions,
  test: Transitions,
  graph: CausalGraph,
  configs: dict[str, NCMConfig],
  seeds: int = 1,
  threshold: float = 0.1,
  progress_fn: Callable[[str, dict[str, Any]], None] | None = None,
) -> tuple[dict[str, Any], dict[str, FittedNCM]]:
  """Fits every config on `train` and scores its significant edges on `test` (one Table 1 block)."""
  rows = [
    dict(
      model="graph (all discovered edges)",
      **linear_rmse(train, test, graph.adjacency, graph.n_state),
    ),
    dict(
      model="no edges (mean)",
      **linear_rmse(train, test, np.zeros_like(graph.adjacency), graph.n_state),
    ),
  ]
  fitted: dict[str, FittedNCM] = {}
  for name, cfg in configs.items():
    t0 = time.perf_counter()
    f = fit_ncm(train, graph, cfg, seeds=seeds, progress_fn=progress_fn)
    kept = significant_adjacency(f.edge_weights, graph.adjacency, threshold)
    row = dict(
      model=MODEL_LABELS.get(cfg.model, cfg.model),
      key=name,
      **linear_rmse(train, test, kept, graph.n_state),
    )
    row.update(
      fit_s=time.perf_counter() - t0,
      final_val_mse=float(np.mean(f.curve["val_mse"][:, -1])),
      weights=f.weights_dict(),
      kept_edges=[[graph.input_names[j], graph.output_names[i]] for j, i in np.argwhere(kept)],
    )
    rows.append(row)
    fitted[name] = f
  block = {
    "env": train.spec.name,
    "n_train": len(train),
    "n_test": len(test),
    "threshold": threshold,
    "graph_edges": graph.num_edges,
    "output_names": list(graph.output_names),
    "rows": rows,
    "configs": {k: dataclasses.asdict(c) for k, c in configs.items()},
    "seeds": seeds,
  }
  return block, fitted


def block_markdown(block: dict[str, Any]) -> str:
  """One env's Table 1 block as a markdown table."""
  lines = [
    f"### {block['env']} (train {block['n_train']}, held-out {block['n_test']} transitions; "
    f"discovered graph: {block['graph_edges']} edges)",
    "",
  ]
  cells = [
    (
      r["model"],
      r["edges"],
      f"{r['nrmse_state']:.4f}",
      f"{r['nrmse_reward']:.4f}",
      f"{r['nrmse_all']:.4f}",
      f"{r['final_val_mse']:.3f}" if "final_val_mse" in r else "-",
    )
    for r in block["rows"]
  ]
  header = "model | edges kept | nRMSE next state | nRMSE reward | nRMSE all"
  lines += table(f"{header} | held-out return MSE (std.)", cells, "lrrrrr")
  return "\n".join(lines) + "\n"


def verdict(block: dict[str, Any]) -> str:
  """An honest one-line comparison of GNN-NCM with the baselines on one block (by nRMSE all)."""
  models = [r for r in block["rows"] if "key" in r]
  gnn = [r for r in models if r["key"] == "gnn"]
  base = [r for r in models if r["key"] != "gnn"]
  if not gnn or not base:
    return ""
  g = gnn[0]
  best = min(base, key=lambda r: r["nrmse_all"])
  diff = g["nrmse_all"] - best["nrmse_all"]
  if abs(diff) < 1e-3:
    word = "ties with"
  elif diff < 0:
    word = "beats"
  else:
    word = "does not beat"
  line = (
    f"{block['env']}: GNN-NCM {word} the best baseline ({best['model']}) on nRMSE: {g['nrmse_all']:.4f} with "
    f"{g['edges']} edges vs {best['nrmse_all']:.4f} with {best['edges']} edges."
  )
  if g["edges"] == block["graph_edges"]:
    line += " GNN-NCM kept every discovered edge, so its row equals the full graph's: it wins by pruning nothing."
  elif g["edges"] > best["edges"] and diff < 0:
    line += " It keeps more edges than that baseline, so part of the gap is the larger parent sets."
  return line
