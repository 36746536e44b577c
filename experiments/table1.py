"""Table 1 reproduction: GNN-NCM vs the attention and MLP-scored baselines on lunar_lander, hopper and
causal_chain (significant edges -> held-out linear-regression RMSE; see `c2net_jax.ncm.evaluation`).

    python experiments/table1.py [--cache-dir DIR] [--envs lunar_lander,hopper,causal_chain]

Datasets (20k transitions each): lunar_lander from Gymnasium's heuristic + N(0, 0.3) noise
(`experiments/lunar_lander.py`), hopper (MJX) and causal_chain under the uniform random policy (`collect`).
`--cache-dir` keeps the collected datasets so a rerun skips collection (hopper's MJX compile takes
about a minute on CPU). Each dataset is split by episode (80/20, seed 0); the graph is discovered
with `c2net_jax.discover.discover_graph` (default fisherz test) on the training split, the NCMs are
fitted on the training split and every row is scored on the held-out split.
Writes experiments/results/table1.{json,md}.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from c2net_jax.cli.common import setup_jax  # noqa: E402

setup_jax()

import dataclasses  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
import scipy.stats  # noqa: E402

import envs  # noqa: E402
from c2net_jax import storage  # noqa: E402
from c2net_jax.collect import CollectConfig, collect_transitions, random_policy  # noqa: E402
from c2net_jax.data import Transitions  # noqa: E402
from c2net_jax.discover import DiscoverConfig, discover_graph, edge_metrics  # noqa: E402
from c2net_jax.evaluate.replication import across, ci_text  # noqa: E402
from c2net_jax.report.markdown import table  # noqa: E402
from c2net_jax.ncm import MODELS, NCMConfig, fit_ncm  # noqa: E402
from c2net_jax.ncm.evaluation import (
  MODEL_LABELS,
  block_markdown,
  evaluate_models,
  linear_rmse,
  normalized_edge_weights,
  significant_adjacency,
  verdict,
)


def dataset(name: str, cache_dir: Path | None) -> Transitions:
  path = cache_dir / f"{name}.npz" if cache_dir else None
  if path is not None and path.exists():
    return Transitions.load(path)
  if name == "lunar_lander":
    from lunar_lander import collect_lunar_lander

    data = collect_lunar_lander(CollectConfig(num_transitions=20_000, noise_std=0.3, seed=0))
  else:
    env = envs.make(name)
    data = collect_transitions(
      env,
      random_policy(env.action_size),
      CollectConfig(num_transitions=20_000, num_envs=64, seed=0),
    )
  if path is not None:
    data.save(path)
  return data


def equal_edges(
  train, test, graph, configs, seeds: int, truth=None, points: int = 5, progress_fn=None
) -> dict:
  """Each model's top-k discovered edges by its own normalised edge weight, for k from the smallest
  count any model keeps at the 0.1 cut to the full graph; per k the held-out nRMSE (all outputs) of
  the linear SCM on those edges, mean and 95 % CI over `seeds` independently fitted NCMs (and, given
  the true adjacency, the precision and recall of the k edges). The discovery score's own ranking is
  a reference row (one graph, no seeds)."""
  adjacency = np.asarray(graph.adjacency, bool)
  cand = np.argwhere(adjacency)
  total = len(cand)

  def top_k(weights: np.ndarray, k: int) -> np.ndarray:
    order = np.lexsort((-graph.score[adjacency], -weights[adjacency]))  # ties: discovery score
    adj = np.zeros_like(adjacency)
    chosen = cand[order[:k]]
    adj[chosen[:, 0], chosen[:, 1]] = True
    return adj

  weights, kept = {}, []
  for name, cfg in configs.items():
    weights[name] = []
    for s in range(seeds):
      f = fit_ncm(train, graph, dataclasses.replace(cfg, seed=s), progress_fn=progress_fn)
      weights[name].append(normalized_edge_weights(f.edge_weights, graph.adjacency))
      kept.append(int(significant_adjacency(f.edge_weights, graph.adjacency).sum()))
  ks = sorted({int(round(k)) for k in np.linspace(max(min(kept), 1), total, points)})

  def score(adj):
    row = {"nrmse_all": linear_rmse(train, test, adj, graph.n_state)["nrmse_all"]}
    if truth is not None:
      m = edge_metrics(adj, truth)
      row.update(precision=m["precision"], recall=m["recall"])
    return row

  rows = []
  for name, ws in weights.items():
    per_k = []
    for k in ks:
      scores = [score(top_k(w, k)) for w in ws]
      per_k.append({"k": k, **{m: across([r[m] for r in scores]) for m in scores[0]}})
    rows.append({"model": MODEL_LABELS.get(configs[name].model, name), "key": name, "per_k": per_k})
  reference = [
    {"k": k, **{m: across([v]) for m, v in score(top_k(graph.score, k)).items()}} for k in ks
  ]
  rows.append({"model": "discovery score (no NCM)", "key": "score", "per_k": reference})
  return {"ks": ks, "graph_edges": total, "kept_at_cut": kept, "seeds": seeds, "rows": rows}


def equal_edges_markdown(env: str, eq: dict) -> str:
  """One env's equal-edge table, then who wins at each k, whether that is within noise, and every
  pair of NCMs whose CIs do not overlap there (the top two can overlap while others separate)."""
  ks = eq["ks"]
  has_truth = "precision" in eq["rows"][0]["per_k"][0]
  lines = [
    f"#### {env}: held-out nRMSE (all outputs) of each model's top-k edges, mean [95 % CI] over "
    f"{eq['seeds']} NCM seeds ({eq['graph_edges']} discovered edges)",
    "",
  ]
  header, align = ["model", *(f"k = {k}" for k in ks)], "l" + "r" * len(ks)
  lines += table(header, [(r["model"], *map(_cell, r["per_k"])) for r in eq["rows"]], align)
  if has_truth:
    lines += [
      "",
      "Edge recovery against the true graph, precision / recall (means over seeds):",
      "",
    ]
    recovery = [
      (
        r["model"],
        *(f"{c['precision']['mean']:.2f} / {c['recall']['mean']:.2f}" for c in r["per_k"]),
      )
      for r in eq["rows"]
    ]
    lines += table(header, recovery, align)
  lines += [""]
  models = [r for r in eq["rows"] if r["key"] != "score"]
  for i, k in enumerate(ks):
    ranked = sorted(models, key=lambda r: r["per_k"][i]["nrmse_all"]["mean"])
    best, second = ranked[0]["per_k"][i]["nrmse_all"], ranked[1]["per_k"][i]["nrmse_all"]
    overlap = not best["ci"][1] < second["ci"][0]  # no CI (one seed): nothing is told apart
    apart = [
      f"{lo['model']} {_cell(lo['per_k'][i])} below {hi['model']} {_cell(hi['per_k'][i])}"
      for j, lo in enumerate(ranked)
      for hi in ranked[j + 1 :]
      if lo["per_k"][i]["nrmse_all"]["ci"][1] < hi["per_k"][i]["nrmse_all"]["ci"][0]
    ]
    lines.append(
      f"- k = {k}: lowest {ranked[0]['model']} ({best['mean']:.4f}), then {ranked[1]['model']} "
      f"({second['mean']:.4f}): "
      + ("within noise (the CIs overlap)" if overlap else "the CIs do not overlap")
      + (f"; separate CIs: {'; '.join(apart)}." if apart else "; every pair's CIs overlap.")
    )
  reference = next(r for r in eq["rows"] if r["key"] == "score")["per_k"]
  below = [
    k
    for i, k in enumerate(ks)
    if reference[i]["nrmse_all"]["mean"] < min(r["per_k"][i]["nrmse_all"]["ci"][0] for r in models)
  ]
  lines.append(
    f"- The discovery score's own ranking (no NCM) is below every model's 95 % CI at "
    f"{len(below)} of the {len(ks)} edge counts ({', '.join(map(str, below)) or 'none'})."
  )
  return "\n".join(lines) + "\n"


def _cell(c: dict) -> str:
  """One model's nRMSE at one k: mean [95 % CI]."""
  v = c["nrmse_all"]
  return f"{v['mean']:.4f} [{ci_text(v['ci'], '.4f')}]"


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--cache-dir", type=Path, default=None)
  ap.add_argument("--envs", default="lunar_lander,hopper,causal_chain")
  ap.add_argument("--hidden", type=int, default=64)
  ap.add_argument("--epochs", type=int, default=15)
  ap.add_argument("--seeds", type=int, default=1)
  ap.add_argument(
    "--equal-edge-seeds",
    type=int,
    default=5,
    help="independently fitted NCMs per model for the equal-edge table",
  )
  ap.add_argument("--out", type=Path, default=ROOT / "experiments" / "results")
  ap.add_argument(
    "--render-only", action="store_true", help="Rewrite table1.md from the existing table1.json."
  )
  args = ap.parse_args()
  if args.render_only:
    result = storage.read_json(args.out / "table1.json")
    result["command"] = _command(result["command"].split()[2:])
    storage.write_json(args.out / "table1.json", result)
    storage.write_text(args.out / "table1.md", render_markdown(result))
    return
  configs = {m: NCMConfig(model=m, hidden=args.hidden, epochs=args.epochs, seed=0) for m in MODELS}
  blocks, lines = [], []
  for name in args.envs.split(","):
    t0 = time.perf_counter()
    data = dataset(name, args.cache_dir)
    train, test = data.split(0.2, seed=0)
    graph = discover_graph(train, DiscoverConfig())
    block, fitted = evaluate_models(
      train,
      test,
      graph,
      configs,
      seeds=args.seeds,
      progress_fn=lambda e, i: print(f"[{name}] {e} {i}", flush=True),
    )
    if name.startswith("causal_chain"):
      truth = envs.make(name).true_action_influence()
      block["spearman_vs_true_influence"] = {
        k: float(scipy.stats.spearmanr(f.precomputed_weights.sum(1), truth.sum(1)).statistic)
        for k, f in fitted.items()
      }
      block["true_action_influence"] = truth.tolist()
    truth = envs.make(name).true_adjacency() if name.startswith("causal_chain") else None
    block["equal_edges"] = equal_edges(
      train,
      test,
      graph,
      configs,
      args.equal_edge_seeds,
      truth,
      progress_fn=lambda e, i: print(f"[{name}] equal-edge {e}", flush=True),
    )
    block["seconds"] = time.perf_counter() - t0
    blocks.append(block)
    lines.append(verdict(block))
    print(block_markdown(block), flush=True)
    storage.write_json(
      args.out / "table1.partial.json", {"blocks": blocks}
    )  # a killed run keeps these
  result = {
    "blocks": blocks,
    "verdicts": lines,
    "jax": jax.__version__,
    "packages": storage.package_versions(),
    "device": jax.devices()[0].device_kind,
    "configs": {k: c.to_dict() for k, c in configs.items()},
    "seeds": args.seeds,
    "equal_edge_seeds": args.equal_edge_seeds,
    "command": _command(sys.argv[1:]),
  }
  storage.write_json(args.out / "table1.json", result)
  storage.write_text(args.out / "table1.md", render_markdown(result))
  (args.out / "table1.partial.json").unlink(missing_ok=True)
  print(render_markdown(result))


