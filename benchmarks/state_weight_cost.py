"""Cost of the state-dependent causal weights W(s) @ m (what `--mode state` evaluates every step).

For a humanoid-sized discovered graph (`benchmarks/data/humanoid_smoke_graph.json`, 4,344 edges, from
the humanoid PPO smoke pipeline), evaluates c(s) = W(s) @ m for a batch of states in one VJP per state
and ensemble member, once with the GNN called joint (one [node, batch, hidden] array), once split
(`GNN.__call__`: the nodes that depend on the action apart from those that do not, so that the
derivative skips the latter), both vmapped over the states, and once `batched`: split, with the model
applied to all states at once and differentiated once (`make_batch_weight_vector_fn`). Reports XLA's cost analysis of the call: FLOPs (device
independent: the HLO before optimisation) and bytes accessed (after fusion, as this device's
compiler counts them), its best wall time, and checks that both paths give the same weights.
The params are a random init (cost does not depend on their values).

  python benchmarks/state_weight_cost.py [--hidden 128 32] [--seeds 1 4] [--states 4096] [--paths ...] [--head 256] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from c2net_jax.cli.common import setup_jax  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from _timing import best_of, device_name, fresh_head, fresh_ncm, load_edge_list_graph  # noqa: E402
from _timing import add_aggregation_argument, print_table, results_path, write_results, xla_cost  # noqa: E402
from c2net_jax.ncm import NCMConfig, make_batch_weight_vector_fn, make_weight_vector_fn  # noqa: E402


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument(
    "--graph", type=Path, default=ROOT / "benchmarks" / "data" / "humanoid_smoke_graph.json"
  )
  ap.add_argument("--hidden", nargs="+", type=int, default=[128, 32])
  ap.add_argument(
    "--seeds",
    nargs="+",
    type=int,
    default=[1],
    help="NCM ensemble sizes (state mode evaluates every member)",
  )
  ap.add_argument("--states", type=int, default=4096)
  ap.add_argument("--repeats", type=int, default=5)
  add_aggregation_argument(ap)
  ap.add_argument(
    "--paths",
    nargs="+",
    choices=("joint", "split", "batched"),
    default=["joint", "split", "batched"],
  )
  ap.add_argument(
    "--head",
    nargs="*",
    type=int,
    default=[],
    help="also time a distilled weight head (two layers of this width) on the same states: path 'head'",
  )
  ap.add_argument("--no-time", action="store_true", help="cost analysis only (no compile, no run)")
  ap.add_argument("--out", type=Path, default=None)
  args = ap.parse_args()
  setup_jax()
  graph = load_edge_list_graph(args.graph)
  ns = graph.n_state
  n_out = len(graph.output_names) - ns
  obs = jax.random.normal(jax.random.PRNGKey(0), (args.states, ns))
  mix = jnp.ones(n_out)
  device = device_name()
  out = results_path(args.out, f"state_weight_cost_{device.replace(' ', '_').lower()}")
  meta = dict(
    graph=args.graph.name,
    aggregation=args.aggregation,
    n_state=ns,
    n_action=graph.n_action,
    edges=int(graph.adjacency.sum()),
    states=args.states,
    note="one call = W(s) @ m for every state and member (one VJP each), vmapped over states",
  )
  rows = []
  jobs = [(hidden, seeds, args.paths) for hidden in args.hidden for seeds in args.seeds] + [
    (w, 1, ["head"]) for w in args.head
  ]
  for hidden, seeds, paths in jobs:
    if paths == ["head"]:
      head = fresh_head(ns, graph.n_action, n_out, hidden)
      params = head.params
    else:
      fresh = fresh_ncm(graph, NCMConfig(hidden=hidden), seeds)
      model, params, nz = (
        fresh.model.clone(aggregation=args.aggregation),
        fresh.params,
        fresh.normalizer,
      )
    results = {}
    for path in paths:
      if path == "head":  # W(s) @ m from a distilled MLP (c2net_jax.ncm.head)
        fn = jax.jit(head.batch_weight_vector_fn)
      elif path == "batched":  # split, applied to all states at once (make_batch_weight_vector_fn)
        fn = jax.jit(make_batch_weight_vector_fn(model, nz, ns))
      else:
        fn = jax.jit(
          jax.vmap(
            make_weight_vector_fn(model, nz, ns, split=path == "split"), in_axes=(None, 0, None)
          )
        )
      lowered = fn.lower(params, obs, mix)
      flops = xla_cost(lowered).get("flops")
      row = {
        "hidden": hidden,
        "seeds": seeds,
        "path": path,
        "gflop": float("nan") if flops is None else float(flops) / 1e9,
      }
      if args.no_time and flops is None:
        raise SystemExit("this backend gives no cost analysis before compiling; drop --no-time")
      if not args.no_time:
        t0 = time.perf_counter()
        compiled = lowered.compile()
        row["compile_s"] = time.perf_counter() - t0
        if flops is None:  # the compiled program's count (after the device compiler's rewrites)
          row["gflop"] = float(xla_cost(compiled).get("flops", float("nan"))) / 1e9
        row["gb_accessed"] = (
          float(xla_cost(compiled).get("bytes accessed", float("nan"))) / 1e9
        )  # after fusion, this device's compiler
        row["call_ms"], value = best_of(compiled, lambda r: (params, obs, mix), args.repeats)
        row["call_ms"] *= 1e3
        row["us_per_state"] = 1e3 * row["call_ms"] / args.states
        results[path] = np.asarray(value)
      rows.append(row)
      print({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}, flush=True)
    if "joint" in paths:  # the other paths against it
      joint = rows[-len(paths)]
      for row in rows[-len(paths) + 1 :]:
        row["flop_ratio_vs_joint"] = row["gflop"] / joint["gflop"]
        if results:
          row["speedup_vs_joint"] = joint["call_ms"] / row["call_ms"]
          scale = float(np.max(np.abs(results["joint"])))
          row["max_rel_diff_vs_joint"] = float(
            np.max(np.abs(results[row["path"]] - results["joint"]))
          ) / max(scale, 1e-30)
    write_results(out, rows, **meta)
  cols = [
    ("hidden", "hidden", "d"),
    ("seeds", "seeds", "d"),
    ("path", "path", ""),
    ("GFLOP per call", "gflop", ".1f"),
  ]
  if not args.no_time:
    cols += [("GB accessed", "gb_accessed", ".2f"), ("ms per call", "call_ms", ".2f")]
  print_table(rows, cols)
  print(f"device: {device}; written {out}")


if __name__ == "__main__":
  main()
