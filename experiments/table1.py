"""Table 1 reproduction: GNN-NCM vs the attention and MLP-scored baselines on lunar_lander, hopper and
causal_chain (significant edges -> held-out linear-regression RMSE; see `c2net_jax.ncm_eval`).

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

import jax  # noqa: E402
import scipy.stats  # noqa: E402

import envs  # noqa: E402
from c2net_jax import storage  # noqa: E402
from c2net_jax.collect import CollectConfig, collect_transitions, random_policy  # noqa: E402
from c2net_jax.data import Transitions  # noqa: E402
from c2net_jax.discover import DiscoverConfig, discover_graph  # noqa: E402
from c2net_jax.ncm import MODELS, NCMConfig  # noqa: E402
from c2net_jax.ncm_eval import block_markdown, evaluate_models, verdict  # noqa: E402


def dataset(name: str, cache_dir: Path | None) -> Transitions:
  path = cache_dir / f"{name}.npz" if cache_dir else None
  if path is not None and path.exists():
    return Transitions.load(path)
  if name == "lunar_lander":
    from lunar_lander import LunarCollectConfig, collect_lunar_lander

    data = collect_lunar_lander(LunarCollectConfig(num_transitions=20_000, noise_std=0.3, seed=0))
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


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--cache-dir", type=Path, default=None)
  ap.add_argument("--envs", default="lunar_lander,hopper,causal_chain")
  ap.add_argument("--hidden", type=int, default=64)
  ap.add_argument("--epochs", type=int, default=15)
  ap.add_argument("--seeds", type=int, default=1)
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
    block["seconds"] = time.perf_counter() - t0
    blocks.append(block)
    lines.append(verdict(block))
    print(block_markdown(block), flush=True)
  result = {
    "blocks": blocks,
    "verdicts": lines,
    "jax": jax.__version__,
    "packages": storage.package_versions(),
    "device": jax.devices()[0].device_kind,
    "configs": {k: c.to_dict() for k, c in configs.items()},
    "seeds": args.seeds,
    "command": _command(sys.argv[1:]),
  }
  storage.write_json(args.out / "table1.json", result)
  storage.write_text(args.out / "table1.md", render_markdown(result))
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
    "RMSE is close to the full graph's; an equal-edge-count comparison is not part of this table.",
    "",
  ]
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