def render_markdown(result: dict) -> str:
  """table1.md from table1.json's content (verdicts recomputed from the rows)."""
  gnn = result["configs"]["gnn"]
  md = [
    "# Table 1: world-model quality of each NCM's significant edges",
    "",
    "Edges with per-output normalised weight > 0.1 are kept; each next-state variable and reward is",
    "regressed (OLS) on its kept parents on the training split; the numbers are held-out RMSE divided",
    "by the output's training std (nRMSE; lower is better). `graph` and `no edges` are reference rows;",
    "the last column is each NCM's own validation MSE of the standardised Monte Carlo return.",
    f"Models: hidden {gnn['hidden']}, {gnn['epochs']} epochs, {result['seeds']} seed(s), lambda_sparse "
    f"{gnn['lambda_sparse']}; device {result['device']}, jax {result['jax']}. Command: `{result['command']}`.",
    "",
  ]
  for b in result["blocks"]:
    md.append(block_markdown(b))
    if "spearman_vs_true_influence" in b:
      md.append(
        "Spearman of sum_k W[:, k] with the true immediate influence (true_action_influence): "
        + ", ".join(f"{k} {v:.3f}" for k, v in b["spearman_vs_true_influence"].items())
        + "\n"
      )
  md += ["## Verdict", ""] + [f"- {verdict(b)}" for b in result["blocks"]]
  for b in result["blocks"]:
    models = sorted(
      (r for r in b["rows"] if "final_val_mse" in r), key=lambda r: r["final_val_mse"]
    )
    md.append(
      f"- {b['env']}: return prediction (validation MSE, standardised): "
      + ", ".join(f"{r['model']} {r['final_val_mse']:.3f}" for r in models)
      + f" (best: {models[0]['model']})."
    )
  md += [
    "",
    "At the 0.1 cut the GNN-NCM prunes least (its edge weights are the most uniform), so its edge-based",
    "RMSE is close to the full graph's: the comparison above rewards keeping edges. The tables below",
    "compare the models at equal edge counts instead.",
    "",
    "## Equal edge counts",
    "",
  ]
  for b in result["blocks"]:
    if "equal_edges" in b:
      md.append(equal_edges_markdown(b["env"], b["equal_edges"]))
  return "\n".join(md)


def _command(argv: list[str]) -> str:
  """The command line, with the (machine-specific) cache directory left out."""
  out, skip = [], False
  for a in argv:
    if skip:
      out.append("DIR")
      skip = False
      continue
    skip = a == "--cache-dir"
    out.append(a.split("=")[0] + "=DIR" if a.startswith("--cache-dir=") else a)
  return " ".join(["python experiments/table1.py"] + out)


if __name__ == "__main__":
  main()
